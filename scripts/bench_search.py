#!/usr/bin/env python3
"""Benchmark (not a test): kinodynamic LazyPRM* search vs OMPL (RRTConnect; RRT*, PRM* with --anytime) on SE(2) with
the same footprint checker, on the corridor, doorway and forest worlds, on a generated suite of 42 maps
(`--suite`, default: 10 doors 0.5-0.8 m in walls at any angle, 10 rows of 3-4 rooms with offset doors
0.55-0.8 m, 10 cave-like fields with 0.6 m passages, 8 dense 30 x 8 m corridors, 4 impassable maps) and
on seeded random 12 x 12 m maps (`--random N`, the planner's local window). Prints success rate,
planning time (median, p95) and trajectory duration.

Every path is timed the same way: each segment takes T_ref = max(|dxy| / v_ref, |dyaw| / w_ref) (the
search's own edge durations), OMPL's straight SE(2) segments included. RRTConnect stops at its first
solution (with and without OMPL's simplifier); RRT* and PRM* are anytime and run for --ompl-time.

    .venv/bin/python scripts/bench_search.py [--no-suite] [--random 20] [--ompl-time 5.0] [--repeats 5] [--no-ompl]
        [--anytime] [--only door]

OMPL's validity checker is the search's own rule compiled: the EDF lower-bound screen in Python, then
`kernels._pose_free` (the footprint circles against the bilinear EDF), states every ~1 cm.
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
from agile_nav.planning import kernels  # noqa: E402
from agile_nav.planning.search import KinodynamicSearch, SearchConfig  # noqa: E402
from agile_nav.sim.world import World  # noqa: E402

RES = 0.05


# ---- the generated suite ------------------------------------------------------------------------

def _walls_box(x0, y0, x1, y1, t=0.1):
    return [{"type": "wall", "from": a, "to": b, "thickness": t} for a, b in
            (([x0, y0], [x1, y0]), ([x0, y1], [x1, y1]), ([x0, y0], [x0, y1]), ([x1, y0], [x1, y1]))]

def door_world(seed, width=None, closed=False):
    rng = np.random.default_rng(2000 + seed)
    w = float(rng.uniform(0.5, 0.8)) if width is None else width
    ang = float(rng.uniform(-1.0, 1.0))  # wall direction relative to +y
    c = np.array([6.0, 4.0]) + rng.uniform(-0.5, 0.5, 2)
    d = np.array([math.sin(ang), math.cos(ang)])
    s = float(rng.uniform(-1.5, 1.5))
    th = float(rng.uniform(0.1, 0.2))
    obs = _walls_box(0.05, 0.05, 11.95, 7.95)
    if closed:
        obs.append({"type": "wall", "from": (c - 12 * d).tolist(), "to": (c + 12 * d).tolist(), "thickness": th})
    else:
        a, b = c + (s - w / 2 - th / 2) * d, c + (s + w / 2 + th / 2) * d  # wall() extends ends by th/2
        obs.append({"type": "wall", "from": (c - 12 * d).tolist(), "to": a.tolist(), "thickness": th})
        obs.append({"type": "wall", "from": b.tolist(), "to": (c + 12 * d).tolist(), "thickness": th})
    start = [1.2, float(rng.uniform(1.5, 6.5)), float(rng.uniform(-math.pi, math.pi))]
    goal = [10.8, float(rng.uniform(1.5, 6.5)), float(rng.uniform(-math.pi, math.pi))]
    return World.from_dict({"name": f"door{seed}" + ("_closed" if closed else f"_{w:.2f}"), "bounds": [0, 0, 12, 8],
                            "start": start, "goal": goal, "obstacles": obs})

def rooms_world(seed, last_width=None):
    rng = np.random.default_rng(3000 + seed)
    n = int(rng.integers(3, 5))
    L, H = 4.0, 6.0
    obs = _walls_box(0.05, 0.05, n * L - 0.05, H - 0.05)
    widths = []
    for k in range(1, n):
        x = k * L
        w = float(rng.uniform(0.55, 0.8))
        if last_width is not None and k == n - 1:
            w = last_width
        widths.append(w)
        yc = float(rng.uniform(0.8, 2.2)) if k % 2 else float(rng.uniform(3.8, 5.2))
        obs.append({"type": "wall", "from": [x, 0.0], "to": [x, yc - w / 2 - 0.05]})
        obs.append({"type": "wall", "from": [x, yc + w / 2 + 0.05], "to": [x, H]})
    start = [1.0, float(rng.uniform(1.0, 5.0)), float(rng.uniform(-math.pi, math.pi))]
    goal = [n * L - 1.0, float(rng.uniform(1.0, 5.0)), float(rng.uniform(-math.pi, math.pi))]
    name = f"rooms{seed}_{n}x" + ("" if last_width is None else f"_last{last_width:.2f}")
    return World.from_dict({"name": name, "bounds": [0, 0, n * L, H], "start": start, "goal": goal, "obstacles": obs})

def cave_world(seed, passage=0.6):
    rng = np.random.default_rng(4000 + seed)
    start = [1.0, float(rng.uniform(1.5, 10.5)), float(rng.uniform(-math.pi, math.pi))]
    goal = [11.0, float(rng.uniform(1.5, 10.5)), float(rng.uniform(-math.pi, math.pi))]
    return World.from_dict({"name": f"cave{seed}", "bounds": [0, 0, 12, 12], "start": start, "goal": goal,
                            "seed": seed, "obstacles": _walls_box(0.05, 0.05, 11.95, 11.95),
                            "random": {"count": 90, "region": [1.0, 0.3, 11.0, 11.7], "shapes": ["box", "cylinder"],
                                       "box_size": [0.4, 1.8], "cylinder_radius": [0.3, 0.8], "clear_radius": 0.6,
                                       "min_gap": passage, "min_passage": passage, "resolution": 0.05,
                                       "max_tries": 1500}})

def clutter_world(seed, count=85):
    rng = np.random.default_rng(5000 + seed)
    start = [1.0, float(rng.uniform(-3, 3)), 0.0]
    goal = [29.0, float(rng.uniform(-3, 3)), 0.0]
    return World.from_dict({"name": f"clutter{seed}", "bounds": [-0.5, -4.5, 30.5, 4.5], "start": start, "goal": goal,
                            "seed": seed, "obstacles": _walls_box(-0.05, -4.05, 30.05, 4.05),
                            "random": {"count": count, "region": [2.0, -3.8, 28.0, 3.8], "shapes": ["box", "cylinder"],
                                       "box_size": [0.3, 1.4], "cylinder_radius": [0.15, 0.5], "clear_radius": 1.0,
                                       "min_gap": 0.7, "min_passage": 0.8, "resolution": 0.1, "max_tries": 1500}})

def cave_trapped(seed):
    w = cave_world(seed)
    d = w.to_dict()
    sx, sy = w.start[:2]
    # a closed ring of walls around the start
    d["obstacles"] += _walls_box(sx - 0.6, sy - 0.6, sx + 0.6, sy + 0.6, 0.1)
    d["name"] = f"cave{seed}_trapped"
    return World.from_dict(d)

def suite_maps():
    out = []
    for s in range(10):
        out.append(("door", True, door_world(s)))
    for s in range(10):
        out.append(("rooms", True, rooms_world(s)))
    for s in range(10):
        out.append(("cave", True, cave_world(s)))
    for s in range(8):
        out.append(("clutter", True, clutter_world(s)))
    out.append(("impassable", False, door_world(90, closed=True)))
    out.append(("impassable", False, door_world(91, width=0.35)))
    out.append(("impassable", False, rooms_world(92, last_width=0.3)))
    out.append(("impassable", False, cave_trapped(93)))
    return out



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
    """(name, group, passable, world)."""
    for name in args.worlds:
        yield name, name, True, World.load(name)
    if args.suite:
        for group, passable, world in suite_maps():
            yield world.name, group, passable, world
    for seed in range(args.random):
        yield f"random{seed}", "random 12x12", True, random_world(seed)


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


def ours_label(res) -> str:
    st = res.stats
    stage = st.get("stage", "grid")
    if stage == "guided":
        gt = st.get("grid_try", {})
        return (f"guided ({gt.get('reason')} on the grid after {gt.get('ms', 0):.0f} ms; guide {st.get('guide_ms', 0):.0f} ms, "
                f"{st.get('rounds')} round(s), {st.get('roadmap_states')} states)")
    return stage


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

    tab = kernels.EdfTables(edf, fp)
    pose_free = kernels._pose_free
    args = (tab.values, tab.lower_pad, tab.scalars, tab.ints, tab.circles, tab.need, tab.outer_need)

    def valid(s) -> bool:  # the search's own checker: cheap EDF screen, then the footprint circles
        x, y, yaw = s.getX(), s.getY(), s.getYaw()
        if edf.lower_bound_at(x, y) >= threshold:
            return True
        return pose_free(x, y, yaw, *args)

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
    ap.add_argument("--no-suite", dest="suite", action="store_false", help="skip the generated 42-map suite")
    ap.add_argument("--random", type=int, default=0, help="seeded random 12 x 12 m maps")
    ap.add_argument("--repeats", type=int, default=5, help="timed repeats of our search per problem (median)")
    ap.add_argument("--ompl-time", type=float, default=5.0, help="RRTConnect's cap and the RRT* / PRM* budget (s)")
    ap.add_argument("--no-ompl", action="store_true")
    ap.add_argument("--anytime", action="store_true", help="also run RRT* and PRM* for --ompl-time each")
    ap.add_argument("--only", default="", help="only problems whose name contains this")
    ap.add_argument("--also-footprint", nargs=3, type=float, metavar=("LENGTH", "WIDTH", "CIRCLES"),
                    help="also run our search with this footprint rectangle on every problem, in the same run "
                         "(e.g. 0.5 0.3 3, the footprint before it covered the legs)")
    args = ap.parse_args(argv)

    planners = [] if args.no_ompl else [("RRTConnect", False), ("RRTConnect+simplify", True)]
    if args.anytime and not args.no_ompl:
        planners += [("RRT*", False), ("PRM*", False)]
    kernels.warm_up()
    results: dict[str, dict[str, list]] = {}
    pairs = []  # (group, passable, ours row, RRTConnect row)
    fp = Footprint.from_rectangle()
    print(f"{'problem':<20} {'planner':<20} {'ok':>3} {'ms':>8} {'cpu':>8} {'dur s':>7}   (ours: first call incl. map build; stage)")
    for name, group, passable, world in problems(args):
        if args.only and args.only not in name:
            continue
        occ, origin = world.rasterize(RES)
        gm = GridMap(occ > 0, RES, origin)
        t0, c0 = time.perf_counter(), time.process_time()
        edf = DistanceField.from_gridmap(gm)
        ks = KinodynamicSearch(edf, fp, gm.bounds, SearchConfig())
        first = ks.plan(world.start, world.goal)
        first_ms, first_cpu = (time.perf_counter() - t0) * 1e3, (time.process_time() - c0) * 1e3
        ok, ms, dur, cpu, res = run_ours(ks, world, args.repeats)
        row = (ok, ms, dur, cpu, res.reason, first_ms, first_cpu)
        results.setdefault(group, {}).setdefault("LazyPRM* (ours)", []).append(row)
        print(f"{name:<20} {'LazyPRM* (ours)':<20} {int(ok):>3} {ms:>8.1f} {cpu:>8.1f} {dur:>7.2f}   "
              f"first {first_ms:.1f} ms ({first_cpu:.1f} cpu), {res.reason}, {ours_label(res)}")
        if args.also_footprint:
            length, width, circles = args.also_footprint
            alt = Footprint.from_rectangle(length, width, int(circles))
            a_ok, a_ms, a_dur, a_cpu, a_res = run_ours(KinodynamicSearch(edf, alt, gm.bounds, SearchConfig()), world,
                                                       args.repeats)
            alt_name = f"ours, {length:g} x {width:g}/{int(circles)}"
            results[group].setdefault(alt_name, []).append((a_ok, a_ms, a_dur, a_cpu))
            print(f"{'':<20} {alt_name:<20} {int(a_ok):>3} {a_ms:>8.1f} {a_cpu:>8.1f} {a_dur:>7.2f}   {a_res.reason}")
        rrtc = None
        for i, (pname, simplify) in enumerate(planners):
            base = "RRTConnect" if pname.startswith("RRTConnect") else pname
            seed = sum(map(ord, name)) + i
            o_ok, o_ms, o_dur, o_cpu = run_ompl(base, edf, fp, world, args.ompl_time, seed, simplify)
            results[group].setdefault(pname, []).append((o_ok, o_ms, o_dur, o_cpu))
            if pname == "RRTConnect":
                rrtc = (o_ok, o_ms, o_dur, o_cpu)
            print(f"{'':<20} {pname:<20} {int(o_ok):>3} {o_ms:>8.1f} {o_cpu:>8.1f} {o_dur:>7.2f}")
        pairs.append((group, passable, row, rrtc))
        sys.stdout.flush()

    print(f"\nms = wall clock (median of --repeats for ours), cpu = process CPU time (less sensitive "
          f"to other load); dur = trajectory duration (s),\nduration = sum over segments of max(|dxy| / {SearchConfig().search_v_ref}, |dyaw| / "
          f"{SearchConfig().search_w_ref}); RRTConnect stops at its first solution or after {args.ompl_time} s")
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
    suite = [p for p in pairs if p[0] in ("door", "rooms", "cave", "clutter", "impassable")]
    if suite:
        pas = [p for p in suite if p[1]]
        imp = [p for p in suite if not p[1]]
        print(f"\n== suite: {len(pas)} passable + {len(imp)} impassable maps")
        ours_ok = sum(p[2][0] for p in pas)
        line = f"passable, ours: {ours_ok}/{len(pas)} solved"
        if pas and pas[0][3] is not None:
            r_ok = sum(p[3][0] for p in pas)
            ot = np.array([p[2][1] for p in pas]); oc = np.array([p[2][3] for p in pas])
            rt = np.array([p[3][1] for p in pas]); rc = np.array([p[3][3] for p in pas])
            line += (f"; RRTConnect {r_ok}/{len(pas)}\n  search ms  median / p95: ours {np.median(ot):.1f} / "
                     f"{np.percentile(ot, 95):.1f}, RRTConnect {np.median(rt):.1f} / {np.percentile(rt, 95):.1f} "
                     f"(failures count at their {args.ompl_time} s cap)"
                     f"\n  search cpu median / p95: ours {np.median(oc):.1f} / {np.percentile(oc, 95):.1f}, RRTConnect "
                     f"{np.median(rc):.1f} / {np.percentile(rc, 95):.1f}")
            both = [(p[2][2], p[3][2]) for p in pas if p[2][0] and p[3][0]]
            if both:
                ratio = np.array([a / b for a, b in both])
                line += (f"\n  duration ours / RRTConnect on the {len(both)} maps both solve: median {np.median(ratio):.2f}, "
                         f"max {ratio.max():.2f}; ours no longer on {int(np.sum(ratio <= 1.0))}/{len(both)}")
        print(line)
        if imp:
            reasons = sorted({p[2][4] for p in imp})
            print(f"impassable, ours: answers {reasons}; plan ms max {max(p[2][1] for p in imp):.1f}, first call incl. "
                  f"EDF + roadmap + precheck build max {max(p[2][5] for p in imp):.1f} ms"
                  + (f"; RRTConnect solved {sum(p[3][0] for p in imp)}/{len(imp)}" if imp[0][3] is not None else ""))
    sys.stdout.flush()
    os._exit(0)  # skip nanobind's leak report from the OMPL bindings at interpreter shutdown


if __name__ == "__main__":
    sys.exit(main())
