# The real rig A on SocketCAN: the devices of sim_rig_a.yaml (node ids, COB-ids, ADC ranges,
# rated current) on can0, with no simulation behind them, so `run` paces on the wall clock and
# imports nothing from sim_target. Bring the interface up first:
#   sudo ip link set can0 up type can bitrate 1000000
extends: sim_rig_a.yaml
name: rig_a
description: Rig A hardware on SocketCAN can0 (devices as in sim_rig_a.yaml)
bus:
  interface: socketcan
  channel: can0
simulation: null      # a real rig: nothing simulated stands behind the devices
