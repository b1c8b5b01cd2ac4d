# Rig B for chapter 5 case 1: parameter uncertainty only, delta f_i = -0.3 f_i (i = 2, 3).
# From (5.4)-(5.5): f2 = -(k x1 + b x2)/m and f3 = -h1 x2 - h2 x3, so the true plant has k, b,
# h1, h2 at 0.7 of the nominal values the controllers use (rig `model` = simulation.plant);
# m, Ap (g2) and h3 (g3) are not uncertain in (5.4). No load, no friction.
extends: sim_rig_b.yaml
name: sim_rig_b_c5_uncertain
description: >
  Rig B, Won (2015) chapter 5 case 1: true plant k, b, h1, h2 at 0.7 x nominal (delta f_i =
  -0.3 f_i of (5.4)); no load force, no friction.
simulation:
  plant_scale: {k: 0.7, b: 0.7, h1: 0.7, h2: 0.7}
