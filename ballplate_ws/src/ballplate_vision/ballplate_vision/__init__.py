"""Camera ball tracking: detection, plate-frame transform (eq. 2), Kalman estimation, calibration and
the vision node."""
