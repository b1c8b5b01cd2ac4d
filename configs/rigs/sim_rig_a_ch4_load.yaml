# sim_rig_a_ch4 with chapter 4's rotational joint as the physical load on the piston (Figure 4.1):
# d = 294 sin(62.83 x1) + 20 sgn(x2) [N] (section 4.6.1), entering (4.3) as m x1'' = ... - d,
# i.e. as FL of (2.39) (positive opposes extension). sgn(x2) is tanh(x2/v_s) with v_s = 1 mm/s
# (2 % of the case's peak speed of 50 mm/s). Its stiffness near x2 = 0, a/(v_s m) = 4e4 1/s, is
# stepped explicitly by either integrator and needs step x 4e4 <= 2: 5e-5 s, 20 ETDRK4 steps per
# 1 kHz period (sim_rig_a_ch4's 2e-4 s would not resolve it; the config check refuses it). At
# 20 steps ETDRK4 is 7x closer to solve_ivp Radau in x1 and x3 than RK4 at the 40 (2.5e-5 s)
# used before, 3x further in x2 at the velocity reversals (tests/test_plant.py), at 0.7 of the
# cost: the load's tanh, not the oil column, sets the step here.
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
  max_step_s: 5.0e-5        # 20 ETDRK4 steps per 1 kHz period; see the header
