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
    assert p["controller"]["state_queue_depth"] == 1  # running free: the newest state, not a queued one
    assert p["mapping"]["odom_topic"] == p["planner"]["odom_topic"] == "/odom"
    assert p["controller"]["initial_pose"] == list(world.start)
    q = graph_parameters(world, start=(1.0, 2.0, 0.5))
    assert "nav_odom_topic" not in q["controller"]  # both on the sim's state: one frame, nothing to align
    assert "state_queue_depth" not in q["controller"]  # lockstep: every state answered (the node's default)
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


# ---- the identified overlay (issue 18): the demo applies it -------------------------------------
def _mission_args(*argv):
    from agile_nav.eval.mission import parse_args
    return parse_args(["--world", "doorway", *argv])


def test_the_demo_applies_a_parameter_overlay_to_the_nodes_it_names(tmp_path, installed):
    import subprocess
    from agile_nav.eval.mission import node_commands
    overlay = tmp_path / "identified.yaml"
    overlay.write_text("planner:\n  ros__parameters:\n    nto_v_mx: 2.111\n"
                       "controller:\n  ros__parameters:\n    reference:\n      v_max_y: 1.333\n")
    cmds = node_commands(_mission_args("--overlay", str(overlay)), World.load("doorway"), tmp_path)
    for name in ("planner", "controller"):
        files = [cmds[name][i + 1] for i, x in enumerate(cmds[name]) if x == "--params-file"]
        assert files[-1] == str(overlay) and files[0].endswith(f"config/{name}.yaml"), files
    assert str(overlay) not in cmds["sim"] and str(overlay) not in cmds["mapping"]
    # the nodes take its values over their config/<node>.yaml (their parameter tables say so)
    for name, key, value in (("planner", "nto_v_mx", "2.111"), ("controller", "reference.v_max_y", "1.333")):
        cmd = cmds[name]
        i = cmd.index("--ros-args")
        out = subprocess.run(cmd[:i] + ["--list-params"] + cmd[i:], capture_output=True, text=True, timeout=120)
        assert out.returncode == 0, out.stderr
        line = next(ln for ln in out.stdout.splitlines() if ln.split(" ", 1)[0] == key)
        assert value in line, line


def test_no_overlay_unless_asked_or_present(tmp_path, monkeypatch):
    from agile_nav.eval import mission
    monkeypatch.setattr("agile_nav.params.package_root", lambda: tmp_path)
    (tmp_path / "config").mkdir()
    assert _mission_args().overlay_file is None  # auto, and no config/identified.yaml
    (tmp_path / "config/identified.yaml").write_text("planner:\n  ros__parameters:\n    nto_v_mx: 2.0\n")
    assert _mission_args().overlay_file == str(tmp_path / "config/identified.yaml")
    assert _mission_args("--overlay", "none").overlay_file is None
    cmds = mission.node_commands(_mission_args(), World.load("doorway"), tmp_path)
    assert str(tmp_path / "config/identified.yaml") in cmds["planner"]
    bad = tmp_path / "bad.yaml"
    bad.write_text("nto_v_mx: 2.0\n")
    with pytest.raises(SystemExit):
        _mission_args("--overlay", str(bad))
    with pytest.raises(SystemExit):
        _mission_args("--overlay", str(tmp_path / "missing.yaml"))


# ---- --control-dt, --rt-priority, the realtime start order (issue 15) -------------------------------
def test_control_dt_sets_both_ends_of_the_loop_and_the_user_still_wins(tmp_path):
    from agile_nav.eval import mission
    cmds = mission.node_commands(_mission_args("--control-dt", "0.004", "--overlay", "none"), World.load("doorway"),
                                 tmp_path)
    for name in ("sim", "controller"):
        assert "control_dt:=0.004" in cmds[name], cmds[name]
    assert not any("control_dt" in x for x in cmds["planner"])
    cmds = mission.node_commands(_mission_args("--control-dt", "0.004", "--overlay", "none",
                                               "--sim-param", "control_dt:=0.002"), World.load("doorway"), tmp_path)
    sim = [x for x in cmds["sim"] if x.startswith("control_dt:=")]
    assert sim == ["control_dt:=0.004", "control_dt:=0.002"]  # the last one given is the one ROS takes
    for bad in ("0.0045", "0", "-0.004", "0.05", "nan"):
        with pytest.raises(SystemExit):
            _mission_args("--control-dt", bad)


def test_rt_priority_orders_the_nodes_and_refuses_what_cannot_be_had(monkeypatch):
    from agile_nav.eval import mission
    assert mission.rt_policy("sim", 50) == ("-f", 51)  # the sim paces the world: above the controller
    assert mission.rt_policy("controller", 50) == ("-f", 50)
    for name in ("odometry", "mapping", "planner", "recorder", "monitor"):
        assert mission.rt_policy(name, 50) == ("-r", 1)  # below both, above every non-real-time job
    with pytest.raises(SystemExit):
        _mission_args("--rt-priority", "1")  # 1 is the other nodes'
    with pytest.raises(SystemExit):
        _mission_args("--rt-priority", "99")
    monkeypatch.setattr(mission.shutil, "which", lambda _: None)
    assert "chrt" in mission.rt_priority_unavailable(50)
