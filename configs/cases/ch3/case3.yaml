# C3-3 (section 3.7.2, Figs. 3.8-3.9): the experiment, 0.015 sin(2 pi t) at 1 kHz; the figures
# show 15-17.5 s. Claim: passivity + HGO error < 40 % of PI+FF's, with similar current. The
# bench stands in for the real rig with the chapter 3 noise; the rig's static friction and
# asymmetry, which the text blames for the error peaks at reversals, are not printed and not
# modelled.
name: ch3-case3
description: C3-3 passivity + high-gain observer, 1 Hz 15 mm sine, 17.5 s as in Figs. 3.8-3.9
rig: ../../rigs/sim_rig_a_ch3.yaml
controller:
  name: passivity_hgo
reference: {kind: sine, amplitude_m: 0.015, frequency_hz: 1.0}
duration_s: 17.5
rate_hz: 1000.0
seed: 0
log: {dir: logs}
