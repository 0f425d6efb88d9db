"""Simulation room: worlds (`world`), the MuJoCo scene (`scene`), lidar and IMU models, the simulator."""
