# planner node and the offline `plan` CLI (agile_nav/nodes/planner_node.py PlannerNodeConfig, and the
# planning room's MapConfig, FootprintConfig, SearchConfig, OptimizerConfig, ReplannerConfig, PlanConfig).
# Parameters are flat and prefixed by the part that uses them: map_*, footprint_*, search_* (kinodynamic
# LazyPRM*, defaults from the authors' release), nto_* (trajectory optimization: limits from the paper's
# Fig. 6, weights from the authors' release), replanner_*, planner_*, plan_* (the CLI). The dataclass
# defaults are the values this package runs with; every parameter, its default and its description:
#     ros2 run agile_nav planner --list-params
# This file holds only what a deployment changes from them.
planner:
  ros__parameters:
    use_sim_time: true  # the graph runs on the sim's /clock: planning cycles and plan stamps in sim time
