# Simulated rig A as an EtherCAT segment: the plant and device twins of sim_rig_a.yaml behind
# the slaves of ethercat_rig_a.yaml. `ehs-bench sim-serve` serves it on `segment_ifname`;
# the bench's side is `bus.ifname` (veth0, the other end of the pair).
extends: ethercat_rig_a.yaml
name: sim_rig_a_ethercat
description: Simulated rig A behind an emulated EtherCAT segment (one slave per device)
simulation:
  plant:
    m: 0.5
    Ap: 5.058e-4
    k: 5.561e5
    b: 0.0
    h1: 3.2569e10
    h2: 2.1456
    h3: 7.1693e9
    kv: 1.333e-5
    Ps: 2.1e7
    valve_dynamics: true
    wn: 950.0
    zeta: 0.5
    stroke_min_m: -0.026
    stroke_max_m: 0.026
    coulomb_N: 0.0
  load: {kind: constant, force_N: 0.0}
  noise: {lvdt: 1.05e-5, pressure_a: 1.0e4, pressure_b: 1.0e4, pressure_supply: 1.0e4, load_cell: 1.0}
  integrator: etdrk4
  max_step_s: 5.0e-4
  initial_position_m: 0.0
  segment_ifname: veth1
