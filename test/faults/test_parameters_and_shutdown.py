"""Faults: bad parameters and stopping (issue 20, items 5 and 9), as a user meets them with `ros2 run`.

A value out of its declared range, or a key in a params file that the node does not have, stops the node
at start-up with exit code 2 and a line naming the parameter and its range (or the closest known key); a
bad change at run time, made through the parameter services as `ros2 param set` does, is refused with the
reason. SIGINT or SIGTERM to a running graph (sim, controller, planner, monitor: messages at 500 Hz and
timers firing) ends every node with exit code 0 and nothing on stderr that looks like a traceback."""
import os
import signal
import subprocess

import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

from conftest import collect, make_node, ros2run, spin_until, stop_process

pytestmark = pytest.mark.usefixtures("installed")

TRACEBACK_MARKS = ("Traceback", "Exception in '", "Error occurred at", "RuntimeError")


def run_to_exit(exe: str, ros_args: list[str], timeout: float = 60.0) -> tuple[int | None, str]:
    """Start `ros2 run agile_nav exe --ros-args ...`, wait for it to exit by itself; (exit code, stderr).
    A node that does not exit within `timeout` (it took the bad value and runs) gives None."""
    proc = ros2run(exe, ros_args=ros_args)
    try:
        proc.wait(timeout=timeout)
        rc = proc.returncode
    except subprocess.TimeoutExpired:
        rc = None
    err = stop_process(proc, timeout=10)[2]
    return rc, err


@pytest.mark.parametrize("exe, arg, message", [
    ("planner", "planner_rate:=-10.0", "parameter planner_rate = -10.0 is out of range: must be > 0"),
    ("controller", "control_dt:=-0.002", "parameter control_dt = -0.002 is out of range: must be > 0"),
    ("sim", "lidar_rays:=-5", "parameter lidar_rays = -5 is out of range: must be >= 1"),
])
def test_a_value_out_of_range_stops_the_node_at_start_up(exe, arg, message):
    rc, err = run_to_exit(exe, ["-p", arg])
    assert rc == 2, f"{exe} with {arg}: exit {rc} (None: still running)\n{err[-2000:]}"
    assert f"[{exe}] bad parameters:" in err and message in err, err[-2000:]
    assert not any(m in err for m in TRACEBACK_MARKS), err[-2000:]


@pytest.mark.parametrize("exe, section, typo, closest", [
    ("planner", {"search_v_reff": 2.0}, "search_v_reff", "search_v_ref"),
    ("sim", {"lidar_rayz": 500}, "lidar_rayz", "lidar_rays"),
    ("controller", {"mpc": {"horizn": 12}}, "mpc.horizn", "mpc.horizon"),  # a nested key
])
def test_a_typo_in_a_params_file_stops_the_node_naming_the_key_and_the_closest(tmp_path, exe, section, typo, closest):
    path = tmp_path / f"{exe}.yaml"
    path.write_text(yaml.safe_dump({exe: {"ros__parameters": section}}))
    rc, err = run_to_exit(exe, ["--params-file", str(path)])
    assert rc == 2, f"{exe} with {typo} in {path.name}: exit {rc} (None: still running)\n{err[-2000:]}"
    assert (f"parameter {typo} was given but is not a parameter of the {exe} node (did you mean {closest}?)"
            in err), err[-2000:]


def test_a_bad_change_at_run_time_is_refused_with_the_reason(ros_context, executor):
    """Through the node's ~/set_parameters service, as `ros2 param set` does; the value in use stays."""
    from agile_nav.nodes.odometry_node import OdometryNode

    odo = OdometryNode(context=ros_context)
    executor.add_node(odo)
    user = make_node(ros_context, executor, "param_user")
    client = user.create_client(SetParameters, "/odometry/set_parameters")
    assert client.wait_for_service(timeout_sec=10.0)

    def set_remote(name, value):
        req = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
        future = client.call_async(req)
        assert spin_until(executor, future.done, 10.0)
        return future.result().results[0]

    r = set_remote("initial_pose", [1.0, 2.0])  # its on_change takes initial_pose at run time
    assert not r.successful and r.reason == "parameter initial_pose = [1.0, 2.0] is out of range: must be 3 or 6 values"
    r = set_remote("voxel_size", -1.0)  # read at start-up only, and out of range: the range is the reason
    assert not r.successful and r.reason == "parameter voxel_size = -1.0 is out of range: must be > 0"
    r = set_remote("min_range", 50.0)  # in its own range, but not below max_range
    assert not r.successful and "min_range 50.0 must be below max_range 40.0" in r.reason, r.reason
    assert list(odo.get_parameter("initial_pose").value) == [0.0, 0.0, 0.0]
    assert odo.get_parameter("voxel_size").value == 0.15
    r = set_remote("initial_pose", [1.0, 2.0, 0.5])  # a good one is taken
    assert r.successful and list(odo.get_parameter("initial_pose").value) == [1.0, 2.0, 0.5]


GRAPH = {  # what runs at once: 500 Hz sim <-> controller traffic, a sim-time planner, the mission monitor
    "sim": [],
    "controller": [],
    "planner": ["-p", "use_sim_time:=true", "-p", "odom_topic:=/ground_truth/odom"],
    "monitor": [],
}


ROUNDS = (signal.SIGINT, signal.SIGTERM, signal.SIGINT)  # before the fix about half the stops logged tracebacks


def test_sigint_and_sigterm_stop_a_running_graph_with_exit_0_and_no_traceback(ros_context, executor, processes):
    probe = make_node(ros_context, executor, "shutdown_probe")
    commands = collect(probe, JointState, "/joint_commands", 100)
    planner_diags = []
    probe.create_subscription(DiagnosticArray, "/diagnostics",
                              lambda m: planner_diags.extend(s for s in m.status if s.name == "planner"), 50)
    for i, sig in enumerate(ROUNDS):
        procs = {exe: ros2run(exe, ros_args=args or None) for exe, args in GRAPH.items()}
        processes.extend(procs.values())
        n_cmd, n_diag = len(commands), len(planner_diags)
        # running: the controller answers the sim's states, the planner cycles on sim time
        assert spin_until(executor, lambda: len(commands) > n_cmd + 200 and len(planner_diags) > n_diag, 90.0), \
            f"round {i}: the graph did not come up ({len(commands) - n_cmd} commands)"
        for p in procs.values():
            os.killpg(p.pid, sig)  # once: a second signal would mean "die now"
        for exe, p in procs.items():
            try:
                _, err = p.communicate(timeout=30)
            except subprocess.TimeoutExpired:
                err = stop_process(p, signal.SIGKILL)[2]
            name = signal.Signals(sig).name
            assert p.returncode == 0, f"round {i}: {exe} exited {p.returncode} on {name}\n{err[-3000:]}"
            assert not any(m in err for m in TRACEBACK_MARKS), f"round {i}: {exe} on {name}:\n{err[-3000:]}"


def test_recorder_stops_on_a_misspelt_key_before_it_creates_a_bag(tmp_path, installed):
    params = tmp_path / "recorder.yaml"
    params.write_text("recorder:\n  ros__parameters:\n    flush_perod: 0.5\n")
    bag = tmp_path / "bag"
    proc = ros2run("recorder", ros_args=["--params-file", str(params), "-p", f"output:={bag}"],
                   stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 2, err
    assert "flush_perod" in err and "flush_period" in err, err
    assert not bag.exists()
