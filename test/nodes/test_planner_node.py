"""Node tests of `planner`: in-process, driven in sim time by the test (it publishes /clock, /odom that
follows the published reference, /map and goals), so every run sees the same cycles."""
from __future__ import annotations

import math

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import OccupancyGrid, Odometry, Path
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Image
from std_srvs.srv import Trigger
from trajectory_msgs.msg import MultiDOFJointTrajectory
from visualization_msgs.msg import MarkerArray

from agile_nav.conversions import (Grid, OdomState, edf_to_msg, grid_to_msg, odometry_to_msg, path_from_msg,
                                   pose_stamped, reference_from_msg, sec_to_stamp)
from agile_nav.geometry import quat_from_yaw, world_to_body_xy
from agile_nav.nodes.common import diagnostic_values
from agile_nav.nodes.planner_node import PlannerNode
from agile_nav.planning.footprint import Footprint
from agile_nav.gridmap import DistanceField, GridMap
from agile_nav.planning.optimizer import OptimizerConfig
from agile_nav.planning.trajectory import PiecewisePolynomial
from conftest import collect, make_node, spin_until, wait_for_subscribers

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
RES = 0.05


def room(obstacle=None) -> GridMap:
    """A walled 10 m x 6 m room, optionally with a box (x0, y0, x1, y1) in it."""
    occ = np.zeros((120, 200), dtype=bool)
    occ[:2, :] = occ[-2:, :] = occ[:, :2] = occ[:, -2:] = True
    if obstacle is not None:
        x0, y0, x1, y1 = (int(round(v / RES)) for v in obstacle)
        occ[y0:y1, x0:x1] = True
    return GridMap(occ, RES, (0.0, 0.0))


def check_reference(ref, edf, fp: Footprint, cfg: OptimizerConfig, tol: float = 5e-3) -> None:
    """The dense feasibility check on a published reference: limits on every sample, footprint clearance
    on a 0.01 s (cubic Hermite) resampling."""
    p, v, a = ref.p, ref.v, ref.a
    vbx, vby = world_to_body_xy(v[:, 0], v[:, 1], p[:, 2])
    assert np.max((vbx / cfg.nto_v_mx) ** 2 + (vby / cfg.nto_v_my) ** 2) <= 1 + tol
    assert np.abs(v[:, :2]).max() <= cfg.nto_v_max * (1 + tol)
    assert np.abs(v[:, 2]).max() <= cfg.nto_w_max * (1 + tol)
    assert np.abs(a[:, :2]).max() <= cfg.nto_a_max * (1 + tol)
    assert np.abs(a[:, 2]).max() <= cfg.nto_w_dot_max * (1 + tol)
    dense = PiecewisePolynomial.from_cubic_hermite(ref.t - ref.t[0], p, v).sample_uniform(0.01)[1]
    assert fp.clearance(edf, dense[:, 0], dense[:, 1], dense[:, 2]).min() >= fp.margin - 2e-3


class Drive:
    """Publishes /clock in 0.1 s steps and /odom that follows the newest /trajectory exactly."""

    def __init__(self, ctx, executor, params: dict, start=(1.0, 3.0, 0.0)):
        overrides = [Parameter("use_sim_time", value=True), Parameter("replanner_reference_horizon", value=2.5)]
        overrides.append(Parameter("replanner_map_timeout", value=1e9))  # a map published once stays fresh here
        overrides += [Parameter(k, value=v) for k, v in params.items()]
        self.executor = executor
        self.node = PlannerNode(context=ctx, parameter_overrides=overrides)
        executor.add_node(self.node)
        io = self.io = make_node(ctx, executor, "planner_test_io")
        self.clock_pub = io.create_publisher(Clock, "/clock", 10)
        self.odom_pub = io.create_publisher(Odometry, "/odom", 10)
        self.goal_pub = io.create_publisher(PoseStamped, "/goal_pose", 10)
        self.map_pub = io.create_publisher(OccupancyGrid, "/map", LATCHED)
        self.edf_pub = io.create_publisher(Image, "/edf", LATCHED)
        self.trajs = collect(io, MultiDOFJointTrajectory, "/trajectory")
        self.plans = collect(io, Path, "/plan", LATCHED)
        self.markers = collect(io, MarkerArray, "/planner/markers", 1)
        self.diags = collect(io, DiagnosticArray, "/diagnostics", 100)
        self.cancel = io.create_client(Trigger, "/planner/cancel")
        self.t_ns = 0
        self.pose = np.array(start, float)
        self.vel = np.zeros(3)
        self.odom = True
        assert wait_for_subscribers(executor, self.goal_pub)
        assert wait_for_subscribers(executor, self.clock_pub)

    @property
    def t(self) -> float:
        return self.t_ns * 1e-9

    def publish_map(self, gm: GridMap, edf_values=None, edf_frame: str = "map") -> None:
        """/map and its /edf, as the mapping node publishes them (the EDF of `gm` on its cells unless given)."""
        if edf_values is None:
            edf_values = DistanceField.from_gridmap(gm).values[1:-1, 1:-1]
        self.map_pub.publish(grid_to_msg(Grid(np.where(gm.occupied, 100, 0).astype(np.int8), gm.resolution,
                                              (*gm.origin_xy, 0.0)), "map", self.t))
        self.edf_pub.publish(edf_to_msg(edf_values, edf_frame, self.t))

    def goal(self, x, y, yaw, frame="map") -> None:
        msg = pose_stamped(0.0, 0.0, 0.0, frame, self.t)
        msg.pose.position.x, msg.pose.position.y = x, y
        msg.pose.orientation.z, msg.pose.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
        self.goal_pub.publish(msg)
        spin_until(self.executor, lambda: False, 0.1)  # deliver it before the next cycle

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            self.t_ns += 100_000_000
            if self.trajs:  # the robot is exactly on the newest reference
                ref = reference_from_msg(self.trajs[-1])
                self.pose = np.array([np.interp(self.t, ref.t, ref.p[:, k]) for k in range(3)])
                self.vel = np.array([np.interp(self.t, ref.t, ref.v[:, k]) for k in range(3)])
            if self.odom:
                c, s = math.cos(self.pose[2]), math.sin(self.pose[2])
                vb = np.array([c * self.vel[0] + s * self.vel[1], -s * self.vel[0] + c * self.vel[1], 0.0])
                self.odom_pub.publish(odometry_to_msg(OdomState(self.t, np.array([*self.pose[:2], 0.3]),
                                                                quat_from_yaw(self.pose[2]), vb,
                                                                np.array([0, 0, self.vel[2]]))))
                spin_until(self.executor, lambda: self.node.odom_t >= self.t - 1e-9, 2.0)
            cycles, n_traj = self.node.cycles, len(self.trajs)
            self.clock_pub.publish(Clock(clock=sec_to_stamp(self.t)))
            assert spin_until(self.executor, lambda: self.node.cycles > cycles, 10.0), "no planning cycle"
            if self.node.replanner.plan is not None:
                spin_until(self.executor, lambda: len(self.trajs) > n_traj, 2.0)
            spin_until(self.executor, lambda: False, 0.01)

    def run_until(self, predicate, seconds: float) -> bool:
        for _ in range(int(round(seconds * 10))):
            self.step()
            if predicate():
                return True
        return False

    def planner_status(self, since: int = 0) -> list[dict]:
        out = []
        for m in self.diags[since:]:
            for s in m.status:
                if s.name == "planner":
                    out.append({"message": s.message, "level": s.level, **diagnostic_values(s)})
        return out

    def saw(self, predicate, since: int = 0, timeout: float = 2.0) -> bool:
        """A planner status since diagnostics message `since` satisfies predicate (waits for delivery)."""
        return spin_until(self.executor, lambda: any(predicate(s) for s in self.planner_status(since)), timeout)

    def state(self) -> str:
        st = self.planner_status()
        return st[-1].get("state", "") if st else ""


@pytest.fixture
def tmp_static_map(tmp_path):
    return str(room().save_nav2(tmp_path / "room.yaml"))


def test_static_map_goal_gives_feasible_plan_and_reaches(ros_context, executor, tmp_static_map):
    d = Drive(ros_context, executor, {"static_map": tmp_static_map})
    d.step(2)
    st = d.planner_status()
    assert st and st[-1]["ready"] == "True" and "ready" in st[-1]["message"]
    d.goal(7.0, 2.0, math.pi / 2)
    d.step()
    assert d.plans, "no /plan"
    wp = path_from_msg(d.plans[-1])
    assert len(wp) >= 2 and np.allclose(wp[0, :2], (1.0, 3.0), atol=1e-6)
    assert np.allclose(wp[-1], (7.0, 2.0, math.pi / 2), atol=1e-6)
    ref = reference_from_msg(d.trajs[-1])
    assert ref.t[-1] - ref.t[0] >= 2.0 - 1e-9 and np.diff(ref.t).max() <= 0.05 + 1e-9
    assert ref.frame_id == "map" and abs(ref.t[0] - d.t) < 1e-9
    assert d.markers and {m.ns for m in d.markers[-1].markers} >= {"footprint", "velocity_ellipse"}
    edf = DistanceField.from_gridmap(room())
    fp, cfg = d.node.replanner.footprint, d.node.replanner.nto_cfg
    assert d.run_until(lambda: d.state() == "reached", 15.0), d.planner_status()[-1]
    for msg in d.trajs:  # every reference published on the way passes the check
        check_reference(reference_from_msg(msg), edf, fp, cfg)
    assert np.hypot(*(d.pose[:2] - (7.0, 2.0))) < 0.2
    final = reference_from_msg(d.trajs[-1])
    assert np.abs(final.v).max() < 1e-6  # at rest at the goal
    assert "goal reached" in d.planner_status()[-1]["reason"]


def test_new_obstacle_in_map_triggers_continuous_replan(ros_context, executor):
    d = Drive(ros_context, executor, {"replanner_lead_time": 0.5})
    d.publish_map(room())
    d.step(2)
    d.goal(8.5, 3.0, 0.0)
    d.step(8)
    before = reference_from_msg(d.trajs[-1])
    n_plans = len(d.plans)
    assert d.state() == "following"
    # a box appears across the reference ~1.5-2.5 s ahead
    x_hit = float(np.interp(d.t + 2.0, before.t, before.p[:, 0]))
    y_hit = float(np.interp(d.t + 2.0, before.t, before.p[:, 1]))
    blocked = room((x_hit - 0.3, y_hit - 0.6, x_hit + 0.3, y_hit + 0.6))
    d.publish_map(blocked)
    spin_until(executor, lambda: d.node.replanner.map_version >= 2, 2.0)
    d.step()
    after = reference_from_msg(d.trajs[-1])
    assert len(d.plans) > n_plans, "no replan"
    assert d.saw(lambda s: "collision" in s["reason"]), d.planner_status()[-1]
    # continuity: the first 0.5 s are the previous reference
    first = after.t <= after.t[0] + 0.5 + 1e-9
    for k in range(3):
        old = np.interp(after.t[first], before.t, before.p[:, k])
        assert np.abs(after.p[first, k] - old).max() < 1e-6
        oldv = np.interp(after.t[first], before.t, before.v[:, k])
        assert np.abs(after.v[first, k] - oldv).max() < 1e-6
    edf = DistanceField.from_gridmap(blocked)
    check_reference(after, edf, d.node.replanner.footprint, d.node.replanner.nto_cfg)
    assert d.run_until(lambda: d.state() == "reached", 15.0), d.planner_status()[-1]


def test_bad_inputs_get_a_diagnostic_and_the_node_keeps_serving(ros_context, executor):
    d = Drive(ros_context, executor, {})
    d.odom = False
    d.step()
    n = len(d.diags)
    d.goal(5.0, 3.0, 0.0)  # no map, no odometry yet
    d.step()
    assert d.saw(lambda s: "waiting for map and odometry" in s["reason"] and s["state"] == "planning", n)
    d.odom = True
    d.publish_map(room((4.0, 2.0, 6.0, 4.0)))  # the waiting goal (5, 3) lies inside this box
    d.step(2)
    assert d.saw(lambda s: "goal rejected" in s["reason"] and "collides" in s["reason"], n), d.planner_status(n)
    assert d.node.replanner.goal is None

    cases = [((float("nan"), 1.0, 0.0, "map"), "non-finite"),
             ((3.0, 1.0, 0.0, "base_link"), "frame 'base_link'"),
             ((5.0, 3.0, 0.0, "map"), "collides")]
    for (x, y, yaw, frame), expect in cases:
        n = len(d.diags)
        d.goal(x, y, yaw, frame)
        d.step()
        assert d.saw(lambda s: "goal rejected" in s["message"] and expect in s["message"], n), \
            (expect, d.planner_status(n))
        assert d.node.replanner.goal is None
    n = len(d.diags)
    d.goal(4.0, 4.8, 0.0, "odom")  # the odometry frame is accepted
    d.step()
    assert d.state() == "following" and d.trajs
    d.goal(7.0, 1.2, 0.0)  # a good goal preempts
    d.step(10)
    assert np.allclose(d.node.replanner.goal, (7.0, 1.2, 0.0))
    fut = d.cancel.call_async(Trigger.Request())
    assert spin_until(executor, fut.done, 5.0) and fut.result().success
    d.step(25)
    assert d.saw(lambda s: s["state"] == "idle" and "cancelled" in s["reason"])
    final = reference_from_msg(d.trajs[-1])
    assert np.abs(final.v).max() < 1e-6, "the robot brakes to a stand"
    d.goal(2.0, 3.0, math.pi)  # and still serves the next goal
    assert d.run_until(lambda: d.state() == "reached", 15.0), d.planner_status()[-1]


def test_the_published_edf_is_planned_on_with_its_map_and_a_mismatch_is_refused(ros_context, executor):
    d = Drive(ros_context, executor, {})
    gm = room((4.0, 2.0, 5.0, 4.0))
    values = DistanceField.from_gridmap(gm).values[1:-1, 1:-1] + 0.01  # shifted: not what the map would give
    occ = np.where(gm.occupied, 100, 0).astype(np.int8)
    occ[:, :3] = -1  # unknown cells: the guidance's frontier comes from /map's -1 cells
    d.map_pub.publish(grid_to_msg(Grid(occ, RES, (0.0, 0.0, 0.0)), "map", d.t))
    d.step()
    assert d.node.replanner.edf is None  # a /map alone waits for its /edf
    assert d.saw(lambda s: "waits for the /edf" in s["reason"])
    d.edf_pub.publish(edf_to_msg(values, "map", d.t + 0.05))  # a stamp no /map has: not paired
    d.step()
    assert d.node.replanner.edf is None
    d.map_pub.publish(grid_to_msg(Grid(occ, RES, (0.0, 0.0, 0.0)), "map", d.t))
    d.edf_pub.publish(edf_to_msg(values, "map", d.t))
    assert spin_until(executor, lambda: d.node.replanner.edf is not None, 3.0)
    rp = d.node.replanner
    # the published values themselves (float32 as sent), inside the obstacle ring around the map edge
    np.testing.assert_array_equal(rp.edf.values[1:-1, 1:-1], values.astype(np.float32).astype(np.float64))
    assert rp.edf.origin_xy == (-RES, -RES) and np.all(rp.edf.values[[0, -1], :] < 0)
    assert rp.edf.distance(np.array([[2.0, 3.0]]))[0] == pytest.approx(
        DistanceField.from_gridmap(gm).distance(np.array([[2.0, 3.0]]))[0] + 0.01, abs=1e-6)
    np.testing.assert_array_equal(rp.gridmap.occupied, values < 0)  # obstacles: the EDF's sign
    np.testing.assert_array_equal(rp.gridmap.unknown, occ < 0)
    d.step()
    assert d.saw(lambda s: s["ready"] == "True" and "/edf" in s["map"])
    assert d.saw(lambda s: s.get("ellipse_v_mx") == "2.4" and s.get("ellipse_v_my") == "1.2")
    d.goal(7.0, 3.0, 0.0)
    d.step()
    assert d.saw(lambda s: s["state"] == "following") and d.plans

    version = rp.map_version
    cases = [(dict(edf_values=values[:-1]), "119 x 200 cells, its /map 120 x 200"),
             (dict(edf_frame="odom"), "/edf in frame 'odom', its /map in 'map'")]
    for kw, expect in cases:
        n = len(d.diags)
        d.publish_map(room(), **kw)
        assert d.saw(lambda s: "refused" in s["message"] and expect in s["message"], n), (expect, d.planner_status(n))
        assert rp.map_version == version  # the map in use stays
    d.publish_map(room())
    assert spin_until(executor, lambda: rp.map_version == version + 1, 3.0)


def test_a_pose_that_does_not_fit_the_known_map_holds_the_goal(ros_context, executor, tmp_static_map):
    """With a known map, the mapping node's /map (built at the navigation pose) must show the known walls
    where the known map has them. Walls seen 0.8 m and 0.3 rad off (a wrong initial pose): the goal waits
    with an ERROR naming the fit and nothing moves; once the observed walls fit, the goal is planned."""
    d = Drive(ros_context, executor, {"static_map": tmp_static_map})
    known = room()
    occ = known.occupied
    c, s = math.cos(0.3), math.sin(0.3)
    i, j = np.nonzero(occ)
    x, y = (j + 0.5) * RES - 1.0, (i + 0.5) * RES - 3.0  # rotated about the robot's believed (1, 3), then moved
    xs, ys = 1.0 + c * x - s * y + 0.8, 3.0 + s * x + c * y
    off = np.zeros_like(occ)
    keep = (xs >= 0) & (xs < 10) & (ys >= 0) & (ys < 6)
    off[(ys[keep] / RES).astype(int), (xs[keep] / RES).astype(int)] = True
    d.map_pub.publish(grid_to_msg(Grid(np.where(off, 100, 0).astype(np.int8), RES, (0.0, 0.0, 0.0)), "map", d.t))
    d.step(3)
    d.goal(7.0, 2.0, 0.0)
    d.step(5)
    assert d.saw(lambda st: "fits the known map" in st["message"] and st["level"] == b"\x02"
                 and float(st["known_map_fit"]) < 0.7), d.planner_status()[-1]
    assert not d.trajs or np.abs(reference_from_msg(d.trajs[-1]).v).max() < 1e-6  # nothing in motion
    assert np.hypot(*(d.pose[:2] - (1.0, 3.0))) < 1e-6
    d.map_pub.publish(grid_to_msg(Grid(np.where(occ, 100, 0).astype(np.int8), RES, (0.0, 0.0, 0.0)), "map", d.t))
    assert d.run_until(lambda: d.state() == "following", 3.0), d.planner_status()[-1]
    assert float(d.planner_status()[-1]["known_map_fit"]) > 0.95
    assert d.run_until(lambda: d.state() == "reached", 15.0), d.planner_status()[-1]
