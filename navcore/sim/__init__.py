"""The simulator: reference trajectories, exact IMU increments, GPS fixes and truth."""
