#!/usr/bin/env python3
"""Planning cycle time of the online replanner over a simulated run of a world (default `corridor`).

The map is revealed progressively: every `--map-period` s the cells within `--radius` m (a square window
of that half side around the robot, like the mapping node's local window) become known; the robot
follows the published reference exactly. The replanner runs every 0.1 s of simulated time. Printed:
cycle time (median, p95, max), the local window re-optimization and the replan times, events, the run's
outcome (time, reached, minimum footprint clearance on the true map, max ellipse value), and the ratio
to the baseline measured in the same run: planning the whole way to the goal every cycle (search +
optimizer on the full map, `plan_on_map`).

    .venv/bin/python scripts/bench_planner.py [--world corridor] [--radius 6] [--unknown occupied|free|both]

`--maps-from BAG` replays the maps a mission recorded instead (/map + /edf pairs, as the planner node
reads them, each from its stamp on): the replanner's decisions on what the lidar really saw, without the
sim, e.g. to reproduce a mission's planner failure in seconds.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

# one BLAS thread (set before numpy is imported): CPU time below is then this thread's, like the wall time
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from agile_nav.ellipse import VelocityEllipse  # noqa: E402
from agile_nav.params import config_path, from_dict, read_ros_params  # noqa: E402
from agile_nav.planning.cli import plan_on_map  # noqa: E402
from agile_nav.gridmap import DistanceField, GridMap, MapConfig  # noqa: E402
from agile_nav.planning.reference import state_at  # noqa: E402
from agile_nav.planning.replanner import REACHED, FAILED, RobotState, replanner_from_params  # noqa: E402
from agile_nav.sim.world import World  # noqa: E402


def stats(xs) -> str:
    xs = np.asarray(xs, float)
    if xs.size == 0:
        return "n/a"
    return f"median {np.median(xs):6.1f}  p95 {np.percentile(xs, 95):6.1f}  max {xs.max():6.1f} ms  (n={xs.size})"


def recorded_maps(bag) -> list[tuple[float, GridMap, DistanceField]]:
    """(stamp, map, EDF) of every /map + /edf pair of a mission bag, in stamp order, built as the
    planner node builds them."""
    from agile_nav.bagio import read_bag
    from agile_nav.conversions import edf_from_msg, grid_from_msg, stamp_to_sec
    from agile_nav.planning.pipeline import published_field
    maps, edfs = {}, {}
    for m in read_bag(bag, ["/map", "/edf"]):
        msg = m.decode()
        (maps if m.topic == "/map" else edfs)[stamp_to_sec(msg.header.stamp)] = msg
    out = []
    for t in sorted(set(maps) & set(edfs)):
        grid, values = grid_from_msg(maps[t]), edf_from_msg(edfs[t])
        res = 0.05 if abs(grid.resolution - 0.05) < 1e-6 else grid.resolution
        out.append((t, GridMap(values < 0, res, grid.origin[:2], unknown=grid.data < 0),
                    published_field(values, res, grid.origin[:2])))
    if not out:
        raise SystemExit(f"{bag}: no /map + /edf pairs recorded")
    return out


def run(world: World, params: dict, radius: float, unknown_occupied: bool, map_period: float, t_max: float,
        replay=None, verbose=False):
    occ, origin = world.rasterize(0.05)
    occ = occ > 0
    truth = GridMap(occ, 0.05, origin)
    truth_edf = DistanceField.from_gridmap(truth)
    xs, ys = truth.cell_centers()
    X, Y = np.meshgrid(xs, ys)
    observed = np.zeros_like(occ)
    rp = replanner_from_params(params)
    fp = rp.footprint

    t0 = replay[0][0] if replay else 0.0  # replay: bench time 0 is the first recorded map's stamp
    shown = [-1]

    def reveal(x, y, t=0.0):
        if replay:
            k = max(i for i, (ts, _, _) in enumerate(replay) if ts <= t0 + t + 1e-9)
            if k != shown[0]:
                shown[0] = k
                rp.set_map(replay[k][1], replay[k][2])
            return
        observed[(np.abs(X - x) <= radius) & (np.abs(Y - y) <= radius)] = True
        unknown = ~observed
        known_occ = occ & observed
        rp.set_map(GridMap(known_occ | unknown if unknown_occupied else known_occ, 0.05, origin, unknown))

    robot = RobotState(*world.start)
    reveal(robot.x, robot.y)
    ok, msg = rp.set_goal(*world.goal)
    assert ok, msg
    cyc, win, rep, driven = [], [], [], []
    cyc_cpu, win_cpu, rep_cpu = [], [], []
    t, last_map, out, last_reason = 0.0, 0.0, None, None
    while t <= t_max:
        if t - last_map >= map_period - 1e-9:
            reveal(robot.x, robot.y, t)
            last_map = t
        c0 = time.process_time()
        out = rp.step(t, robot)
        if verbose and out.reason != last_reason:
            print(f"  {t0 + t:7.2f} s  {out.state}: {out.reason}  ({out.stats['cycle_ms']:.0f} ms)")
            last_reason = out.reason
        cyc_cpu.append((time.process_time() - c0) * 1e3)
        cyc.append(out.stats["cycle_ms"])
        if "window_ms" in out.stats:
            win.append(out.stats["window_ms"])
            win_cpu.append(out.stats.get("window_cpu_ms", np.nan))
        if "replan_ms" in out.stats:
            rep.append(out.stats["replan_ms"])
            rep_cpu.append(out.stats.get("replan_cpu_ms", np.nan))
        if out.state == REACHED or (out.state == FAILED and rp.goal is None):
            break
        t = round(t + 0.1, 10)
        if rp.plan is not None:
            # the robot follows the reference exactly; record it densely for the safety figures
            ts = np.linspace(t - 0.1, t, 11)
            p, v = rp.plan.evaluate(ts, 0), rp.plan.evaluate(ts, 1)
            driven.append(np.hstack([p, v]))
            s = state_at(rp.plan, t)
            robot = RobotState(s[0, 0], s[0, 1], s[0, 2], *s[1])
    d = np.vstack(driven) if driven else np.zeros((1, 6))
    clear = fp.clearance(truth_edf, d[:, 0], d[:, 1], d[:, 2])
    ell = VelocityEllipse(rp.nto_cfg.nto_v_mx, rp.nto_cfg.nto_v_my).value_world(d[:, 3], d[:, 4], d[:, 2])
    return {"cycle": cyc, "window": win, "replan": rep, "cycle_cpu": cyc_cpu, "window_cpu": win_cpu,
            "replan_cpu": rep_cpu, "state": out.state, "reason": out.reason, "t": t,
            "min_clear": float(clear.min()), "max_ellipse": float(ell.max()), "counts": out.stats}


def baseline(world: World, params: dict, n: int = 3) -> list[float]:
    """Whole-way plan (search + optimizer on the full, known map) from the start: ms per call."""
    occ, origin = world.rasterize(0.05)
    gm = GridMap(occ > 0, 0.05, origin)
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        res = plan_on_map(gm, world.start, world.goal, params)
        times.append((time.perf_counter() - t0) * 1e3)
        assert res["ok"], res["reason"]
    return times


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--world", default="corridor")
    ap.add_argument("--radius", type=float, default=6.0, help="perception radius (half side of the window, m)")
    ap.add_argument("--unknown", choices=("occupied", "free", "both", "config"), default="config",
                    help="unknown cells in the planning map (default: map_unknown_is_occupied of planner.yaml)")
    ap.add_argument("--map-period", type=float, default=0.5, help="map update period (s), 2 Hz like the mapping node")
    ap.add_argument("--t-max", type=float, default=90.0, help="simulated time limit (s)")
    ap.add_argument("--params", default=str(config_path("planner")))
    ap.add_argument("--maps-from", metavar="BAG", help="replay a mission bag's /map + /edf instead of revealing the world")
    ap.add_argument("--events", action="store_true", help="print every change of the replanner's state or reason")
    args = ap.parse_args()
    params = read_ros_params(args.params, "planner")
    world = World.load(args.world)
    modes = {"occupied": [True], "free": [False], "both": [True, False],
             "config": [from_dict(MapConfig, params, strict=False).map_unknown_is_occupied]}[args.unknown]
    replay = recorded_maps(args.maps_from) if args.maps_from else None
    if replay:
        modes = [True]
        args.map_period = 0.1
        print(f"replaying {len(replay)} maps of {args.maps_from} ({replay[0][0]:.2f}-{replay[-1][0]:.2f} s)")
    base = baseline(world, params)
    print(f"world {world.name}: start {world.start} goal {world.goal}, perception radius {args.radius} m, "
          f"map every {args.map_period} s")
    print(f"baseline, whole-way plan every cycle (plan_on_map): {stats(base)}")
    for unknown_occupied in modes:
        r = run(world, params, args.radius, unknown_occupied, args.map_period, args.t_max, replay, args.events)
        c = r["counts"]
        print(f"\nunknown cells {'occupied (frontier targets)' if unknown_occupied else 'free (optimistic)'}:")
        print(f"  cycle time        {stats(r['cycle'])}")
        print(f"  window re-opt     {stats(r['window'])}")
        print(f"  replan            {stats(r['replan'])}")
        print(f"  cycle CPU         {stats(r['cycle_cpu'])}")
        print(f"  window re-opt CPU {stats(r['window_cpu'])}")
        print(f"  replan CPU        {stats(r['replan_cpu'])}")
        print(f"  events: plans {c['plans']}, collision replans {c['replans_collision']}, horizon replans "
              f"{c['replans_horizon']}, drift {c['replans_drift']}, windows {c['windows']} "
              f"(rejected {c['windows_rejected']}), brakes {c['brakes']}, failed plans {c['failed_plans']}")
        print(f"  outcome: {r['state']} at t = {r['t']:.1f} s ({r['reason']}); min clearance on the true map "
              f"{r['min_clear']:.3f} m; max ellipse {r['max_ellipse']:.3f}")
        p95 = np.percentile(r["cycle"], 95)
        w95 = np.percentile(r["window"], 95) if r["window"] else np.inf
        print(f"  ratio p95 cycle / baseline median: {p95 / np.median(base):.3f}; targets (wall): cycle p95 < 100 ms "
              f"({'met' if p95 < 100 else 'NOT met'}), window p95 < 30 ms ({'met' if w95 < 30 else 'NOT met'})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
