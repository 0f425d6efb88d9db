#!/usr/bin/env python3
"""Benchmark (not a test): kinodynamic LazyPRM* search vs OMPL (RRTConnect, RRT*, PRM*) on SE(2) with the same footprint
checker, on the corridor, doorway and forest worlds and on seeded random 12 x 12 m maps (the planner's
local window). Prints success rate, planning time (median, p95) and trajectory duration.

Every path is timed the same way: each segment takes T_ref = max(|dxy| / v_ref, |dyaw| / w_ref) (the
search's own edge durations), OMPL's straight SE(2) segments included. RRTConnect stops at its first
solution (with and without OMPL's simplifier); RRT* and PRM* are anytime and run for --ompl-time.

    .venv/bin/python scripts/bench_search.py [--random 20] [--ompl-time 1.0] [--repeats 5] [--no-ompl]
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

# one BLAS thread (set before numpy is imported): CPU time below is then this thread's, like the wall time
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agile_nav.geometry import angle_diff  # noqa: E402
from agile_nav.planning.footprint import Footprint  # noqa: E402
from agile_nav.gridmap import DistanceField, GridMap  # noqa: E402
from agile_nav.planning.search import KinodynamicSearch, SearchConfig  # noqa: E402
from agile_nav.sim.world import World  # noqa: E402

RES = 0.05


def random_world(seed: int) -> World:
    rng = np.random.default_rng(1000 + seed)
    start = [1.0, float(rng.uniform(1.5, 10.5)), float(rng.uniform(-math.pi, math.pi))]
    goal = [11.0, float(rng.uniform(1.5, 10.5)), float(rng.uniform(-math.pi, math.pi))]
    return World.from_dict({
        "name": f"random{seed}", "bounds": [0.0, 0.0, 12.0, 12.0], "start": start, "goal": goal, "seed": seed,
        "obstacles": [],
        "random": {"count": 22, "region": [1.5, 0.5, 10.5, 11.5], "shapes": ["box", "cylinder"],
                   "box_size": [0.3, 1.5], "cylinder_radius": [0.15, 0.5], "clear_radius": 1.0,
                   "min_gap": 1.0, "min_passage": 1.0},
    })


def problems(args):
    for name in args.worlds:
        yield name, World.load(name)
    for seed in range(args.random):
        yield f"random{seed}", random_world(seed)


def path_duration(states: np.ndarray, cfg: SearchConfig) -> float:
    d = np.diff(states, axis=0)
    dyaw = np.abs(angle_diff(states[1:, 2], states[:-1, 2]))
    return float(np.sum(np.maximum(np.hypot(d[:, 0], d[:, 1]) / cfg.search_v_ref, dyaw / cfg.search_w_ref)))


def run_ours(ks: KinodynamicSearch, world: World, repeats: int):
    wall, cpu, res = [], [], None
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        res = ks.plan(world.start, world.goal)
        wall.append((time.perf_counter() - t0) * 1e3)
        cpu.append((time.process_time() - c0) * 1e3)
    return (res.ok, float(np.median(wall)), res.trajectory.duration if res.ok else math.nan,
            float(np.median(cpu)), res)


def run_ompl(planner_name: str, edf, fp: Footprint, world: World, budget: float, seed: int, simplify=False):
    from ompl import base as ob, geometric as og, util as ou
    ou.setLogLevel(ou.LOG_NONE)
    ou.RNG.setSeed(seed + 1)
    x0, y0, x1, y1 = world.bounds
    space = ob.SE2StateSpace()
    bounds = ob.RealVectorBounds(2)
    bounds.setLow(0, x0); bounds.setHigh(0, x1); bounds.setLow(1, y0); bounds.setHigh(1, y1)
    space.setBounds(bounds)
    ss = og.SimpleSetup(space)
    threshold = fp.outer_radius + fp.margin

    def valid(s) -> bool:  # the search's own checker: cheap EDF screen, then the footprint circles
        x, y, yaw = s.getX(), s.getY(), s.getYaw()
        if edf.lower_bound_at(x, y) >= threshold:
            return True
        return bool(fp.clearance(edf, x, y, yaw)[0] >= fp.margin)

    ss.setStateValidityChecker(valid)
    start, goal = space.allocState(), space.allocState()
    start.setX(world.start[0]); start.setY(world.start[1]); start.setYaw(world.start[2])
    goal.setX(world.goal[0]); goal.setY(world.goal[1]); goal.setYaw(world.goal[2])
    ss.setStartAndGoalStates(start, goal, 1e-6)
    si = ss.getSpaceInformation()
    si.setStateValidityCheckingResolution(0.01 / space.getMaximumExtent())  # about 1 cm between checks
    planner = {"RRTConnect": og.RRTConnect, "RRT*": og.RRTstar, "PRM*": og.PRMstar}[planner_name](si)
    ss.setPlanner(planner)
    t0, c0 = time.perf_counter(), time.process_time()
    status = ss.solve(budget)
    ok = ss.haveExactSolutionPath()
    if ok and simplify:
        ss.simplifySolution()
    ms, cpu_ms = (time.perf_counter() - t0) * 1e3, (time.process_time() - c0) * 1e3
    if not ok:
        return False, ms, math.nan, cpu_ms
    path = ss.getSolutionPath()
    states = np.array([[s.getX(), s.getY(), s.getYaw()] for s in
                       (path.getState(i) for i in range(path.getStateCount()))])
    del status
    return True, ms, path_duration(states, SearchConfig()), cpu_ms


def nanmedian(values) -> float:
    values = [v for v in values if not math.isnan(v)]
    return float(np.median(values)) if values else math.nan


def summarise(rows, label):
    ok = [r for r in rows if r[0]]
    t = np.array([r[1] for r in rows])
    cpu = np.array([r[3] for r in rows])
    return (f"{label:<22} {len(ok):>3}/{len(rows):<3} {np.median(t):>9.1f} {np.percentile(t, 95):>9.1f} "
            f"{np.median(cpu):>9.1f} {np.percentile(cpu, 95):>9.1f} {nanmedian([r[2] for r in ok]):>9.2f}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--worlds", nargs="*", default=["corridor", "doorway", "forest"])
    ap.add_argument("--random", type=int, default=20, help="seeded random 12 x 12 m maps")
    ap.add_argument("--repeats", type=int, default=5, help="timed repeats of our search per problem (median)")
    ap.add_argument("--ompl-time", type=float, default=1.0, help="budget of RRT* / PRM* and the RRTConnect cap (s)")
    ap.add_argument("--no-ompl", action="store_true")
    args = ap.parse_args(argv)

    planners = [] if args.no_ompl else [("RRTConnect", False), ("RRTConnect+simplify", True), ("RRT*", False),
                                        ("PRM*", False)]
    results: dict[str, dict[str, list]] = {}
    fp = Footprint.from_rectangle()
    print(f"{'problem':<11} {'planner':<20} {'ok':>3} {'ms':>8} {'dur s':>7}   (ours: expanded/checked edges)")
    for name, world in problems(args):
        occ, origin = world.rasterize(RES)
        gm = GridMap(occ > 0, RES, origin)
        t0 = time.perf_counter()
        edf = DistanceField.from_gridmap(gm)
        ks = KinodynamicSearch(edf, fp, gm.bounds, SearchConfig())
        build_ms = (time.perf_counter() - t0) * 1e3
        group = name if not name.startswith("random") else "random 12x12"
        ok, ms, dur, cpu, res = run_ours(ks, world, args.repeats)
        results.setdefault(group, {}).setdefault("LazyPRM* (ours)", []).append((ok, ms, dur, cpu))
        print(f"{name:<11} {'LazyPRM* (ours)':<20} {int(ok):>3} {ms:>8.1f} {dur:>7.2f}   cpu {cpu:.1f} ms, "
              f"{res.stats['expanded']}/{res.stats['edges_checked']}, EDF+roadmap {build_ms:.1f} ms"
              + ("" if ok else f", {res.reason}"))
        for i, (pname, simplify) in enumerate(planners):
            base = "RRTConnect" if pname.startswith("RRTConnect") else pname
            budget = args.ompl_time if base != "RRTConnect" else max(args.ompl_time, 5.0)
            seed = sum(map(ord, name)) + i
            ok, ms, dur, cpu = run_ompl(base, edf, fp, world, budget, seed, simplify)
            results[group].setdefault(pname, []).append((ok, ms, dur, cpu))
            print(f"{'':<11} {pname:<20} {int(ok):>3} {ms:>8.1f} {dur:>7.2f}")
        sys.stdout.flush()

    print(f"\nms = wall clock (median of --repeats for ours), cpu = process CPU time (less sensitive "
          f"to other load); dur = trajectory duration (s),\nduration = sum over segments of max(|dxy| / {SearchConfig().search_v_ref}, |dyaw| / "
          f"{SearchConfig().search_w_ref}); RRT*/PRM* time = their {args.ompl_time} s budget")
    print(f"{'group / planner':<22} {'success':>7} {'ms med':>9} {'ms p95':>9} {'cpu med':>9} {'cpu p95':>9} "
          f"{'dur med':>9}  time vs ours  duration vs ours")
    for group, per in results.items():
        print(f"-- {group}")
        ours = per["LazyPRM* (ours)"]
        t_ours = np.median([r[1] for r in ours])
        d_ours = nanmedian([r[2] for r in ours if r[0]])
        for pname, rows in per.items():
            line = summarise(rows, pname)
            t = np.median([r[1] for r in rows])
            d = nanmedian([r[2] for r in rows if r[0]])
            print(f"{line}  {t / t_ours:>10.2f}x {d / d_ours:>12.2f}x")
    sys.stdout.flush()
    os._exit(0)  # skip nanobind's leak report from the OMPL bindings at interpreter shutdown


if __name__ == "__main__":
    sys.exit(main())
