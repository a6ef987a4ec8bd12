"""Nonlinear ball-on-plate plant (paper eq. 16, derived with sympy), non-ideal effects,
integrator, virtual camera and the simulator node."""
