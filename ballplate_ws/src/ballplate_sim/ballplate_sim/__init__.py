"""Nonlinear ball-on-plate plant (paper eq. 16, derived with sympy), non-ideal effects, integrator, headless experiments and the simulator node."""
