# sim node (agile_nav/nodes/sim_node.py): SimNodeConfig + SimConfig fields (agile_nav/sim/simulator.py).
sim:
  ros__parameters:
    # scenario
    world: corridor            # config/worlds/<name>.yaml, a world YAML path, or a nav2 map YAML
    world_seed: -1             # -1: the world file's seed
    use_world_start: true      # false: start at `start`
    start: [0.0, 0.0, 0.0]     # [x, y, yaw]
    # time
    lockstep: false
    lockstep_timeout: 0.1      # wall s
    lockstep_start_timeout: 60.0  # wall s to hold sim time at start until a controller appears
    real_time_factor: 1.0      # when not in lockstep; <= 0: flat out
    # publishing
    imu_rate: 250.0
    odom_rate: 500.0           # = joint_state_rate: the controller waits for odometry of each state's stamp
    clock_rate: 500.0          # /clock per sim second; 500 = every control period
    joint_state_rate: 500.0
    world_frame: world
    max_steps_per_tick: 50
    # lockstep: never more than lag s of sim time past the last done report of each (period + latency budget)
    lockstep_followers: ["planner:0.15", "mapping:0.15", "odometry:0.15"]
    lockstep_follower_timeout: 5.0  # wall s; a silent follower is not waited for
    # physics and motor driver
    physics_dt: 0.001
    control_dt: 0.002
    kp: [60.0, 60.0, 60.0]     # hip, thigh, calf (or 12 values)
    kd: [2.0, 2.0, 2.0]
    torque_limit: 33.5
    command_timeout: 0.1       # sim s without a command -> damping mode
    damping_kd: 2.0
    floor_friction: 0.8
    fall_height: 0.15
    fall_tilt: 1.0
    seed: 0
    # lidar (Livox Mid-360-like)
    lidar_rays: 10000
    lidar_rate: 10.0
    lidar_min_elevation_deg: -7.0
    lidar_max_elevation_deg: 52.0
    lidar_min_range: 0.1
    lidar_max_range: 40.0
    lidar_range_noise: 0.02
    lidar_stream: true         # rays fired at their own times during the scan (motion-true scans)
    lidar_stream_slices: 10    # in 10 bursts of 10 ms
    # IMU
    imu_gyro_noise: 0.005
    imu_gyro_bias: 0.002
    imu_accel_noise: 0.05
    imu_accel_bias: 0.02
    imu_orientation_noise: 0.001
