# The quick start: rig A simulated, PI with velocity feedforward (4.36), 1 Hz sine, 5 s at 1 kHz.
name: quickstart
description: PI+FF tracking xd = 0.015 sin(2 pi t) m on simulated rig A
rig: ../rigs/sim_rig_a.yaml
controller:
  name: pi_ff
  gains: {kp: 1500.0, ki: 200.0, kff: 100.0}   # (4.36) as printed in chapter 4
reference: {kind: sine, amplitude_m: 0.015, frequency_hz: 1.0}
duration_s: 5.0
rate_hz: 1000.0
mode: auto          # lockstep on a simulated rig
seed: 0
log: {dir: logs}
