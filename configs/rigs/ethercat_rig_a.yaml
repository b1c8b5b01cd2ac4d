# Rig A over EtherCAT: each device an EtherCAT slave (its ESI in configs/devices), the segment
# on the network interface `ifname`. To the bench this is hardware: no `simulation` block,
# realtime pacing. The simulated segment `ehs-bench sim-serve configs/rigs/sim_rig_a_ethercat.yaml`
# answers as this segment does (on the other end of a veth pair, see README "EtherCAT").
extends: sim_rig_a.yaml
name: ethercat_rig_a
description: Rig A's devices as EtherCAT slaves (CiA 408 amplifier, transducers) through pysoem
bus:
  interface: ethercat
  channel: null
  ifname: veth0             # the NIC the segment is cabled to (a real rig: e.g. eth1)
  slaves:                   # in segment order, each carrying one device
    - {device: lvdt, esi: ehs_sim_sensor.xml}
    - {device: pressure_a, esi: ehs_sim_sensor.xml}
    - {device: pressure_b, esi: ehs_sim_sensor.xml}
    - {device: pressure_supply, esi: ehs_sim_sensor.xml}
    - {device: load_cell, esi: ehs_sim_sensor.xml}
    - {device: valve, esi: ehs_sim_valve.xml}
simulation: null
