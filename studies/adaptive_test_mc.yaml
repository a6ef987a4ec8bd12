# Issue 14's test set on the Monte-Carlo +-20 % spread of studies/robustness.yaml (the same 13
# factors and seed: draws 0-9 of its 100, on the ideal profile, where only the rigid-body factors
# change the plant); the controllers keep the paper's design model. 650 runs.
#
#   scripts/sweep.sh studies/adaptive_test_mc.yaml --out runs/adaptive_test_mc
name: adaptive-test-mc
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
plant:
  draws: 10
  seed: 2026
  factors:
    m_b: {uniform: [0.8, 1.2]}
    r: {uniform: [0.8, 1.2]}
    I_px: {uniform: [0.8, 1.2]}
    I_py: {uniform: [0.8, 1.2]}
    rolling_resistance: {uniform: [0.8, 1.2]}
    joint_viscous_friction: {uniform: [0.8, 1.2]}
    joint_coulomb_friction: {uniform: [0.8, 1.2]}
    level_offset_x: {uniform: [0.8, 1.2]}
    level_offset_y: {uniform: [0.8, 1.2]}
    actuator_time_constant: {uniform: [0.8, 1.2]}
    ball_position_noise_std: {uniform: [0.8, 1.2]}
    ball_velocity_noise_std: {uniform: [0.8, 1.2]}
    measurement_delay: {uniform: [0.8, 1.2]}
