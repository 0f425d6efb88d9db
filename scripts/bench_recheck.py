#!/usr/bin/env python3
"""Benchmark (not a test): the search with and without `search_grid_recheck`, in one run, against OMPL RRTConnect:
the 38 passable maps of scripts/bench_search.py's suite and 30 seeded random 12 x 12 m maps (not tuned on).
CPU ms are the median of 3 warm calls.  .venv/bin/python scripts/bench_recheck.py"""
import sys, time, numpy as np
sys.path.insert(0, __import__("os").path.dirname(__file__))
import bench_search as bs
from agile_nav.planning.search import KinodynamicSearch, SearchConfig
from agile_nav.planning.footprint import Footprint
from agile_nav.gridmap import GridMap, DistanceField
from agile_nav.planning import kernels
kernels.warm_up()
fp = Footprint.from_rectangle()
groups = {"suite": [w for g, p, w in bs.suite_maps() if p], "random (untuned)": [bs.random_world(s) for s in range(30)]}
for gname, worlds in groups.items():
    rows = []
    for w in worlds:
        occ, origin = w.rasterize(bs.RES); gm = GridMap(occ > 0, bs.RES, origin); edf = DistanceField.from_gridmap(gm)
        r = {}
        for rc in (0.0, 1.0):
            ks = KinodynamicSearch(edf, fp, gm.bounds, SearchConfig(search_grid_recheck=rc))
            ks.plan(w.start, w.goal)
            ms = []
            for _ in range(3):
                t = time.process_time(); res = ks.plan(w.start, w.goal); ms.append((time.process_time() - t) * 1e3)
            r[rc] = (res.ok, float(np.median(ms)), res.trajectory.duration if res.ok else np.nan)
        o_ok, o_ms, o_dur, _ = bs.run_ompl("RRTConnect", edf, fp, w, 5.0, 0)
        rows.append((w.name, r[0.0], r[1.0], (o_ok, o_ms, o_dur)))
    a = np.array([[x[1][1], x[2][1], x[3][1], x[1][2], x[2][2], x[3][2], x[1][0], x[2][0], x[3][0]] for x in rows], float)
    print(f"== {gname}: {len(rows)} maps; solved off/on/RRTC {int(a[:,6].sum())}/{int(a[:,7].sum())}/{int(a[:,8].sum())}")
    print(f"  cpu ms median/p95: recheck off {np.median(a[:,0]):.1f}/{np.percentile(a[:,0],95):.1f}, on {np.median(a[:,1]):.1f}/{np.percentile(a[:,1],95):.1f}, RRTConnect {np.median(a[:,2]):.1f}/{np.percentile(a[:,2],95):.1f}")
    ok = np.isfinite(a[:,3]) & np.isfinite(a[:,4]) & np.isfinite(a[:,5])
    print(f"  duration / RRTConnect: off median {np.median(a[ok,3]/a[ok,5]):.2f} max {np.max(a[ok,3]/a[ok,5]):.2f} (longer on {int((a[ok,3]>a[ok,5]+1e-9).sum())}), on median {np.median(a[ok,4]/a[ok,5]):.2f} max {np.max(a[ok,4]/a[ok,5]):.2f} (longer on {int((a[ok,4]>a[ok,5]+1e-9).sum())})")
    ch = [(x[0], round(x[1][2],2), round(x[2][2],2)) for x in rows if abs(x[1][2]-x[2][2]) > 1e-9]
    print(f"  changed by the recheck: {len(ch)}: {ch}")
