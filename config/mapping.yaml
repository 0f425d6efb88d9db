# mapping node: log-odds occupancy grid + signed EDF (agile_nav/nodes/mapping_node.py MappingNodeConfig +
# agile_nav/perception/occupancy.py MappingConfig, which owns the occupancy policy of /map and /edf; the
# lidar mount defaults to the a1.xml site, agile_nav/robot/model.py). The dataclass defaults are the
# values this package runs with; every parameter, its default and its description:
#     ros2 run agile_nav mapping --list-params
# This file holds only what a deployment changes from them (nothing here). scripts/demo.sh sets bounds to
# the world's extent on the command line; for one known world set bounds to it (corridor:
# [-0.5, -4.5, 30.5, 4.5]): a 180 x 620 grid, EDF ~3 ms.
mapping:
  ros__parameters:
    use_sim_time: true  # the graph runs on the sim's /clock: /map at 2 Hz sim time, the stale-map check and /lockstep/done in sim time
