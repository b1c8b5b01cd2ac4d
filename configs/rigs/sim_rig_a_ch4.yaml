# Simulated rig A as chapter 4 models it: the three-state plant (4.5), no load spring (k = 0,
# section 4.6.1), no valve dynamics (x4 = kv u, (4.1)), no disturbance. Everything else (devices,
# 16-bit transducers and DAC, Ps = 21 MPa, h1..h3, stroke) is sim_rig_a's.
#
# Noise: none. Chapter 4's simulations (section 4.6.1) state no sensor noise, only the rig's
# 16-bit A/D and D/A (section 4.6.2), which the device twins' quantisation keeps (LVDT LSB
# 0.92 um, pressure LSB 381 Pa).
#
# Step: 2e-4 s (5 ETDRK4 steps per 1 kHz period), not sim_rig_a's 5e-4. With the spool algebraic,
# the controller's current steps reach the oil column sqrt(h1 Ap/m) = 5740 rad/s (914 Hz)
# directly and ring it every period; ETDRK4 integrates that mode exactly (no numerical damping,
# which with RK4 decided whether chapter 4's law is stable at 1 kHz: RK4 at 2.5e-4 s damps it by
# ~190 1/s where the model has h2/2 = 1 1/s, hiding a sampled-loop instability, so RK4 needed
# 2.5e-5 s, 40 steps), but the orifice flow that the ringing modulates is explicit: 5 steps are
# as accurate against solve_ivp Radau as RK4's 40 (tests/test_plant.py), at a ninth of the
# cost (94k instead of 826k instructions a period).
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
  integrator: etdrk4
  max_step_s: 2.0e-4        # 5 steps per 1 kHz period; see the header
