# Simulated rig A served by another process (`ehs-bench sim-serve configs/rigs/sim_rig_a.yaml`),
# reached over python-can-remote on loopback. To the bench this is hardware: no `simulation`
# block, realtime pacing, nothing from sim_target imported.
extends: sim_rig_a.yaml
name: remote_sim_rig_a
description: Simulated rig A in a separate process, over python-can-remote on 127.0.0.1
bus:
  interface: remote
  channel: ws://127.0.0.1:54701/
simulation: null
