# recorder node: topics -> rosbag2 bag (agile_nav/nodes/recorder_node.py RecorderConfig; the default
# topics are every topic of the node graph). Every parameter, its default and its description:
#     ros2 run agile_nav recorder --list-params
# This file holds only what a deployment changes from the defaults.
recorder:
  ros__parameters:
    use_sim_time: true  # the graph runs on the sim's /clock: bag times in sim time, as the report expects
