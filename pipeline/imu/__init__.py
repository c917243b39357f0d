"""IMU characterization from recordings: Allan variance, deterministic calibration, noise tuning."""
