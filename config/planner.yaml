# The planner node and the offline `plan` CLI read this file. Keys are flat and prefixed by the room that
# uses them: map_* (GridMap/EDF), footprint_*, search_* (kinodynamic LazyPRM*), plan_* (the CLI pipeline);
# the optimizer's keys follow in their own block.
planner:
  ros__parameters:
    # map and EDF
    map_unknown_is_occupied: true
    map_edf_resolution: 0.05
    # robot footprint: circles covering an A1-class rectangle, with a safety margin
    footprint_length: 0.5
    footprint_width: 0.3
    footprint_circles: 3
    footprint_margin: 0.05
    # kinodynamic search (defaults from the authors' release)
    search_grid_size: 0.4
    search_grid_bias: 0.2
    search_neighbor_radius: 3
    search_lambda_yaw: 0.06
    search_v_ref: 1.2
    search_w_ref: 1.2
    search_max_iterations: 1200
    search_collision_dt: 0.01
    search_seed: 0
    search_goal_snap_radius: 0.5
    search_shortcut: true  # ours, after Alg. 1: join path nodes by single edges where that is cheaper
    # plan CLI output
    plan_output_dt: 0.05
    # nonlinear trajectory optimization (NTO): limits from the paper's Fig. 6, weights from the authors'
    # release; descriptions in agile_nav/planning/optimizer.py OptimizerConfig
    nto_v_mx: 2.4
    nto_v_my: 1.2
    nto_v_max: 1.2
    nto_w_max: 1.8
    nto_a_max: 1.6
    nto_w_dot_max: 2.4
    nto_lambda_s: 0.1
    nto_lambda_c: 10.0
    nto_lambda_t: 100.0
    nto_d_th: 0.5
    nto_energy_derivative: 2
    nto_energy_yaw_weight: 10.0
    nto_obstacle_speed_floor: 0.1
    nto_rho_ellipse: 10000.0
    nto_rho_velocity: 10000.0
    nto_rho_acceleration: 10000.0
    nto_rho_clearance: 100000.0
    nto_rho_heading: 1000.0
    nto_constraint_margin: 0.03
    nto_ellipse_margin: 0.13
    nto_clearance_extra: 0.03
    nto_tie_yaw_to_heading: false
    nto_samples_per_segment: 16
    nto_solver: lbfgs
    nto_max_iterations: 200
    nto_lbfgs_memory: 16
    nto_g_tol: 1.0e-05
    nto_f_rel_tol: 1.0e-06
    nto_min_segment_duration: 0.05
    nto_window_segments: 5
    nto_window_max_iterations: 30
    nto_window_f_rel_tol: 0.0001
    nto_check_dt: 0.01
    nto_check_tolerance: 0.001
    nto_check_clearance_tolerance: 0.001
    nto_check_state_tolerance: 1.0e-06
    nto_repair_rounds: 4
    # planner node (agile_nav/nodes/planner_node.py PlannerNodeConfig) and its online replanning loop
    # (agile_nav/planning/replanner.py ReplannerConfig)
    use_sim_time: true
    goal_topic: "/goal_pose"  # goal input (geometry_msgs/PoseStamped)
    map_topic: "/map"  # occupancy grid input (ignored with static_map)
    edf_topic: "/edf"  # EDF input of the mapping node (with planner_edf_source: edf)
    odom_topic: "/odom"  # odometry: /odom or /ground_truth/odom
    static_map: ""  # nav2 map YAML of a known environment (empty: use /map)
    planner_edf_source: "map"  # map: compute the EDF from /map with map_unknown_is_occupied; edf: take /edf as published
    planner_occupancy_threshold: 51  # /map cells at or above this percent are obstacles
    planner_frame: "map"  # planning frame: frame of /trajectory, /plan and accepted goals
    planner_rate: 10.0  # planning cycle rate (Hz, node clock)
    planner_odom_timeout: 1.0  # odometry older than this (s) does not count
    planner_markers_period: 1.0  # markers at most this often (s), and on every new plan
    replanner_lead_time: 0.5  # replans start from the reference this far ahead (s); that part is kept as published
    replanner_horizon: 8.0  # path length (m) of a plan: farther goals get an intermediate target toward them
    replanner_guidance_cell: 0.2  # cell of the coarse goal guidance grid (m)
    replanner_detour_factor: 3.0  # guidance ranks cells not connected to the goal by this times their straight distance
    replanner_refresh_remaining: 3.0  # replan toward the goal when an intermediate plan has this little time left (s)
    replanner_refresh_gain: 1.5  # replan when a new map offers a target this much closer to the goal (m of cost-to-go)
    replanner_min_replan_interval: 1.0  # at least this long (s) between replans that are not forced by a collision
    replanner_collision_clearance: 0.02  # the remaining reference is in collision where its footprint clearance drops below this (m)
    replanner_check_dt: 0.05  # sampling of the collision check (s)
    replanner_drift_position: 0.6  # robot-reference distance that forces a replan (m)
    replanner_drift_yaw: 0.8  # robot-reference yaw error that forces a replan (rad)
    replanner_goal_tolerance: 0.2  # reached: position error below this (m)
    replanner_goal_yaw_tolerance: 0.2  # reached: wrapped yaw error below this (rad)
    replanner_settle_time: 3.0  # after the final reference ends, replan from the robot when it is not at the goal within this (s)
    replanner_goal_snap_radius: 0.5  # a goal whose footprint collides moves to the nearest free pose within this radius (m), else it is rejected
    replanner_optimize: true  # optimize the search trajectory (false: KD-T)
    replanner_plan_yaw: true  # plan yaw freely (false: tie it to the direction of travel)
    replanner_replan_iterations: 30  # optimizer iterations of a replan (window re-optimizations refine it later)
    replanner_reoptimize: true  # re-optimize the local window ahead every cycle
    replanner_reoptimize_period: 0.0  # at least this long (s) between window re-optimizations (0: every cycle)
    replanner_brake_deceleration: 1.6  # deceleration of a brake to a stop (m/s^2)
    replanner_retry_period: 0.5  # after a failure, try again this often (s)
    replanner_retry_time: 10.0  # give a goal up after failing this long (s)
    replanner_reference_horizon: 3.0  # length of the published reference (s, >= 2)
    replanner_reference_dt: 0.05  # sampling step of the published reference (s)
