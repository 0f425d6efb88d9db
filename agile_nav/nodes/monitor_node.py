"""`monitor` node: what a mission runner (or a user at a terminal) needs to know about the running graph,
as one JSON line on stdout every `period` seconds of wall time.

    ros2 run agile_nav monitor [--period 0.1]

Each line: `sim_time` (/clock), `rtf` (sim's real-time factor), `pose` ([x, y, yaw] of
/ground_truth/odom, or null), `planner_state`, `planner_reason` and `planner_goal`, `fallen` and `collisions` (sim),
and `seen` (node name -> level of its latest /diagnostics status; 3 = STALE, still starting).
`agile_nav.eval.mission` reads these lines; it imports no rclpy itself.
The 500 Hz topics arrive raw and only the newest message is decoded, once per line.
"""
from __future__ import annotations

import argparse
import json
import sys
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from rclpy.executors import ExternalShutdownException
from rclpy.serialization import deserialize_message
from rclpy.signals import SignalHandlerOptions
from rosgraph_msgs.msg import Clock

from agile_nav.conversions import odometry_from_msg, stamp_to_sec
from agile_nav.nodes.common import StopSignals, make_executor


def _num(v, default):
    try:
        return float(v)
    except (TypeError, ValueError):
        return default


class MonitorNode:
    """Holds the status; `line()` is its JSON form."""

    def __init__(self, node):
        self.node = node
        self.status = {"sim_time": 0.0, "rtf": None, "pose": None, "planner_state": "-",
                       "planner_reason": "", "planner_goal": "", "fallen": False, "collisions": 0, "seen": {}}
        self._latest: dict[str, bytes] = {}
        self._decoders = {"/clock": (Clock, self._on_clock), "/ground_truth/odom": (Odometry, self._on_odom)}
        node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 50)
        for topic, (cls, _) in self._decoders.items():
            node.create_subscription(cls, topic, lambda d, t=topic: self._latest.__setitem__(t, d), 10, raw=True)

    def _on_diag(self, msg) -> None:
        st = self.status
        for s in msg.status:
            vals = {kv.key: kv.value for kv in s.values}
            name = s.name.split(":")[0].strip().lstrip("/")
            st["seen"][name] = s.level[0] if isinstance(s.level, bytes) else int(s.level)
            if name == "sim":
                st["rtf"] = _num(vals.get("real_time_factor"), st["rtf"])
                st["fallen"] = st["fallen"] or vals.get("fallen", "").lower() == "true"
                st["collisions"] = max(st["collisions"], int(_num(vals.get("collisions"), 0)))
            elif name == "planner":
                st["planner_state"] = vals.get("state", st["planner_state"])
                st["planner_reason"] = vals.get("reason", s.message)
                st["planner_goal"] = vals.get("goal", st["planner_goal"])  # "-": it holds none (gave it up)

    def _on_clock(self, msg) -> None:
        self.status["sim_time"] = stamp_to_sec(msg.clock)

    def _on_odom(self, msg) -> None:
        o = odometry_from_msg(msg)
        self.status["pose"] = [float(o.pos[0]), float(o.pos[1]), float(o.yaw)]

    def line(self) -> str:
        for topic, data in list(self._latest.items()):
            cls, apply = self._decoders[topic]
            try:
                apply(deserialize_message(data, cls))
            except ValueError:  # a malformed message says nothing; the next one will
                pass
        self._latest.clear()
        return json.dumps(self.status)


def main(argv=None) -> int:
    argv = sys.argv if argv is None else argv
    args = rclpy.utilities.remove_ros_args(argv)[1:]
    ap = argparse.ArgumentParser(prog="monitor", description=__doc__.splitlines()[0])
    ap.add_argument("--period", type=float, default=0.1, help="wall seconds between status lines")
    a = ap.parse_args(args)
    if not 0 < a.period < float("inf"):
        ap.error(f"--period must be a finite number > 0, got {a.period}")
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    stop = StopSignals()  # SIGINT/SIGTERM end the loop between callbacks: exit 0, no traceback
    node = rclpy.create_node("mission_monitor")
    monitor = MonitorNode(node)
    executor = make_executor("events")
    executor.add_node(node)
    try:
        next_line = time.monotonic()
        while not stop.requested.is_set() and rclpy.ok():
            executor.spin_once(timeout_sec=0.02)
            if time.monotonic() >= next_line:
                next_line += a.period
                print(monitor.line(), flush=True)
    except (KeyboardInterrupt, ExternalShutdownException, BrokenPipeError):
        pass
    finally:
        executor.shutdown()
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
        stop.restore()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
