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
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a source checkout

from agile_nav.control.harness import Profile, load_controller_config, run  # noqa: E402


def physics_only_ms(steps: int = 2000) -> float:
    from agile_nav.robot import model as robot
    from agile_nav.sim.simulator import SimConfig, Simulator
    from agile_nav.sim.world import World

    sim = Simulator(SimConfig(lidar_rays=10), World.load("open"))
    sim.reset((0.0, 0.0, 0.0))
    t0 = time.perf_counter()
    for _ in range(steps):
        sim.set_command(robot.STANDING_Q, np.zeros(12), np.zeros(12))
        sim.step()
    return (time.perf_counter() - t0) / steps * 1e3


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="shorter runs")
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
          f"solved every {cfg.mpc_period * 1e3:.0f} ms)")
    print(f"  closed loop real-time factor {m['real_time_factor']:.2f} "
          f"(controller ~{ctrl_ms:.2f} ms per period = {ctrl_ms / phys:.1f}x the physics)")

    top = replace(cfg, safety_enabled=False, v_max_x=4.0)
    cap = 3.5
    ramp_dur = (cap / 0.25 + 3.0) if not a.quick else 8.0
    r = run(Profile("bench_ramp", ramp_dur, lambda t: (min(cap, 0.25 * t), 0.0, 0.0), settle=1e9), top)
    print(f"speed ramp 0.25 m/s^2 to {cap} m/s, safety off: top 2 s mean speed {r['max_forward_speed_2s']:.2f} m/s, "
          f"fell={r['fell']}" + (f" at {r['fall_time']:.1f} s ({r['fall_reason']})" if r["fell"] else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
