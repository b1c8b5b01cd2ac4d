# Simulated rig A with chapter 3's simulation noise (section 3.7.1): "the measurement noises in
# the position sensor and the input noise are 0.035 % and 0.15 % of the maximum ranges". Read as
# bounds on uniform noise (Remark 3.7: the position noise "is less than 0.035 % of the full
# range (+-0.026 m)"), each a percentage of the whole span:
#   position: 0.035 % of 0.052 m (+-0.026 m)  = 1.82e-5 m  half-width
#   input:    0.15 %  of 40 mA   (+-20 mA)    = 0.06 mA    half-width, on the torque-motor current
# `distribution: uniform` applies to every sensor, so the pressure and load-cell levels inherited
# from sim_rig_a.yaml (gaussian std 1e4 Pa, 1 N) are restated as uniform half-widths with the
# same standard deviation (x sqrt(3)); the chapter 3 controllers do not read them.
extends: sim_rig_a.yaml
name: sim_rig_a_ch3
description: >
  Rig A of Won (2015), chapter 3 simulations: plant (2.39) with valve dynamics and k = 5.561e5,
  uniform position noise +-0.035 % and input noise +-0.15 % of the full ranges.
simulation:
  noise:
    distribution: uniform
    lvdt: 1.82e-5          # m, 0.035 % of 0.052 m
    valve_current: 0.06    # mA, 0.15 % of 40 mA
    pressure_a: 1.7321e4   # Pa, = gaussian std 1e4 of sim_rig_a.yaml
    pressure_b: 1.7321e4
    pressure_supply: 1.7321e4
    load_cell: 1.7321      # N
