#!/usr/bin/env python3
"""Micro-benchmark: the 500 Hz messages as hand-built CDR bytes (agile_nav/cdr.py) against rclpy messages.

Per message type (JointState of the 12 joints, Imu, Odometry, Clock), in one process:
- build + publish: what the sim and controller nodes do with `serialized_io: true` (numpy arrays ->
  cdr.encode_* -> Publisher.publish(bytes)) against `false` (numpy -> rclpy message via
  agile_nav.conversions -> Publisher.publish(msg));
- parse: cdr.decode_* of the bytes against rclpy.serialization.deserialize_message (what a
  non-raw subscription does before the callback).
Publishing goes to one raw subscriber in a separate process (like the graph; `--subscriber none`: no
subscriber, so DDS sends nothing), in an isolated domain on localhost. Figures are CPU microseconds of
this process per message (median of batches; wall time is noisier on a loaded machine), and the ratio
rclpy / ours.

    scripts/bench_cdr.py [--n 3000] [--batches 7] [--subscriber process|none]
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time

import numpy as np

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", str(100 + os.getpid() % 100))

import rclpy  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.serialization import deserialize_message  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import Imu, JointState  # noqa: E402

from agile_nav import cdr  # noqa: E402
from agile_nav import conversions as conv  # noqa: E402
from agile_nav.robot import model as robot  # noqa: E402

TOPICS = {JointState: "/bench_cdr/joint_states", Imu: "/bench_cdr/imu", Odometry: "/bench_cdr/odom",
          Clock: "/bench_cdr/clock"}

SUBSCRIBER = f"""
import rclpy, sys
from nav_msgs.msg import Odometry
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState
rclpy.init()
node = rclpy.create_node("bench_cdr_subscriber")
for t, topic in {{JointState: {TOPICS[JointState]!r}, Imu: {TOPICS[Imu]!r}, Odometry: {TOPICS[Odometry]!r},
                 Clock: {TOPICS[Clock]!r}}}.items():
    node.create_subscription(t, topic, lambda b: None, 10, raw=True)
print("ready", flush=True)
try:
    rclpy.spin(node)
except (KeyboardInterrupt, Exception):
    pass
"""


def cpu_us_per_call(fn, n: int, batches: int) -> float:
    out = []
    for _ in range(batches):
        t0 = time.process_time()
        for _ in range(n):
            fn()
        out.append((time.process_time() - t0) / n * 1e6)
    return statistics.median(out)


def state(rng):
    """Values as the sim has them: numpy arrays."""
    q, dq, tau = robot.STANDING_Q + rng.normal(0, 0.01, 12), rng.normal(0, 1, 12), rng.normal(0, 5, 12)
    quat = np.array([0.99, 0.01, -0.02, 0.1])
    quat /= np.linalg.norm(quat)
    return q, dq, tau, np.array([1.0, 2.0, 0.3]), quat, rng.normal(0, 1, 3), rng.normal(0, 1, 3)


def builders(t: float, values):
    """type -> (ours, rclpy's): functions that build the message of sim time t, as the nodes do."""
    q, dq, tau, pos, quat, v, w = values
    cov = [np.diag([1e-4] * 3).ravel()] * 3

    def ours_joints():
        sec, ns = cdr.stamp_from_sec(t)
        return cdr.encode_joint_state(sec, ns, "", robot.JOINT_NAMES, q, dq, tau)

    def ours_imu():
        sec, ns = cdr.stamp_from_sec(t)
        return cdr.encode_imu(sec, ns, "imu_link", (quat[1], quat[2], quat[3], quat[0]), w, v, *cov)

    def ours_odom():
        sec, ns = cdr.stamp_from_sec(t)
        return cdr.encode_odometry(sec, ns, "world", "base_link", pos, (quat[1], quat[2], quat[3], quat[0]), v, w)

    def ours_clock():
        return cdr.encode_clock(*cdr.stamp_from_sec(t))

    def rclpy_imu():
        msg = Imu(header=conv.make_header("imu_link", t))
        msg.orientation = conv.wxyz_to_quat_msg(quat)
        av, la = msg.angular_velocity, msg.linear_acceleration
        av.x, av.y, av.z = (float(x) for x in w)
        la.x, la.y, la.z = (float(x) for x in v)
        for c in (msg.orientation_covariance, msg.angular_velocity_covariance, msg.linear_acceleration_covariance):
            c[0] = c[4] = c[8] = 1e-4
        return msg

    return {
        JointState: (ours_joints, lambda: conv.joint_state_to_msg(robot.JOINT_NAMES, t, q, dq, tau)),
        Imu: (ours_imu, rclpy_imu),
        Odometry: (ours_odom, lambda: conv.odometry_to_msg(conv.OdomState(t, pos, quat, v, w, "world", "base_link"))),
        Clock: (ours_clock, lambda: Clock(clock=conv.sec_to_stamp(t))),
    }


DECODERS = {JointState: cdr.JointStateDecoder().decode, Imu: cdr.decode_imu, Odometry: cdr.decode_odometry,
            Clock: cdr.decode_clock}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=3000, help="messages per batch")
    ap.add_argument("--batches", type=int, default=7)
    ap.add_argument("--subscriber", choices=("process", "none"), default="process")
    args = ap.parse_args()

    sub = None
    if args.subscriber == "process":
        sub = subprocess.Popen([sys.executable, "-c", SUBSCRIBER], stdout=subprocess.PIPE, text=True)
        sub.stdout.readline()
    rclpy.init()
    node = rclpy.create_node("bench_cdr")
    try:
        pubs = {t: node.create_publisher(t, topic, 10) for t, topic in TOPICS.items()}
        if sub is not None:
            end = time.monotonic() + 10
            while min(p.get_subscription_count() for p in pubs.values()) < 1 and time.monotonic() < end:
                time.sleep(0.05)
            if min(p.get_subscription_count() for p in pubs.values()) < 1:
                print("the subscriber process was not discovered within 10 s", file=sys.stderr)
                return 1
        build = builders(12.345678, state(np.random.default_rng(0)))
        print(f"CPU us per message (median of {args.batches} x {args.n}), subscriber: {args.subscriber}, "
              f"load {os.getloadavg()[0]:.1f}")
        head = (f"{'type':<11}{'build ours':>11}{'rclpy':>8}{'+publish ours':>15}{'rclpy':>8}{'ratio':>7}"
                f"{'parse ours':>12}{'rclpy':>8}{'ratio':>7}  bytes")
        print(head)
        for t, (ours, theirs) in build.items():
            pub, data = pubs[t], ours()
            assert data == ours() and isinstance(deserialize_message(data, t), t)
            b_ours = cpu_us_per_call(ours, args.n, args.batches)
            b_theirs = cpu_us_per_call(theirs, args.n, args.batches)
            p_ours = cpu_us_per_call(lambda: pub.publish(ours()), args.n, args.batches)
            p_theirs = cpu_us_per_call(lambda: pub.publish(theirs()), args.n, args.batches)
            decode = DECODERS[t]
            d_ours = cpu_us_per_call(lambda: decode(data), args.n, args.batches)
            d_theirs = cpu_us_per_call(lambda: deserialize_message(data, t), args.n, args.batches)
            print(f"{t.__name__:<11}{b_ours:>11.1f}{b_theirs:>8.1f}{p_ours:>15.1f}{p_theirs:>8.1f}"
                  f"{p_theirs / p_ours:>6.1f}x{d_ours:>12.1f}{d_theirs:>8.1f}{d_theirs / d_ours:>6.1f}x  {len(data)}")
    finally:
        node.destroy_node()
        rclpy.shutdown()
        if sub is not None:
            sub.terminate()
            sub.wait(timeout=10)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
