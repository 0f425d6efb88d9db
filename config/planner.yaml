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
    # plan CLI output
    plan_output_dt: 0.05
