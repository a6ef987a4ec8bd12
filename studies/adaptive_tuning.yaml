# Issue 14's tuning set (docs/reproduction.md, "Mode adaptive: how it is judged"), on both
# profiles, adaptive with its defaults and its learning-off twin. The variants tried on the
# hardware profile: studies/adaptive_tuning_hardware.yaml. 80 runs.
#
#   scripts/sweep.sh studies/adaptive_tuning.yaml --out runs/adaptive_tuning
name: adaptive-tuning
scenarios:
  - {name: circle}
  - {name: circle-slow}
  - {name: stabilize}
  - {name: wander, path_seed: [0, 1, 2, 3, 4]}
controllers: [afl, aflnn, adaptive, bound]
profiles: [ideal, hardware]
set: {adaptive.learn: [true, false]}
seeds: [0]
metrics: [rms_tracking_m, rms_radial_m, steady_state_error_m, max_error_m]
