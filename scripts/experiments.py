#!/usr/bin/env python3
"""The paper's experiments through the whole ROS graph: the corridor mission (Table I: v_ref 1.5 m/s,
w_ref 1.0 rad/s) and the doorway mission (Fig. 6 parameters) for NO-T, KD-T and NOY-T, with one
comparison table beside the paper's own numbers. The corridor is driven on the mapping node's map (6 m perception, unknown
space = obstacle), and so are the doorway missions on estimated state; the doorway's ground-truth row
gets the world's map (`--known-map`), as Fig. 6 is about tracking a planned trajectory through the door
(a known map needs a localiser to put the /odom pose on it, which agile_nav does not have: KISS-ICP's
drift by the door, ~0.1 m, is twice the door's clearance). Beside them, on the mapping node's map: `clutter` (a
30 x 8 m corridor as dense as the paper's, Table I's parameters), `rooms` and `narrow_door` (office
doors of 0.55-0.8 m, the planner's defaults). The table and figures go into `docs/experiments/`
and, between the markers `<!-- experiments:begin -->` / `<!-- experiments:end -->`, into README.md.

    scripts/experiments.py [--only WORLD | --rows WORLD/METHOD ...] [--timeout SIM_S] [--no-readme]

Rows "-id" use the limits `identify` measured on our robot (docs/identify/identified.yaml, issue 18)
beside the hand-set ones. Every row navigates on KISS-ICP /odom with the controller on its leg + IMU
estimate (what a robot knows); "-gt" rows use the sim's ground truth for both, for comparison.
"""
from __future__ import annotations

import argparse
import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

from agile_nav.eval.report import format_value
from agile_nav.params import config_path, from_dict, read_ros_params
from agile_nav.planning.footprint import Footprint, FootprintConfig
from agile_nav.planning.optimizer import OptimizerConfig
from agile_nav.gridmap import GridMap
from agile_nav.planning.search import KinodynamicSearch, SearchConfig
from agile_nav.sim.world import World

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "experiments"

PAPER = {
    ("corridor", "full"): dict(time_s=40.1, v_ave_mps=1.0024, w_ave_radps=0.5673, v_max_mps=1.6819,
                               w_max_radps=3.0731),
    ("corridor", "baseline"): dict(time_s=111.1, v_ave_mps=0.2468, w_ave_radps=0.0905, v_max_mps=0.6012,
                                   w_max_radps=0.7785),
    ("doorway", "full"): dict(time_s=12.0),
    ("doorway", "search-only"): dict(time_s=21.26),
    ("doorway", "no-yaw"): dict(note="falls (paper)"),
}
LABEL = {"full": "NO-T (proposed)", "search-only": "KD-T (search only)", "no-yaw": "NOY-T (no yaw)",
         "full-gt": "NO-T, ground truth (navigation and controller; doorway: known map)",
         "full-id": "NO-T, identified limits (docs/identify/identified.yaml)"}
# navigation on /odom, the controller on its leg + IMU estimate; "-gt" runs are the ablation on the sim's state
# "-id" runs plan and control with the limits `identify` measured (issue 18) instead of the hand-set ones
RUNS = [("corridor", "full"), ("corridor", "full-id"), ("corridor", "full-gt"), ("clutter", "full"),
        ("clutter", "full-id"), ("clutter", "full-gt"), ("doorway", "full"), ("doorway", "full-id"),
        ("doorway", "full-gt"), ("doorway", "search-only"), ("doorway", "no-yaw"), ("rooms", "full"),
        ("rooms", "full-gt"), ("narrow_door", "full"), ("narrow_door", "full-gt")]
IDENTIFIED = ROOT / "docs" / "identify" / "identified.yaml"
# on the mapping node's map like the corridor: clutter (Table I's parameters: a corridor as dense as the
# paper's), rooms and narrow_door (the planner's defaults: office doors of 0.55-0.8 m)
MAPPED = ("corridor", "clutter", "rooms", "narrow_door")
# Table I: v_ref 1.5 m/s, w_ref 1.0 rad/s; the per-axis speed bound of the NTO follows v_ref
CORRIDOR_PARAMS = ["search_v_ref:=1.5", "search_w_ref:=1.0", "nto_v_max:=1.5"]
# Fig. 6: v_ref 0.8 m/s, w_ref 1.2 rad/s; v_mx 2.4, v_my 1.2, v_max 1.2, w_max 1.8, a_max 1.6 and
# w_dot_max 2.4 are config/planner.yaml's defaults already
DOORWAY_PARAMS = ["search_v_ref:=0.8", "search_w_ref:=1.2"]


def run(world: str, planner: str, timeout: float, known_map: bool, extra: list[str]) -> dict:
    out = OUT / f"{world}_{planner}"
    if out.exists():
        shutil.rmtree(out)
    mode = planner.removesuffix("-gt").removesuffix("-id")
    # what a robot knows (the demo's default): navigation on KISS-ICP /odom, the controller on its leg + IMU
    # estimate; "-gt" rows use the sim's ground truth for both
    nav, state = ("ground_truth", "ground_truth") if planner.endswith("-gt") else ("odometry", "estimator")
    # hand-set rows never pick up a config/identified.yaml a user may have written
    overlay = str(IDENTIFIED) if planner.endswith("-id") else "none"
    cmd = [str(ROOT / "scripts/demo.sh"), "--world", world, "--planner", mode, "--state-source", nav, "--controller-state", state, "--timeout",
           str(timeout), "--out", str(out), "--overlay", overlay, *extra]
    if world in ("corridor", "clutter"):
        cmd += ["--planner-param", *CORRIDOR_PARAMS]
    elif world in MAPPED:
        pass
    else:
        cmd += ["--planner-param", *DOORWAY_PARAMS]
        # Fig. 6 is about tracking a planned trajectory through the door: a known map, where the pose is
        # the map's (ground truth); on /odom, the mapping node's map, which moves with the odometry's drift
        if known_map and nav == "ground_truth":
            cmd += ["--known-map"]
    print("$", " ".join(cmd), flush=True)
    r = subprocess.run(cmd)
    rep = out / "report" / "report.json"
    m = json.loads(rep.read_text()) if rep.exists() else {"note": "no report"}
    m["exit_code"] = r.returncode
    return m


def fmt(v, nd=2):
    return format_value(v, f".{nd}f")


def table(results: dict) -> str:
    cols = ["time_s", "v_ave_mps", "w_ave_radps", "v_max_mps", "w_max_radps"]
    lines = ["| world | method | source | time [s] | v_ave [m/s] | w_ave [rad/s] | v_max [m/s] | "
             "w_max [rad/s] | reached | falls | collisions | min clearance [m] | max ellipse |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for (world, planner), m in results.items():
        lines.append(f"| {world} | {LABEL[planner]} | agile_nav | " +
                     " | ".join(fmt(m.get(c)) for c in cols) +
                     f" | {fmt(m.get('reached'))} | {fmt(m.get('falls'))} | {fmt(m.get('collisions'))} | "
                     f"{fmt(m.get('min_clearance_m'))} | {fmt(m.get('max_ellipse'))} |")
        paper = PAPER.get((world, planner))
        if paper:
            lines.append(f"| {world} | {LABEL[planner]} | paper | " +
                         " | ".join(fmt(paper.get(c), 4) for c in cols) +
                         f" | | {paper.get('note', '')} | | | |")
    paper = PAPER[("corridor", "baseline")]
    lines.append("| corridor | baseline (champ + OMPL) | paper | " +
                 " | ".join(fmt(paper.get(c), 4) for c in cols) + " | | | | | |")
    return "\n".join(lines)


def rest_to_rest_time(distance: float, v_max: float, a_max: float) -> float:
    """Shortest time to move `distance` along one axis from rest to rest with |v| <= v_max, |a| <= a_max."""
    if distance * a_max <= v_max ** 2:  # never reaches v_max: accelerate, then brake
        return 2.0 * math.sqrt(distance / a_max)
    return distance / v_max + v_max / a_max


def doorway_margin(results: dict) -> str:
    """How far the doorway's NO-T vs KD-T margin can go at all under Fig. 6's bounds: a lower bound of any
    trajectory's duration (per-axis speed and acceleration bounds of the optimizer) against the planned
    duration of the search trajectory (KD-T) that the search-only mission tracks."""
    no, kd = results.get(("doorway", "full"), {}), results.get(("doorway", "search-only"), {})
    if not (no.get("reached") and kd.get("reached")):
        return ""
    world = World.load("doorway")
    params = read_ros_params(config_path("planner"), "planner")
    params.update({k: float(v) for k, v in (a.split(":=") for a in DOORWAY_PARAMS)})
    cfg = from_dict(SearchConfig, params, strict=False)
    nto = from_dict(OptimizerConfig, params, strict=False)
    v_max, a_max = nto.nto_v_max, nto.nto_a_max
    d = np.abs(np.subtract(world.goal[:2], world.start[:2]))
    bound = max(rest_to_rest_time(float(x), v_max, a_max) for x in d)
    occ, origin = world.rasterize(0.05)
    fp = Footprint.from_config(from_dict(FootprintConfig, params, strict=False))
    res = KinodynamicSearch.from_gridmap(GridMap(occ > 0, 0.05, origin), fp, cfg).plan(world.start, world.goal)
    kd_planned = res.trajectory.duration if res.ok else math.nan
    t_no, t_kd = no["time_s"], kd["time_s"]
    paper_no, paper_kd = PAPER[("doorway", "full")]["time_s"], PAPER[("doorway", "search-only")]["time_s"]
    return (f"Doorway margin: NO-T is {t_kd - t_no:.2f} s faster than KD-T (x{t_kd / t_no:.2f}); the paper's "
            f"margin is {paper_kd - paper_no:.2f} s (x{paper_kd / paper_no:.2f}). Under Fig. 6's bounds "
            f"(|v_x|, |v_y| <= {v_max:g} m/s, a_max {a_max:g} m/s^2) no trajectory within them from the start to the goal "
            f"lasts less than {bound:.2f} s, and the search trajectory that KD-T tracks lasts {kd_planned:.2f} s "
            f"(v_ref {cfg.search_v_ref:g} m/s), so a KD-T tracked on time stays within x{kd_planned / bound:.2f} "
            f"of any NO-T: the paper's margin needs the KD-T tracking errors of its Fig. 6(f), which our "
            f"controller does not have (KD-T mission {t_kd:.2f} s for {kd_planned:.2f} s planned).")


def write_readme(md: str, figures: list[str]) -> None:
    readme = ROOT / "README.md"
    text = readme.read_text()
    begin, end = "<!-- experiments:begin -->", "<!-- experiments:end -->"
    body = (f"{begin}\n{md}\n\n" + "\n".join(f"![{Path(f).parent.parent.name}]({f})" for f in figures)
            + f"\n{end}")
    if begin in text and end in text:
        text = text[:text.index(begin)] + body + text[text.index(end) + len(end):]
    else:
        text += "\n## Experiments (regenerated by scripts/experiments.py)\n\n" + body + "\n"
    readme.write_text(text)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--only", choices=sorted({w for w, _ in RUNS}))
    p.add_argument("--unknown-doorway", action="store_true",
                   help="the doorway's ground-truth row on the mapping node's map too (no --known-map)")
    p.add_argument("--timeout", type=float, default=150.0)
    p.add_argument("--no-readme", action="store_true")
    p.add_argument("--rows", nargs="*", default=[], choices=[f"{w}/{m}" for w, m in RUNS], metavar="WORLD/METHOD",
                   help="run only these rows (e.g. doorway/full-id), keeping the others from the last run")
    p.add_argument("--rt-priority", type=int, metavar="PRIO",
                   help="demo.sh --rt-priority: the sim and the controller under SCHED_FIFO (root or CAP_SYS_NICE); "
                        "lockstep, so the same trajectories, in less wall time")
    p.add_argument("--keep-bags", action="store_true", help="keep each row's bag and node logs (not for the repo)")
    a = p.parse_args(argv)
    extra = ["--rt-priority", str(a.rt_priority)] if a.rt_priority is not None else []
    OUT.mkdir(parents=True, exist_ok=True)
    wanted = [tuple(r.split("/")) for r in a.rows] or [(w, m) for w, m in RUNS if not a.only or w == a.only]
    results = {}
    saved = OUT / "results.json"
    if (a.only or a.rows) and saved.exists():  # keep the other rows from the last run
        for key, m in json.loads(saved.read_text()).items():
            world, planner = key.split("/")
            if (world, planner) not in wanted:
                results[(world, planner)] = m
    for world, planner in wanted:
        results[(world, planner)] = run(world, planner, a.timeout, not a.unknown_doorway, extra)
    results = {k: results[k] for k in RUNS if k in results}
    md = table(results)
    margin = doorway_margin(results)
    if margin:
        md += "\n\n" + margin
    (OUT / "table.md").write_text(md + "\n")
    (OUT / "results.json").write_text(json.dumps({f"{w}/{p}": m for (w, p), m in results.items()},
                                                 indent=2, default=str))
    # keep the figures small in the repo: the path plots only, not the bags
    figures = []
    for (world, planner) in results:
        f = OUT / f"{world}_{planner}" / "report" / "path.png"
        if f.exists():
            figures.append(str(f.relative_to(ROOT)))
        for bulky in () if a.keep_bags else ("bag", "logs"):  # keep the reports in the repo, not the bags and node logs
            if (OUT / f"{world}_{planner}" / bulky).exists():
                shutil.rmtree(OUT / f"{world}_{planner}" / bulky)
    print(md)
    if not a.no_readme:
        write_readme(md, figures)
    return 0


if __name__ == "__main__":
    sys.exit(main())
