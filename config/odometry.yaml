# odometry node: KISS-ICP lidar odometry (agile_nav/nodes/odometry_node.py OdometryNodeConfig +
# agile_nav/perception/odometry.py OdometryConfig; the lidar and IMU mounts default to the a1.xml sites,
# agile_nav/robot/model.py). The dataclass defaults are the values this package runs with; every
# parameter, its default and its description:
#     ros2 run agile_nav odometry --list-params
# This file holds only what a deployment changes from them (nothing here). scripts/demo.sh sets
# initial_pose to the sim's start pose on the command line, e.g. [1.0, 0.0, 0.0] in the corridor.
odometry:
  ros__parameters:
    use_sim_time: true  # the graph runs on the sim's /clock: the scan watchdog and /lockstep/done in sim time
