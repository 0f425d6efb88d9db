"""Faults: inputs that go stale. A planner whose navigation pose or map stops coming brakes to a stop, says
which input and how old, and plans again once it is fresh; odometry without scans, or whose scan does not
fit the previous one, says it lost track and its covariance grows; mapping without scans says its map is
stale. The nodes run in-process in sim time, driven by the test."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import PointCloud2

from agile_nav.conversions import cloud_to_msg, odometry_to_msg, OdomState, reference_from_msg, sec_to_stamp
from agile_nav.nodes.common import ERROR, OK, WARN, diagnostic_values
from agile_nav.nodes.mapping_node import MappingNode
from agile_nav.nodes.odometry_node import OdometryNode
from agile_nav.perception.odometry import LidarOdometry, OdometryConfig
from agile_nav.planning.replanner import ReplannerConfig
from conftest import collect, make_node, spin_until, wait_for_subscribers

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "nodes"))
from test_planner_node import Drive, room  # noqa: E402  the planner node's sim-time driver

DECEL = ReplannerConfig().replanner_brake_deceleration


def first_speeds(msgs) -> np.ndarray:
    """Speed at the first point (now) of each published /trajectory."""
    return np.array([np.hypot(*reference_from_msg(m).v[0, :2]) for m in msgs])


def assert_braked_to_rest(d: Drive, since: int) -> None:
    """The trajectories published since `since` slow the robot to rest within the braking deceleration
    and hold it there."""
    v = first_speeds(d.trajs[since:])
    assert v.max() > 0.3, "it was moving"
    assert np.diff(v).min() / 0.1 >= -1.05 * DECEL, np.diff(v).min() / 0.1
    assert v[-5:].max() < 1e-6 and np.abs(reference_from_msg(d.trajs[-1]).v).max() < 1e-6


def test_planner_brakes_on_a_stale_pose_names_it_and_plans_again_from_a_fresh_one(ros_context, executor):
    d = Drive(ros_context, executor, {})
    d.publish_map(room())
    d.step(2)
    d.goal(8.5, 3.0, 0.0)
    d.step(15)
    assert d.state() == "following" and first_speeds(d.trajs[-1:])[0] > 0.3
    n_diag, n_traj, seen = len(d.diags), len(d.trajs), d.pose[:2].copy()
    d.odom = False  # the odometry stops; the robot walks on along what the planner publishes
    stale = lambda s: "navigation pose is" in s["message"]  # noqa: E731
    assert d.run_until(lambda: any(stale(s) for s in d.planner_status(n_diag)),
                       ReplannerConfig().replanner_pose_timeout + 0.5), d.planner_status(n_diag)[-1]
    s = next(s for s in d.planner_status(n_diag) if stale(s))
    assert s["level"] == ERROR and s["state"] == "planning" and "braking to a stop" in s["message"], s
    assert float(s["pose_age_s"]) > ReplannerConfig().replanner_pose_timeout and "s old" in s["message"]
    d.step(25)
    assert_braked_to_rest(d, n_traj)
    v0, limit = first_speeds(d.trajs[n_traj - 1:n_traj])[0], ReplannerConfig().replanner_pose_timeout
    blind = v0 * (limit + 0.2) + 0.75 * v0 ** 2 / DECEL  # on until the limit, then the brake (T = 1.5 v / decel)
    assert np.hypot(*(d.pose[:2] - seen)) < blind + 0.1 < 3.0  # not the 5 m it walked blind before
    assert d.saw(lambda s: stale(s) and "holding the stop" in s["message"], n_diag)
    n = len(d.diags)
    d.odom = True
    assert d.run_until(lambda: d.state() == "following", 2.0), d.planner_status()[-1]
    assert d.saw(lambda s: s["reason"].startswith("inputs fresh again"), n), d.planner_status(n)
    assert d.run_until(lambda: d.state() == "reached", 20.0), d.planner_status()[-1]


def test_planner_brakes_on_a_stale_map_names_it_and_plans_again_on_a_fresh_one(ros_context, executor):
    timeout = ReplannerConfig().replanner_map_timeout
    d = Drive(ros_context, executor, {"replanner_map_timeout": timeout})  # the default (the driver turns it off)

    def mapped(steps: int) -> None:  # the mapping node's 2 Hz updates
        for _ in range(steps):
            if round(d.t * 10) % 5 == 0:
                d.publish_map(room())
            d.step()

    mapped(2)
    d.goal(8.5, 3.0, 0.0)
    mapped(15)
    assert d.state() == "following" and first_speeds(d.trajs[-1:])[0] > 0.3
    n_diag, n_traj = len(d.diags), len(d.trajs)
    stale = lambda s: "the map is" in s["message"]  # noqa: E731 - the mapping stops
    assert d.run_until(lambda: any(stale(s) for s in d.planner_status(n_diag)), timeout + 1.0)
    s = next(s for s in d.planner_status(n_diag) if stale(s))
    assert s["level"] == ERROR and s["state"] == "planning" and "braking to a stop" in s["message"], s
    assert float(s["map_age_s"]) > timeout
    d.step(25)
    assert_braked_to_rest(d, n_traj)
    n, version = len(d.diags), d.node.replanner.map_version
    d.publish_map(room())  # the mapping is back
    assert spin_until(executor, lambda: d.node.replanner.map_version > version, 2.0)
    mapped(2)
    assert d.state() == "following", d.planner_status()[-1]
    assert d.saw(lambda s: s["reason"].startswith("inputs fresh again"), n), d.planner_status(n)
    for _ in range(20):
        mapped(10)
        if d.state() == "reached":
            break
    assert d.state() == "reached", d.planner_status()[-1]


# ---- odometry and mapping: scans from the simulator's lidar along the corridor --------------------------
@pytest.fixture(scope="module")
def corridor_scans():
    from agile_nav.eval.perception import KinematicLidar, clear_path
    from agile_nav.sim.world import World
    world = World.load("corridor")
    path = clear_path(world, x_range=(1.0, 6.0))
    lidar = KinematicLidar(world, rays=10000)
    return world, path, lidar, [lidar.scan(*p) for p in path]


def start_pose(path, lidar) -> list:
    x0, y0, yaw0 = path[0]
    return [float(x0), float(y0), lidar.height, 0.0, 0.0, float(yaw0)]


def sigma_xy(cov) -> float:
    return float(np.sqrt(np.asarray(cov).reshape(6, 6)[0, 0]))


def test_odometry_says_a_gap_or_a_scan_that_does_not_fit_and_the_uncertainty_stays(corridor_scans):
    world, path, lidar, scans = corridor_scans
    cfg = OdometryConfig(initial_pose=start_pose(path, lidar))
    odo = LidarOdometry(cfg)
    for k in range(10):
        r = odo.register(scans[k], 0.1 * k)
        assert r.ok and r.estimate.tracking.state == "tracking" and r.estimate.tracking.sigma_lost == 0.0
    assert r.estimate.tracking.overlap > 0.8
    tracked = sigma_xy(r.estimate.pose_covariance)
    assert tracked < 0.05
    # 3 s without scans, standing: the same place again, re-registered (it fits the previous scan): it
    # says it was interrupted, and its covariance stays what the drift model says
    r = odo.register(scans[9], 0.9 + 3.0)
    tr = r.estimate.tracking
    assert tr.state == "interrupted" and "a gap in the scans of 3.0 s" in tr.reason and tr.overlap > 0.9, tr
    assert tr.sigma_lost == 0.0 and sigma_xy(r.estimate.pose_covariance) < 0.05
    r = odo.register(scans[10], 4.0)
    assert r.estimate.tracking.state == "tracking"
    # 2 m walked unseen in 2 s: the scan does not fit the previous one: lost track (the pose is off), and
    # the covariance grows with the time since the last good registration
    r = odo.register(scans[31], 6.0)
    tr = r.estimate.tracking
    assert tr.state == "lost" and tr.overlap < cfg.min_overlap and "lost track" in tr.reason, tr
    assert np.linalg.norm(r.estimate.position[:2] - lidar.base_pose(*path[31])[:2, 3]) > 1.0
    assert sigma_xy(r.estimate.pose_covariance) >= 2.0 * cfg.lost_position_sigma_rate
    # the next scans fit the misplaced one: re-registered, but the loss is not forgotten
    r = odo.register(scans[32], 6.1)
    assert r.estimate.tracking.state == "interrupted" and "losing track for 2.1 s" in r.estimate.tracking.reason
    r = odo.register(scans[33], 6.2)
    assert r.estimate.tracking.state == "tracking" and r.estimate.tracking.interruptions == 2
    assert r.estimate.tracking.sigma_lost == pytest.approx(2.1 * cfg.lost_position_sigma_rate)
    assert sigma_xy(r.estimate.pose_covariance) >= 2.1 * cfg.lost_position_sigma_rate
    odo.reset(cfg.initial_pose)  # at a known pose again
    r = odo.register(scans[0], 7.0)
    assert r.estimate.tracking.sigma_lost == 0.0 and sigma_xy(r.estimate.pose_covariance) < 0.05


def statuses(diags: list, name: str) -> list[dict]:
    return [{"message": s.message, "level": s.level, **diagnostic_values(s)}
            for m in diags for s in m.status if s.name == name]


class Feeder:
    """Publishes /clock, and /points and ground-truth odometry when asked, in sim time."""

    def __init__(self, ctx, executor, node, odom_topic: str = "/ground_truth/odom"):
        self.executor, self.node = executor, node
        executor.add_node(node)
        io = make_node(ctx, executor, "stale_feeder")
        self.points = io.create_publisher(PointCloud2, "/points", 10)
        self.odom = io.create_publisher(Odometry, odom_topic, 50)
        self.clock = io.create_publisher(Clock, "/clock", 10)
        self.odoms = collect(io, Odometry, "/odom", 50)
        self.diags = collect(io, DiagnosticArray, "/diagnostics", 100)
        assert wait_for_subscribers(executor, self.points) and wait_for_subscribers(executor, self.clock)

    def tick(self, t: float, scan=None, pose=None, lidar=None) -> None:
        """Sim time t; the scan taken at t and the robot's true pose at t, when given."""
        self.clock.publish(Clock(clock=sec_to_stamp(t)))
        if pose is not None:
            T = lidar.base_pose(*pose)
            q = np.array([np.cos(pose[2] / 2), 0.0, 0.0, np.sin(pose[2] / 2)])
            self.odom.publish(odometry_to_msg(OdomState(t, T[:3, 3], q, np.zeros(3), np.zeros(3), "world")))
        if scan is not None:
            self.points.publish(cloud_to_msg(scan, "lidar_link", t))
        spin_until(self.executor, lambda: False, 0.03)

    def register(self, t: float, scan) -> None:
        """A scan at sim time t for the odometry node, and its /odom out."""
        n = len(self.odoms)
        self.tick(t, scan)
        assert spin_until(self.executor, lambda: len(self.odoms) > n, 3.0), f"no /odom for the scan at {t} s"

    def saw(self, name: str, predicate, since: int, timeout: float = 2.0) -> bool:
        return spin_until(self.executor, lambda: any(predicate(s) for s in statuses(self.diags[since:], name)),
                          timeout)


def test_odometry_node_without_scans_says_so_and_its_covariance_grows(ros_context, executor, corridor_scans):
    world, path, lidar, scans = corridor_scans
    cfg = OdometryConfig()
    f = Feeder(ros_context, executor, OdometryNode(context=ros_context, parameter_overrides=[
        Parameter("use_sim_time", value=True), Parameter("imu_topic", value=""),
        Parameter("initial_pose", value=start_pose(path, lidar))]))
    for k in range(10):
        f.register(0.1 * (k + 1), scans[k])
    assert len(f.odoms) == 10
    tracked = sigma_xy(f.odoms[-1].pose.covariance)
    assert f.saw("odometry", lambda s: s["level"] == OK and s["message"] == "tracking", 0)
    n = len(f.diags)
    for i in range(30):  # 3 s of sim time without /points
        f.tick(1.0 + 0.1 * (i + 1))
    assert f.saw("odometry", lambda s: s["level"] == WARN and s["message"].startswith("no scans registered for"), n)
    assert f.saw("odometry", lambda s: s["level"] == ERROR and s["message"].startswith("lost track: no scans "
                                                                                       "registered for"), n)
    ages = [float(s["unseen_s"]) for s in statuses(f.diags[n:], "odometry") if "no scans" in s["message"]]
    assert max(ages) > cfg.lost_timeout and ages == sorted(ages)  # the age grows
    # scans again, the robot 2 m on: the scan does not fit, lost track; the covariance has grown with the
    # time since the last good registration
    n = len(f.diags)
    f.register(4.1, scans[30])
    assert sigma_xy(f.odoms[-1].pose.covariance) >= tracked + 3.0 * cfg.lost_position_sigma_rate
    assert f.saw("odometry", lambda s: s["level"] == ERROR and "the scan overlaps the previous one by" in s["message"], n)
    # tracking again, but it does not pretend all is well: WARN, and the covariance stays
    for k in range(31, 36):
        f.register(4.1 + 0.1 * (k - 30), scans[k])
    assert sigma_xy(f.odoms[-1].pose.covariance) >= 3.0 * cfg.lost_position_sigma_rate
    assert f.saw("odometry", lambda s: s["level"] == WARN and s["message"].startswith("interrupted") and
                 "losing track" in s["message"], n)
    n = len(f.diags)
    assert f.saw("odometry", lambda s: s["level"] == WARN and "uncertain by" in s["message"] and
                 int(s["interruptions"]) == 1, n)


def test_mapping_node_without_scans_or_odometry_says_its_map_is_stale(ros_context, executor, corridor_scans):
    world, path, lidar, scans = corridor_scans
    f = Feeder(ros_context, executor, MappingNode(context=ros_context, parameter_overrides=[
        Parameter("use_sim_time", value=True), Parameter("bounds", value=list(world.bounds)),
        Parameter("odom_topic", value="/ground_truth/odom")]))
    node, t = f.node, 0.0
    for k in range(10):
        t = round(t + 0.1, 10)
        f.tick(t, scans[k], path[k], lidar)
    assert spin_until(executor, lambda: node.integrated == 10, 3.0)
    assert f.saw("mapping", lambda s: s["level"] == OK and s["message"] == "mapping", 0)
    n = len(f.diags)
    for _ in range(20):  # the lidar stops; the robot stands, its odometry goes on
        t = round(t + 0.1, 10)
        f.tick(t, pose=path[9], lidar=lidar)
    assert f.saw("mapping", lambda s: s["level"] == WARN and s["message"].startswith("map stale") and
                 "no scans on /points for" in s["message"], n), statuses(f.diags[n:], "mapping")
    n = len(f.diags)
    for k in range(10, 16):  # scans again: mapping
        t = round(t + 0.1, 10)
        f.tick(t, scans[k], path[k], lidar)
    assert f.saw("mapping", lambda s: s["level"] == OK and s["message"] == "mapping", n)
    n = len(f.diags)
    for k in range(16, 36):  # scans without odometry: they wait, then are dropped
        t = round(t + 0.1, 10)
        f.tick(t, scans[k])
    assert f.saw("mapping", lambda s: s["level"] == WARN and s["message"].startswith("map stale") and
                 "no odometry on /ground_truth/odom for" in s["message"], n), \
        statuses(f.diags[n:], "mapping")
