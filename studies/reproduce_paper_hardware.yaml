# The hardware-profile half of the paper table of docs/reproduction.md (bench/reproduce.py
# --section paper) as a sweep: AFL, and AFLNN pre-trained to the paper's gains (the defaults) and
# to controller_best.yaml's, seed 0; with one seed a variant's median is its run's value. The
# final positions are in results.csv (final_x_m, final_y_m).
#   scripts/sweep.sh studies/reproduce_paper_hardware.yaml  # -> studies/out/reproduce_paper_hardware/
# tests/test_reproduce.py holds these runs equal to the section's.
name: reproduce_paper_hardware
scenarios: [stabilize, circle-slow]
controllers: [afl, aflnn]
profiles: [hardware]
set: {pretrain.gains: [[1.0, 1.0, 0.1], [0.0, 1.0, 0.5]]}   # the defaults; controller_best.yaml
metrics: [steady_state_error_m, rms_radial_m, mean_radial_error_m, rms_tracking_m]
