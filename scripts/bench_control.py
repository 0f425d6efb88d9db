#!/usr/bin/env python3
"""Locomotion controller benchmark (not a test): solve times, closed-loop real-time factor, top speed.

    .venv/bin/python scripts/bench_control.py [--quick]

Prints WBC ms per control step and MPC ms per solve (median / p95, targets < 1 ms and < 10 ms), the
in-process closed-loop real-time factor (Simulator + Controller, ground-truth state), and the top forward
speed sustained for 2 s without a fall on a slow speed ramp (safety constraint off, ellipse widened).
Baseline measured in the same run: the simulator alone (physics + joint law) per control period, so the
controller's cost reads as a multiple of the physics it drives.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a source checkout

from agile_nav.eval.harness import Profile, load_controller_config, run  # noqa: E402
from agile_nav.params import replace_leaves  # noqa: E402


def physics_only_ms(steps: int = 2000) -> float:
    from agile_nav.robot import model as robot
    from agile_nav.sim.simulator import SimConfig, Simulator
    from agile_nav.sim.world import World

    sim = Simulator(SimConfig(lidar_rays=10, lidar_stream=False), World.load("open"))
    sim.reset((0.0, 0.0, 0.0))
    t0 = time.perf_counter()
    for _ in range(steps):
        sim.set_command(robot.STANDING_Q, np.zeros(12), np.zeros(12))
        sim.step()
    return (time.perf_counter() - t0) / steps * 1e3


def lockstep_rtf(sim_seconds: float = 3.0) -> tuple[float, int]:
    """sim node + controller node in lockstep in one process (SingleThreadedExecutor), walking at 0.8 m/s:
    (sim seconds per wall second, lockstep misses)."""
    import os

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from agile_nav.nodes.controller_node import ControllerNode
    from agile_nav.nodes.sim_node import SimNode

    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    rclpy.init()
    try:
        # instantaneous scans and h_th 1.9: the figure as it has always been measured (walking at 0.8 m/s the
        # safety constraint does not bind at either threshold)
        params = {"world": "open", "lockstep": True, "lockstep_timeout": 0.5, "lidar_rays": 200,
                  "use_world_start": False, "start": [0.0, 0.0, 0.0], "lidar_stream": False}
        sim = SimNode(parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
        ctl = ControllerNode(parameter_overrides=[Parameter("safety.threshold", value=1.9)])
        ex = SingleThreadedExecutor()
        ex.add_node(sim)
        ex.add_node(ctl)
        while sim.sim.time < 0.2:
            ex.spin_once(timeout_sec=0.01)
        t_wall, t_sim = time.perf_counter(), sim.sim.time
        while sim.sim.time - t_sim < sim_seconds:
            ctl.controller.reference.set_cmd_vel(ctl.time, 0.8, 0.0, 0.0)
            ex.spin_once(timeout_sec=0.01)
        rtf = (sim.sim.time - t_sim) / (time.perf_counter() - t_wall)
        misses = sim.misses
        ex.shutdown()
        sim.destroy_node()
        ctl.destroy_node()
        return rtf, misses
    finally:
        rclpy.shutdown()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="shorter runs")
    ap.add_argument("--no-lockstep", action="store_true", help="skip the ROS lockstep figure")
    a = ap.parse_args(argv)
    cfg = load_controller_config()
    dur = 4.0 if a.quick else 10.0

    phys = physics_only_ms()
    print(f"baseline: simulator alone {phys:.3f} ms per 2 ms control period ({2.0 / phys:.1f}x real time)")

    m = run(Profile("bench_forward", dur, lambda t: (1.0, 0.0, 0.0)), cfg)
    ctrl_ms = 2.0 / m["real_time_factor"] - phys
    print(f"trot 1.0 m/s, {dur:.0f} s: fell={m['fell']}")
    print(f"  WBC  ms/step : median {m['wbc_ms_p50']:.3f}  p95 {m['wbc_ms_p95']:.3f}   (target < 1 ms median)")
    print(f"  MPC  ms/solve: median {m['mpc_ms_p50']:.3f}  p95 {m['mpc_ms_p95']:.3f}   (target < 10 ms median; "
          f"solved every {cfg.mpc.period * 1e3:.0f} ms)")
    print(f"  closed loop real-time factor {m['real_time_factor']:.2f} "
          f"(controller ~{ctrl_ms:.2f} ms per period = {ctrl_ms / phys:.1f}x the physics)")

    if not a.no_lockstep:
        rtf, misses = lockstep_rtf(2.0 if a.quick else 4.0)
        print(f"  lockstep (sim node + controller node, one process): real-time factor {rtf:.2f}, misses {misses} "
              f"(in-process harness above: {m['real_time_factor']:.2f})")

    top = replace_leaves(cfg, {"safety.enabled": False, "reference.v_max_x": 4.0})
    cap = 3.5
    ramp_dur = (cap / 0.25 + 3.0) if not a.quick else 8.0
    r = run(Profile("bench_ramp", ramp_dur, lambda t: (min(cap, 0.25 * t), 0.0, 0.0), settle=1e9), top)
    print(f"speed ramp 0.25 m/s^2 to {cap} m/s, safety off: top 2 s mean speed {r['max_forward_speed_2s']:.2f} m/s, "
          f"fell={r['fell']}" + (f" at {r['fall_time']:.1f} s ({r['fall_reason']})" if r["fell"] else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
