"""IMU error models: profiles, noise synthesis, Allan variance, deterministic calibration, measurement model."""
