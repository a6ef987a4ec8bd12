# The ideal-profile half of the paper table of docs/reproduction.md (bench/reproduce.py --section
# paper) as a sweep: AFL, and AFLNN pre-trained to the paper's gains (the defaults) and to
# controller_best.yaml's, seed 0; with one seed a variant's median is its run's value.
#   scripts/sweep.sh studies/reproduce_paper_ideal.yaml     # -> studies/out/reproduce_paper_ideal/summary.md
# tests/test_reproduce.py holds these runs equal to the section's.
name: reproduce_paper_ideal
scenarios: [stabilize, circle]
controllers: [afl, aflnn]
profiles: [ideal]
set: {pretrain.gains: [[1.0, 1.0, 0.1], [0.0, 1.0, 0.5]]}   # the defaults; controller_best.yaml
metrics: [steady_state_error_m, overshoot_m, rms_radial_m, rms_tracking_m]
