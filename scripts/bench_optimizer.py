#!/usr/bin/env python3
"""Benchmark of the NTO (not a test): whole-trajectory optimize time next to the search time on the
corridor / doorway / forest worlds, the 5-segment local window of the 10 Hz loop, and the solver
comparison (hand-written L-BFGS vs nlopt LD_MMA (the paper's), nlopt LD_LBFGS, scipy L-BFGS-B).

    .venv/bin/python scripts/bench_optimizer.py [--repeats 5] [--windows 20] [--worlds corridor doorway forest]

Targets (issue 5): local window < 30 ms, whole corridor < 500 ms on this 2-core machine.
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

# one BLAS thread: the small matrices here gain nothing from threads, and on 2 shared cores OpenBLAS
# threads made scipy's L-BFGS-B 7x slower (set before numpy is imported)
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

from agile_nav.planning.footprint import Footprint  # noqa: E402
from agile_nav.gridmap import DistanceField, GridMap  # noqa: E402
from agile_nav.planning.optimizer import SOLVERS, OptimizerConfig, optimize, reoptimize_window  # noqa: E402
from agile_nav.planning.search import KinodynamicSearch, SearchConfig  # noqa: E402
from agile_nav.sim.world import World  # noqa: E402

# search speeds: the paper's corridor simulation (v_ref 1.5, w_ref 1.0) and Fig. 6 for the doorway
SEARCH = {"corridor": SearchConfig(search_v_ref=1.5, search_w_ref=1.0),
          "doorway": SearchConfig(search_v_ref=0.8, search_w_ref=1.2),
          "forest": SearchConfig(search_v_ref=1.2, search_w_ref=1.2)}


def setup(name):
    w = World.load(name)
    occ, origin = w.rasterize(0.05)
    gm = GridMap(occ.astype(bool), 0.05, origin)
    edf = DistanceField.from_gridmap(gm)
    fp = Footprint.from_rectangle()
    return w, gm, edf, fp, KinodynamicSearch(edf, fp, gm.bounds, SEARCH.get(name, SearchConfig()))


def stats_ms(xs):
    xs = np.asarray(xs, float)
    return float(np.median(xs)), float(np.percentile(xs, 95))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--windows", type=int, default=20, help="window re-optimizations along the corridor")
    ap.add_argument("--worlds", nargs="+", default=["corridor", "doorway", "forest"])
    ap.add_argument("--no-solvers", action="store_true", help="skip the solver comparison")
    args = ap.parse_args(argv)
    cfg = OptimizerConfig()
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; OPENBLAS_NUM_THREADS="
          f"{os.environ.get('OPENBLAS_NUM_THREADS')}")
    envs = {name: setup(name) for name in args.worlds}

    print("== whole trajectory: search then optimize (default solver %s, %d iterations max) ==" %
          (cfg.nto_solver, cfg.nto_max_iterations))
    print(f"{'world':<9} {'segs':>4} {'search ms med/p95':>18} {'optimize ms med/p95':>20} {'cpu ms med':>10} "
          f"{'opt/search':>10} {'KD-T s':>7} {'NO-T s':>7} {'ellipse':>7} {'clear m':>7} feasible")
    results = {}
    for name, (w, gm, edf, fp, search) in envs.items():
        s_ms, o_ms, o_cpu = [], [], []
        for _ in range(args.repeats):
            t0 = time.perf_counter(); sr = search.plan(w.start, w.goal); s_ms.append((time.perf_counter() - t0) * 1e3)
            if not sr.ok:
                break
            t0, c0 = time.perf_counter(), time.process_time()
            res = optimize(sr, edf, fp, cfg)
            o_ms.append((time.perf_counter() - t0) * 1e3); o_cpu.append((time.process_time() - c0) * 1e3)
        if not sr.ok:
            print(f"{name:<9} search failed: {sr.reason}")
            continue
        results[name] = (sr, res)
        sm, sp = stats_ms(s_ms); om, op = stats_ms(o_ms)
        print(f"{name:<9} {len(sr.times) - 1:>4} {sm:>8.1f} / {sp:>6.1f} {om:>9.1f} / {op:>7.1f} "
              f"{np.median(o_cpu):>10.1f} {om / sm:>10.2f} "
              f"{sr.times[-1]:>7.2f} {res.feasibility.duration_s:>7.2f} {res.feasibility.max_ellipse:>7.3f} "
              f"{res.feasibility.min_clearance_m:>7.3f} {res.ok}")

    if "corridor" in results:
        sr, res = results["corridor"]
        _, _, edf, fp, _ = envs["corridor"]
        traj = res.trajectory
        print(f"\n== local window: {cfg.nto_window_segments} segments, start state (p, v, a, j) fixed, "
              f"{cfg.nto_window_max_iterations} iterations max, along the optimized corridor ==")
        ms, cpu, oks = [], [], []
        for t_now in np.linspace(0.2, traj.duration - 1.0, args.windows):
            c0 = time.process_time()
            r = reoptimize_window(traj, t_now, edf, fp, cfg)
            cpu.append((time.process_time() - c0) * 1e3)
            ms.append(r.stats.get("optimize_ms", np.nan)); oks.append(r.ok)
        m, p = stats_ms(ms)
        cm, cp = stats_ms(cpu)
        print(f"window wall ms median {m:.1f}, p95 {p:.1f}, max {np.max(ms):.1f} (target < 30); cpu ms median {cm:.1f}, "
              f"p95 {cp:.1f}; feasible {sum(oks)}/{len(oks)}; whole-corridor search {sr.stats['search_ms']:.1f} ms")

    if not args.no_solvers:
        print("\n== solvers: same problem, same initial guess (the search result), same iteration budget ==")
        print(f"{'world':<9} {'solver':<13} {'ms':>7} {'x MMA':>6} {'iters':>6} {'evals':>6} {'cost':>9} "
              f"{'NO-T s':>7} {'ellipse':>7} {'repairs':>7} feasible")
        for name, (sr, _) in results.items():
            _, _, edf, fp, _ = envs[name]
            rows = {}
            for solver in SOLVERS:
                c = dataclasses.replace(cfg, nto_solver=solver)
                times = []
                for _ in range(max(1, args.repeats // 2)):
                    t0 = time.perf_counter(); r = optimize(sr, edf, fp, c); times.append((time.perf_counter() - t0) * 1e3)
                rows[solver] = (float(np.median(times)), r)
            base = rows["nlopt_mma"][0]
            for solver, (ms_, r) in rows.items():
                print(f"{name:<9} {solver:<13} {ms_:>7.1f} {ms_ / base:>6.2f} {r.stats['iterations']:>6} "
                      f"{r.stats['evaluations']:>6} {r.stats['cost']:>9.1f} {r.feasibility.duration_s:>7.2f} "
                      f"{r.feasibility.max_ellipse:>7.3f} {len(r.stats['repairs']):>7} {r.ok}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
