"""#20 item 2: a robot parked against a wall (after an unreachable goal) is still moved by the planner.
It stands with 12 mm of footprint clearance, inside the 5 cm margin: the sim says it is free, so every
later goal must be planned from there (edges that leave it may not get closer than it already is)."""
from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

from agile_nav.gridmap import DistanceField
from agile_nav.planning.feasibility import check_trajectory
from agile_nav.planning.replanner import FOLLOWING, REACHED, Replanner, RobotState

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "planning"))
from test_replanner import drive, fast_config, room  # noqa: E402


def parked_against_the_wall(rp: Replanner, edf: DistanceField, clearance: float = 0.012) -> RobotState:
    """The robot facing the east wall at y = 3, with `clearance` between its footprint and the wall."""
    lo, hi = 8.0, 9.9
    for _ in range(60):  # clearance falls as x grows
        mid = 0.5 * (lo + hi)
        if float(rp.footprint.clearance(edf, mid, 3.0, 0.0)[0]) > clearance:
            lo = mid
        else:
            hi = mid
    return RobotState(lo, 3.0, 0.0)


def test_a_robot_parked_at_the_wall_gets_the_next_goal():
    gm = room()
    rp = Replanner(fast_config())
    rp.set_map(gm)
    edf = DistanceField.from_gridmap(gm)
    robot = parked_against_the_wall(rp, edf)
    clear = float(rp.footprint.clearance(edf, robot.x, robot.y, robot.yaw)[0])
    assert 0.0 < clear < rp.footprint.margin and abs(clear - 0.012) < 1e-3
    for goal in ((2.0, 3.0, math.pi), (5.0, 1.5, 0.0)):
        assert rp.set_goal(*goal)[0]
        out = rp.step(0.1, robot)
        assert out.state == FOLLOWING, (out.state, out.reason)
        # the way out never gets closer to the wall than the robot already is, and then keeps the margin
        p, _, _ = rp.plan.traj.sample(rp.plan.traj.uniform_times(0.01))
        c = rp.footprint.clearance(edf, p[:, 0], p[:, 1], p[:, 2])
        assert c.min() >= clear - 1e-3
        t, robot, out = drive(rp, robot, 0.2, 25.0, until=lambda o: o.state == REACHED)
        assert out.state == REACHED, out.reason
        assert math.hypot(robot.x - goal[0], robot.y - goal[1]) < 0.2
        robot = parked_against_the_wall(rp, edf)  # and back at the wall for the next goal
