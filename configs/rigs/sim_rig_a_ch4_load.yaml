# sim_rig_a_ch4 with chapter 4's rotational joint as the physical load on the piston (Figure 4.1):
# d = 294 sin(62.83 x1) + 20 sgn(x2) [N] (section 4.6.1), entering (4.3) as m x1'' = ... - d,
# i.e. as FL of (2.39) (positive opposes extension). sgn(x2) is tanh(x2/v_s) with v_s = 1 mm/s
# (2 % of the case's peak speed of 50 mm/s); the RK4 step of sim_rig_a_ch4 resolves it.
extends: sim_rig_a_ch4.yaml
name: sim_rig_a_ch4_load
description: >
  Rig A, chapter 4 model, with the rotational load d = 294 sin(62.83 x1) + 20 sgn(x2) N (4.4).
bus:
  channel: ehs-sim-a-ch4-load
simulation:
  load:
    kind: rotational
    force_N: null           # the base's constant-load key does not apply
    amplitude_N: 294.0      # mL
    spatial_rad_per_m: 62.83  # r
    coulomb_N: 20.0         # a
    smoothing_mps: 1.0e-3   # v_s of tanh(x2/v_s)
