# C4-3 (section 4.6.1, Figure 4.6): the rotational load, (4.35) with Friedland's adaptation
# (4.34). Claim: the estimate is poor near zero velocity, so the error peaks there.
# ka and mu are not printed: ka = 10, mu = 1 (adaptation rate ka mu/m = 20 1/s, matched to the
# DOB's sqrt(kI) = 18.8 rad/s; see ehs_bench/controllers/ch4.py).
name: ch4-case3
description: "C4-3: flatness + Friedland (4.34) under the rotational load, xd = 8 mm sin(2 pi t)"
rig: ../../rigs/sim_rig_a_ch4_load.yaml
controller:
  name: flatness_friedland
  gains: {k0: 1000.0, k1: 200000.0, k2: 2500.0, k3: 600.0, k1v: 100.0, ka: 10.0, mu: 1.0}
reference: {kind: sine, amplitude_m: 0.008, frequency_hz: 1.0}
duration_s: 6.0
rate_hz: 1000.0
mode: auto
seed: 0
log: {dir: logs}
