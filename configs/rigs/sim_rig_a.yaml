# Simulated rig A: the quadruped-robot actuator of chapters 3-4 (Star Hydraulics flapper valve,
# LVDT, 16-bit ADC/DAC). Plant parameters: PAPER_NOTES section 2; h3 per metre of spool (trap 5.1).
name: sim_rig_a
description: >
  Rig A of Won (2015), chapters 3-4, simulated: plant (2.39) with second-order valve dynamics,
  chapter 3 load spring, device twins on an in-process CAN bus.
bus:
  interface: ehs_loopback   # in-process, fast; `virtual` (python-can) works too
  channel: ehs-sim-a
max_rate_hz: 10000
safety:                     # limits and actions: warn (event), hold (valve HOLD), stop (DISABLED)
  slew_ma_per_s: 1.0e+5     # 100 mA per ms: no brake on the controllers at 1 kHz, a guard above
  stroke: {min_m: -0.024, max_m: 0.024, braking_zone_m: 0.002, action: stop}
  pressure_max_pa: {max: 2.3e+07, cycles: 2, action: stop}
  force_max_n: {max: 1.2e+4, cycles: 2, action: stop}   # the rod's load cell
  supply_min_pa: {min: 1.5e+07, cycles: 5, action: stop}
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
    setpoint_cob_id: 0x201     # RPDO1: control word + INT16 setpoint
    status_cob_id: 0x181       # TPDO1: status word + actual current + counter
    rated_current_ma: 20.0     # setpoint 16384 = 20 mA
    current_limit_ma: 20.0     # saturation after the controller
    # CiA 301 0x1016: no master heartbeat for 300 ms (3 periods) and the amplifier, if enabled,
    # faults to 0 mA (EMCY 0x8130). Two late or lost heartbeats (a stalled VM, a busy link:
    # tens of ms) are tolerated; a dead bench's valve is off at most 0.3 s after its last beat.
    heartbeat_consumer_ms: 300
  sensors:
    lvdt:            {node_id: 2, cob_id: 0x182, range_min: -0.030, range_max: 0.030, bits: 16}
    pressure_a:      {node_id: 3, cob_id: 0x183, range_min: 0.0, range_max: 2.5e7, bits: 16}
    pressure_b:      {node_id: 4, cob_id: 0x184, range_min: 0.0, range_max: 2.5e7, bits: 16}
    pressure_supply: {node_id: 5, cob_id: 0x185, range_min: 0.0, range_max: 2.5e7, bits: 16}
    load_cell:       {node_id: 6, cob_id: 0x186, range_min: -2.0e4, range_max: 2.0e4, bits: 16}
simulation:
  plant:
    m: 0.5            # kg
    Ap: 5.058e-4      # m^2
    k: 5.561e5        # N/m (chapter 3; chapter 4 uses 0)
    b: 0.0            # N s/m
    h1: 3.2569e10     # 4 beta_e Ap / Vt
    h2: 2.1456        # 4 beta_e Ctl / Vt
    h3: 7.1693e9      # 4 beta_e Cd w / (Vt sqrt(rho)), per metre of spool
    kv: 1.333e-5      # m/mA
    Ps: 2.1e7         # Pa (printed in chapter 4)
    valve_dynamics: true
    wn: 950.0         # rad/s
    zeta: 0.5
    stroke_min_m: -0.026
    stroke_max_m: 0.026
    coulomb_N: 0.0
  load: {kind: constant, force_N: 0.0}
  noise:
    # chapter 3: position noise < 0.035 % of the full range (0.052 m) = 18.2 um; a uniform
    # distribution of that half-width has std 18.2/sqrt(3) = 10.5 um.
    lvdt: 1.05e-5
    pressure_a: 1.0e4
    pressure_b: 1.0e4
    pressure_supply: 1.0e4
    load_cell: 1.0
  # Integrator and step. ETDRK4 integrates the piston, the oil column and the spool exactly, so
  # rig A's fast, barely damped oil column (sqrt((h1 Ap + k)/m) = 5836 rad/s) neither limits its
  # step nor is damped numerically by it. (RK4 damps that mode by a rate that grows as
  # (omega h)^6: ~200 1/s at 2.5e-4 s, enough to make an unstable sampled loop look stable, and
  # 2.6 1/s at 1.0e-4 s, about the model's own leakage h2 = 2.1 1/s; hence `integrator: rk4`
  # with `max_step_s: 1.0e-4`, ten steps a period, before.) ETDRK4's step is set by accuracy
  # against solve_ivp Radau (tests/test_plant.py): at 5e-4 s, two steps per 1 kHz period, it
  # is as accurate as that RK4 (x1 within 5e-9 m smooth, 3.6e-8 m rough current; x3 within
  # 1.3e2 / 9.3e2 Pa) at a sixth of the cost (46k instead of 279k instructions a period).
  integrator: etdrk4
  max_step_s: 5.0e-4
  initial_position_m: 0.0
