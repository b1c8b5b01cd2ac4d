# C4-4 (section 4.6.1, Figure 4.7): the rotational load, the proposed method: DOB (4.6)-(4.7)
# with kP = 10 pi, kI = (6 pi)^2 and the VSC term of (4.26) with d~max ("dLmax") = 5 N.
# Claim: the error is back near case 1's and d_hat tracks d (compare internals d_hat with the
# plant's FL in the log).
name: ch4-case4
description: "C4-4: flatness + DOB + VSC (4.26) under the rotational load, xd = 8 mm sin(2 pi t)"
rig: ../../rigs/sim_rig_a_ch4_load.yaml
controller:
  name: flatness_dob
  gains:
    k0: 1000.0
    k1: 200000.0
    k2: 2500.0
    k3: 600.0
    k1v: 100.0
    kP: 31.41592653589793      # 10 pi
    kI: 355.3057584392169      # (6 pi)^2
    d_tilde_max: 5.0           # printed "dLmax"
reference: {kind: sine, amplitude_m: 0.008, frequency_hz: 1.0}
duration_s: 6.0
rate_hz: 1000.0
mode: auto
seed: 0
log: {dir: logs}
