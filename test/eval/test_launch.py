"""launch/navigation.launch.py: it describes the demo's graph. Needs the `launch` packages of a real
ROS 2 Jazzy install (the PyPI wheels have none): skipped with the reason otherwise. The parameters it
gives come from `graph_parameters`, tested here without launch."""
import importlib.util
import runpy

import pytest

from agile_nav.eval.mission import NODES, graph_parameters
from agile_nav.sim.world import World
from conftest import ROOT


def test_graph_parameters_are_the_demos():
    world = World.load("doorway")
    p = graph_parameters(world, controller_state="estimator", state_source="odometry", realtime=True)
    assert set(p) == set(NODES)
    assert p["sim"]["lockstep"] is False and p["sim"]["real_time_factor"] == 1.0
    assert p["controller"]["state_source"] == "estimator" and p["controller"]["nav_odom_topic"] == "/odom"
    assert p["mapping"]["odom_topic"] == p["planner"]["odom_topic"] == "/odom"
    assert p["controller"]["initial_pose"] == list(world.start)
    q = graph_parameters(world, start=(1.0, 2.0, 0.5))
    assert "nav_odom_topic" not in q["controller"]  # both on the sim's state: one frame, nothing to align
    assert q["sim"]["start"] == [1.0, 2.0, 0.5] and q["sim"]["use_world_start"] is False
    assert q["odometry"]["initial_pose"][:2] == [1.0, 2.0] and q["odometry"]["initial_pose"][5] == 0.5


@pytest.mark.skipif(importlib.util.find_spec("launch") is None or importlib.util.find_spec("launch_ros") is None,
                    reason="no `launch` / `launch_ros` (PyPI rclpy wheels): the launch file needs a real ROS 2 Jazzy")
def test_the_launch_file_describes_the_graph():
    from launch import LaunchContext
    mod = runpy.run_path(str(ROOT / "launch/navigation.launch.py"))
    ld = mod["generate_launch_description"]()
    context = LaunchContext()
    for entity in ld.entities:
        entity.visit(context)
    nodes = mod["_nodes"](context)
    assert sorted(n.node_executable for n in nodes) == sorted(NODES)
