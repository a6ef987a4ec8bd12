# Monte-Carlo robustness of AFL and AFLNN (the paper's settings) on the hardware profile:
# every physical and non-ideal parameter of the plant drawn within +-20 % of its nominal value
# (uniform, independent, 100 draws), the controllers' design model left at the paper's nominal
# plant (they do not know the draw). Draw d is the same plant for both controllers and all three
# scenarios. The summary is in docs/sweeps.md ("Robustness study").
#
#   scripts/sweep.sh studies/robustness.yaml          # ~600 runs; a 2-core machine: see docs
name: robustness
scenarios:
  - {name: stabilize}
  - {name: circle}
  - {name: circle-slow}
controllers: [afl, aflnn]
profiles: [hardware]
seeds: [0]
plant:
  draws: 100
  seed: 2026
  factors:
    # the ball (its inertia follows m r^2: a solid ball stays solid) and the plate
    m_b: {uniform: [0.8, 1.2]}
    r: {uniform: [0.8, 1.2]}
    I_px: {uniform: [0.8, 1.2]}
    I_py: {uniform: [0.8, 1.2]}
    # the non-ideal effects of plant_hardware.yaml
    rolling_resistance: {uniform: [0.8, 1.2]}
    joint_viscous_friction: {uniform: [0.8, 1.2]}
    joint_coulomb_friction: {uniform: [0.8, 1.2]}
    level_offset_x: {uniform: [0.8, 1.2]}
    level_offset_y: {uniform: [0.8, 1.2]}
    actuator_time_constant: {uniform: [0.8, 1.2]}
    ball_position_noise_std: {uniform: [0.8, 1.2]}
    ball_velocity_noise_std: {uniform: [0.8, 1.2]}
    measurement_delay: {uniform: [0.8, 1.2]}
metrics: [rms_tracking_m, rms_radial_m, steady_state_error_m, max_error_m]
