# C3-4 (section 3.7.2, Figs. 3.11-3.12): 0.015 sin(6 pi t), peak speed 0.28 m/s, about the
# valve's no-load speed at 20 mA (PAPER_NOTES section 5). Claim: flow-limited, both controllers
# saturate the current; the proposed method's amplitude is > 120 % of PI+FF's.
name: ch3-case4
description: C3-4 passivity + high-gain observer, 0.015 sin(6 pi t), flow-limited
rig: ../../rigs/sim_rig_a_ch3.yaml
controller:
  name: passivity_hgo
reference: {kind: sine, amplitude_m: 0.015, frequency_hz: 3.0}
duration_s: 5.0
rate_hz: 1000.0
seed: 0
log: {dir: logs}
