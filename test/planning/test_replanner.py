"""The online replanning loop without ROS: a robot that follows the reference exactly, maps that change."""
from __future__ import annotations

import math

import numpy as np
import pytest

from agile_nav.planning.feasibility import check_trajectory
from agile_nav.gridmap import DistanceField, GridMap
from agile_nav.planning.reference import BrakeTrajectory, TimedTrajectory, as_polynomial, state_at
from agile_nav.planning.footprint import Footprint
from agile_nav.planning.replanner import (FAILED, FOLLOWING, IDLE, PLANNING, REACHED, Replanner, ReplannerConfig,
                                          RobotState)
from agile_nav.planning.trajectory import PiecewisePolynomial, crop

RES = 0.05


def room(w=10.0, h=6.0, boxes=()) -> GridMap:
    """A walled w x h room with boxes (x0, y0, x1, y1)."""
    occ = np.zeros((int(round(h / RES)), int(round(w / RES))), dtype=bool)
    occ[:2, :] = occ[-2:, :] = occ[:, :2] = occ[:, -2:] = True
    for x0, y0, x1, y1 in boxes:
        occ[int(round(y0 / RES)):int(round(y1 / RES)), int(round(x0 / RES)):int(round(x1 / RES))] = True
    return GridMap(occ, RES, (0.0, 0.0))


def on_reference(rp: Replanner, t: float) -> RobotState:
    s = state_at(rp.plan, t)
    return RobotState(s[0, 0], s[0, 1], s[0, 2], *s[1])


def drive(rp: Replanner, robot: RobotState, t: float, seconds: float, until=None, each=None):
    """Cycle at 10 Hz with the robot exactly on the reference; returns (t, robot, last output)."""
    out = None
    for _ in range(int(round(seconds * 10))):
        out = rp.step(t, robot)
        if each is not None:
            each(t, out)
        if until is not None and until(out):
            return t, robot, out
        t = round(t + 0.1, 10)
        if rp.plan is not None:
            robot = on_reference(rp, t)
    return t, robot, out


def robot_xy(r: RobotState) -> np.ndarray:
    return np.array([r.x, r.y])


def fast_config(**kw) -> ReplannerConfig:
    return ReplannerConfig(**{"replanner_reoptimize": False, **kw})


def assert_same_reference(a, b, t0: float, t1: float, tol: float = 1e-6):
    ts = np.linspace(t0, t1, 26)
    for k in range(3):
        assert np.abs(a.evaluate(ts, k) - b.evaluate(ts, k)).max() < tol, f"derivative {k} differs"


# ---- building blocks ----------------------------------------------------------------------------
def test_crop_and_brake_keep_the_reference_continuous():
    rng = np.random.default_rng(3)
    traj = PiecewisePolynomial([0.7, 1.1, 0.9], rng.normal(size=(3, 8, 3)) * 0.3)
    part = crop(traj, 0.5, 2.2)
    ts = np.linspace(0.0, 1.7, 35)
    for k in range(4):
        assert np.allclose(part.evaluate(ts, k), traj.evaluate(ts + 0.5, k), atol=1e-9)
    assert part.duration == pytest.approx(1.7)

    # a straight run at 1.2 m/s; braking from t = 1 s
    base = TimedTrajectory(PiecewisePolynomial([10.0], [[[0, 0, 0], [1.2, 0, 0], [0, 0, 0], [0, 0, 0]]]), 0.0)
    brake = BrakeTrajectory(base, 1.0, 1.5 * 1.2 / 1.6)
    eps = 1e-6
    for k in range(3):  # p, v, a continuous where braking starts
        assert np.allclose(brake.evaluate([1.0 - eps], k), brake.evaluate([1.0 + eps], k), atol=1e-4)
    t_end = brake.t_end
    assert np.allclose(brake.evaluate([t_end, t_end + 1.0], 1), 0.0)  # at rest
    assert np.allclose(brake.evaluate([t_end, t_end + 1.0], 2), 0.0, atol=1e-9)
    ts = np.linspace(1.0, t_end, 200)
    acc = brake.evaluate(ts, 2)[:, 0]
    assert acc.min() >= -1.6 * (1 + 1e-6)  # within the braking deceleration
    p = brake.evaluate(ts, 0)
    assert np.allclose(p[:, 1], 0.0) and np.all(np.diff(p[:, 0]) >= -1e-12)  # along the path, no reversing
    assert p[-1, 0] == pytest.approx(1.2 + 0.5 * 1.2 * (t_end - 1.0))
    # as a polynomial prefix (what a replan during braking keeps): p, v, a, j exact at its knots
    poly = as_polynomial(brake, 0.8, t_end)
    ts = np.linspace(0.8, t_end, 97)
    assert np.abs(poly.evaluate(ts - 0.8, 0) - brake.evaluate(ts, 0)).max() < 1e-4
    assert np.abs(poly.evaluate(ts - 0.8, 1) - brake.evaluate(ts, 1)).max() < 1e-3


# ---- the loop -----------------------------------------------------------------------------------
def test_goal_on_a_static_map_is_planned_feasibly_and_reached():
    gm = room(boxes=[(4.0, 1.5, 5.0, 4.5)])
    rp = Replanner()
    rp.set_map(gm)
    edf = DistanceField.from_gridmap(gm)
    assert rp.set_goal(8.0, 3.0, math.pi / 2) == (True, "goal accepted")
    robot, t = RobotState(1.0, 3.0, 0.0), 0.0
    out = rp.step(t, robot)
    assert out.state == FOLLOWING and out.new_plan and out.plan_waypoints is not None
    assert rp.target.final
    rep = check_trajectory(rp.plan.traj, edf, rp.footprint, rp.nto_cfg)
    assert rep.ok, rep.summary()
    ts, p, v, a = out.reference
    assert ts[0] == t and ts[-1] - ts[0] >= 2.0 and np.allclose(np.diff(ts), 0.05)
    assert np.allclose(p[0], (1.0, 3.0, 0.0)) and np.allclose(v[0], 0.0)
    windows = []

    def each(t, out):
        if out.stats["event"] == "window":
            windows.append(rp.counts["windows"])
            assert check_trajectory(rp.plan.traj, edf, rp.footprint, rp.nto_cfg).ok

    t, robot, out = drive(rp, robot, 0.1, 20.0, until=lambda o: o.state == REACHED, each=each)
    assert out.state == REACHED, out.reason
    assert windows and rp.counts["windows"] > 0
    assert math.hypot(robot.x - 8.0, robot.y - 3.0) < 0.2 and abs(robot.yaw - math.pi / 2) < 0.2
    ts, p, v, a = out.reference  # keeps the robot at rest on the goal
    assert np.allclose(v, 0.0) and np.allclose(p[:, :2], (8.0, 3.0), atol=1e-6)


def test_new_obstacle_replans_continuously_and_a_new_goal_preempts_smoothly():
    rp = Replanner(fast_config(replanner_lead_time=0.5))
    rp.set_map(room())
    rp.set_goal(9.0, 3.0, 0.0)
    t, robot, out = drive(rp, RobotState(1.0, 3.0, 0.0), 0.0, 1.0)
    old = rp.plan
    hit = state_at(old, t + 2.0)[0]
    blocked = room(boxes=[(hit[0] - 0.3, hit[1] - 0.7, hit[0] + 0.3, hit[1] + 0.7)])
    rp.set_map(blocked)
    out = rp.step(t, robot)
    assert out.new_plan and "collision" in out.reason and out.state == FOLLOWING
    assert rp.counts["replans_collision"] == 1
    assert_same_reference(old, rp.plan, t, t + 0.5)
    edf = DistanceField.from_gridmap(blocked)
    p = rp.plan.evaluate(np.arange(t, rp.plan.t_end, 0.01), 0)
    assert rp.footprint.clearance(edf, p[:, 0], p[:, 1], p[:, 2]).min() >= rp.footprint.margin - 1e-3

    t, robot, out = drive(rp, robot, round(t + 0.1, 10), 1.0)
    old = rp.plan
    assert rp.set_goal(2.0, 1.0, math.pi)[0]
    out = rp.step(t, robot)
    assert out.new_plan and out.reason.startswith("new goal"), out.reason
    # preempted without a jump: p, v, a continuous now; the published first 0.5 s kept unless the robot
    # had to slow down along the old reference first to turn onto the new plan
    for k in range(3):
        assert np.allclose(old.evaluate([t], k), rp.plan.evaluate([t], k), atol=1e-9)
    if "slowing down" not in out.reason:
        assert_same_reference(old, rp.plan, t, t + 0.5)
    else:
        p_new, p_old = rp.plan.evaluate([t + 0.5], 0)[0], old.evaluate([t + 0.5], 0)[0]
        assert np.hypot(*(p_new[:2] - robot_xy(robot))) < np.hypot(*(p_old[:2] - robot_xy(robot)))
    t, robot, out = drive(rp, robot, round(t + 0.1, 10), 25.0, until=lambda o: o.state == REACHED)
    assert out.state == REACHED, out.reason


def test_goal_beyond_the_known_map_goes_through_frontier_targets():
    truth = room(16.0, 6.0, boxes=[(5.0, 0.0, 5.6, 3.8), (10.0, 2.2, 10.6, 6.0)])
    xs, ys = truth.cell_centers()
    X, Y = np.meshgrid(xs, ys)
    seen = np.zeros_like(truth.occupied)
    rp = Replanner(fast_config(replanner_horizon=6.0))

    def reveal(x, y):
        seen[(np.abs(X - x) <= 4.0) & (np.abs(Y - y) <= 4.0)] = True
        rp.set_map(GridMap(truth.occupied | ~seen, RES, (0.0, 0.0), ~seen))  # unknown is obstacle

    reveal(1.0, 3.0)
    ok, msg = rp.set_goal(15.0, 3.0, 0.0)  # in unknown space: accepted, judged when seen
    assert ok, msg
    robot, t = RobotState(1.0, 3.0, 0.0), 0.0
    out = rp.step(t, robot)
    assert out.state == FOLLOWING and not rp.target.final and "intermediate" in out.reason
    finals, edf_truth = [], DistanceField.from_gridmap(truth)
    for k in range(400):
        if k % 5 == 0:
            reveal(robot.x, robot.y)
        out = rp.step(t, robot)
        finals.append(rp.target.final if rp.target else False)
        if out.state in (REACHED, FAILED):
            break
        t = round(t + 0.1, 10)
        robot = on_reference(rp, t)
        assert rp.footprint.clearance(edf_truth, robot.x, robot.y, robot.yaw)[0] > 0.0
    assert out.state == REACHED, out.reason
    assert rp.counts["replans_horizon"] >= 1 and not finals[0] and finals[-1]


def test_no_safe_plan_brakes_along_the_reference_and_says_so():
    rp = Replanner(fast_config(replanner_retry_time=1.0))
    rp.set_map(room())
    rp.set_goal(9.0, 3.0, 0.0)
    t, robot, out = drive(rp, RobotState(1.0, 3.0, 0.0), 0.0, 1.5)
    old = rp.plan
    speed = float(np.hypot(*state_at(old, t)[1, :2]))
    assert speed > 0.5
    x_wall = state_at(old, t + 1.0)[0, 0]  # too close to stop in front of it with a plan from t + lead
    closed = room(boxes=[(x_wall, 0.0, x_wall + 0.2, 6.0)])  # a wall across the whole room
    rp.set_map(closed)
    out = rp.step(t, robot)
    # either no plan from t + lead avoids the wall: brake along the reference; or one does after slowing
    # down along it first (to the best point before the wall)
    if out.state == FAILED:
        assert "no safe plan" in out.reason and "braking" in out.reason, out.reason
        assert isinstance(rp.plan, BrakeTrajectory) and rp.counts["brakes"] == 1
    else:
        assert out.state == FOLLOWING and "after slowing down" in out.reason, out.reason
    for k in range(3):  # p, v, a do not jump where braking starts
        assert np.allclose(rp.plan.evaluate([t], k), old.evaluate([t], k), atol=1e-9)
    ts, p, v, a = out.reference
    edf = DistanceField.from_gridmap(closed)
    assert rp.footprint.clearance(edf, p[:, 0], p[:, 1], p[:, 2]).min() > 0.0  # stops before the wall
    for _ in range(300):  # the goal behind a closed wall is given up; the robot never hits the wall
        t, robot, out = drive(rp, robot, round(t + 0.1, 10), 0.1)
        assert rp.footprint.clearance(edf, robot.x, robot.y, robot.yaw)[0] > 0.0
        if rp.goal is None:
            break
    assert out.state == FAILED and rp.goal is None and "gave the goal up" in out.reason, out.reason


def test_goal_in_an_obstacle_is_moved_or_rejected_and_bad_goals_are_refused():
    rp = Replanner(fast_config())
    ok, msg = rp.set_goal(float("nan"), 1.0, 0.0)
    assert not ok and "not finite" in msg
    ok, msg = rp.set_goal(5.0, 3.0, 0.0)  # before any map: kept and waiting
    assert ok and "waiting for a map" in msg
    out = rp.step(0.0, None)
    assert out.state == PLANNING and "waiting for map and odometry" in out.reason and out.reference is None
    gm = room(boxes=[(4.0, 2.0, 6.0, 4.0)])
    rp.set_map(gm)
    out = rp.step(0.1, RobotState(1.0, 3.0, 0.0))  # the waiting goal is now judged: deep inside the box
    assert out.state == FAILED and "goal rejected" in out.reason and rp.goal is None
    ok, msg = rp.set_goal(3.95, 3.0, 0.0)  # just inside the box's margin: moved out
    assert ok and "moved" in msg
    edf = DistanceField.from_gridmap(gm)
    assert rp.footprint.is_free(edf, *rp.goal)[0]
    assert np.hypot(rp.goal[0] - 3.95, rp.goal[1] - 3.0) <= rp.cfg.replanner_goal_snap_radius
    ok, msg = rp.set_goal(5.0, 3.0, 0.0)
    assert not ok and "collides" in msg
    for x, y in ((50.0, 50.0), (1e300, 0.0), (-0.5, 3.0)):  # outside the map: never reachable, refused
        ok, msg = rp.set_goal(x, y, 0.0)
        assert not ok and "outside the map" in msg, msg
    waiting = Replanner(fast_config())
    assert waiting.set_goal(50.0, 50.0, 0.0)[0]  # before a map: kept, then judged when the map comes
    waiting.set_map(gm)
    out = waiting.step(0.0, RobotState(1.0, 3.0, 0.0))
    assert out.state == FAILED and "outside the map" in out.reason and waiting.goal is None
    t, robot, out = drive(rp, RobotState(1.0, 3.0, 0.0), 0.2, 15.0, until=lambda o: o.state == REACHED)
    assert out.state == REACHED and np.hypot(robot.x - rp.goal[0], robot.y - rp.goal[1]) < 0.2


def test_drift_replans_from_the_robot_and_cancel_brakes_to_a_stand():
    rp = Replanner(fast_config())
    rp.set_map(room())
    rp.set_goal(9.0, 3.0, 0.0)
    t, robot, out = drive(rp, RobotState(1.0, 3.0, 0.0), 0.0, 1.5)
    pushed = RobotState(robot.x - 0.3, robot.y + 0.8, robot.yaw, robot.vx, robot.vy, robot.wz)
    out = rp.step(t, pushed)
    assert out.new_plan and "drifted" in out.reason and rp.counts["replans_drift"] == 1
    ts, p, v, a = out.reference
    assert np.allclose(p[0, :2], (pushed.x, pushed.y)) and np.allclose(v[0, :2], (pushed.vx, pushed.vy))
    t, robot, out = drive(rp, pushed, round(t + 0.1, 10), 0.5)
    assert np.hypot(robot.vx, robot.vy) > 0.3
    msg = rp.cancel(t)
    assert "braking" in msg
    out = rp.step(t, robot)
    assert out.state == IDLE and out.goal is None
    ts, p, v, a = out.reference
    assert np.allclose(v[-1], 0.0) and np.allclose(v[0, :2], (robot.vx, robot.vy), atol=1e-9)


def test_goal_moved_while_its_area_was_unseen_returns_to_the_requested_goal():
    """A goal first judged on a map where something (here: unseen space marked occupied) covers it is
    moved aside; once the map shows it free, the planner goes to the goal that was asked for."""
    rp = Replanner(fast_config())
    rp.set_map(room())
    ok, msg = rp.set_goal(8.0, 3.0, 0.0)
    assert ok and "moved" not in msg
    rp.set_map(room(boxes=[(8.2, 2.6, 9.0, 3.4)]))  # e.g. unknown cells in front of the goal
    t, robot, out = drive(rp, RobotState(1.0, 3.0, 0.0), 0.0, 3.0)
    assert rp.goal[0] < 8.0 - 0.05  # moved off the covered goal
    rp.set_map(room())  # the space turns out free
    t, robot, out = drive(rp, robot, t, 20.0, until=lambda o: o.state == REACHED)
    assert out.state == REACHED
    assert np.hypot(robot.x - 8.0, robot.y - 3.0) < 0.2 and np.allclose(rp.goal, [8.0, 3.0, 0.0])


def test_a_half_seen_door_is_a_frontier_until_it_is_seen():
    """A door whose far jamb is still unknown (so occupied) leaves a strip of mm for the footprint: the
    replanner does not aim through it (the search cannot thread it; it would think for seconds) but
    stops in front of the door; once the far side is seen it goes through to the goal."""
    def door_map(seen: bool) -> GridMap:
        gm = room(boxes=[(5.0, 0.0, 5.1, 2.7), (5.0, 3.3, 5.1, 6.0)])  # a wall at x = 5 with a 0.6 m door
        unknown = np.zeros_like(gm.occupied)
        if not seen:  # the lidar's shadow behind the lower jamb
            unknown[int(2.7 / RES):int(2.85 / RES), int(5.1 / RES):int(5.25 / RES)] = True
            unknown[:, int(6.5 / RES):] = True  # and the room beyond, not seen yet
        return GridMap(gm.occupied | unknown, RES, (0.0, 0.0), unknown)

    # the strip was sized for the 0.5 m, 3-circle footprint (inscribed radius 0.172 m: 6 mm to spare)
    rp = Replanner(fast_config(), footprint=Footprint.from_rectangle(0.5, 0.3, 3))
    rp.set_map(door_map(False))
    ok, msg = rp.set_goal(9.0, 3.0, 0.0)
    assert ok, msg
    robot, t = RobotState(1.0, 3.0, 0.0), 0.0
    out = rp.step(t, robot)
    assert out.state == FOLLOWING and not rp.target.final and rp.target.pose[0] < 5.0, (out.reason, rp.target)
    t, robot, out = drive(rp, robot, 0.1, 6.0)
    assert robot.x < 5.0 and rp.goal is not None, out.reason  # waits in front of the door (retrying)
    rp.set_map(door_map(True))
    t, robot, out = drive(rp, robot, t, 20.0, until=lambda o: o.state == REACHED or rp.goal is None)
    assert out.state == REACHED, out.reason


# ---- stale inputs: a reference never outlives its source ------------------------------------------
def assert_brakes_to_rest(rp: Replanner, old, t: float) -> float:
    """From t the reference follows `old` continuously and slows to rest within the braking deceleration;
    returns the time it is at rest."""
    for k in range(3):
        assert np.allclose(rp.plan.evaluate([t], k), old.evaluate([t], k), atol=1e-9)
    ts = np.arange(t, t + 5.0, 0.01)
    speed = np.hypot(*rp.plan.evaluate(ts, 1)[:, :2].T)
    assert speed[0] > 0.3  # it was moving
    assert np.diff(speed).min() / 0.01 >= -1.05 * rp.cfg.replanner_brake_deceleration
    assert speed[-1] < 1e-9 and np.abs(rp.plan.evaluate(ts[-1:], 1)).max() < 1e-9
    return float(ts[np.argmax(speed < 1e-9)])


def test_a_stale_pose_brakes_to_a_stop_says_so_and_a_fresh_one_resumes_the_goal():
    rp = Replanner(fast_config())
    rp.set_map(room())
    rp.set_goal(9.0, 3.0, 0.0)
    t, robot, out = drive(rp, RobotState(1.0, 3.0, 0.0), 0.0, 1.5)
    assert out.state == FOLLOWING
    seen = RobotState(robot.x, robot.y, robot.yaw, robot.vx, robot.vy, robot.wz, t=t)  # odometry stops here
    old, t_last = rp.plan, t
    while t - t_last <= rp.cfg.replanner_pose_timeout:  # young enough: followed as before
        out = rp.step(t, seen)
        assert out.state == FOLLOWING and rp.plan is old, out.reason
        t = round(t + 0.1, 10)
    out = rp.step(t, seen)
    assert out.state == PLANNING and out.level == "error", out.reason
    assert f"navigation pose is {t - t_last:.2f} s old" in out.reason and "braking to a stop" in out.reason
    assert out.stats["pose_age_s"] == pytest.approx(t - t_last)
    t_rest = assert_brakes_to_rest(rp, old, t)
    assert t_rest - t <= 1.5 * 2.0 / rp.cfg.replanner_brake_deceleration + 0.1  # from at most 2 m/s
    brake = rp.plan
    for _ in range(30):  # held for as long as the pose stays stale: the stop, not the old reference
        t = round(t + 0.1, 10)
        out = rp.step(t, seen)
        assert rp.plan is brake and out.state == PLANNING and "pose" in out.reason
    assert "holding the stop" in out.reason
    ts, p, v, a = out.reference
    assert np.allclose(v, 0.0) and np.allclose(p, p[0])
    stop = state_at(brake, t)[0]
    # a fresh pose, 0.3 m off the stop (the robot slid, or the odometry corrected itself): planned anew from it
    fresh = RobotState(stop[0] - 0.3, stop[1] + 0.2, stop[2], t=t)
    out = rp.step(t, fresh)
    assert out.state == FOLLOWING and out.new_plan and out.reason.startswith("inputs fresh again"), out.reason
    ts, p, v, a = out.reference
    assert np.allclose(p[0, :2], (fresh.x, fresh.y)) and np.allclose(v[0], 0.0)
    t, robot, out = drive(rp, fresh, round(t + 0.1, 10), 20.0, until=lambda o: o.state == REACHED)
    assert out.state == REACHED, out.reason


def test_a_stale_map_brakes_to_a_stop_says_so_and_a_fresh_one_resumes_the_goal():
    rp = Replanner(fast_config())
    rp.set_map(room(), stamp=0.0)
    rp.set_goal(9.0, 3.0, 0.0)

    def refresh(t, out):  # a mapping node's update every 0.5 s
        if round(t * 10) % 5 == 0:
            rp.set_map(room(), stamp=t)

    t, robot, out = drive(rp, RobotState(1.0, 3.0, 0.0), 0.0, 1.6, each=refresh)
    assert out.state == FOLLOWING and rp.map_stamp == pytest.approx(1.5)
    old, t_map = rp.plan, rp.map_stamp
    while True:  # the mapping stops: its last map ages
        out = rp.step(t, robot)
        if out.state != FOLLOWING:
            break
        assert t - t_map <= rp.cfg.replanner_map_timeout, out.reason
        old = rp.plan
        t = round(t + 0.1, 10)
        robot = on_reference(rp, t)
    assert t - t_map > rp.cfg.replanner_map_timeout
    assert out.state == PLANNING and out.level == "error", out.reason
    assert f"the map is {t - t_map:.2f} s old" in out.reason and "braking to a stop" in out.reason
    assert_brakes_to_rest(rp, old, t)
    t, robot, out = drive(rp, robot, round(t + 0.1, 10), 3.0)
    assert out.state == PLANNING and "holding the stop" in out.reason and np.allclose(out.reference[2], 0.0)
    rp.set_map(room(), stamp=t)  # mapping is back
    out = rp.step(t, robot)
    assert out.state == FOLLOWING and out.new_plan and out.reason.startswith("inputs fresh again"), out.reason
    t, robot, out = drive(rp, robot, round(t + 0.1, 10), 20.0, until=lambda o: o.state == REACHED, each=refresh)
    assert out.state == REACHED, out.reason


def test_an_untrustworthy_pose_brakes_to_a_stop_and_a_trustworthy_one_resumes_the_goal():
    """A pose whose covariance says it is metres off (lidar odometry that lost track) is not planned on."""
    rp = Replanner(fast_config())
    rp.set_map(room())
    rp.set_goal(9.0, 3.0, 0.0)
    assert rp.step(0.0, RobotState(1.0, 3.0, 0.0, sigma=0.05)).stats["pose_sigma_m"] == 0.05
    t, robot, out = drive(rp, on_reference(rp, 0.1), 0.1, 1.5)
    assert out.state == FOLLOWING
    old = rp.plan
    lost = RobotState(robot.x, robot.y, robot.yaw, robot.vx, robot.vy, robot.wz, t=t,
                      sigma=rp.cfg.replanner_pose_sigma_max + 1.0)
    out = rp.step(t, lost)
    assert out.state == PLANNING and out.level == "error" and "braking to a stop" in out.reason, out.reason
    assert f"the navigation pose is uncertain by {lost.sigma:.2f} m" in out.reason
    assert_brakes_to_rest(rp, old, t)
    t = round(t + 0.1, 10)
    out = rp.step(t, RobotState(*state_at(rp.plan, t)[0], *state_at(rp.plan, t)[1], t=t, sigma=0.05))
    assert out.state == FOLLOWING and out.new_plan and out.reason.startswith("inputs fresh again"), out.reason


def test_a_late_pose_is_judged_against_the_reference_of_its_time():
    """Lidar odometry comes a few tenths of a second late: a robot on the reference is no drift, though the
    reference (re-optimized every cycle) has moved on 0.5-1 m by the time its pose arrives."""
    rp = Replanner(ReplannerConfig())  # window re-optimization every cycle
    rp.set_map(room())
    rp.set_goal(9.0, 3.0, 0.0)
    lag, t, out = 0.8, 0.0, rp.step(0.0, RobotState(1.0, 3.0, 0.0, t=0.0))
    trail = [(0.0, RobotState(1.0, 3.0, 0.0))]
    speeds = []
    for _ in range(60):
        t = round(t + 0.1, 10)
        trail.append((t, on_reference(rp, t)))
        stamp, seen = next((ts, r) for ts, r in reversed(trail) if ts <= t - lag + 1e-9) if t >= lag else trail[0]
        out = rp.step(t, RobotState(seen.x, seen.y, seen.yaw, seen.vx, seen.vy, seen.wz, t=stamp))
        speeds.append(float(np.hypot(*state_at(rp.plan, t)[1, :2])))
        if out.state == REACHED:
            break
    assert max(speeds) > 1.0  # at speed, 0.8 s late: 0.8 m or more behind the reference of now
    assert rp.counts["replans_drift"] == 0, out.reason
    assert out.state in (FOLLOWING, REACHED) and trail[-1][1].x > 7.0
