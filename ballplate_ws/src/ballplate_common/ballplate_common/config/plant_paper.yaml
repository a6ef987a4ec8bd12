# The ideal rigid-body model of Sect. 2 with Table 2 in its corrected reading: the printed
# exponents of I_b and I_p are swapped (I_b = 4.077e-3 would be 900x a 67 g, 13 mm steel
# ball's 2/5 m r^2; I_p = 4.315e-6 is 1000x too small for the acrylic plate). Every non-ideal
# effect is off. Load as ROS parameters with --params-file.
/**:
  ros__parameters:
    plant:
      m_b: 0.067
      r: 0.013
      I_b: 4.077e-6
      I_px: 4.315e-3
      I_py: 4.315e-3
      I_pz: 8.630e-3
      g: 9.81
