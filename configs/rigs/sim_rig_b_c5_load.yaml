# Rig B for chapter 5 case 2: load force and friction only, d2 = -FL/m - FF/m, d3 = 0.
# FL = -600 N (constant); FF = sgn(x2) N, smoothed as FF = Fc tanh(x2 / v_s) with the rig's
# v_s = 1 mm/s (Assumption 5.1: a differentiable approximation of the Coulomb friction).
extends: sim_rig_b.yaml
name: sim_rig_b_c5_load
description: >
  Rig B, Won (2015) chapter 5 case 2: FL = -600 N, Coulomb friction 1 N (tanh-smoothed);
  nominal parameters.
simulation:
  plant: {coulomb_N: 1.0}
  load: {kind: constant, force_N: -600.0}
