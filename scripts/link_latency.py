#!/usr/bin/env python3
"""One-way latency between the two hosts of `demo.sh --two-hosts` (agile_nav.eval.two_hosts): a talker in
the robot namespace publishes `--count` PointCloud2 messages of `--size` bytes (a /points scan of 10k
rays is about 160 kB) at `--rate` Hz, RELIABLE, stamped with the wall clock; a listener in the planning
namespace, subscribed through agile_nav.nodes.common.subscribe (so `--link-faults` applies as in the
graph's nodes), takes its wall clock minus the stamp (both namespaces read one CLOCK_REALTIME).
Prints one JSON line: sent, received, p50_ms, p95_ms, max_ms, link_bytes (what the planning host's veth
received). Needs root and iproute2.

    python scripts/link_latency.py [--count 300] [--size 160000] [--rate 50] [--netem SPEC]
        [--link-faults "topics=/link_probe drop=0.02 delay=0.005"]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
TOPIC = "/link_probe"


def qos(count: int):
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(depth=count, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE)


def talk(a) -> int:
    import rclpy
    from sensor_msgs.msg import PointCloud2
    rclpy.init()
    node = rclpy.create_node("link_probe_talker")
    pub = node.create_publisher(PointCloud2, TOPIC, qos(a.count))
    end = time.monotonic() + a.discovery_timeout
    while pub.get_subscription_count() < 1 and time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)
    if pub.get_subscription_count() < 1:
        print(f"link_latency: no listener across the link within {a.discovery_timeout:g} s", file=sys.stderr)
        return 1
    time.sleep(0.5)  # the listener's reader matched too
    msg = PointCloud2(data=bytes(a.size), height=1, width=a.size)
    for i in range(a.count):
        msg.header.frame_id = str(i)
        t = time.time_ns()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t, 1_000_000_000)
        pub.publish(msg)
        time.sleep(1.0 / a.rate)
    pub.wait_for_all_acked()
    node.destroy_node()
    rclpy.shutdown()
    return 0


def listen(a) -> int:
    import rclpy
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import PointCloud2
    from agile_nav.eval.two_hosts import parse_link_faults
    from agile_nav.nodes.common import subscribe
    rclpy.init()
    faults = parse_link_faults(a.link_faults) if a.link_faults else {}
    node = rclpy.create_node("link_probe_listener", parameter_overrides=[
        Parameter(k, value=float(v) if k != "link_fault_topics" else v) for k, v in faults.items()])
    lat: list[float] = []
    subscribe(node, PointCloud2, TOPIC, lambda m: lat.append(
        time.time() - m.header.stamp.sec - m.header.stamp.nanosec * 1e-9), qos(a.count))
    end = time.monotonic() + a.discovery_timeout + a.count / a.rate + 5.0
    seen, quiet_since = 0, None
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)
        if len(lat) != seen:
            seen, quiet_since = len(lat), time.monotonic()
        if quiet_since is not None and time.monotonic() - quiet_since > 2.0 + float(faults.get("link_fault_delay", 0)):
            break  # two quiet seconds after the last message: the talker is done
    s = sorted(x * 1e3 for x in lat)
    q = (lambda f: round(s[min(len(s) - 1, int(f * len(s)))], 3)) if s else (lambda f: None)
    print(json.dumps({"received": len(s), "p50_ms": q(0.5), "p95_ms": q(0.95), "max_ms": round(s[-1], 3) if s else None}))
    node.destroy_node()
    rclpy.shutdown()
    return 0


def run(a) -> dict:
    """Namespaces up, listener and talker on their hosts, namespaces down: the measurement."""
    from agile_nav.eval import two_hosts
    hosts = two_hosts.TwoHosts(f"{os.getpid()}")
    hosts.up()
    try:
        if a.netem:
            hosts.netem(a.netem, ("planning",))
        env = two_hosts.env()
        me = [sys.executable, __file__, "--count", str(a.count), "--size", str(a.size), "--rate", str(a.rate),
              "--discovery-timeout", str(a.discovery_timeout)]
        before = hosts.link_bytes()["planning"]
        listener = subprocess.Popen(hosts.wrap("planning", me + ["--role", "listen"] + (
            ["--link-faults", a.link_faults] if a.link_faults else [])), env=env, stdout=subprocess.PIPE, text=True)
        talker = subprocess.run(hosts.wrap("robot", me + ["--role", "talk"]), env=env)
        out, _ = listener.communicate(timeout=a.discovery_timeout + a.count / a.rate + 30)
        if talker.returncode != 0 or listener.returncode != 0:
            raise RuntimeError(f"probe failed (talker {talker.returncode}, listener {listener.returncode})")
        r = json.loads(out.strip().splitlines()[-1])
        r.update(sent=a.count, size=a.size, link_bytes=hosts.link_bytes()["planning"] - before)
        return r
    finally:
        hosts.down()


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--count", type=int, default=300)
    p.add_argument("--size", type=int, default=160_000, help="payload bytes per message")
    p.add_argument("--rate", type=float, default=50.0, help="messages per second")
    p.add_argument("--netem", help="netem on the link into the planning host (where the kernel has it)")
    p.add_argument("--link-faults", help="as demo.sh's, applied in the listener")
    p.add_argument("--discovery-timeout", type=float, default=20.0)
    p.add_argument("--role", choices=["talk", "listen"], help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.count < 1 or a.size < 0 or a.rate <= 0:
        p.error("--count >= 1, --size >= 0 and --rate > 0")
    if a.role == "talk":
        return talk(a)
    if a.role == "listen":
        return listen(a)
    try:
        print(json.dumps(run(a)))
    except Exception as e:
        print(f"link_latency: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
