# Simulated rig A with CiA devices: the CiA 408 valve amplifier and CiA 404 transducers of
# rig_cia_pcan.yaml (extended, so the twins are built from the same device entries and
# EDS files as the drivers) in front of rig A's simulated plant, on the in-process bus:
#   ehs-bench run configs/experiments/quickstart.yaml --rig configs/rigs/sim_rig_cia.yaml
# The simulation block is sim_rig_a.yaml's (tests/test_bus_config.py checks the two are equal).
extends: rig_cia_pcan.yaml
name: sim_rig_cia
description: >
  Rig A of Won (2015), chapters 3-4, simulated behind CiA 408 / CiA 404 device twins built from
  their EDS files, on an in-process CAN bus.
bus:
  interface: ehs_loopback   # in-process, fast; `virtual` (python-can) works too
  channel: ehs-sim-cia
  bitrate: null             # null removes the real rig's: an in-process bus has no bit rate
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
