# odometry node (KISS-ICP lidar odometry); also read offline with agile_nav.params.load_config.
# The demo sets initial_pose to the sim's start pose, e.g. [1.0, 0.0, 0.0] in the corridor.
odometry:
  ros__parameters:
    # OdometryNodeConfig
    points_topic: "/points"  # input point cloud topic
    odom_topic: "/odom"  # output odometry topic
    imu_topic: "/imu"  # IMU whose roll/pitch level the pose; empty: lidar only
    imu_rotation: [0.0, 0.0, 0.0]  # rotation of imu_link in base_link [roll, pitch, yaw] (rad)
    imu_max_age: 0.05  # an IMU sample farther than this from the scan time is not used (s)
    lidar_frame: "lidar_link"  # frame the clouds must be in (the extrinsic's child)
    odom_frame: "odom"  # header.frame_id of the odometry
    base_frame: "base_link"  # child_frame_id of the odometry
    warn_period: 2.0  # at most one warning of each kind per this many seconds
    time_jump_reset: 1.0  # a scan this much older than the last one means time restarted (sim reset): restart at initial_pose (s)
    # OdometryConfig
    voxel_size: 0.15  # KISS-ICP voxel size (m); the library default (max_range/100) drifts badly on these scans
    max_range: 40.0  # points farther than this from base_link are dropped (m)
    min_range: 0.3  # points closer than this to base_link are dropped (m)
    max_points_per_voxel: 8  # KISS-ICP local map points per voxel (8 instead of the library's 20: 40 % less time, same drift here)
    deskew: true  # motion-compensate with the per-point time offsets (constant-velocity model); the pose is then the scan's end. Off: the pose of a moving scan is about its middle
    initial_threshold: 2.0  # KISS-ICP initial correspondence threshold (m)
    min_motion_th: 0.1  # KISS-ICP motion below which the threshold is not adapted (m)
    max_num_iterations: 500  # ICP iterations per scan at most
    convergence_criterion: 0.001  # ICP stops when the update is smaller (library: 1e-4; 1e-3 cost a third less, no more drift here)
    max_num_threads: 1  # KISS-ICP threads (0 = all cores; more did not help on 2 cores)
    lidar_extrinsic: [0.12, 0.0, 0.117, 0.0, 0.0, 0.0]  # pose of lidar_link in base_link [x, y, z, roll, pitch, yaw] (m, rad); default: the a1.xml site
    initial_pose: [0.0, 0.0, 0.0]  # base_link pose in odom at the first scan: [x, y, yaw] or [x, y, z, roll, pitch, yaw]
    min_points: 200  # scans with fewer valid points are skipped
    translation_drift: 0.01  # position standard deviation gained per metre travelled (fraction; measured 0.4-0.8 % in the corridor)
    yaw_drift_per_m: 0.0005  # yaw standard deviation gained per metre travelled (rad/m; measured 0.1-0.4 mrad/m)
    yaw_drift_per_rad: 0.01  # yaw standard deviation gained per radian turned
    position_sigma_min: 0.02  # floor of the position standard deviation (m)
    angle_sigma_min: 0.005  # floor of the roll/pitch/yaw standard deviation (rad)
    scan_position_sigma: 0.007  # registration error of one scan (m; measured 0.005-0.007 rms), sets the twist covariance
    scan_angle_sigma: 0.0015  # registration error of one scan (rad; measured 0.0012 rms)
