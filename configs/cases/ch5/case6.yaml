# Won (2015) chapter 5, case 6 (Fig. 5.10): case 4 with measurement noise.
# The lead's `reproduce` runs every compared controller on it (clf, blf, blf_hgdob, blf_dob);
# this file names the proposed one. Gains: the printed defaults (section 5.5).
# Reference: as case4.yaml.
name: ch5_case6
description: "case 4 conditions with |x1n| < 50 um, |x3n| < 5e4 Pa: DOB (5.8) against HGDOB"
rig: ../../rigs/sim_rig_b_c5_noise.yaml
controller: {name: blf_hgdob}
reference: {kind: near_rectangular, amplitude_m: 0.01, period_s: 4.0, transition_s: 0.5}
duration_s: 8.0     # the span of the dissertation's figures 5.4-5.10
rate_hz: 1000.0     # rig B's TwinCAT 3 rate; the rate study also runs 2 and 5 kHz
mode: auto
seed: 0
log: {dir: logs}
