# Won (2015) chapter 5, case 1 (Fig. 5.4): parameter uncertainty only, delta f_i = -0.3 f_i.
# The lead's `reproduce` runs every compared controller on it (clf, blf, blf_hgdob);
# this file names the proposed one. Gains: the printed defaults (section 5.5).
name: ch5_case1
description: "yd = 20 sin(pi t) mm on rig B with k, b, h1, h2 at 0.7 x nominal"
rig: ../../rigs/sim_rig_b_c5_uncertain.yaml
controller: {name: blf_hgdob}
reference: {kind: sine, amplitude_m: 0.02, frequency_hz: 0.5}   # yd = 20 sin(pi t) mm (Fig. 5.3)
duration_s: 8.0     # the span of the dissertation's figures 5.4-5.10
rate_hz: 1000.0     # rig B's TwinCAT 3 rate; the rate study also runs 2 and 5 kHz
mode: auto
seed: 0
log: {dir: logs}
