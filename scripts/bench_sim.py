#!/usr/bin/env python3
"""Simulator figures on this machine (not a test): physics steps per wall second, lidar ms per scan,
and the sim node's real-time factor, free-running and in lockstep against a trivial PD controller node.

    .venv/bin/python scripts/bench_sim.py [--world corridor] [--seconds 5] [--no-ros]

Baselines in the same run: raw `mj_step` for the physics figures, the free-running node for lockstep.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from agile_nav.robot import model as rm  # noqa: E402
from agile_nav.sim.simulator import SimConfig, Simulator  # noqa: E402
from agile_nav.sim.world import World  # noqa: E402


def bench_physics(world: World, seconds: float) -> dict:
    import mujoco

    sim = Simulator(SimConfig(lidar_stream=False), world)
    m, d = sim.model, sim.data
    n = int(seconds / m.opt.timestep)
    d.qfrc_applied[:] = 0
    t0 = time.perf_counter()
    mujoco.mj_step(m, d, nstep=n)
    raw = n / (time.perf_counter() - t0)
    sim.reset()
    steps = int(seconds / sim.cfg.control_dt)
    t0 = time.perf_counter()
    for _ in range(steps):
        sim.set_command(rm.STANDING_Q, np.zeros(12), np.zeros(12))
        sim.step()
    wall = time.perf_counter() - t0
    law = steps * sim.substeps / wall
    return {"mj_step_per_s": raw, "sim_physics_steps_per_s": law, "sim_rtf_core": seconds / wall,
            "fallen": sim.fallen}


def bench_lidar(world: World, rays: int, scans: int = 30) -> dict:
    sim = Simulator(SimConfig(lidar_rays=rays, lidar_stream=False), world)
    sim.lidar_scan()  # warm up
    walls, n_points = [], 0
    for _ in range(scans):
        t0 = time.perf_counter()
        points, _ = sim.lidar_scan()
        walls.append(time.perf_counter() - t0)
        n_points += len(points)
    # streamed: the same rays fired in bursts while stepping; time spent inside the lidar part of step()
    stream = Simulator(SimConfig(lidar_rays=rays, lidar_stream=True), world)
    inner = stream._advance_lidar
    spent = [0.0]

    def timed():
        t0 = time.perf_counter()
        inner()
        spent[0] += time.perf_counter() - t0

    stream._advance_lidar = timed
    for _ in range(scans * int(round(0.1 / stream.cfg.control_dt))):
        stream.set_command(rm.STANDING_Q, np.zeros(12), np.zeros(12))
        stream.step()
    return {"rays": rays, "ms_per_scan": float(np.median(walls)) * 1e3, "points_per_scan": n_points / scans,
            "streamed_ms_per_scan": spent[0] / scans * 1e3}


CONTROLLER = r"""
import sys, time, json
import numpy as np
import rclpy
from sensor_msgs.msg import JointState
from agile_nav import cdr
from agile_nav.robot import model as rm
rclpy.init()
node = rclpy.create_node("bench_pd_controller")
# raw CDR both ways, as the real controller (serialized_io): the figures are the sim's, not this node's
pub = node.create_publisher(JointState, "/joint_commands", 10)
decoder = cdr.JointStateDecoder()
zeros = np.zeros(12)
count = [0]
def on_state(data):
    msg = decoder.decode(data)
    pub.publish(cdr.encode_joint_state(msg.sec, msg.nanosec, "", rm.JOINT_NAMES, rm.STANDING_Q, zeros, zeros))
    count[0] += 1
node.create_subscription(JointState, "/joint_states", on_state, 10, raw=True)
from rclpy.experimental import EventsExecutor
ex = EventsExecutor()
ex.add_node(node)
end = time.monotonic() + float(sys.argv[1])
while time.monotonic() < end:
    ex.spin_once(timeout_sec=0.05)
print(json.dumps({"commands": count[0]}))
ex.shutdown()
node.destroy_node()
rclpy.shutdown()
"""


def process_cpu_seconds(pid: int) -> float:
    """utime + stime of one process, from /proc."""
    with open(f"/proc/{pid}/stat") as f:
        rest = f.read().rsplit(")", 1)[1].split()
    return (int(rest[11]) + int(rest[12])) / os.sysconf("SC_CLK_TCK")


def bench_node(world: str, lockstep: bool, seconds: float, rays: int) -> dict:
    """Sim node in its own process (+ a PD controller process in lockstep); reads ~/status at the end."""
    import rclpy
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    env = dict(os.environ, PYTHONPATH=str(ROOT), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    env.setdefault("ROS_DOMAIN_ID", str(40 + os.getpid() % 50))
    sim_cmd = [sys.executable, "-m", "agile_nav.nodes.sim_node", "--ros-args", "--params-file",
               str(ROOT / "config/sim.yaml"), "-p", f"world:={world}", "-p", f"lockstep:={str(lockstep).lower()}",
               "-p", "real_time_factor:=0.0", "-p", f"lidar_rays:={rays}"]
    procs = []
    if lockstep:
        procs.append(subprocess.Popen([sys.executable, "-c", CONTROLLER, str(seconds + 40)], env=env,
                                      stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
    procs.append(subprocess.Popen(sim_cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True))
    os.environ.update(env)
    rclpy.init()
    node = rclpy.create_node("bench_probe")
    latest = {}
    qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    node.create_subscription(String, "/sim/status", lambda m: latest.update(json.loads(m.data)), qos)
    try:
        t_end = time.monotonic() + 30
        while time.monotonic() < t_end and not latest.get("sim_time"):
            rclpy.spin_once(node, timeout_sec=0.1)
        while time.monotonic() < t_end and lockstep and not latest.get("controller_present"):
            rclpy.spin_once(node, timeout_sec=0.1)
        from std_srvs.srv import Trigger  # the robot may have sat down before the controller connected
        client = node.create_client(Trigger, "/sim/reset")
        if client.wait_for_service(timeout_sec=10.0):
            future = client.call_async(Trigger.Request())
            rclpy.spin_until_future_complete(node, future, timeout_sec=10.0)
        first, cpu0 = (dict(latest), time.monotonic()), process_cpu_seconds(procs[-1].pid)
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.1)
        last, cpu1 = (dict(latest), time.monotonic()), process_cpu_seconds(procs[-1].pid)
    finally:
        node.destroy_node()
        rclpy.shutdown()
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
    (s0, w0), (s1, w1) = first, last
    if not s0 or not s1:
        return {"error": "no status from the sim node: " + procs[-1].stderr.read()[-500:]}
    rtf = (s1["sim_time"] - s0["sim_time"]) / (w1 - w0)
    periods = max(1, s1["steps"] - s0["steps"])
    return {"lockstep": lockstep, "rtf": rtf, "node_reported_rtf": s1["real_time_factor"],
            "sim_cpu_ms_per_period": (cpu1 - cpu0) / periods * 1e3,
            **{k: round(s1[k], 3) for k in ("step_p50_ms", "publish_p50_ms", "wait_p50_ms", "period_p50_ms")
               if k in s1},
            "misses": s1["command_misses"] - s0["command_misses"],
            "steps": s1["steps"] - s0["steps"], "fallen": s1["fallen"]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--world", default="corridor")
    ap.add_argument("--seconds", type=float, default=5.0, help="sim seconds for physics, wall for nodes")
    ap.add_argument("--no-ros", action="store_true", help="skip the node figures")
    ap.add_argument("--nodes-only", action="store_true", help="only the node figures (no physics, lidar)")
    args = ap.parse_args()
    world = World.load(args.world)
    print(f"world {world.name}: {len(world.obstacles)} obstacles")
    if args.nodes_only:
        return bench_nodes(args)
    ph = bench_physics(world, args.seconds)
    print(f"physics: raw mj_step {ph['mj_step_per_s']:.0f} steps/s (baseline); Simulator.step with the joint "
          f"law {ph['sim_physics_steps_per_s']:.0f} physics steps/s = {ph['sim_rtf_core']:.1f}x real time "
          f"({ph['sim_physics_steps_per_s'] / ph['mj_step_per_s']:.2f} of baseline); fell: {ph['fallen']}")
    for rays in (10000, 20000):
        li = bench_lidar(world, rays)
        print(f"lidar {rays} rays: {li['ms_per_scan']:.2f} ms/scan instantaneous (median), "
              f"{li['streamed_ms_per_scan']:.2f} ms/scan streamed in 10 bursts, "
              f"{li['points_per_scan']:.0f} points/scan")
    if args.no_ros:
        return 0
    return bench_nodes(args)


def bench_nodes(args) -> int:
    free = bench_node(args.world, False, args.seconds, 10000)
    print(f"node free-running flat out (10k rays, all topics): rtf {free.get('rtf', float('nan')):.2f} "
          f"(baseline) {free}")
    lock = bench_node(args.world, True, args.seconds, 10000)
    ratio = lock.get("rtf", float("nan")) / free.get("rtf", float("nan"))
    print(f"node lockstep vs trivial PD controller process: rtf {lock.get('rtf', float('nan')):.2f} "
          f"({ratio:.2f} of free-running) {lock}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
