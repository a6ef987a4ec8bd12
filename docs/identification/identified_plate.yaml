# Plant parameters identified by scripts/identify.sh (docs/identification.md)
# (the worked example of docs/identification.md: python bench/identify_example.py wrote it from the
# excite run of docs/identification/unknown_plate.yaml)
# from: out/identify-example/excite.mcap
# command: identify out/identify-example/excite.mcap --fix m_b=0.0747483 --fix r=0.0154634 --validate out/identify-example/circle-slow.mcap --out out/identify-example/plant.yaml
# written 2026-12-22 03:27:51; fit RMS 0.4718 (start 0.6242) over 5998 holds
# Each identified value carries its standard error; the others say why they were not identified.
/**:
  ros__parameters:
    plant:
      m_b: 0.0747483  # held: fixed by the user (--fix)
      r: 0.0154634  # held: fixed by the user (--fix)
      I_b: 3.70335e-06  # identified, +- 4.77e-07
      I_px: 0.00315068  # identified, +- 7.74e-05
      I_py: 0.00450215  # identified, +- 0.000105
      I_pz: 0.00863  # held: these runs hardly excite it: standard error 260 % of its value
      g: 9.81  # from the start model (not identified here)
      rolling_resistance: 0.0184731  # identified, +- 0.00115
      rolling_resistance_speed: 0.0002  # from the start model (not identified here)
      joint_viscous_friction: 0.002  # held: these runs hardly excite it: standard error 0.00079 against a typical size of 0.002
      joint_coulomb_friction: 0.00643301  # identified, +- 0.000106
      joint_friction_speed: 0.002  # from the start model (not identified here)
      level_offset_x: -0.0187381  # identified, +- 0.00106
      level_offset_y: 0.0216745  # identified, +- 0.00133
      actuator_time_constant: 0.00494528  # identified, +- 0.000396
      torque_scale: 1.13075  # identified, +- 0.00613
      torque_limit: 7.5  # from the start model (not identified here)
      motor_chain: true  # from the start model (not identified here)
      current_limit: 3.20917  # from the start model (not identified here)
      angle_limit: 0.3  # from the start model (not identified here)
      ball_position_noise_std: 0.0006  # from the start model (not identified here)
      ball_velocity_noise_std: 0.01  # from the start model (not identified here)
      measurement_delay: 0.015  # from the start model (not identified here)
