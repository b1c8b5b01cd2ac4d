# Won (2015) chapter 5, case 4 (Figs. 5.7-5.8): case 3 with a near-rectangular reference.
# The lead's `reproduce` runs every compared controller on it (clf, blf, blf_hgdob);
# this file names the proposed one. Gains: the printed defaults (section 5.5).
# Reference: the dissertation prints only a plot (Fig. 5.7: about +-10 mm over 8 s) and says it
# is "stiff" against the sine. Chosen: +-10 mm plateaus, period 4 s (two cycles in the 8 s the
# figures span), septic-smoothstep transitions of 0.5 s: peak speed 87.5 mm/s and acceleration
# 0.60 m/s^2, against the sine's 62.8 mm/s and 0.197 m/s^2; starts at rest at 0.
name: ch5_case4
description: "near-rectangular +-10 mm (period 4 s, 0.5 s transitions) on the case 3 plant"
rig: ../../rigs/sim_rig_b_c5_combined.yaml
controller: {name: blf_hgdob}
reference: {kind: near_rectangular, amplitude_m: 0.01, period_s: 4.0, transition_s: 0.5}
duration_s: 8.0     # the span of the dissertation's figures 5.4-5.10
rate_hz: 1000.0     # rig B's TwinCAT 3 rate; the rate study also runs 2 and 5 kHz
mode: auto
seed: 0
log: {dir: logs}
