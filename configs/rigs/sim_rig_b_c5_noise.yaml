# Rig B for chapter 5 case 6: the case 3-5 plant plus the printed measurement noise,
# |x1n| < 50 um and |x3n| < 5e4 Pa, uniform. x3 = PA - PB comes from two transducers with
# independent noise, so each gets half the bound: |nA - nB| <= 2.5e4 + 2.5e4 = 5e4 Pa (the
# printed bound; nA - nB is then triangular on (-5e4, 5e4), std 2.04e4 Pa). The 12-bit ADCs
# of sim_rig_b quantise on top (LVDT 24.4 um, pressures 3.9 kPa per count).
extends: sim_rig_b.yaml
name: sim_rig_b_c5_noise
description: >
  Rig B, Won (2015) chapter 5 case 6: as cases 3-5 (delta f_i = -0.3 f_i, FL = -600 N, 1 N
  Coulomb friction) with uniform noise |x1n| < 50 um and 2.5e4 Pa on each of PA and PB.
simulation:
  plant_scale: {k: 0.7, b: 0.7, h1: 0.7, h2: 0.7}
  plant: {coulomb_N: 1.0}
  load: {kind: constant, force_N: -600.0}
  noise: {distribution: uniform, lvdt: 5.0e-5, pressure_a: 2.5e4, pressure_b: 2.5e4}
# The bench's safety layer stays on, with one change for this simulation study: a pressure
# transducer at its rail is logged as a warning instead of stopping the run. The three-state
# model splits PL symmetrically (PB = (Ps - PL)/2), so a transient PL > Ps shows as PB < 0, a
# reading a real chamber cannot produce (it would cavitate at ~0 Pa); the dissertation's
# simulations have no transducer ranges at all. On hardware keep `broken_wire: stop`.
safety:
  broken_wire: {cycles: 1, action: warn}
