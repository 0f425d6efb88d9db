#!/usr/bin/env python3
"""A navigation pose that jumps mid-mission (#16: a relocalisation or drift correction as a localiser makes
it): a mission through the whole graph (`agile_nav.eval.mission`, what scripts/demo.sh runs) in which, at
`--jump-at` sim seconds after the goal, the odometry node is restarted (`~/reset`) at its current pose moved
by `--jump DX DY DYAW` (metres along the world axes, radians). From then on /odom, and everything mapped
and planned on it, is off the world by that transform; the goal keeps its coordinates in the navigation
frame, so in the world the robot should end where the jumped frame puts the goal (up to the odometry's
drift after the jump).

    scripts/pose_faults.py [--jump DX DY DYAW] [--jump-at SIM_S | --jump-near M] [mission options, e.g. --world doorway]

Prints one JSON line: the jump (asked and seen on /odom), the goal in the world after the jump, the
outcome, falls, collisions, and the ground-truth distance from the end pose to that goal. Exit 0 when
the robot reached it without fall or collision.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import threading
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import rclpy  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.parameter_client import AsyncParameterClient  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from agile_nav.conversions import quat_msg_to_wxyz  # noqa: E402
from agile_nav.eval import mission  # noqa: E402
from agile_nav.geometry import yaw_from_quat  # noqa: E402
from agile_nav.robot.model import STANDING_HEIGHT  # noqa: E402

GOAL_TOLERANCE = 0.3  # m: the planner's own reach tolerance is tighter; this leaves the estimate's error


def compose(a, b):
    """Planar a * b of (x, y, yaw) poses."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return (a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], a[2] + b[2])


def inverse(a):
    c, s = math.cos(a[2]), math.sin(a[2])
    return (-c * a[0] - s * a[1], s * a[0] - c * a[1], -a[2])


def jumped_pose(pose, jump):
    """`pose` (x, y, yaw) moved by `jump` (dx, dy along the world axes, dyaw)."""
    return (pose[0] + jump[0], pose[1] + jump[1], pose[2] + jump[2])


class JumpInjector:
    """A small rclpy node in this process: follows /odom and restarts the odometry at a moved pose."""

    def __init__(self, odom_topic: str = "/odom"):
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node("pose_jump_injector", context=self.context)
        self.odom: list[tuple[float, tuple]] = []  # (stamp, (x, y, yaw)) of /odom
        self._lock = threading.Lock()
        self.node.create_subscription(Odometry, odom_topic, self._on_odom, 20)
        self.params = AsyncParameterClient(self.node, "odometry")
        self.reset = self.node.create_client(Trigger, "/odometry/reset")
        self.executor = rclpy.executors.SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._spinning = True
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self):
        while self._spinning and self.context.ok():
            self.executor.spin_once(timeout_sec=0.05)

    def _on_odom(self, msg: Odometry):
        p = msg.pose.pose
        pose = (p.position.x, p.position.y, yaw_from_quat(*quat_msg_to_wxyz(p.orientation)))
        with self._lock:
            self.odom.append((msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9, pose))

    def latest(self):
        with self._lock:
            return self.odom[-1] if self.odom else None

    def jump(self, jump, timeout: float = 10.0) -> tuple:
        """Restart the odometry at its latest pose moved by `jump`; returns that pose (x, y, yaw) and the
        pose /odom had just before."""
        stamp, pose = self.latest()
        target = jumped_pose(pose, jump)
        future = self.params.set_parameters([Parameter("initial_pose", value=[
            float(target[0]), float(target[1]), float(STANDING_HEIGHT), 0.0, 0.0, float(target[2])])])
        _wait(future, timeout, "set odometry initial_pose")
        if not all(r.successful for r in future.result().results):
            raise RuntimeError(f"odometry refused initial_pose: {[r.reason for r in future.result().results]}")
        if not self.reset.wait_for_service(timeout_sec=timeout):
            raise RuntimeError("no /odometry/reset service")
        future = self.reset.call_async(Trigger.Request())
        _wait(future, timeout, "/odometry/reset")
        if not future.result().success:
            raise RuntimeError(f"/odometry/reset failed: {future.result().message}")
        return target, pose

    def close(self):
        self._spinning = False
        self.thread.join(timeout=2.0)
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


def _wait(future, timeout: float, what: str):
    done = threading.Event()
    future.add_done_callback(lambda _f: done.set())
    if not done.wait(timeout):
        raise RuntimeError(f"{what}: no answer within {timeout:g} s")


class PoseJumpMission(mission.Mission):
    """The mission, with the navigation pose jumped by `jump` at `jump_at` sim s after the goal."""

    def __init__(self, a, jump, jump_at: float, jump_near: float | None = None):
        super().__init__(a)
        self.jump_req, self.jump_at, self.jump_near = tuple(jump), jump_at, jump_near
        self.t_goal: float | None = None
        self.injector: JumpInjector | None = None
        self.figures: dict = {"jump": list(self.jump_req)}
        self.transform = None  # believed = transform * true, after the jump

    def attach(self):
        super().attach()
        self.injector = JumpInjector()

    def stop_nodes(self):
        if self.injector is not None:
            self.injector.close()
            self.injector = None
        super().stop_nodes()

    def spin(self, seconds: float):
        super().spin(seconds)
        st = self.status
        if self.t_goal is None and st.planner_state not in ("-", "idle"):
            self.t_goal = st.sim_time
        if self.t_goal is None or self.transform is not None or st.pose is None:
            return
        true = st.pose
        if self.jump_near is not None:
            if math.hypot(true[0] - self.goal[0], true[1] - self.goal[1]) > self.jump_near:
                return
        elif st.sim_time - self.t_goal < self.jump_at:
            return
        target, before = self.injector.jump(self.jump_req)
        # the navigation frame after the jump against the world: believed = T * true, from the ground truth
        # at the jump (so the odometry's drift before the jump is counted in, its drift after is not)
        self.transform = compose(target, inverse(true))
        gx, gy, gyaw = self.goal
        goal_world = compose(inverse(self.transform), (gx, gy, gyaw))
        self.figures.update(jump_at_sim=round(st.sim_time, 3), pose_true_at_jump=true, odom_before=before,
                            odom_after=target, goal_in_world_after_jump=[round(v, 3) for v in goal_world])
        print(f"[fault] navigation pose jumped at sim {st.sim_time:.2f} s: /odom {tuple(round(v, 3) for v in before)}"
              f" -> {tuple(round(v, 3) for v in target)}; the goal is now at {tuple(round(v, 3) for v in goal_world)}"
              " in the world", flush=True)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--jump", nargs=3, type=float, default=[1.0, 0.0, 0.3], metavar=("DX", "DY", "DYAW"))
    p.add_argument("--jump-at", type=float, default=4.0, help="sim seconds after the goal (default 4)")
    p.add_argument("--jump-near", type=float, help="instead: once the robot is this close to the goal [m]")
    a, rest = p.parse_known_args(sys.argv[1:] if argv is None else argv)
    rest = rest or ["--world", "doorway", "--timeout", "60"]
    if "--state-source" not in rest:  # a jump of /odom is a jump of the navigation pose only on /odom
        rest = ["--state-source", "odometry", *rest]
    ma = mission.parse_args(rest)
    if ma.state_source != "odometry":
        p.error("a jump of /odom needs --state-source odometry")
    release_domain = mission.claim_domain()
    m = PoseJumpMission(ma, a.jump, a.jump_at, a.jump_near)
    try:
        outcome, reached = m.run()
        end = m.status.pose
    finally:
        m.stop_nodes()
        release_domain()
    st = m.status
    f = dict(m.figures, outcome=outcome, reached=reached, fallen=st.fallen, collisions=st.collisions,
             end_pose_true=end)
    ok = reached and not st.fallen and st.collisions == 0 and m.transform is not None
    if m.transform is not None and end:
        gw = f["goal_in_world_after_jump"]
        f["end_to_goal_in_world_m"] = round(math.hypot(end[0] - gw[0], end[1] - gw[1]), 3)
        ok = ok and f["end_to_goal_in_world_m"] < GOAL_TOLERANCE
    f["ok"] = ok
    print(json.dumps(f), flush=True)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
