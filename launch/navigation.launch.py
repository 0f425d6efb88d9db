"""The graph `scripts/demo.sh` runs, for users with `ros2 launch` (a real ROS 2 Jazzy install):

    ros2 launch agile_nav navigation.launch.py world:=doorway [controller_state:=estimator]
        [state_source:=odometry] [planner:=full|search-only|no-yaw] [realtime:=true] [record:=false]
        [overlay:=auto|none|FILE]

Each node gets its installed config/<node>.yaml, then the parameter overlay (auto: config/identified.yaml
when it exists, what `identify --out` writes), then the mission's parameters from
`agile_nav.eval.mission.graph_parameters` (the same function the demo uses). Send a goal with
`ros2 run agile_nav send_goal X Y YAW`, or from RViz (`config/agile_nav.rviz`).
"""
from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

ARGUMENTS = {"world": ("corridor", "world name in config/worlds or a YAML path"),
             "controller_state": ("ground_truth", "what the controller balances on: ground_truth or estimator"),
             "state_source": ("ground_truth", "what mapping and planning navigate on: ground_truth or odometry"),
             "planner": ("full", "full (NO-T), search-only (KD-T) or no-yaw (NOY-T)"),
             "realtime": ("false", "true: no lockstep, the sim paced by the wall clock"),
             "record": ("true", "record a bag (rosbag2_<time> in the working directory)"),
             "overlay": ("auto", "parameter overlay: auto (config/identified.yaml when it exists), none, or a file")}


def _nodes(context):
    from agile_nav.eval.mission import graph_parameters, overlay_nodes, resolve_overlay
    from agile_nav.sim.world import World
    arg = {k: LaunchConfiguration(k).perform(context) for k in ARGUMENTS}
    world = World.load(arg["world"])
    params = graph_parameters(world, state_source=arg["state_source"], controller_state=arg["controller_state"],
                              planner=arg["planner"], realtime=arg["realtime"].lower() == "true",
                              world_arg=arg["world"])
    config = Path(get_package_share_directory("agile_nav")) / "config"
    overlay = resolve_overlay(arg["overlay"])
    overlaid = overlay_nodes(overlay) if overlay else []
    nodes = []
    for name, p in params.items():
        if name == "recorder" and arg["record"].lower() != "true":
            continue
        files = [str(config / f"{name}.yaml")] if (config / f"{name}.yaml").exists() else []
        files += [overlay] if name in overlaid else []
        nodes.append(Node(package="agile_nav", executable=name, name=name, output="screen",
                          parameters=[*files, p]))
    return nodes


def generate_launch_description():
    return LaunchDescription([*(DeclareLaunchArgument(k, default_value=d, description=h)
                                for k, (d, h) in ARGUMENTS.items()),
                              OpaqueFunction(function=_nodes)])
