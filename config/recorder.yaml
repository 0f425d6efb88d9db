recorder:
  ros__parameters:
    use_sim_time: true
    # Topic names or fnmatch patterns; the default is every topic of the node graph.
    topics: ["/clock", "/points", "/imu", "/joint_states", "/joint_commands", "/ground_truth/odom",
             "/odom", "/map", "/edf", "/goal_pose", "/plan", "/trajectory", "/trajectory_path",
             "/cmd_vel", "/diagnostics", "/*/markers", "/sim/status"]
    storage: mcap
    overwrite: false
    discovery_period: 0.5
    drain_seconds: 0.5
