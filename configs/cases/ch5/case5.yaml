# Won (2015) chapter 5, case 5 (Fig. 5.9): case 4 without noise, DOB (5.8) against HGDOB.
# The lead's `reproduce` runs every compared controller on it (clf, blf, blf_hgdob, blf_dob);
# this file names the proposed one. Gains: the printed defaults (section 5.5).
# Reference: as case4.yaml.
name: ch5_case5
description: "case 4 conditions, noise-free: BLF with the DOB (5.8) against BLF with the HGDOB"
rig: ../../rigs/sim_rig_b_c5_combined.yaml
controller: {name: blf_hgdob}
reference: {kind: near_rectangular, amplitude_m: 0.01, period_s: 4.0, transition_s: 0.5}
duration_s: 8.0     # the span of the dissertation's figures 5.4-5.10
rate_hz: 1000.0     # rig B's TwinCAT 3 rate; the rate study also runs 2 and 5 kHz
mode: auto
seed: 0
log: {dir: logs}
