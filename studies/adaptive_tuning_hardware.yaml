# Issue 14's tuning set on the hardware profile: the adaptive variants tried there. Rigid-body
# fit only (the default) or with the non-ideal terms (rolling resistance, joint friction, levelling
# offsets) fitted too; the ball measurement's delay undone in the fit's data or not (the hardware
# profile's 15 ms is 2 holds at 10 ms, rounded as the simulator's sensor rounds it). 32 runs.
#
#   scripts/sweep.sh studies/adaptive_tuning_hardware.yaml --out runs/adaptive_tuning_hardware
name: adaptive-tuning-hardware
scenarios:
  - {name: circle}
  - {name: circle-slow}
  - {name: stabilize}
  - {name: wander, path_seed: [0, 1, 2, 3, 4]}
controllers: [adaptive]
profiles: [hardware]
set: {adaptive.non_ideal: [false, true], adaptive.ball_delay_holds: [0, 2]}
seeds: [0]
metrics: [rms_tracking_m, rms_radial_m, steady_state_error_m, max_error_m]
