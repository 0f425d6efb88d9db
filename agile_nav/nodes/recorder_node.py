"""`recorder`: topics -> a rosbag2 bag (MCAP by default) written with the `rosbags` library.

Subscribes raw, so each message is stored exactly as it was serialized on the wire. Topics may be
names or fnmatch patterns (`/*/markers`); topics that appear after start-up are picked up by a
periodic graph scan. The QoS the publishers offer is stored in the bag so that transient-local
topics such as `/map` replay right. SIGINT or SIGTERM: what is already in the middleware queue is
taken and written, then the bag is closed. Every `flush_period` (and whenever an MCAP chunk reaches
`chunk_size`) what is recorded goes to the file, so SIGKILL loses at most that much: such a bag has no
metadata.yaml and no MCAP summary until `ros2 run agile_nav reindex BAG` rebuilds it.
"""
from __future__ import annotations

import fnmatch
import importlib
import signal
import sys
import time
from dataclasses import dataclass, field

import rclpy
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from agile_nav.bagio import MAX_CHUNK_SIZE, BagWriter, QosSpec
from agile_nav.nodes.common import (ERROR, EXIT_BAD_PARAMETERS, LIST_PARAMS, OK, DiagnosticsPublisher,
                                    ParameterError, check_overrides, declare_config, list_parameters,
                                    make_executor)

DEFAULT_TOPICS = [
    "/clock", "/points", "/imu", "/joint_states", "/joint_commands", "/ground_truth/odom", "/odom", "/odometry/legged",
    "/map", "/edf", "/goal_pose", "/plan", "/trajectory", "/trajectory_path", "/cmd_vel",
    "/diagnostics", "/*/markers", "/sim/status", "/tf", "/tf_static", "/robot_description",
]


@dataclass
class RecorderConfig:
    topics: list = field(default_factory=lambda: list(DEFAULT_TOPICS),
                         metadata={"help": "topic names or fnmatch patterns to record", "min_len": 1})
    output: str = field(default="", metadata={
        "help": "bag directory; empty: rosbag2_YYYY_MM_DD-HH_MM_SS in the working directory"})
    storage: str = field(default="mcap", metadata={"help": "storage plugin: mcap or sqlite3", "choices": ("mcap", "sqlite3")})
    overwrite: bool = field(default=False, metadata={"help": "replace an existing bag at output"})
    discovery_period: float = field(default=0.5, metadata={
        "help": "seconds between scans of the ROS graph for new topics", "gt": 0})
    drain_seconds: float = field(default=0.5, metadata={
        "help": "on shutdown, keep taking queued messages this long (wall time) before closing", "ge": 0})
    flush_period: float = field(default=1.0, metadata={
        "help": "seconds (wall time) between writes of what is recorded to the file (the open MCAP "
                "chunk closed, the sqlite3 transaction committed): what a SIGKILL can lose", "gt": 0})
    chunk_size: int = field(default=MAX_CHUNK_SIZE, metadata={
        "help": "MCAP chunk size in bytes: a chunk this big is closed and written at once",
        "ge": 1, "le": MAX_CHUNK_SIZE})


def _import_msg(type_name: str):
    pkg, kind, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


def _qos_spec(p: QoSProfile) -> QosSpec:
    rel = "best_effort" if p.reliability == ReliabilityPolicy.BEST_EFFORT else "reliable"
    dur = "transient_local" if p.durability == DurabilityPolicy.TRANSIENT_LOCAL else "volatile"
    hist = "keep_all" if p.history == HistoryPolicy.KEEP_ALL else "keep_last"
    return QosSpec(rel, dur, hist, max(int(p.depth), 1))


class Recorder(Node):
    def __init__(self, open_bag: bool = True, **node_kwargs):
        """open_bag False: parameters only (for --list-params), no bag is created."""
        super().__init__("recorder", **node_kwargs)
        self.cfg = declare_config(self, RecorderConfig)
        self.writer = None
        if not open_bag:
            return
        check_overrides(self)  # a misspelt key stops start-up before a bag is created
        out = self.cfg.output or time.strftime("rosbag2_%Y_%m_%d-%H_%M_%S")
        # raises on an existing bag, an unknown storage or a chunk_size out of range
        self.writer = BagWriter(out, self.cfg.storage, self.cfg.overwrite, self.cfg.chunk_size)
        self._subs = {}
        self._bad_topics: set[str] = set()
        self._write_error = ""
        self.diag = DiagnosticsPublisher(self)
        self.diag.set(OK, "recording", bag=str(self.writer.path), topics=0, messages=0, on_disk=0)
        steady = rclpy.clock.Clock(clock_type=rclpy.clock.ClockType.STEADY_TIME)
        self.create_timer(self.cfg.discovery_period, self._discover, clock=steady)
        self.create_timer(self.cfg.flush_period, self._flush, clock=steady)
        self.get_logger().info(f"recording to {self.writer.path} ({self.cfg.storage})")
        self._discover()

    def _wanted(self, topic: str) -> bool:
        return any(fnmatch.fnmatchcase(topic, pat) for pat in self.cfg.topics)

    def _discover(self) -> None:
        for topic, types in self.get_topic_names_and_types():
            if topic in self._subs or topic in self._bad_topics or not self._wanted(topic):
                continue
            pubs = self.get_publishers_info_by_topic(topic)
            if not pubs:
                continue  # only a subscriber so far: no offered QoS to match yet
            try:
                if len(types) != 1:
                    raise ValueError(f"it has {len(types)} types {types}")
                msg_cls = _import_msg(types[0])
                offered = [_qos_spec(p.qos_profile) for p in pubs]
                self.writer.add_topic(topic, types[0], offered)
            except Exception as e:
                self._bad_topics.add(topic)
                self.get_logger().warning(f"not recording {topic}: {e}")
                continue
            # Match the most demanding publisher: transient-local if any offers it (late-joiner data
            # such as /map), best effort if any publisher is best effort (else we would miss it).
            qos = QoSProfile(depth=max(100, max(o.depth for o in offered)))
            qos.reliability = (ReliabilityPolicy.BEST_EFFORT
                               if any(o.reliability == "best_effort" for o in offered)
                               else ReliabilityPolicy.RELIABLE)
            qos.durability = (DurabilityPolicy.TRANSIENT_LOCAL
                              if any(o.durability == "transient_local" for o in offered)
                              else DurabilityPolicy.VOLATILE)
            self._subs[topic] = self.create_subscription(
                msg_cls, topic, lambda data, t=topic: self._on_message(t, data), qos, raw=True)
            self.get_logger().info(f"recording {topic} [{types[0]}]")
        self._report()

    def _report(self) -> None:
        level, message = (ERROR, f"cannot write the bag: {self._write_error}") if self._write_error \
            else (OK, "recording")
        self.diag.set(level, message, topics=len(self._subs), messages=self.writer.messages,
                      on_disk=self.writer.on_disk)

    def _write(self, action, *args) -> None:
        """A write to the bag; a failure (a full disk, say) is reported, and recording goes on."""
        try:
            action(*args)
        except OSError as e:
            if not self._write_error:
                self.get_logger().error(f"cannot write the bag: {e}")
            self._write_error = str(e)
            return
        self._write_error = ""

    def _flush(self) -> None:
        self._write(self.writer.flush)
        self._report()

    def _on_message(self, topic: str, data: bytes) -> None:
        self._write(self.writer.write, topic, self.get_clock().now().nanoseconds, data)

    def close(self) -> None:
        if self.writer is None:
            return
        self.writer.close()
        counts = ", ".join(f"{t}: {n}" for t, n in sorted(self.writer.counts.items()))
        self.get_logger().info(f"bag {self.writer.path} closed ({counts or 'no messages'})")


def main(args=None) -> int:
    args = list(args if args is not None else sys.argv)
    if LIST_PARAMS in args:
        return list_parameters(lambda: Recorder(open_bag=False), args)
    # Our own signal handling: rclpy's would shut the context down at once and lose what is still
    # queued; we stop spinning, take what is queued, and close the bag.
    rclpy.init(args=args, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    stop = {"now": False}

    def _on_signal(signum, frame):
        stop["now"] = True

    signal.signal(signal.SIGINT, _on_signal)
    signal.signal(signal.SIGTERM, _on_signal)
    try:
        node = Recorder()
    except ParameterError as e:
        print(f"[recorder] {e}", file=sys.stderr)
        rclpy.shutdown()
        return EXIT_BAD_PARAMETERS
    except Exception as e:
        print(f"[recorder] fatal: {e}", file=sys.stderr)
        rclpy.shutdown()
        return 1
    executor = make_executor("events")  # recording is per-message work: the cheaper executor
    executor.add_node(node)
    try:
        while not stop["now"] and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
        end = time.monotonic() + node.cfg.drain_seconds
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.02)
    finally:
        node.close()
        node.destroy_node()
        rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
