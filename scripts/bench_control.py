#!/usr/bin/env python3
"""Locomotion controller benchmark (not a test): solve times, closed-loop real-time factor, top speed.

    .venv/bin/python scripts/bench_control.py [--quick]
    .venv/bin/python scripts/bench_control.py --compare [--quick]     # convex vs nonlinear MPC, side by side
    .venv/bin/python scripts/bench_control.py --modes [--quick] [--set mpc_kind=nonlinear]
                                                   # MPC inline vs in its own thread (mpc_mode), side by side

Prints WBC ms per control step and MPC ms per solve (median / p95, targets < 1 ms and < 10 ms), the
in-process closed-loop real-time factor (Simulator + Controller, ground-truth state), and the top forward
speed sustained for 2 s without a fall on a slow speed ramp (safety constraint off, ellipse widened).
Baseline measured in the same run: the simulator alone (physics + joint law) per control period, so the
controller's cost reads as a multiple of the physics it drives.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a source checkout

from agile_nav.eval.harness import Profile, arc_profile, load_controller_config, make_profile, run  # noqa: E402
from agile_nav.geometry import rpy_from_quat, world_to_body_xy  # noqa: E402
from agile_nav.params import replace_leaves  # noqa: E402

MPC_KINDS = ("convex", "nonlinear")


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


def lockstep_rtf(sim_seconds: float = 3.0, controller_params: dict | None = None) -> tuple[float, int, dict]:
    """sim node + controller node in lockstep in one process (SingleThreadedExecutor), walking at 0.8 m/s:
    (sim seconds per wall second, lockstep misses, the controller's step timing: step_p50_ms, ...)."""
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
        ctl = ControllerNode(parameter_overrides=[Parameter(k, value=v) for k, v in
                                                  {"safety.threshold": 1.9, **(controller_params or {})}.items()])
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
        timing = ctl.timing.summary("step")
        ex.shutdown()
        sim.destroy_node()
        ctl.destroy_node()
        return rtf, misses, timing
    finally:
        rclpy.shutdown()


class Trace:
    """on_step recorder for `run`: the trunk's body-frame planar velocity and yaw rate at every step, and
    the MPC's solve times, wall (as the controller reports them) and this thread's CPU time (without what
    the shared machine's other processes take)."""

    def __init__(self, wall_ms: list, cpu_ms: list):
        self.v, self.wall_ms, self.cpu_ms = [], wall_ms, cpu_ms
        self._wrapped = False

    def __call__(self, sim, ctl, _source):
        if not self._wrapped:
            for mpc in (ctl.mpc, ctl.mpc_stand):
                mpc.solve = self._timed(mpc.solve)
            self._wrapped = True
        _, quat, v_world, w_body = sim.base_state()
        yaw = rpy_from_quat(*quat)[2]
        self.v.append((*world_to_body_xy(v_world[0], v_world[1], yaw), w_body[2]))

    def _timed(self, solve):
        def timed(*args, **kwargs):
            t0, c0 = time.perf_counter(), time.thread_time()
            out = solve(*args, **kwargs)
            self.cpu_ms.append((time.thread_time() - c0) * 1e3)
            self.wall_ms.append((time.perf_counter() - t0) * 1e3)
            return out
        return timed

    def gait_mean(self, window: int) -> np.ndarray:
        v = np.asarray(self.v)
        return np.column_stack([np.convolve(v[:, i], np.ones(window) / window, mode="same") for i in range(3)])

    def ripple_p99(self, window: int, skip: int) -> str:
        """p99 of |raw - gait-cycle mean|: planar velocity [m/s] / yaw rate [rad/s], after `skip` steps."""
        d = (np.asarray(self.v) - self.gait_mean(window))[skip + window:len(self.v) - window]
        return f"{np.percentile(np.hypot(d[:, 0], d[:, 1]), 99):.3f} / {np.percentile(np.abs(d[:, 2]), 99):.3f}"


class StepTimer:
    """on_step recorder for `run`: the wall time of every `Controller.update` after the first (the wrapper
    goes in at the first on_step), and the wall time each step waited for a late MPC plan."""

    def __init__(self):
        self.step_ms: list = []
        self.ctl = None

    def __call__(self, sim, ctl, _source):
        if self.ctl is None:
            self.ctl, update = ctl, ctl.update

            def timed(*args, **kwargs):
                t0 = time.perf_counter()
                out = update(*args, **kwargs)
                self.step_ms.append((time.perf_counter() - t0) * 1e3)
                return out
            ctl.update = timed


def modes(quick: bool, overrides: dict) -> int:
    """The MPC inline (in the step it is due in) and in its own thread (`mpc_mode` threaded, `mpc_delay`),
    on the same runs: controller step, MPC solve and WBC times, late plans, tracking, and the sim node and
    controller node in lockstep in one process."""
    base = replace_leaves(load_controller_config(), overrides)
    dur = 4.0 if quick else 10.0
    rows: dict[str, dict[str, str]] = {}
    load0 = os.getloadavg()
    setups = {"inline": {"mpc_mode": "inline"}, "threaded, thread": {"mpc_mode": "threaded", "mpc_worker": "thread"},
              "threaded, process": {"mpc_mode": "threaded", "mpc_worker": "process"}}
    kinds = tuple(setups)
    for mode, params in setups.items():
        cfg = replace_leaves(base, params)

        def put(name, value):
            rows.setdefault(name, {})[mode] = value

        steps = StepTimer()
        m = run(make_profile("forward_yaw", dur, cfg=cfg), cfg, seed=3, on_step=steps)
        steps.ctl.close()
        st = np.asarray(steps.step_ms)
        put("forward 1 m/s + yaw 1 rad/s, fell", str(m["fell"]))
        put("  controller step ms: median / p95 / max", f"{np.median(st):.2f} / {np.percentile(st, 95):.2f} / {st.max():.1f}")
        put("  MPC solve ms wall: median / p95", f"{m['mpc_ms_p50']:.2f} / {m['mpc_ms_p95']:.2f}")
        put("  WBC ms: median / p95", f"{m['wbc_ms_p50']:.3f} / {m['wbc_ms_p95']:.3f}")
        put("  late MPC plans (the step waited) / plans", f"{steps.ctl.mpc_late} / {steps.ctl.mpc_plans}")
        put("  velocity RMSE gait-mean / raw [m/s]", f"{m['rmse_lin']:.3f} / {m['rmse_lin_raw']:.3f}")
        put("  yaw-rate RMSE gait-mean / raw [rad/s]", f"{m['rmse_wz']:.3f} / {m['rmse_wz_raw']:.3f}")
        put("  closed loop real-time factor (in-process)", f"{m['real_time_factor']:.2f}")
        put("  MPC / WBC failures", f"{m['mpc_failures']} / {m['wbc_failures']}")
        rtf, misses, timing = lockstep_rtf(2.0 if quick else 4.0, {**params, **overrides})
        put("lockstep (sim + controller node, one process): RTF, misses", f"{rtf:.2f}, {misses}")
        put("  node step ms: median / p95", f"{timing.get('step_p50_ms', float('nan')):.2f} / "
            f"{timing.get('step_p95_ms', float('nan')):.2f}")
    load1 = os.getloadavg()
    print(f"MPC inline vs threaded ({'quick' if quick else 'full'} runs, overrides {overrides or 'none'}; 1-min load "
          f"average {load0[0]:.2f} at the start, {load1[0]:.2f} at the end; {os.cpu_count()} CPUs)")
    width = max(len(k) for k in rows) + 2
    print(f"{'':{width}}" + "".join(f"{k:>24}" for k in kinds))
    for name, vals in rows.items():
        print(f"{name:{width}}" + "".join(f"{vals.get(k, ''):>24}" for k in kinds))
    return 0


def compare(quick: bool) -> int:
    """Convex and nonlinear MPC on the same runs: solve times, tracking, the 1.75 rad/s turn, in-stride
    ripple, pushes, top speed."""
    base = load_controller_config()
    rows: dict[str, dict[str, str]] = {}
    window = int(round(base.gait_period / base.control_dt))
    skip = int(1.0 / base.control_dt)
    load0 = os.getloadavg()
    for kind in MPC_KINDS:
        cfg = replace_leaves(base, {"mpc_kind": kind})
        wall, cpu, failures = [], [], [0, 0]

        def trial(profile, config=cfg):
            tr = Trace(wall, cpu)
            m = run(profile, config, seed=3, on_step=tr)
            failures[0] += m["mpc_failures"]
            failures[1] += m["wbc_failures"]
            return m, tr

        def put(name, value):
            rows.setdefault(name, {})[kind] = value

        fell = lambda m: " FELL" if m["fell"] else ""  # noqa: E731
        m, tr = trial(make_profile("random", 12.0 if quick else 40.0, seed=3, cfg=cfg))
        put("random commands (cmd_vel ellipse), fell", str(m["fell"]))
        put("  velocity RMSE gait-mean / raw [m/s]", f"{m['rmse_lin']:.3f} / {m['rmse_lin_raw']:.3f}")
        put("  yaw-rate RMSE gait-mean / raw [rad/s]", f"{m['rmse_wz']:.3f} / {m['rmse_wz_raw']:.3f}")
        put("  in-stride ripple p99, speed [m/s] / yaw rate [rad/s]", tr.ripple_p99(window, skip))
        m, tr = trial(Profile("yaw_175", 5.0, lambda t: (0.0, 0.0, 1.75)))
        wz = tr.gait_mean(window)[skip:-window, 2]
        put("yaw 1.75 rad/s in place: peak yaw rate gait-mean / raw", f"{wz.max():.3f} / "
            f"{np.asarray(tr.v)[skip:, 2].max():.3f}{fell(m)}")
        m, _ = trial(Profile("sideways_turn_055", 8.0, lambda t: (0.0, 0.55, 1.5)))
        put("sideways 0.55 m/s turning at 1.5 rad/s: gait-mean speed sideways / forward [m/s]",
            f"{m['mean_v'][1]:.3f} / {m['mean_v'][0]:.3f}{fell(m)}")
        m, tr = trial(arc_profile("arc_175"))
        wz = tr.gait_mean(window)[window:-window, 2]
        put("arc, 1.04 m/s sideways at 1.75 rad/s: peak yaw rate gait-mean / raw",
            f"{wz.max():.3f} / {np.asarray(tr.v)[:, 2].max():.3f}{fell(m)}")
        put("  max tracking error [m]", f"{m['max_tracking_error_m']:.3f}")
        put("  planner ellipse max raw / gait-mean", f"{m['max_ellipse_raw']:.3f} / {m['max_ellipse_mean']:.3f}")
        put("  in-stride ripple p99 in the arc, speed / yaw rate", tr.ripple_p99(window, int(0.5 / cfg.control_dt)))
        for force in (60.0, 150.0, 250.0):
            m, _ = trial(Profile(f"push_{force:.0f}", 7.0, lambda t: (0.5, 0.0, 0.0),
                                 push=(4.0, 0.1, (0.0, force, 0.0))))
            put(f"push {force:.0f} N x 0.1 s sideways at 0.5 m/s: fell / min height",
                f"{m['fell']} / {m['min_height']:.3f}")
        # top speed: slow ramp with the safety constraint off and the ellipse widened (as in the default mode)
        top = replace_leaves(cfg, {"safety.enabled": False, "reference.v_max_x": 4.0})
        cap = 3.5
        r, _ = trial(Profile("bench_ramp", cap / 0.25 + 3.0, lambda t: (min(cap, 0.25 * t), 0.0, 0.0),
                             settle=1e9), top)
        put("top forward speed, 2 s mean (ramp 0.25 m/s^2 to 3.5)", f"{r['max_forward_speed_2s']:.2f}"
            + (f" FELL {r['fall_time']:.1f} s" if r["fell"] else " no fall"))
        put("MPC solve ms, all runs: wall median / p95 (NMPC target: p95 <= 3)",
            f"{np.median(wall):.2f} / {np.percentile(wall, 95):.2f}")
        put("MPC solve ms, all runs: CPU median / p95 / p99",
            f"{np.median(cpu):.2f} / {np.percentile(cpu, 95):.2f} / {np.percentile(cpu, 99):.2f}")
        put("MPC / WBC failures, all runs", f"{failures[0]} / {failures[1]}")
    load1 = os.getloadavg()
    print(f"convex vs nonlinear MPC ({'quick' if quick else 'full'} runs; 1-min load average {load0[0]:.2f} at "
          f"the start, {load1[0]:.2f} at the end; {os.cpu_count()} CPUs)")
    width = max(len(k) for k in rows) + 2
    print(f"{'':{width}}{'convex':>24}{'nonlinear':>24}")
    for name, vals in rows.items():
        print(f"{name:{width}}{vals.get('convex', ''):>24}{vals.get('nonlinear', ''):>24}")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="shorter runs")
    ap.add_argument("--no-lockstep", action="store_true", help="skip the ROS lockstep figure")
    ap.add_argument("--compare", action="store_true", help="convex vs nonlinear MPC side by side (mpc_kind)")
    ap.add_argument("--modes", action="store_true", help="MPC inline vs in its own thread side by side (mpc_mode)")
    ap.add_argument("--set", nargs="*", default=[], metavar="NAME=VALUE",
                    help="--modes: controller parameters for both runs, e.g. mpc_kind=nonlinear")
    a = ap.parse_args(argv)
    if a.compare:
        return compare(a.quick)
    if a.modes:
        import yaml
        return modes(a.quick, {k: yaml.safe_load(v) for k, v in (x.split("=", 1) for x in a.set)})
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
        rtf, misses, _ = lockstep_rtf(2.0 if a.quick else 4.0)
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
