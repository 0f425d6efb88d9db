# mapping node (log-odds occupancy grid + signed EDF); also read offline with agile_nav.params.load_config.
# For one known world set bounds to its extent (corridor: [-0.5, -4.5, 30.5, 4.5]): a 180 x 620 grid, EDF ~3 ms.
mapping:
  ros__parameters:
    # MappingNodeConfig
    points_topic: "/points"  # input point cloud topic
    odom_topic: "/odom"  # odometry giving the base pose: /odom or /ground_truth/odom
    map_topic: "/map"  # occupancy grid output
    edf_topic: "/edf"  # signed distance field output (32FC1 Image on the /map grid)
    markers_topic: "/mapping/markers"  # local window markers
    lidar_frame: "lidar_link"  # frame the clouds must be in
    map_frame: "map"  # frame_id of /map and /edf (the odometry frame, aligned with the map by its initial pose)
    update_rate: 2.0  # map + EDF publication rate (Hz)
    max_pending_scans: 10  # scans kept while waiting for their odometry (1 s at 10 Hz)
    warn_period: 2.0  # at most one warning of each kind per this many seconds
    # MappingConfig
    resolution: 0.05  # grid cell size (m)
    bounds: [-5.0, -10.0, 35.0, 10.0]  # global grid extent [xmin, ymin, xmax, ymax] in the map frame (m); the grid never grows
    p_hit: 0.7  # occupancy probability of a cell holding a beam endpoint
    p_miss: 0.4  # occupancy probability of a cell a beam passes through
    p_min: 0.12  # lower clamp of the cell probability
    p_max: 0.95  # upper clamp of the cell probability (bounds how long a removed obstacle lingers)
    occupied_threshold: 0.5  # cells above this probability are obstacles in the EDF (/map carries the probability itself)
    unknown_is_occupied: false  # treat never-observed cells as obstacles in the EDF
    z_min: -0.2  # lowest point height relative to the trunk that counts (m); below is ground
    z_max: 0.5  # highest point height relative to the trunk that counts (m); above is overhang
    local_radius: 6.0  # half side of the square local window around the robot that scans update (m)
    clear_margin: 0.05  # beams stop clearing this far before their endpoint (m), so a hit does not erase its own wall
    lidar_extrinsic: [0.12, 0.0, 0.117, 0.0, 0.0, 0.0]  # pose of lidar_link in base_link [x, y, z, roll, pitch, yaw] (m, rad)
