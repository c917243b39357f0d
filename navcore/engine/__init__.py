"""The processing engine: one recording's IMU and GPS through a variant; its typed inputs and results; time offset."""
