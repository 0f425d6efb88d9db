"""`send_goal X Y YAW [--frame map] [--topic /goal_pose] [--timeout 10]`: publish one goal pose.

Waits until something subscribes to the topic, publishes once, waits until the subscribers have
acknowledged it (reliable QoS), and exits 0. Exit 1: nobody subscribed within the timeout.
Exit 2: bad arguments (NaN or inf included); nothing is published then.
"""
from __future__ import annotations

import argparse
import math
import sys
import time

import rclpy
from geometry_msgs.msg import PoseStamped
from rclpy.utilities import remove_ros_args

from agile_nav.conversions import xyyaw_to_pose


def parse_args(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="send_goal", description="Publish one goal pose.")
    p.add_argument("x", type=float, help="goal x [m]")
    p.add_argument("y", type=float, help="goal y [m]")
    p.add_argument("yaw", type=float, help="goal yaw [rad]")
    p.add_argument("--frame", default="map", help="frame of the goal (default: map)")
    p.add_argument("--topic", default="/goal_pose", help="topic (default: /goal_pose)")
    p.add_argument("--timeout", type=float, default=10.0,
                   help="seconds to wait for a subscriber (default: 10)")
    p.add_argument("--wait-for", default="", metavar="NODE[,NODE]",
                   help="wait until these nodes (e.g. planner,recorder) subscribe, not just anyone")
    args = p.parse_args(argv)
    bad = [n for n in ("x", "y", "yaw") if not math.isfinite(getattr(args, n))]
    if bad:
        p.error(f"{', '.join(bad)} must be finite numbers")
    if not args.frame:
        p.error("--frame must not be empty")
    if not 0 <= args.timeout < math.inf:  # NaN would wait forever, a negative one not at all
        p.error(f"--timeout must be a finite number >= 0, got {args.timeout}")
    return args


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv if argv is None else argv
    args = parse_args(remove_ros_args(argv)[1:])  # argparse exits 2 on bad input
    rclpy.init(args=argv)
    node = rclpy.create_node("send_goal")
    try:
        pub = node.create_publisher(PoseStamped, args.topic, 10)
        deadline = time.monotonic() + args.timeout
        wanted = {n.strip() for n in args.wait_for.split(",") if n.strip()}

        def missing() -> set[str]:
            if not wanted:
                return set() if pub.get_subscription_count() > 0 else {"anyone"}
            return wanted - {i.node_name for i in node.get_subscriptions_info_by_topic(args.topic)}

        while missing():
            if time.monotonic() > deadline:
                who = (f"node(s) {', '.join(repr(n) for n in sorted(missing()))} have not" if wanted
                       else "nobody has")
                print(f"send_goal: {who} subscribed to {args.topic} "
                      f"within {args.timeout:g} s; is the planner running (same ROS_DOMAIN_ID)?",
                      file=sys.stderr)
                return 1
            rclpy.spin_once(node, timeout_sec=0.05)
        time.sleep(0.2)  # let discovery finish both ways, so the first sample is not dropped
        msg = PoseStamped()
        msg.header.frame_id = args.frame
        msg.header.stamp = node.get_clock().now().to_msg()
        msg.pose = xyyaw_to_pose(args.x, args.y, args.yaw)
        pub.publish(msg)
        pub.wait_for_all_acked(rclpy.duration.Duration(seconds=max(1.0, deadline - time.monotonic())))
        print(f"send_goal: goal ({args.x:g}, {args.y:g}, {args.yaw:g}) in {args.frame} "
              f"published on {args.topic}")
        return 0
    except KeyboardInterrupt:
        return 130
    finally:
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()


if __name__ == "__main__":
    sys.exit(main())
