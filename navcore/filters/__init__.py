"""Kalman filtering: the core, the measurements, the configuration, the parallel filters, the 15-state EKF, the smoother."""
