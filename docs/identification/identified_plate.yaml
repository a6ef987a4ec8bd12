# Plant parameters identified by scripts/identify.sh (docs/identification.md)
# (the worked example of docs/identification.md: python bench/identify_example.py wrote it from the
# excite run of docs/identification/unknown_plate.yaml)
# from: out/identify-example/excite.mcap
# command: identify out/identify-example/excite.mcap --fix m_b=0.0747483 --fix r=0.0154634 --validate out/identify-example/circle-slow.mcap --out out/identify-example/plant.yaml
# written 2026-12-22 02:54:10; fit RMS 0.4933 (start 0.6361) over 5998 holds
# Each identified value carries its standard error; the others say why they were not identified.
/**:
  ros__parameters:
    plant:
      m_b: 0.0747483  # held: fixed by the user (--fix)
      r: 0.0154634  # held: fixed by the user (--fix)
      I_b: 3.70099e-06  # identified, +- 3.3e-07
      I_px: 0.00331692  # identified, +- 5.83e-05
      I_py: 0.00454028  # identified, +- 7.37e-05
      I_pz: 0.00863  # held: these runs hardly excite it: standard error 108 % of its value
      g: 9.81  # from the start model (not identified here)
      rolling_resistance: 0.0184212  # identified, +- 0.0008
      rolling_resistance_speed: 0.0002  # from the start model (not identified here)
      joint_viscous_friction: 0.00229008  # identified, +- 0.000566
      joint_coulomb_friction: 0.00633755  # identified, +- 0.00012
      joint_friction_speed: 0.002  # from the start model (not identified here)
      level_offset_x: -0.0187345  # identified, +- 0.000734
      level_offset_y: 0.0216816  # identified, +- 0.000918
      actuator_time_constant: 0.00514481  # identified, +- 0.000302
      torque_scale: 1.12899  # identified, +- 0.00458
      torque_limit: 7.5  # from the start model (not identified here)
      motor_chain: true  # from the start model (not identified here)
      current_limit: 3.20917  # from the start model (not identified here)
      angle_limit: 0.3  # from the start model (not identified here)
      ball_position_noise_std: 0.0006  # from the start model (not identified here)
      ball_velocity_noise_std: 0.01  # from the start model (not identified here)
      measurement_delay: 0.015  # from the start model (not identified here)
