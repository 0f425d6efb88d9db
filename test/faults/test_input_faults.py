"""Faults on the inputs: a burst of malformed messages on every input topic, duplicated and out-of-order
messages, an IMU that stops, and a /clock that stops. Each node runs in-process (sim time, driven by
the test) and must stay alive, say what was wrong (log, a counter, /diagnostics), never step its output
backwards, and work on the next good message. Lidar dropout for odometry and mapping is in
test_stale_inputs.py."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState, PointCloud2
from trajectory_msgs.msg import MultiDOFJointTrajectory

from agile_nav import conversions as conv
from agile_nav.conversions import OdomState, cloud_to_msg, odometry_to_msg, sec_to_stamp
from agile_nav.nodes.common import OK, WARN
from agile_nav.nodes.controller_node import ControllerNode
from agile_nav.nodes.mapping_node import MappingNode
from agile_nav.nodes.odometry_node import OdometryNode
from agile_nav.robot import model as robot
from conftest import make_node, spin_until, wait_for_subscribers

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "nodes"))
from test_stale_inputs import Feeder, corridor_scans, start_pose, statuses  # noqa: E402,F401  (fixture)
from test_planner_node import Drive, room  # noqa: E402


def malformed_clouds(scan: np.ndarray, t: float) -> list[tuple[str, PointCloud2]]:
    """One of each kind of bad /points message, stamped near t."""
    out = [("empty", cloud_to_msg(np.zeros((0, 3)), "lidar_link", t)),
           ("nan", cloud_to_msg(np.full((500, 3), np.nan), "lidar_link", t)),
           ("inf", cloud_to_msg(np.full((500, 3), np.inf), "lidar_link", t)),
           ("frame", cloud_to_msg(scan, "base_link", t)),
           ("future stamp", cloud_to_msg(scan, "lidar_link", t + 1e6)),
           ("past stamp", cloud_to_msg(scan, "lidar_link", 1e-3))]
    short = cloud_to_msg(scan, "lidar_link", t)
    short.data = bytes(short.data)[:7]  # fewer bytes than width * point_step
    out.append(("truncated", short))
    fields = cloud_to_msg(scan, "lidar_link", t)
    fields.fields = fields.fields[:1]  # no y, z
    out.append(("fields", fields))
    return out


def burst(executor, pub, msgs, n: int = 50) -> None:
    """n messages cycling through msgs, fast (each delivered before the next: sensor QoS keeps 5)."""
    for i in range(n):
        pub.publish(msgs[i % len(msgs)][1])
        spin_until(executor, lambda: False, 0.02)


# ---- odometry ---------------------------------------------------------------------------------------
def test_odometry_survives_malformed_duplicate_and_old_scans_and_names_a_missing_imu(ros_context, executor,
                                                                                    corridor_scans):
    world, path, lidar, scans = corridor_scans
    node = OdometryNode(context=ros_context, parameter_overrides=[
        Parameter("use_sim_time", value=True), Parameter("initial_pose", value=start_pose(path, lidar))])
    f = Feeder(ros_context, executor, node)
    imu_pub = make_node(ros_context, executor, "imu_feeder").create_publisher(Imu, "/imu", 50)
    assert wait_for_subscribers(executor, imu_pub)

    def imu(t: float) -> None:
        m = Imu()
        m.header = conv.make_header("imu_link", t)
        m.orientation.w = 1.0
        imu_pub.publish(m)

    def scan(k: int, t: float, with_imu: bool = True) -> None:
        if with_imu:
            imu(t)
            spin_until(executor, lambda: False, 0.02)
        f.register(t, scans[k])

    for k in range(6):
        scan(k, 0.1 * (k + 1))
    x_before = f.odoms[-1].pose.pose.position.x
    n_odom, skipped = len(f.odoms), node.skipped
    bad = malformed_clouds(scans[6], 0.65)
    reasons = {}
    for kind, msg in bad:  # each refused, with its reason
        f.points.publish(msg)
        assert spin_until(executor, lambda: node.skipped > skipped, 2.0), kind
        skipped, reasons[kind] = node.skipped, node.last_reason
    for kind, word in (("empty", "empty"), ("nan", "empty"), ("inf", "empty"), ("frame", "'base_link'"),
                       ("future stamp", "after the clock"), ("past stamp", "out-of-order"),
                       ("truncated", "malformed cloud"), ("fields", "malformed cloud")):
        assert word in reasons[kind], (kind, reasons[kind])
    burst(executor, f.points, bad)
    assert node.skipped - skipped >= 40, node.skipped - skipped  # sensor QoS may drop a few of 50
    assert f.saw("odometry", lambda s: s["level"] == WARN and s["message"].startswith("scan skipped"), 0)
    assert len(f.odoms) == n_odom, "no bad scan made an /odom"
    for k in range(6, 10):  # good scans again: registered from where it was (not restarted)
        scan(k, 0.1 * (k + 1))
    assert node.odometry.last_stamp < 2.0 and node.registered == 10
    assert abs(f.odoms[-1].pose.pose.position.x - x_before) < 1.0
    # a duplicate (same stamp twice) and an older scan: skipped, the /odom stamps never go back
    n, skipped = len(f.odoms), node.skipped
    f.tick(1.0, scans[9])
    f.points.publish(cloud_to_msg(scans[9], "lidar_link", 0.95))
    spin_until(executor, lambda: node.skipped >= skipped + 2, 2.0)
    assert node.skipped == skipped + 2 and len(f.odoms) == n
    assert "out-of-order" in node.last_reason
    stamps = [conv.stamp_to_sec(o.header.stamp) for o in f.odoms]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)
    # the IMU stops for 2 s while the scans go on: lidar-only, and the diagnostics say /imu is missing
    n = len(f.diags)
    for k in range(10, 30):
        scan(k, 0.1 * (k + 1), with_imu=False)
    assert f.saw("odometry", lambda s: s["level"] >= WARN and "/imu" in s["message"], n), \
        statuses(f.diags[n:], "odometry")[-1]
    n = len(f.diags)
    for k in range(30, 45):  # the IMU is back: OK again
        scan(k, 0.1 * (k + 1))
    assert f.saw("odometry", lambda s: s["level"] == OK and s["message"] == "tracking", n), \
        statuses(f.diags[n:], "odometry")[-1]


# ---- mapping --------------------------------------------------------------------------------------
def bad_odometry(t: float) -> list[Odometry]:
    nan = odometry_to_msg(OdomState(t, np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3), np.zeros(3), "world"))
    nan.pose.pose.position.x = float("nan")
    inf = odometry_to_msg(OdomState(t, np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3), np.zeros(3), "world"))
    inf.twist.twist.linear.x = float("inf")
    zero_q = odometry_to_msg(OdomState(t, np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3), np.zeros(3), "world"))
    zero_q.pose.pose.orientation.w = 0.0
    return [nan, inf, zero_q]


def test_mapping_survives_malformed_duplicate_and_old_scans_and_odometry(ros_context, executor, corridor_scans):
    world, path, lidar, scans = corridor_scans
    node = MappingNode(context=ros_context, parameter_overrides=[
        Parameter("use_sim_time", value=True), Parameter("bounds", value=list(world.bounds)),
        Parameter("odom_topic", value="/ground_truth/odom")])
    f = Feeder(ros_context, executor, node)
    t = 0.0
    for k in range(5):
        t = round(t + 0.1, 10)
        f.tick(t, scans[k], path[k], lidar)
    assert spin_until(executor, lambda: node.integrated == 5, 3.0)
    # a burst of bad clouds and bad odometry: all refused with a reason, none integrated, none waiting
    skipped = node.skipped
    burst(executor, f.points, malformed_clouds(scans[5], t))
    for m in bad_odometry(t) * 10:
        f.odom.publish(m)
        spin_until(executor, lambda: False, 0.01)
    spin_until(executor, lambda: False, 0.2)
    assert node.integrated == 5 and node.skipped - skipped >= 35, (node.integrated, node.skipped - skipped)
    assert node.odom_rejected >= 25 and not node.pending, (node.odom_rejected, len(node.pending))
    assert "odometry ignored" in node.diag.values.get("last_odom_rejected", ""), node.diag.values
    # good input again: the very next scan is integrated
    t = round(t + 0.1, 10)
    f.tick(t, scans[5], path[5], lidar)
    assert spin_until(executor, lambda: node.integrated == 6, 2.0), (node.integrated, node.last_skip)
    # duplicated and out-of-order odometry (the same stamp again, an older one) does not wipe the pose
    # history: the scans around it are still integrated
    f.odom.publish(odometry_to_msg(OdomState(t - 0.3, lidar.base_pose(*path[2])[:3, 3], np.array([1.0, 0, 0, 0]),
                                             np.zeros(3), np.zeros(3), "world")))
    spin_until(executor, lambda: False, 0.05)
    for k in range(6, 10):
        t = round(t + 0.1, 10)
        f.tick(t, scans[k], path[k], lidar)
        f.tick(t, pose=path[k], lidar=lidar)  # its odometry twice
    assert spin_until(executor, lambda: node.integrated == 10, 2.0), (node.integrated, node.last_skip)
    assert node.odom_rejected >= 26
    # a duplicated scan (same stamp) and an older one: integrated at most once each, the map's stamp
    # never goes back
    last = node.last_scan_time
    f.tick(t, scans[9])
    f.points.publish(cloud_to_msg(scans[4], "lidar_link", t - 0.5))  # the clock stays at t
    spin_until(executor, lambda: False, 0.2)
    assert "out of order" in node.last_skip, node.last_skip
    assert node.last_scan_time >= last and node.integrated <= 11
    t = round(t + 0.1, 10)
    f.tick(t, scans[10], path[10], lidar)
    assert spin_until(executor, lambda: node.last_scan_time == t, 2.0), (node.last_scan_time, node.last_skip)


# ---- controller -----------------------------------------------------------------------------------
class ControllerFeed:
    """Drives the controller node on ground truth without a sim: a standing robot's /joint_states and
    /ground_truth/odom of one stamp, one control step each."""

    def __init__(self, ctx, executor):
        self.executor = executor
        self.node = ControllerNode(context=ctx, parameter_overrides=[
            Parameter("use_sim_time", value=True), Parameter("diagnostics_every", value=10),
            Parameter("publish_tf", value=False), Parameter("publish_robot_description", value=False),
            Parameter("state_source", value="ground_truth")])  # it feeds /ground_truth/odom, among the inputs tested
        executor.add_node(self.node)
        io = make_node(ctx, executor, "controller_feeder")
        self.joints = io.create_publisher(JointState, "/joint_states", 10)
        self.odom = io.create_publisher(Odometry, "/ground_truth/odom", 10)
        self.imu = io.create_publisher(Imu, "/imu", 10)
        self.cmd_vel = io.create_publisher(Twist, "/cmd_vel", 10)
        self.traj = io.create_publisher(MultiDOFJointTrajectory, "/trajectory", 10)
        self.commands = []
        io.create_subscription(JointState, "/joint_commands", self.commands.append, 50)
        for p in (self.joints, self.odom, self.imu, self.cmd_vel, self.traj):
            assert wait_for_subscribers(executor, p)
        self.t = 0.0

    def joint_msg(self, t: float) -> JointState:
        return conv.joint_state_to_msg(robot.JOINT_NAMES, t, robot.STANDING_Q, np.zeros(12))

    def odom_msg(self, t: float) -> Odometry:
        return odometry_to_msg(OdomState(t, np.array([0.0, 0.0, robot.STANDING_HEIGHT]), np.array([1.0, 0, 0, 0]),
                                         np.zeros(3), np.zeros(3), "world"))

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            self.t = round(self.t + 0.002, 9)
            k = len(self.commands)
            self.odom.publish(self.odom_msg(self.t))
            self.joints.publish(self.joint_msg(self.t))
            assert spin_until(self.executor, lambda: len(self.commands) > k, 3.0), f"no command at {self.t}"

    def published(self, pub, msgs) -> None:
        for m in msgs:
            pub.publish(m)
            spin_until(self.executor, lambda: False, 0.005)
        spin_until(self.executor, lambda: False, 0.1)


def bad_joint_states(t: float) -> list[JointState]:
    good = lambda: conv.joint_state_to_msg(robot.JOINT_NAMES, t, robot.STANDING_Q, np.zeros(12))  # noqa: E731
    nan, short, unknown, inf = good(), good(), good(), good()
    nan.position[3] = float("nan")
    short.velocity = list(short.velocity)[:5]
    unknown.name = ["a_joint"] + list(unknown.name[1:])
    inf.velocity[0] = float("inf")
    return [nan, short, unknown, inf, JointState()]


def bad_trajectories(t: float) -> list[MultiDOFJointTrajectory]:
    good = lambda: conv.reference_to_msg(conv.Reference(t=np.array([t, t + 1.0]), p=np.zeros((2, 3)),  # noqa: E731
                                                        v=np.zeros((2, 3)), a=np.zeros((2, 3))))
    nan, backwards = good(), good()
    nan.points[1].transforms[0].translation.x = float("nan")
    backwards.points[1].time_from_start = backwards.points[0].time_from_start
    return [MultiDOFJointTrajectory(), nan, backwards]


def test_controller_survives_malformed_and_out_of_order_inputs(ros_context, executor):
    f = ControllerFeed(ros_context, executor)
    ctl = f.node
    f.step(20)
    assert ctl.steps == 20
    # a burst of 50 bad messages per input topic; each refused and counted, no step, no fall
    rejected, steps = ctl.rejected, ctl.steps
    nan_odom = bad_odometry(f.t)
    nan_imu = Imu()
    nan_imu.header = conv.make_header("imu_link", f.t)
    nan_imu.orientation.w, nan_imu.angular_velocity.x = 1.0, float("nan")
    bad_twist = Twist()
    bad_twist.linear.x, bad_twist.angular.z = float("nan"), float("inf")
    for pub, msgs in ((f.joints, bad_joint_states(f.t + 0.002)), (f.odom, nan_odom), (f.imu, [nan_imu]),
                      (f.cmd_vel, [bad_twist]), (f.traj, bad_trajectories(f.t))):
        f.published(pub, [msgs[i % len(msgs)] for i in range(50)])
    assert ctl.rejected - rejected >= 240 and ctl.steps == steps, (ctl.rejected - rejected, ctl.steps - steps)
    for word in ("/joint_states", "/ground_truth/odom", "/imu", "/cmd_vel", "/trajectory"):
        assert ctl.rejected_by.get(word, 0) >= 40, (word, ctl.rejected_by)
    # the next good state is stepped on
    f.step(10)
    assert not ctl.controller.fallen and np.all(np.isfinite(f.commands[-1].effort))
    # a trajectory, then an older one (stamped before it): the newer is kept, the older refused and named
    t0 = f.t
    ref = conv.Reference(t=np.array([t0, t0 + 2.0]), p=np.zeros((2, 3)), v=np.zeros((2, 3)), a=np.zeros((2, 3)))
    f.published(f.traj, [conv.reference_to_msg(ref)])
    f.step(5)
    assert ctl.controller.reference.mode == "trajectory"
    kept = ctl._nav_trajectory
    older = conv.Reference(t=np.array([t0 - 0.02, t0 + 1.5]), p=np.ones((2, 3)), v=np.zeros((2, 3)), a=np.zeros((2, 3)))
    rejected = ctl.rejected
    f.published(f.traj, [conv.reference_to_msg(older)])
    assert ctl.rejected == rejected + 1 and "out of order" in ctl.last_error, ctl.last_error
    assert np.array_equal(ctl._nav_trajectory[1], kept[1])
    # the same plan re-sent (two planner cycles at one sim time): a refresh, counted, never a rejection
    # (refusing it let the reference go stale and stopped a clutter mission, which then collided)
    dup = ctl.duplicate_trajectories
    f.published(f.traj, [conv.reference_to_msg(ref)])
    assert ctl.rejected == rejected + 1 and ctl.duplicate_trajectories == dup + 1
    assert np.array_equal(ctl._nav_trajectory[1], kept[1]) and ctl.controller.reference.mode == "trajectory"
    # duplicated and older joint states: no second command for a stamp, none for an older one; named
    k, rejected, dup = len(f.commands), ctl.rejected, ctl.duplicates
    f.published(f.odom, [f.odom_msg(f.t)])
    f.published(f.joints, [f.joint_msg(f.t), f.joint_msg(f.t - 0.01)])
    assert len(f.commands) == k and ctl.duplicates == dup + 1 and ctl.rejected == rejected + 1
    assert "/joint_states: out of order" in ctl.last_error, ctl.last_error
    stamps = [conv.stamp_to_sec(c.header.stamp) for c in f.commands]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)
    f.step(10)
    assert not ctl.controller.fallen and len(f.commands) == k + 10


# ---- planner --------------------------------------------------------------------------------------
def bad_maps(d: Drive):
    """Bad /map messages, a good one, bad /edf messages of its stamp, and bad goals."""
    from agile_nav.conversions import Grid, edf_to_msg, grid_to_msg, pose_stamped
    from agile_nav.gridmap import DistanceField
    gm = room()
    values = np.where(gm.occupied, 100, 0).astype(np.int8)
    short = grid_to_msg(Grid(values, gm.resolution, (0.0, 0.0, 0.0)), "map", d.t)
    short.data = bytes(short.data)[:100]  # fewer cells than width x height
    rotated = grid_to_msg(Grid(values, gm.resolution, (0.0, 0.0, 0.7)), "map", d.t)
    nan_res = grid_to_msg(Grid(values, gm.resolution, (0.0, 0.0, 0.0)), "map", d.t)
    nan_res.info.resolution = float("nan")
    frame = grid_to_msg(Grid(values, gm.resolution, (0.0, 0.0, 0.0)), "base_link", d.t)
    edf = DistanceField.from_gridmap(gm).values[1:-1, 1:-1]
    nan_edf = edf.copy()
    nan_edf[5, 5] = np.nan
    small_edf = edf_to_msg(edf[:10, :10], "map", d.t)
    encoding = edf_to_msg(edf, "map", d.t)
    encoding.encoding = "mono8"
    goals = []
    for x, y, qz, qw, fr in ((np.nan, 1.0, 0.0, 1.0, "map"), (np.inf, 1.0, 0.0, 1.0, "map"), (1e300, 0.0, 0.0, 1.0, "map"),
                             (3.0, 3.0, 0.0, 0.0, "map"), (3.0, 3.0, 0.0, 1.0, "base_link"), (50.0, 50.0, 0.0, 1.0, "map")):
        g = pose_stamped(0.0, 0.0, 0.0, fr, d.t)
        g.pose.position.x, g.pose.position.y = x, y
        g.pose.orientation.z, g.pose.orientation.w = qz, qw
        goals.append(g)
    good = grid_to_msg(Grid(values, gm.resolution, (0.0, 0.0, 0.0)), "map", d.t)
    return [short, rotated, nan_res, frame], good, [edf_to_msg(nan_edf, "map", d.t), small_edf, encoding], goals


def test_planner_survives_malformed_and_out_of_order_inputs_and_a_stopped_clock(ros_context, executor):
    d = Drive(ros_context, executor, {})
    d.publish_map(room())
    d.step(2)
    d.goal(8.5, 3.0, 0.0)
    assert d.run_until(lambda: d.state() == "following" and len(d.trajs) > 5, 2.0), d.planner_status()[-1]
    goal, version = d.node.replanner.goal, d.node.replanner.map_version
    # a burst of bad maps, EDFs, goals and odometry: each refused with its reason; the goal, map and pose stay
    maps, good_map, edfs, goals = bad_maps(d)
    n = len(d.diags)
    robot_before = d.node.robot
    for i in range(50):
        d.map_pub.publish(maps[i % len(maps)])
        spin_until(executor, lambda: False, 0.005)
        d.map_pub.publish(good_map)  # a good /map with a bad /edf of its stamp
        spin_until(executor, lambda: False, 0.005)
        d.edf_pub.publish(edfs[i % len(edfs)])
        d.goal_pub.publish(goals[i % len(goals)])
        d.odom_pub.publish(bad_odometry(d.t)[i % 3])
        spin_until(executor, lambda: False, 0.01)
    spin_until(executor, lambda: False, 0.3)
    assert np.array_equal(d.node.replanner.goal, goal) and d.node.replanner.map_version == version
    assert d.node.robot is robot_before and d.node.odom_rejected >= 40
    said = " | ".join(s["message"] for s in d.planner_status(n))
    for word in ("map ignored", "refused", "goal rejected", "outside the map"):
        assert word in said, (word, said)
    d.step(3)
    assert d.state() == "following", d.planner_status()[-1]
    # duplicated and out-of-order odometry: an older pose 1 m back is not taken
    robot_before = d.node.robot
    old = odometry_to_msg(OdomState(d.t - 0.3, np.array([d.pose[0] - 1.0, d.pose[1], 0.3]), np.array([1.0, 0, 0, 0]),
                                    np.zeros(3), np.zeros(3), "world"))
    d.odom_pub.publish(old)
    spin_until(executor, lambda: False, 0.2)
    assert d.node.robot is robot_before and "out of order" in d.node.last_odom_rejected, d.node.last_odom_rejected
    # the /clock stops for 2 s (wall) while the odometry goes on: no cycle, no output, no error; then the
    # clock comes back 1 s on and it follows on (no division by a zero or negative time step)
    cycles, n_traj, n = d.node.cycles, len(d.trajs), len(d.diags)
    for i in range(20):
        d.odom_pub.publish(odometry_to_msg(OdomState(d.t + 0.05 * (i + 1), np.array([*d.pose[:2], 0.3]),
                                                     np.array([1.0, 0, 0, 0]), np.zeros(3), np.zeros(3), "world")))
        spin_until(executor, lambda: False, 0.1)
    assert d.node.cycles == cycles and len(d.trajs) == n_traj
    d.t_ns += 1_000_000_000
    d.step(3)
    assert d.state() == "following" and not any(s["level"] == b"\x02" for s in d.planner_status(n)), d.planner_status(n)
    assert d.run_until(lambda: d.state() == "reached", 20.0), d.planner_status()[-1]


def test_odometry_on_a_stopped_clock_says_so_and_registers_again_when_it_runs(ros_context, executor, corridor_scans):
    world, path, lidar, scans = corridor_scans
    node = OdometryNode(context=ros_context, parameter_overrides=[
        Parameter("use_sim_time", value=True), Parameter("imu_topic", value=""),
        Parameter("initial_pose", value=start_pose(path, lidar))])
    f = Feeder(ros_context, executor, node)
    for k in range(5):
        f.register(0.1 * (k + 1), scans[0])  # standing
    # the /clock stops at 0.5 s; the scans go on for 2 s: taken while near the clock, then refused, naming it
    registered, n = node.registered, len(f.diags)
    for k in range(20):
        f.points.publish(cloud_to_msg(scans[0], "lidar_link", 0.5 + 0.1 * (k + 1)))
        spin_until(executor, lambda: False, 0.05)
    assert registered + 5 <= node.registered <= registered + 11 and "after the clock" in node.last_reason, \
        (node.registered - registered, node.last_reason)
    assert f.saw("odometry", lambda s: s["level"] == WARN and "after the clock" in s["message"], n)
    # the clock runs again: registered, and no pipeline restart
    for k in range(5):
        f.register(2.5 + 0.1 * (k + 1), scans[0])
    assert node.odometry.last_stamp > 2.9 and abs(f.odoms[-1].pose.pose.position.x - path[0][0]) < 0.2


def test_controller_on_its_estimate_names_an_imu_dropout_and_steps_again_when_it_resumes(ros_context, executor):
    ctl = ControllerNode(context=ros_context, parameter_overrides=[
        Parameter("use_sim_time", value=True), Parameter("diagnostics_every", value=10),
        Parameter("state_source", value="estimator"), Parameter("publish_tf", value=False),
        Parameter("publish_robot_description", value=False)])
    executor.add_node(ctl)
    io = make_node(ros_context, executor, "estimator_feeder")
    joints, imu_pub = io.create_publisher(JointState, "/joint_states", 10), io.create_publisher(Imu, "/imu", 10)
    commands = []
    io.create_subscription(JointState, "/joint_commands", commands.append, 50)
    assert wait_for_subscribers(executor, joints) and wait_for_subscribers(executor, imu_pub)

    def feed(t: float, with_imu: bool) -> None:
        if with_imu:
            m = Imu()
            m.header = conv.make_header("imu_link", t)
            m.orientation.w, m.linear_acceleration.z = 1.0, 9.81
            imu_pub.publish(m)
            spin_until(executor, lambda: False, 0.003)
        joints.publish(conv.joint_state_to_msg(robot.JOINT_NAMES, t, robot.STANDING_Q, np.zeros(12)))
        spin_until(executor, lambda: ctl._joints is not None and ctl._joints[0] >= t - 1e-9, 1.0)

    t = 0.0
    for _ in range(20):
        t = round(t + 0.002, 9)
        feed(t, True)
    assert spin_until(executor, lambda: len(commands) >= 20, 2.0)
    steps = ctl.steps
    for _ in range(100):  # 0.2 s of joint states without /imu
        t = round(t + 0.002, 9)
        feed(t, False)
    assert ctl.steps <= steps + 26  # it stops stepping once the IMU is older than odom_max_age
    assert "/imu" in ctl.diag.message and "older than the joint state" in ctl.diag.message, ctl.diag.message
    assert ctl.diag.level == WARN
    for _ in range(20):  # the IMU is back: steps again, on a sane estimate
        t = round(t + 0.002, 9)
        feed(t, True)
    assert spin_until(executor, lambda: ctl.steps >= steps + 40, 2.0) and not ctl.controller.fallen
    assert np.all(np.isfinite(commands[-1].effort))
