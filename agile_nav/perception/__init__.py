"""Perception: KISS-ICP lidar odometry (`odometry`), the log-odds occupancy grid and its EDF (`occupancy`),
pose look-up at scan times (`pose_buffer`), and offline evaluation against a simulated world (`evaluation`)."""
