# C4-2 (section 4.6.1, Figure 4.5): the rotational load d = 294 sin(62.83 x1) + 20 sgn(x2) N,
# still (4.35) alone. Claim: a larger error than case 1, force peaks at velocity reversals.
name: ch4-case2
description: "C4-2: flatness (4.35) under d = 294 sin(62.83 x1) + 20 sgn(x2), xd = 8 mm sin(2 pi t)"
rig: ../../rigs/sim_rig_a_ch4_load.yaml
controller:
  name: flatness
  gains: {k0: 1000.0, k1: 200000.0, k2: 2500.0, k3: 600.0, k1v: 100.0}   # section 4.6.1
reference: {kind: sine, amplitude_m: 0.008, frequency_hz: 1.0}
duration_s: 6.0
rate_hz: 1000.0
mode: auto
seed: 0
log: {dir: logs}
