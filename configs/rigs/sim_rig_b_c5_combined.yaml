# Rig B for chapter 5 cases 3-5: parameter uncertainty (k, b, h1, h2 at 0.7 x nominal, see
# sim_rig_b_c5_uncertain.yaml), FL = -600 N and Coulomb friction 1 N together. Noise-free.
extends: sim_rig_b.yaml
name: sim_rig_b_c5_combined
description: >
  Rig B, Won (2015) chapter 5 cases 3-5: delta f_i = -0.3 f_i (k, b, h1, h2 at 0.7 x nominal),
  FL = -600 N, Coulomb friction 1 N (tanh-smoothed); no sensor noise.
simulation:
  plant_scale: {k: 0.7, b: 0.7, h1: 0.7, h2: 0.7}
  plant: {coulomb_N: 1.0}
  load: {kind: constant, force_N: -600.0}
