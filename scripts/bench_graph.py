#!/usr/bin/env python3
"""The whole graph's cost: one mission through every node (`scripts/demo.sh`'s), measured from outside.

Prints the real-time factor (sim seconds per wall second from the goal to the end), each node's CPU
seconds per sim second (its process group's utime + stime from /proc), the lockstep chain of one control
period (the sim's physics step, its publishing, the wait for the command: two transports and the
controller's step and publish; and the whole period), and each node's latency median and p95 against
its period, with how many periods missed it (from the nodes' own /diagnostics in the bag).

    scripts/bench_graph.py [--world doorway] [--known-map] [--realtime] [--out DIR] [mission options]

Any further option goes to the mission (`python -m agile_nav.eval.mission --help`). `--realtime` runs
the graph free (no lockstep, the sim paced to the wall clock) as a robot's computer would.
The mission's `--controller-param` compares controller settings, e.g. `mpc_mode:=inline` against
`mpc_mode:=threaded`.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from agile_nav.eval import mission  # noqa: E402

TICK = os.sysconf("SC_CLK_TCK")
# node, diagnostics prefix, what
LATENCIES = [("controller", "step", "control step (WBC; MPC when due)"), ("controller", "mpc", "MPC solve"),
             ("controller", "mpc_wait", "step waiting for a late MPC plan"),
             ("odometry", "process", "KISS-ICP per scan"), ("mapping", "integrate", "map update per scan"),
             ("mapping", "edf", "map + EDF publication"), ("planner", "cycle", "planning cycle"),
             ("planner", "replan", "replan (search + optimizer)")]


def group_cpu_seconds() -> dict[int, float]:
    """CPU seconds (user + system) per process group, over every live process."""
    out: dict[int, float] = {}
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            with open(f"/proc/{pid}/stat") as f:
                rest = f.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        pgrp, utime, stime = int(rest[2]), int(rest[11]), int(rest[12])
        out[pgrp] = out.get(pgrp, 0.0) + (utime + stime) / TICK
    return out


class MeasuredMission(mission.Mission):
    """The mission, sampling every node's CPU time and the sim time about once a second."""

    samples: list = []  # (wall s, sim s, {node: cpu s})

    def spin(self, seconds: float):
        super().spin(seconds)
        now = time.monotonic()
        if not self.samples or now - self.samples[-1][0] >= 1.0:
            cpu = group_cpu_seconds()
            self.samples.append((now, self.status.sim_time,
                                 {n: cpu.get(p.pid, float("nan")) for n, p in self.procs.items()}))


def pct(v) -> str:
    return "-" if v is None else f"{float(v):8.2f}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--world", default="doorway")
    ap.add_argument("--out", default=None, help="mission output directory (default runs/bench_graph_<world>_<time>)")
    ap.add_argument("--json", default=None, help="also write the figures to this JSON file")
    a, rest = ap.parse_known_args(argv)
    out = Path(a.out or ROOT / "runs" / f"bench_graph_{a.world}_{time.strftime('%Y%m%d_%H%M%S')}")
    controller_params = mission.parse_args(["--world", a.world, *rest]).controller_param  # for the heading
    mission.Mission = MeasuredMission
    t0 = time.monotonic()
    code = mission.main(["--world", a.world, "--out", str(out), *rest])
    wall = time.monotonic() - t0
    s = MeasuredMission.samples
    rep_path = out / "report" / "report.json"
    rep = json.loads(rep_path.read_text()) if rep_path.exists() else {}
    moving = [x for x in s if x[1] > 0]
    figures: dict = {"world": a.world, "mission_exit": code, "mission_wall_s": wall, "success": rep.get("success"),
                     "realtime": "--realtime" in rest, "controller_params": controller_params,
                     "load_average": os.getloadavg()}
    print(f"\n== bench_graph: {a.world} ({'free-running, --realtime' if figures['realtime'] else 'lockstep'}), "
          f"mission {'succeeded' if rep.get('success') else 'FAILED'}, {wall:.0f} s wall, controller "
          f"{' '.join(controller_params) or 'defaults'}, 1-min load average at the end "
          f"{figures['load_average'][0]:.2f} ==")
    if len(moving) >= 2:
        (w0, s0, c0), (w1, s1, c1) = moving[0], moving[-1]
        figures["rtf"] = (s1 - s0) / (w1 - w0)
        figures["cpu_per_sim_s"] = {n: (c1[n] - c0[n]) / (s1 - s0) for n in c1 if n in c0 and s1 > s0}
        print(f"real-time factor {figures['rtf']:.3f} ({s1 - s0:.1f} sim s in {w1 - w0:.1f} wall s)")
        print("CPU seconds per sim second:  " + "  ".join(f"{n} {v:.3f}" for n, v in
                                                         sorted(figures["cpu_per_sim_s"].items(), key=lambda kv: -kv[1])))
        print(f"  total {sum(figures['cpu_per_sim_s'].values()):.3f} (2 cores allow 2.0 at RTF 1)")
    sim, ctl = rep.get("sim") or {}, rep.get("controller") or {}
    print("\nlockstep chain of one control period (wall ms, p50 / p95):")
    chain = [("sim: physics + sensors", sim, "step"), ("sim: publish the state", sim, "publish"),
             ("wait for the command", sim, "wait"), ("  of it, controller step", ctl, "step"),
             ("  of it, controller publish", ctl, "publish"), ("whole period", sim, "period")]
    figures["chain"] = {}
    for label, d, key in chain:
        p50, p95 = d.get(f"{key}_p50_ms"), d.get(f"{key}_p95_ms")
        figures["chain"][label.strip()] = (p50, p95)
        print(f"  {label:30s} {pct(p50)} / {pct(p95)}")
    if all(sim.get(k) is not None for k in ("wait_p50_ms",)) and ctl.get("step_p50_ms") is not None:
        hops = sim["wait_p50_ms"] - ctl["step_p50_ms"] - (ctl.get("publish_p50_ms") or 0.0)
        figures["chain"]["two transports (p50, by difference)"] = hops
        print(f"  {'  two transports (difference)':30s} {hops:8.2f}")
    print("\nlatency against the period (wall ms: p50 / p95, deadline; missed / count):")
    figures["latency"] = {}
    for node, key, what in LATENCIES:
        d = rep.get(node) or {}
        p50, p95, dl = d.get(f"{key}_p50_ms"), d.get(f"{key}_p95_ms"), d.get(f"{key}_deadline_ms")
        missed, count = d.get(f"{key}_missed"), d.get(f"{key}_count")
        figures["latency"][f"{node} {key}"] = {"p50": p50, "p95": p95, "deadline": dl, "missed": missed, "count": count}
        share = f"{missed:.0f} / {count:.0f} ({100 * missed / count:.1f}%)" if missed is not None and count else "-"
        print(f"  {node + ' ' + what:42s} {pct(p50)} / {pct(p95)}   deadline {pct(dl)}   {share}")
    periods, missed = sim.get("control_periods"), sim.get("control_missed")
    if periods:
        figures["control_missed"] = (missed, periods)
        print(f"  sim: control periods without their command in time: {missed:.0f} / {periods:.0f} "
              f"({100 * missed / periods:.2f}%)")
    if a.json:
        Path(a.json).write_text(json.dumps(figures, indent=2, default=str))
    return code


if __name__ == "__main__":
    sys.exit(main())
