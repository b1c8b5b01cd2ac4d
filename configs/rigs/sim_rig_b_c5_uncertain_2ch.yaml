# Rig B for chapter 5 case 1 with the two-chamber plant (2.19)-(2.22), (2.26) instead of (2.39):
# PA and PB each with its own volume VA0 + Ap x1, VB0 - Ap x1 (Vt/2 each at centre), the
# metering edges from Ps and Pr = 0, a cavitation floor at 1e4 Pa. Stepped by RK4 (the plant's
# own stepper) at 4 steps a period: the oil column, 1640 rad/s at centre and 2200 rad/s at the
# stops, times 2.5e-4 s is 0.55 at most (tests/test_plant_two_chamber.py).
extends: sim_rig_b_c5_uncertain.yaml
name: sim_rig_b_c5_uncertain_2ch
description: >
  As sim_rig_b_c5_uncertain (Won (2015) chapter 5 case 1), with the two-chamber plant: the A and B
  transducers read the chambers' own pressures.
simulation:
  integrator: rk4
  max_step_s: 2.5e-4
  chambers: {area_ratio: 1.0, Pr: 0.0, cavitation_floor_pa: 1.0e4, cavitation_band_pa: 1.0e5}
