# Simulated rig B: the chapter 5 actuator (M454 flapper valve without spool sensor, LVDT, load
# cell, 12-bit ADC/DAC over EtherCAT). Three-state model: valve dynamics off, x4 = kv u (5.1).
name: sim_rig_b
description: >
  Rig B of Won (2015), chapter 5, simulated: plant (2.39) without valve dynamics, hydraulic
  coefficients derived from the physical table, 12-bit transducers.
bus:
  interface: ehs_loopback
  channel: ehs-sim-b
max_rate_hz: 10000
safety:                     # limits and actions: warn (event), hold (valve HOLD), stop (DISABLED)
  slew_ma_per_s: 1.0e+5     # 100 mA per ms: no brake on the controllers at 1 kHz, a guard above
  stroke: {min_m: -0.041, max_m: 0.041, braking_zone_m: 0.002, action: stop}
  pressure_max_pa: {max: 1.4e+07, cycles: 2, action: stop}
  force_max_n: {max: 4.0e+3, cycles: 2, action: stop}   # the rod's load cell
  supply_min_pa: {min: 8.0e+06, cycles: 5, action: stop}
  velocity_max_mps: {max: 0.6, cycles: 3, action: stop}
  jump_max_mps: {max: 2.0, action: warn}       # LVDT spikes: logged, kept out of the velocity
  tracking_error_max_m: {max: 0.010, cycles: 5, action: warn}
  stale: {cycles: 3, action: stop}             # a needed sensor or the valve silent 3 cycles
  frozen: {cycles: 10, action: stop}
  broken_wire: {cycles: 1, action: stop}
  controller_output: {cycles: 1, action: stop}
  overruns: {cycles: 10, action: stop}
  valve_fault: {cycles: 1, action: stop}
  foreign_master: {cycles: 1, action: stop}    # a frame on the bench's own ids: a second master
  heartbeat_timeout_s: 0.35                   # devices beat every 100 ms
  stop_ramp_s: 0.05
devices:
  sync_cob_id: 0x080
  master:                      # the bench: NMT master, heartbeat producer (0x700 + 127 = 0x77F)
    node_id: 127
    heartbeat_ms: 100
  valve:
    node_id: 1
    setpoint_cob_id: 0x201
    status_cob_id: 0x181
    rated_current_ma: 20.0     # not printed; chosen (about 3x the 20 sin(pi t) mm demand)
    current_limit_ma: 20.0
    # CiA 301 0x1016: no master heartbeat for 300 ms (3 periods) and the amplifier, if enabled,
    # faults to 0 mA (EMCY 0x8130). Two late or lost heartbeats (a stalled VM, a busy link:
    # tens of ms) are tolerated; a dead bench's valve is off at most 0.3 s after its last beat.
    heartbeat_consumer_ms: 300
  sensors:
    lvdt:            {node_id: 2, cob_id: 0x182, range_min: -0.050, range_max: 0.050, bits: 12}
    pressure_a:      {node_id: 3, cob_id: 0x183, range_min: 0.0, range_max: 1.6e7, bits: 12}
    pressure_b:      {node_id: 4, cob_id: 0x184, range_min: 0.0, range_max: 1.6e7, bits: 12}
    pressure_supply: {node_id: 5, cob_id: 0x185, range_min: 0.0, range_max: 1.6e7, bits: 12}
    load_cell:       {node_id: 6, cob_id: 0x186, range_min: -5.0e3, range_max: 5.0e3, bits: 12}
simulation:
  plant:
    m: 10.0           # kg
    Ap: 4.812e-4      # m^2
    k: 50.0           # N/m
    b: 1000.0         # N s/m
    physical:
      beta_e: 1.8e9     # Pa
      Vt: 6.2e-5        # m^3
      Cd: 0.6
      w: 5.2e-3         # m
      rho: 840.0        # kg/m^3
      Cil: 2.48815e-14  # m^3/(s Pa)
      Cel: 1.666e-14    # m^3/(s Pa)
    kv: 1.33e-5       # m/mA
    Ps: 12.0e6        # Pa
    valve_dynamics: false
    stroke_min_m: -0.043
    stroke_max_m: 0.043
    coulomb_N: 0.0
  load: {kind: constant, force_N: 0.0}
  noise: {}           # chapter 5 cases 1-5 are noise-free; case 6 adds noise
  # ETDRK4 (oil column and piston exact), 2 steps per 1 kHz period: 8x closer to solve_ivp
  # Radau than RK4 at 2.5e-4 s (4 steps), the step here before (tests/test_plant.py)
  integrator: etdrk4
  max_step_s: 5.0e-4
  initial_position_m: 0.0
