# C4-1 (section 4.6.1, Figure 4.4): no disturbance; the position tracking controller (4.35)
# alone. Claim: the position tracks xd with a small error and a small force.
name: ch4-case1
description: "C4-1: flatness (4.35), no disturbance, xd = 8 mm sin(2 pi t), rig A (k = 0)"
rig: ../../rigs/sim_rig_a_ch4.yaml
controller:
  name: flatness
  gains: {k0: 1000.0, k1: 200000.0, k2: 2500.0, k3: 600.0, k1v: 100.0}   # section 4.6.1
reference: {kind: sine, amplitude_m: 0.008, frequency_hz: 1.0}
duration_s: 6.0        # Figures 4.4-4.7 show 0-6 s
rate_hz: 1000.0
mode: auto
seed: 0
log: {dir: logs}
