# The "plate nobody measured" of docs/identification.md's worked example: the hardware profile
# with every identifiable parameter moved by a factor in [0.7, 1.3] (drawn_plant(15) of
# ballplate_bringup.identification, as the ground truth test draws it). identify.sh is not told
# these values; only m_b and r, which a user weighs and measures.
/**:
  ros__parameters:
    plant:
      m_b: 0.0747483  # hardware 0.067
      r: 0.0154634  # hardware 0.013
      I_b: 3.69639e-06  # hardware 4.077e-06
      I_px: 0.00313659  # hardware 0.004315
      I_py: 0.00450037  # hardware 0.004315
      I_pz: 0.00679826  # hardware 0.00863
      g: 9.81
      rolling_resistance: 0.0181443  # hardware 0.02
      rolling_resistance_speed: 0.0002
      joint_viscous_friction: 0.00194841  # hardware 0.002
      joint_coulomb_friction: 0.00642781  # hardware 0.005
      joint_friction_speed: 0.002
      level_offset_x: -0.0187021  # hardware -0.016
      level_offset_y: 0.0216944  # hardware -0.021
      actuator_time_constant: 0.00505989  # hardware 0.004
      torque_scale: 1.13126  # hardware 1
      torque_limit: 7.5
      motor_chain: true
      current_limit: 3.20917
      angle_limit: 0.3
      ball_position_noise_std: 0.0006
      ball_velocity_noise_std: 0.01
      measurement_delay: 0.015
