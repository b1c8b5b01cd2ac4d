# Simulated rig A as chapter 4 models it: the three-state plant (4.5), no load spring (k = 0,
# section 4.6.1), no valve dynamics (x4 = kv u, (4.1)), no disturbance. Everything else (devices,
# 16-bit transducers and DAC, Ps = 21 MPa, h1..h3, stroke) is sim_rig_a's.
#
# Noise: none. Chapter 4's simulations (section 4.6.1) state no sensor noise, only the rig's
# 16-bit A/D and D/A (section 4.6.2), which the device twins' quantisation keeps (LVDT LSB
# 0.92 um, pressure LSB 381 Pa).
#
# max_step_s: 2.5e-5 s, not sim_rig_a's 2.5e-4. With the spool algebraic, the controller's
# current steps reach the oil column sqrt(h1 Ap/m) = 5740 rad/s (914 Hz) directly; RK4 at
# 2.5e-4 s (omega h = 1.43) damps that mode by ~190 1/s where the model has h2/2 = 1 1/s, and
# that numerical damping alone decides whether chapter 4's law is stable at 1 kHz (it hides a
# sampled-loop instability). At 2.5e-5 s (omega h = 0.14) RK4's damping is 2e-3 1/s, and the
# rotational load's tanh friction (stiffness a/(v_s m) = 4e4 1/s) is resolved (h a/(v_s m) = 1).
extends: sim_rig_a.yaml
name: sim_rig_a_ch4
description: >
  Rig A of Won (2015) as chapter 4 simulates it: three-state plant (4.5), k = 0, x4 = kv u,
  no disturbance, no sensor noise (16-bit quantisation only).
bus:
  channel: ehs-sim-a-ch4
simulation:
  plant:
    k: 0.0                  # N/m (section 4.6.1: k = 0, b = 0)
    valve_dynamics: false   # (4.1): x4 = kv u
  load: {kind: constant, force_N: 0.0}
  noise:
    lvdt: 0.0
    pressure_a: 0.0
    pressure_b: 0.0
    pressure_supply: 0.0
    load_cell: 0.0
    valve_current: 0.0
  max_step_s: 2.5e-5        # 40 RK4 steps per 1 kHz period; see the header
