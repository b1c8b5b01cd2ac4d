# C3-1 (PAPER_NOTES section 4; dissertation section 3.7.1, Figs. 3.2-3.3): simulation with noise,
# xd = 0.015 sin(2 pi t). Claim: the observer's estimates track all five states (the estimates
# are logged as controller internals x1_hat..x5_hat, the true states as plant x1..x5).
name: ch3-case1
description: C3-1 passivity + high-gain observer, 0.015 sin(2 pi t), chapter 3 noise
rig: ../../rigs/sim_rig_a_ch3.yaml
controller:
  name: passivity_hgo   # printed gains k1..k5 = 3000, 2500, 2300, 50, 100 are the defaults
reference: {kind: sine, amplitude_m: 0.015, frequency_hz: 1.0}
duration_s: 5.0         # Figs. 3.2-3.3 show 0-2.5 s
rate_hz: 1000.0         # the dissertation's rate
seed: 0
log: {dir: logs}
