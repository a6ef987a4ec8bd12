# Issue 14's test set on the ideal plant (declared in docs/reproduction.md, "Mode adaptive: how
# it is judged"): report only, nothing is tuned on it. 65 runs; bench/adaptive_study.py judges it.
#
#   scripts/sweep.sh studies/adaptive_test_ideal.yaml --out runs/adaptive_test_ideal
name: adaptive-test-ideal
scenarios:
  - {name: circle, radius: [0.04, 0.07], omega: [3.0, 5.0]}
  - {name: figure8, size: 0.06, omega: [2.0, 3.0]}
  - {name: square, side: 0.1, period: 8.0}
  - {name: stabilize, target: [-0.08, 0.05]}
  - {name: wander, path_seed: [100, 101, 102, 103, 104]}
controllers: [afl, aflnn, adaptive, bound]
set: {adaptive.learn: [true, false]}    # false: the learning-off twin (design model's inverse)
seeds: [0]
metrics: [rms_tracking_m, rms_radial_m, steady_state_error_m, max_error_m]
profiles: [ideal]
