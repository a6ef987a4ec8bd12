"""Approximate feedback linearization (AFL) base controller, NN-tuned PID compensator and reference
trajectories, with the per-axis controller and reference nodes."""
