"""The sim node as other nodes see it: topics, types, frames and rates in sim time; lockstep with a PD
stand controller; collapse, fall status and reset; lidar ranges on /points; bad commands rejected."""
import json

import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState, PointCloud2
from std_msgs.msg import String
from std_srvs.srv import Trigger

from agile_nav import conversions as conv
from agile_nav.nodes.common import LockstepReporter
from agile_nav.nodes.sim_node import SimNode
from agile_nav.params import ParameterError
from agile_nav.robot import model as rm
from conftest import collect, make_node, managed_executor, spin_until

DEEP = QoSProfile(depth=2000)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


@pytest.fixture
def executor(ros_context):
    """rclpy's EventsExecutor: ~3x the lockstep round trips per second of the SingleThreadedExecutor."""
    with managed_executor(ros_context, "events") as ex:
        yield ex


@pytest.fixture
def box_world(tmp_path):
    """A 1 m deep box whose near face is 2.5 m ahead of the start, 4 m wide, 2 m tall."""
    path = tmp_path / "box.yaml"
    path.write_text(yaml.safe_dump({
        "name": "box", "bounds": [-5, -5, 5, 5], "start": [0, 0, 0], "goal": [4, 0, 0],
        "obstacles": [{"type": "box", "center": [3.0, 0.0], "size": [1.0, 4.0], "height": 2.0}]}))
    return str(path)


def start_sim(ctx, executor, **params):
    defaults = {"world": "open", "lidar_rays": 2000, "lidar_stream": True, "real_time_factor": 1.0}
    defaults.update(params)
    node = SimNode(context=ctx, parameter_overrides=[Parameter(k, value=v) for k, v in defaults.items()])
    executor.add_node(node)
    return node


def sim_time(clocks):
    return conv.stamp_to_sec(clocks[-1].clock) if clocks else 0.0


class StandController:
    """Answers every /joint_states with a command stamped with that state's time (lockstep handshake)."""

    def __init__(self, node, mode="stand"):
        self.mode = mode
        self.bad: list[JointState] = []
        self.pub = node.create_publisher(JointState, "/joint_commands", 10)
        node.create_subscription(JointState, "/joint_states", self._on_state, 10)

    def _on_state(self, msg):
        while self.bad:
            self.pub.publish(self.bad.pop(0))
        t = conv.stamp_to_sec(msg.header.stamp)
        if self.mode == "stand":
            # names in reverse order: the sim must match by name
            names = list(reversed(rm.JOINT_NAMES))
            cmd = conv.joint_state_to_msg(names, t, rm.STANDING_Q[::-1], np.zeros(12), np.zeros(12))
        else:  # zero torque, pure torque mode (empty position and velocity)
            cmd = conv.joint_state_to_msg(rm.JOINT_NAMES, t, None, None, np.zeros(12))
        self.pub.publish(cmd)


def status_of(statuses):
    return json.loads(statuses[-1].data) if statuses else {}


def test_topics_types_frames_and_rates_in_sim_time(ros_context, executor):
    # lockstep holds sim time at its start while no controller is there (so the robot cannot collapse
    # before control starts), and after lockstep_start_timeout it runs paced like free mode: no hang
    sim = start_sim(ros_context, executor, lockstep=True, lockstep_start_timeout=1.5)
    spin_until(executor, lambda: False, 0.7)
    assert sim.sim.time == 0.0 and sim.steps == 0
    node = make_node(ros_context, executor, "probe")
    clocks = collect(node, Clock, "/clock", DEEP)
    joints = collect(node, JointState, "/joint_states", DEEP)
    imus = collect(node, Imu, "/imu", DEEP)
    clouds = collect(node, PointCloud2, "/points", DEEP)
    odoms = collect(node, Odometry, "/ground_truth/odom", DEEP)
    diags = collect(node, DiagnosticArray, "/diagnostics", DEEP)
    statuses = collect(node, String, "/sim/status", LATCHED)
    assert spin_until(executor, lambda: len(clouds) >= 8 and diags and sim_time(clocks) > 1.0, 20.0)

    def period(msgs, stamp=lambda m: m.header.stamp):
        return float(np.median(np.diff([conv.stamp_to_sec(stamp(m)) for m in msgs])))

    assert period(clocks, lambda m: m.clock) == pytest.approx(0.002, abs=1e-6)
    assert period(joints) == pytest.approx(0.002, abs=1e-6)
    assert period(odoms) == pytest.approx(0.002, abs=1e-6)
    assert period(imus) == pytest.approx(0.004, abs=1e-6)  # 250 Hz >= 200 Hz
    assert period(clouds) == pytest.approx(0.1, abs=1e-6)
    js = joints[-1]
    assert list(js.name) == list(rm.JOINT_NAMES)
    assert len(js.position) == len(js.velocity) == len(js.effort) == 12
    assert imus[-1].header.frame_id == "imu_link"
    q = imus[0].orientation
    assert abs(q.w) > 0.99 and abs(np.linalg.norm([q.w, q.x, q.y, q.z]) - 1) < 1e-6
    assert imus[-1].angular_velocity_covariance[0] > 0
    od = odoms[-1]
    assert od.header.frame_id == "world" and od.child_frame_id == "base_link"
    cloud = conv.cloud_from_msg(clouds[-1])
    assert clouds[-1].header.frame_id == "lidar_link" and len(cloud) > 100  # floor only
    assert cloud.time is not None and 0.0 <= cloud.time.min() and cloud.time.max() <= 0.1 + 1e-6
    assert {f.name for f in clouds[-1].fields} >= {"x", "y", "z", "t"}
    st = [s for d in diags for s in d.status if s.name == "sim"]
    assert st and "real_time_factor" in {kv.key for kv in st[-1].values}
    status = status_of(statuses)
    assert status["lockstep"] and not status["controller_present"] and status["sim_time"] > 0
    # no controller: the driver's timeout put the joints into damping mode and the robot sat down
    assert sim.sim.damping_mode and sim.sim.fallen


def test_lockstep_pd_stand_holds_for_10s_and_bad_commands_are_rejected(ros_context, executor):
    # fewer odometry / IMU messages than the defaults: this test runs 5000 lockstep round trips
    sim = start_sim(ros_context, executor, lockstep=True, lockstep_timeout=0.5, odom_rate=50.0, imu_rate=50.0,
                    lidar_rays=500)
    node = make_node(ros_context, executor, "controller")
    controller = StandController(node)
    odoms = collect(node, Odometry, "/ground_truth/odom", DEEP)
    statuses = collect(node, String, "/sim/status", LATCHED)
    assert spin_until(executor, lambda: sim.sim.time >= 1.0, 30.0)
    misses_before = sim.misses
    unknown = conv.joint_state_to_msg(list(rm.JOINT_NAMES[:11]) + ["tail_joint"], 0.0, rm.STANDING_Q)
    short = conv.joint_state_to_msg(rm.JOINT_NAMES[:11], 0.0, rm.STANDING_Q[:11])
    nan = conv.joint_state_to_msg(rm.JOINT_NAMES, 0.0, np.r_[rm.STANDING_Q[:11], np.nan])
    wrong_len = conv.joint_state_to_msg(rm.JOINT_NAMES, 0.0, rm.STANDING_Q, np.zeros(5))
    controller.bad += [unknown, short, nan, wrong_len]
    assert spin_until(executor, lambda: sim.sim.time >= 10.0, 60.0), f"sim time {sim.sim.time}"
    assert sim.rejected == 4 and sim.sim.time >= 10.0
    assert sim.misses == misses_before, "every period got its command in time"
    assert sim.misses <= 5  # at most the very first states, sent before discovery completed
    assert not sim.sim.fallen and not sim.sim.damping_mode
    z = [o.pose.pose.position.z for o in odoms if conv.stamp_to_sec(o.header.stamp) > 1.0]
    assert min(z) > rm.STANDING_HEIGHT - 0.03 and max(z) < rm.STANDING_HEIGHT + 0.01
    assert spin_until(executor, lambda: status_of(statuses).get("commands_rejected") == 4, 5.0)
    status = status_of(statuses)
    assert not status["fallen"] and status["controller_present"]
    assert "tail_joint" in status["last_reject"] or "values" in status["last_reject"]


def test_zero_command_collapses_fall_is_reported_and_reset_stands_again(ros_context, executor):
    sim = start_sim(ros_context, executor, lockstep=True, lockstep_timeout=0.5)
    node = make_node(ros_context, executor, "controller")
    controller = StandController(node, mode="zero")
    statuses = collect(node, String, "/sim/status", LATCHED)
    diags = collect(node, DiagnosticArray, "/diagnostics", DEEP)
    assert spin_until(executor, lambda: status_of(statuses).get("fallen"), 30.0)
    status = status_of(statuses)
    assert "height" in status["fall_reason"] and 0.0 < status["fall_time"] < 1.5
    assert not status["damping_mode"]  # it fell under the zero-torque command, not the timeout
    def fall_diag():  # the fall event may precede discovery; the 1 Hz diagnostics repeat it
        return [s for d in diags for s in d.status if s.name == "sim" and s.level == s.ERROR]
    assert spin_until(executor, lambda: bool(fall_diag()), 5.0)
    assert any(kv.key == "fall_time" for kv in fall_diag()[-1].values)
    controller.mode = "stand"
    client = node.create_client(Trigger, "/sim/reset")
    assert client.wait_for_service(timeout_sec=5.0)
    t_before = sim.sim.time
    future = client.call_async(Trigger.Request())
    assert spin_until(executor, future.done, 10.0) and future.result().success
    assert not status_of(statuses).get("fallen") or spin_until(
        executor, lambda: not status_of(statuses)["fallen"], 5.0)
    assert spin_until(executor, lambda: sim.sim.time > t_before + 1.0, 30.0)
    assert sim.sim.time > t_before  # sim time kept running forward over the reset
    assert not sim.sim.fallen
    assert sim.sim.base_state().pos[2] > rm.STANDING_HEIGHT - 0.03


def test_points_range_to_a_box_at_known_distance(ros_context, executor, box_world):
    start_sim(ros_context, executor, world=box_world, lidar_rays=10000, real_time_factor=0.0)
    node = make_node(ros_context, executor, "probe")
    clouds = collect(node, PointCloud2, "/points", DEEP)
    assert spin_until(executor, lambda: len(clouds) >= 2, 20.0)
    cloud = conv.cloud_from_msg(clouds[0])  # the first scan: the robot still stands at the start
    p = cloud.xyz
    expected_x = 2.5 - rm.LIDAR_OFFSET[0]
    face = p[(np.abs(p[:, 0] - expected_x) < 0.2) & (p[:, 2] > -0.25) & (np.abs(p[:, 1]) < 1.9)]
    assert len(face) > 200
    err = face[:, 0] - expected_x
    assert abs(err.mean()) < 0.01 and err.std() < 0.03
    assert np.linalg.norm(p, axis=1).min() > 0.5  # the robot's own body is not in the cloud


def test_lockstep_steps_on_after_the_timeout_and_counts_misses(ros_context, executor):
    sim = start_sim(ros_context, executor, lockstep=True, lockstep_timeout=0.02)
    node = make_node(ros_context, executor, "silent_controller")
    node.create_publisher(JointState, "/joint_commands", 10)  # present, but never answers
    statuses = collect(node, String, "/sim/status", LATCHED)
    assert spin_until(executor, lambda: status_of(statuses).get("controller_present"), 10.0)
    t0, misses0 = sim.sim.time, sim.misses
    assert spin_until(executor, lambda: sim.misses >= misses0 + 10, 10.0)
    steps = round((sim.sim.time - t0) / sim.sim.cfg.control_dt)
    assert steps >= 10 and abs(steps - (sim.misses - misses0)) <= 1  # one miss per period stepped


class OnePeriodLateController:
    """Answers the state of time t only once the state after it has come: a controller one period behind."""

    def __init__(self, node):
        self.pub = node.create_publisher(JointState, "/joint_commands", 10)
        self.previous: float | None = None
        node.create_subscription(JointState, "/joint_states", self._on_state, 10)

    def _on_state(self, msg):
        t = conv.stamp_to_sec(msg.header.stamp)
        if self.previous is not None and t > self.previous:
            self.pub.publish(conv.joint_state_to_msg(rm.JOINT_NAMES, self.previous, rm.STANDING_Q, np.zeros(12),
                                                     np.zeros(12)))
        self.previous = t


@pytest.mark.parametrize("lag", [0, 1])
def test_command_lag_1_steps_on_the_answer_to_the_previous_state(ros_context, executor, lag):
    # command_lag 1: the sim publishes the next state before it needs the answer to the last one, so a
    # controller computing while the sim steps keeps lockstep; with 0 the same controller misses every period
    sim = start_sim(ros_context, executor, lockstep=True, lockstep_timeout=0.05, odom_rate=50.0, imu_rate=50.0,
                    lidar_rays=500, command_lag=lag)
    OnePeriodLateController(make_node(ros_context, executor, "late_controller"))
    # the first state has no successor while the sim holds it, so it goes unanswered: start after it
    assert spin_until(executor, lambda: sim.sim.time >= 0.02, 30.0), sim.sim.time
    t0, misses0, commands0 = sim.sim.time, sim.misses, sim.commands
    assert spin_until(executor, lambda: sim.sim.time >= t0 + 0.3, 30.0), sim.sim.time
    periods = round((sim.sim.time - t0) / sim.sim.cfg.control_dt)
    if lag == 1:
        assert sim.misses == misses0 and sim.control_missed == 0, (sim.misses - misses0, sim.control_missed)
        assert sim.commands - commands0 >= periods - 1  # one answer per state
    else:
        assert sim.misses - misses0 >= periods - 1, (sim.misses - misses0, periods)  # each waits out the timeout
    assert not sim.sim.fallen


class StampEchoController:
    """Answers each state at once with a command whose feed-forward torque is the state's stamp (ms)."""

    def __init__(self, node):
        self.pub = node.create_publisher(JointState, "/joint_commands", 10)
        node.create_subscription(JointState, "/joint_states", self._on_state, 10)

    def _on_state(self, msg):
        t = conv.stamp_to_sec(msg.header.stamp)
        self.pub.publish(conv.joint_state_to_msg(rm.JOINT_NAMES, t, rm.STANDING_Q, np.zeros(12),
                                                 np.full(12, 1e3 * t)))


def test_command_lag_1_drives_each_period_with_the_previous_states_answer_however_fast_it_came(
        ros_context, executor):
    # reproducible: a controller faster than the sim's step must not get its answer applied a period early
    sim = start_sim(ros_context, executor, lockstep=True, lockstep_timeout=0.5, odom_rate=50.0, imu_rate=50.0,
                    lidar_rays=500, command_lag=1)
    applied: list[tuple[float, float]] = []  # (sim time of the period's start, stamp of the command driving it)
    set_command = sim.sim.set_command

    def recording(q_des=None, dq_des=None, tau_ff=None, kp=None, kd=None):
        applied.append((sim.sim.time, float(tau_ff[0]) * 1e-3))
        set_command(q_des, dq_des, tau_ff, kp, kd)

    sim.sim.set_command = recording
    StampEchoController(make_node(ros_context, executor, "fast_controller"))
    assert spin_until(executor, lambda: sim.sim.time >= 0.02, 30.0), sim.sim.time
    misses0 = sim.misses  # (the start, while the controller is being discovered)
    assert spin_until(executor, lambda: sim.sim.time >= 0.2, 30.0), sim.sim.time
    dt = sim.sim.cfg.control_dt
    assert len(applied) >= 0.2 / dt - 2
    for t, stamp in applied:
        assert stamp == pytest.approx(t - dt, abs=1e-6), (t, stamp)
    assert sim.misses == misses0


def test_lockstep_followers_bound_how_far_sim_time_runs_ahead(ros_context, executor):
    sim = start_sim(ros_context, executor, lockstep=True, lockstep_timeout=0.5, odom_rate=50.0, imu_rate=50.0,
                    lidar_rays=500, lockstep_followers=["slow_planner:0.15"], lockstep_follower_timeout=3.0)
    node = make_node(ros_context, executor, "controller")
    StandController(node)
    report = LockstepReporter(make_node(ros_context, executor, "slow_planner"))
    # a follower that never reported is not waited for
    assert spin_until(executor, lambda: sim.sim.time >= 0.3, 30.0)
    dt = sim.sim.cfg.control_dt
    for _ in range(2):
        t_done = sim.sim.time + 0.05
        report.done(t_done)
        # the sim stops at t_done + lag and holds there while the follower is silent
        assert spin_until(executor, lambda: sim.sim.time >= t_done + 0.15 - dt - 1e-9, 10.0)
        spin_until(executor, lambda: False, 1.0)
        assert t_done + 0.15 - dt - 1e-9 <= sim.sim.time <= t_done + 0.15 + 1e-9, (t_done, sim.sim.time)
        assert sim.holds >= 1
    # held steps are no misses; a follower silent past the timeout is no longer waited for
    misses = sim.misses
    assert spin_until(executor, lambda: sim.sim.time > t_done + 0.5, 15.0)
    assert sim.misses == misses and not sim.sim.fallen


def test_a_missing_world_is_reported_and_the_node_runs_on_bad_parameters_stop_it(ros_context, executor):
    sim = start_sim(ros_context, executor, world="no_such_world", real_time_factor=0.0)
    assert sim.sim.world.name == "open" and len(sim.startup_errors) == 1 and "no_such_world" in sim.startup_errors[0]
    assert spin_until(executor, lambda: sim.sim.time > 0.2, 10.0)
    with pytest.raises(ParameterError, match=r"kp = \[1.0, 2.0\] is out of range: must be 3 or 12 values"):
        start_sim(ros_context, executor, kp=[1.0, 2.0])
    with pytest.raises(ParameterError, match="lockstep_followers = \\['typo'\\] is out of range"):
        start_sim(ros_context, executor, lockstep_followers=["typo"])


def test_collisions_are_reported_with_geoms_and_sim_time(ros_context, executor, tmp_path):
    path = tmp_path / "wall.yaml"  # a wall right in front of the robot's front legs
    path.write_text(yaml.safe_dump({
        "name": "wall", "bounds": [-3, -3, 3, 3], "start": [0, 0, 0], "goal": [2, 0, 0],
        "obstacles": [{"type": "box", "center": [0.45, 0.0], "size": [0.5, 2.0], "height": 1.0}]}))
    start_sim(ros_context, executor, world=str(path), real_time_factor=0.0)
    node = make_node(ros_context, executor, "probe")
    statuses = collect(node, String, "/sim/status", LATCHED)
    diags = collect(node, DiagnosticArray, "/diagnostics", DEEP)
    assert spin_until(executor, lambda: status_of(statuses).get("collision_count", 0) > 0, 10.0)
    hit = status_of(statuses)["collisions"][0]
    assert hit["obstacle_geom"] == "obstacle_0" and hit["robot_geom"][:3] in ("FL_", "FR_", "tru")
    assert hit["time"] >= 0.0

    def collision_diag():
        return [kv.value for d in diags for s in d.status if s.name == "sim" for kv in s.values
                if kv.key == "last_collision"]
    assert spin_until(executor, lambda: bool(collision_diag()), 5.0)
    assert "obstacle_0" in collision_diag()[-1] and "sim time" in collision_diag()[-1]


def test_free_running_with_wait_for_controller_holds_time_until_the_first_command(ros_context, executor):
    """`--realtime` missions: the sim paced by the wall clock would let the robot collapse before the
    controller has started; with wait_for_controller it holds sim time at 0, re-sending the state, until
    the first command comes, then runs paced from that moment (no burst to catch up)."""
    import time as _time
    sim = start_sim(ros_context, executor, wait_for_controller=True, lidar_rays=500)
    node = make_node(ros_context, executor, "controller")
    states = collect(node, JointState, "/joint_states", DEEP)
    t_end = _time.monotonic() + 1.5
    spin_until(executor, lambda: _time.monotonic() > t_end, 3.0)
    assert sim.sim.time == 0.0 and sim.steps == 0  # held for 1.5 s of wall time
    assert len(states) >= 5 and all(conv.stamp_to_sec(s.header.stamp) == 0.0 for s in states)  # re-sent
    StandController(node)
    assert spin_until(executor, lambda: sim.sim.time >= 1.0, 30.0), f"sim time {sim.sim.time}"
    t0, s0 = _time.monotonic(), sim.sim.time
    spin_until(executor, lambda: _time.monotonic() - t0 > 1.0, 3.0)
    assert sim.sim.time - s0 <= 1.0 + 0.1  # paced: never ahead of the wall clock after the hold
    assert not sim.sim.fallen
