# The "hardware" profile: Table 2 (corrected reading, as plant_paper.yaml) plus the non-ideal
# effects that stand in for what made the paper's hardware results differ from its simulation
# (AFL alone settled at (0.073, -0.076) m instead of (0.1, -0.1) m). Each value is a physically
# plausible value, justified in docs/plant.md; rolling resistance and levelling offset are tuned so
# that AFL alone settles where the paper's rig did (docs/reproduction.md). Load as ROS parameters with --params-file, or PlantParams.named('hardware').
/**:
  ros__parameters:
    plant:
      # rigid body (Table 2, corrected reading)
      m_b: 0.067
      r: 0.013
      I_b: 4.077e-6
      I_px: 4.315e-3
      I_py: 4.315e-3
      I_pz: 8.630e-3
      g: 9.81
      # steel ball on acrylic: ~1e-3..5e-3 clean and flat; 0.02 for a worn/dusty plate with local
      # unevenness, tuned to the paper's AFL offset (docs/reproduction.md)
      rolling_resistance: 0.02
      rolling_resistance_speed: 0.0002
      # universal joint, ball links and motor gear train, referred to the plate
      joint_viscous_friction: 0.002
      joint_coulomb_friction: 0.005
      joint_friction_speed: 0.002
      # plate level vs. its zero reading (assembly / horn alignment): ~0.9-1.2 deg
      level_offset_x: -0.0160
      level_offset_y: -0.0210
      # current loop + PWM + 100 Hz bus: first-order lag of the delivered torque
      actuator_time_constant: 0.004
      # delivered / commanded torque: eq. 53 taken as exact (no measurement says otherwise;
      # scripts/identify.sh estimates it from a rig's bags, docs/identification.md)
      torque_scale: 1.0
      # XM430-W210 stall torque 3.0 N m at 12 V through l/d = 2.5
      torque_limit: 7.5
      # linkage + eq. 53 inverse, 2.69 mA units, Current Limit 1193 units
      motor_chain: true
      current_limit: 3.20917
      # plate tilt hard stop (linkage travel)
      angle_limit: 0.30
      # camera: 320x240 over ~0.4 m at 48 cm height, ~1.25 mm/pixel; centroid noise ~0.5 px
      ball_position_noise_std: 0.0006
      ball_velocity_noise_std: 0.01
      # exposure + USB transfer + detection: ~2 frames at 120 Hz
      measurement_delay: 0.015
