"""A mapping node restarted mid-mission (#20): the planner gets an empty map that fills in scan by scan,
while the robot stands north of the doorway world's dividing wall, 1.5 m from the goal behind it and
4.5 m from the door. The replanner must find the way round through the door, and must not give the
goal up while the first scans still leave holes in the wall beside the robot."""
from __future__ import annotations

import numpy as np

from agile_nav.gridmap import DistanceField, GridMap
from agile_nav.planning.reference import state_at
from agile_nav.planning.replanner import FAILED, FOLLOWING, PLANNING, REACHED, Replanner, ReplannerConfig, RobotState
from agile_nav.sim.world import World

RES = 0.05
PAD = 1.0  # the mapping grid reaches beyond the room's walls (never seen: unknown)
GOAL = (9.0, -2.0, 0.0)
ROBOT = RobotState(8.9, -0.5, -1.5)  # where the robot stood in the failing mission, facing the wall


class RestartedMapping:
    """The doorway world's truth and what a restarted mapping node has seen of it: 2-D beams from the
    robot, each stopping at the first occupied cell, within the 6 m local window."""

    def __init__(self):
        occ, (x0, y0) = World.load("doorway").rasterize(RES)
        p = int(round(PAD / RES))
        self.truth = np.pad(occ.astype(bool), p)
        self.origin = (x0 - PAD, y0 - PAD)
        self.seen = np.zeros_like(self.truth)
        self.rng = np.random.default_rng(0)

    def scan(self, x: float, y: float, rays: int = 720, reach: float = 6.0) -> None:
        ang = self.rng.uniform(-np.pi, np.pi, rays)
        r = np.arange(0.0, reach, RES / 2)
        px = x + np.cos(ang)[:, None] * r
        py = y + np.sin(ang)[:, None] * r
        col = np.floor((px - self.origin[0]) / RES).astype(int)
        row = np.floor((py - self.origin[1]) / RES).astype(int)
        h, w = self.truth.shape
        inside = (row >= 0) & (row < h) & (col >= 0) & (col < w)
        hit = np.zeros_like(inside)
        hit[inside] = self.truth[row[inside], col[inside]]
        first = np.where(hit.any(axis=1), hit.argmax(axis=1), r.size)  # a beam ends on what it hits
        keep = inside & (np.arange(r.size)[None, :] <= first[:, None])
        self.seen[row[keep], col[keep]] = True

    def gridmap(self, hole: tuple[float, float] | None = None) -> GridMap:
        """What the planner gets (unknown is obstacle); `hole`: the wall at y = -1 between these x still unseen."""
        seen = self.seen.copy()
        if hole is not None:
            xs = self.origin[0] + (np.arange(seen.shape[1]) + 0.5) * RES
            ys = self.origin[1] + (np.arange(seen.shape[0]) + 0.5) * RES
            seen[np.ix_((ys > -1.25) & (ys < -0.8), (xs > hole[0]) & (xs < hole[1]))] = False
        return GridMap(self.truth & seen | ~seen, RES, self.origin, ~seen)


def replanner(**kw) -> Replanner:
    return Replanner(ReplannerConfig(**{"replanner_reoptimize": False, **kw}))


def test_a_goal_behind_a_wall_with_its_door_far_away_is_aimed_through_the_door():
    """The wall seen whole: a straight-line cap on the ranking made the robot's spot the best in reach
    (no point closer: the planner failed); the path-length ranking goes through the door."""
    world = RestartedMapping()
    for _ in range(4):
        world.scan(ROBOT.x, ROBOT.y)
    rp = replanner()
    rp.set_map(world.gridmap())
    assert rp.set_goal(*GOAL)[0]
    out = rp.step(0.0, ROBOT)
    assert out.state == FOLLOWING and not rp.target.final, out.reason
    assert rp.target.pose[0] < 5.5, rp.target.pose  # at the door, 4.5 m away: not along the wall
    assert rp.counts["ranked_by_path_length"] == 1  # said on /diagnostics


def test_holes_in_a_restarted_map_are_waited_out_and_the_goal_is_reached():
    """The first scans after a restart leave the wall beside the robot partly unseen: the way toward the
    goal goes through that hole, nothing in reach is closer. The robot stands and waits (state planning,
    not failed) until the map shows the wall, then goes round through the door to the goal, never
    colliding; the map keeps filling in from where the robot is."""
    world = RestartedMapping()
    world.scan(ROBOT.x, ROBOT.y)
    rp = replanner()
    rp.set_map(world.gridmap(hole=(8.5, 9.4)))
    assert rp.set_goal(*GOAL)[0]
    robot, t = ROBOT, 0.0
    edf_truth = DistanceField.from_gridmap(GridMap(world.truth, RES, world.origin))
    out = rp.step(t, robot)
    assert out.state == PLANNING and out.level == "warn" and "waiting for the map" in out.reason, out.reason
    for _ in range(10):  # a second of holes: the robot stands
        t = round(t + 0.1, 10)
        out = rp.step(t, robot)
        assert out.state == PLANNING and rp.goal is not None, out.reason
        assert out.reference is None or np.abs(out.reference[2]).max() < 1e-9
    for k in range(600):
        if k % 5 == 0:  # the map at 2 Hz, from where the robot is now
            world.scan(robot.x, robot.y)
            rp.set_map(world.gridmap())
        out = rp.step(t, robot)
        assert out.state != FAILED, out.reason
        if out.state == REACHED:
            break
        t = round(t + 0.1, 10)
        if rp.plan is not None:
            s = state_at(rp.plan, t)
            robot = RobotState(s[0, 0], s[0, 1], s[0, 2], *s[1])
        assert rp.footprint.clearance(edf_truth, robot.x, robot.y, robot.yaw)[0] > 0.0
    assert out.state == REACHED, out.reason
    assert np.hypot(robot.x - GOAL[0], robot.y - GOAL[1]) < rp.cfg.replanner_goal_tolerance
    assert rp.counts["ranked_by_path_length"] == 1


def test_a_hole_that_never_fills_in_is_given_up_after_the_wait_and_the_retries():
    """Waiting to observe is bounded: a hole that stays unseen fails after `observe_time`, and the goal
    is given up `retry_time` later, the robot standing throughout."""
    world = RestartedMapping()
    world.scan(ROBOT.x, ROBOT.y)
    rp = replanner(replanner_observe_time=2.0, replanner_retry_time=1.0)
    rp.set_map(world.gridmap(hole=(8.5, 9.4)))
    assert rp.set_goal(*GOAL)[0]
    seen = []
    for k in range(60):
        t = round(0.1 * k, 10)
        out = rp.step(t, ROBOT)
        seen.append((t, out.state))
        if rp.goal is None:
            break
    planning = [t for t, s in seen if s == PLANNING]
    failed = [t for t, s in seen if s == FAILED]
    assert planning and failed and max(planning) < min(failed), seen
    assert 1.9 <= min(failed) <= 2.6, seen
    assert rp.goal is None and "gave the goal up" in out.reason, out.reason
    assert rp.plan is None  # nothing was ever planned: the robot stood
