"""Simulation: vehicle motion, the IMU, simulated pose measurements (and, with the simulator, towns and sensors)."""
