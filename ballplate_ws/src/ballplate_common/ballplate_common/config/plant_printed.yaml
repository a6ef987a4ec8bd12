# Table 2 exactly as printed in the paper. Kept for comparison only: the ball inertia makes
# the ball nearly immovable (x'' ~ 0.027 sin(theta) m/s^2). Use plant_paper.yaml.
/**:
  ros__parameters:
    plant:
      m_b: 0.067
      r: 0.013
      I_b: 4.077e-3
      I_px: 4.315e-6
      I_py: 4.315e-6
      I_pz: 8.630e-6
      g: 9.81
