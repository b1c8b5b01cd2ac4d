# C3-2 (section 3.7.1, Figs. 3.4-3.5): step response, simulation with noise. Claim: better
# transient than PI+FF, a small overshoot. The figures' axes run 0-6 mm over 0-2 s with the
# error starting at its largest, so: a 5 mm step at t = 0 without a rate limit (the text gives
# neither the size nor a rate limit).
name: ch3-case2
description: C3-2 passivity + high-gain observer, 5 mm step, chapter 3 noise
rig: ../../rigs/sim_rig_a_ch3.yaml
controller:
  name: passivity_hgo
reference: {kind: step, final_m: 0.005, t_step_s: 0.0}
duration_s: 2.0
rate_hz: 1000.0
seed: 0
log: {dir: logs}
