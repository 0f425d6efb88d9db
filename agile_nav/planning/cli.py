"""`ros2 run agile_nav plan`: plan offline on a nav2 map file and print (or write) the plan as JSON.

    plan --map MAP.yaml --start X Y YAW --goal X Y YAW [--params FILE] [--no-optimize] [--no-yaw]
         [--out FILE.json] [--plot FILE.png] [--dt S]

Exit 0 with a plan, 1 when no plan exists (reason in the JSON), 2 on bad input (message on stderr).
`plan_on_map` runs the planning pipeline (`agile_nav.planning.pipeline`: map -> EDF -> search -> optimizer,
the same one the planner node's replanner runs) and turns its result into that JSON.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from agile_nav.ellipse import VelocityEllipse
from agile_nav.geometry import wrap_angle
from agile_nav.gridmap import GridMap, MapConfig
from agile_nav.params import config_path, from_dict, read_ros_params
from agile_nav.planning.footprint import Footprint, FootprintConfig
from agile_nav.planning.optimizer import OptimizerConfig
from agile_nav.planning.pipeline import Pipeline
from agile_nav.planning.search import Reason, SearchConfig

EXIT_OK, EXIT_NO_PLAN, EXIT_BAD_INPUT = 0, 1, 2
NODE_NAME = "planner"


@dataclass
class PlanConfig:
    plan_output_dt: float = field(default=0.05, metadata={"help": "sampling step of the JSON trajectory (s)", "gt": 0})


class BadInput(ValueError):
    """Input the pipeline refuses (exit 2)."""


def load_params(path: str | Path | None = None) -> dict:
    """Flat ros__parameters of the planner node: config/planner.yaml, or the given file."""
    path = Path(path) if path else config_path("planner")
    if not path.is_file():
        raise BadInput(f"parameter file {path} does not exist")
    try:
        return read_ros_params(path, NODE_NAME)
    except Exception as e:  # yaml errors and the like
        raise BadInput(f"cannot read parameter file {path}: {e}") from e


def _config(cls, params: dict):
    try:
        return from_dict(cls, params, strict=False)
    except ValueError as e:
        raise BadInput(str(e)) from e


def plan_on_map(gridmap: GridMap, start, goal, params: dict | None = None, optimize: bool = True,
                yaw: bool = True, start_velocity=None, keep_objects: bool = False) -> dict:
    """Plan on a map with the planning pipeline (`agile_nav.planning.pipeline`: EDF, kinodynamic search,
    then, optionally, the optimizer). Returns the JSON-ready result dict of the CLI; with keep_objects,
    also '_objects' (edf, footprint, search result, final trajectory, gridmap) for plots and tests.
    Raises BadInput on unusable parameters or inputs."""
    params = dict(params or {})
    map_cfg, fp_cfg = _config(MapConfig, params), _config(FootprintConfig, params)
    search_cfg, plan_cfg = _config(SearchConfig, params), _config(PlanConfig, params)
    try:  # malformed optimizer parameters cost the optimizer stage, not the plan (said in optimizer_note)
        nto_cfg, nto_error = from_dict(OptimizerConfig, params, strict=False), None
    except ValueError as e:
        nto_cfg, nto_error = OptimizerConfig(), e
    try:
        pipe = Pipeline(search_cfg, nto_cfg, Footprint.from_config(fp_cfg), yaw=yaw,
                        optimize=optimize and nto_error is None, map_resolution=map_cfg.map_edf_resolution)
        pipe.set_map(gridmap)
        pipe.searcher  # noqa: B018  (built now: bad search settings are bad input)
    except ValueError as e:
        raise BadInput(str(e)) from e
    plan = pipe.plan(start, goal, start_velocity=start_velocity)
    found, edf, footprint = plan.search, pipe.edf, pipe.footprint
    if found.reason == Reason.INVALID_INPUT:
        raise BadInput(found.stats.get("message", "invalid start or goal"))
    stats = {"search_ms": found.stats["search_ms"], "optimize_ms": 0.0, "yaw_planned": bool(yaw),
             "search": {k: v for k, v in found.stats.items() if k != "search_ms"}}
    out = {"ok": found.ok, "reason": found.reason, "search": _search_json(found), "trajectory": None,
           "stats": stats}
    if "message" in found.stats:
        out["message"] = found.stats["message"]
    traj, report = found.trajectory, None
    stats["trajectory_source"] = "search"
    res, error = plan.optimized, nto_error or plan.exception
    if not optimize:
        stats["optimizer_note"] = "--no-optimize: search trajectory (KD-T) returned"
    elif found.ok and error is not None:  # keep the search plan rather than lose everything
        stats["optimizer_note"] = f"optimizer raised {type(error).__name__}: {error}; search trajectory returned"
    elif found.ok:
        stats["optimize_ms"] = float(res.stats.get("optimize_ms", 0.0))
        stats["optimizer"] = {k: v for k, v in res.stats.items() if isinstance(v, (int, float, str, bool))}
        if res.ok and res.trajectory is not None:
            traj, report = res.trajectory, res.feasibility
            stats["trajectory_source"] = "optimizer"
        else:
            stats["optimizer_note"] = f"optimizer failed ({res.reason}); search trajectory returned"
    if traj is not None:
        out["trajectory"] = sample_json(traj, plan_cfg.plan_output_dt)
        if nto_error is not None:  # the ellipse's own parameters may still be good (else: ValueError, exit 2)
            nto_cfg = from_dict(OptimizerConfig, {k: params[k] for k in ("nto_v_mx", "nto_v_my") if k in params})
        stats.update(_dense_metrics(traj, edf, footprint, VelocityEllipse(nto_cfg.nto_v_mx, nto_cfg.nto_v_my)))
        if report is not None:  # the optimizer's own dense check (same figures, all constraints)
            stats.update({k: float(getattr(report, k)) for k in ("duration_s", "max_ellipse", "min_clearance_m")})
    if keep_objects:
        out["_objects"] = {"edf": edf, "footprint": footprint, "search": found, "trajectory": traj,
                           "gridmap": pipe.gridmap}
    return out


def _dense_metrics(traj, edf, footprint, ellipse: VelocityEllipse, dt: float = 0.01) -> dict:
    """duration, max ellipse value (Eq. 7) and min footprint clearance, sampled every dt."""
    t = traj.uniform_times(dt)
    p, v, _ = traj.sample(t)
    clear = footprint.clearance(edf, p[:, 0], p[:, 1], p[:, 2])
    return {"duration_s": traj.duration, "max_ellipse": float(np.max(ellipse.value_world(v[:, 0], v[:, 1], p[:, 2]))),
            "min_clearance_m": float(clear.min())}


def _search_json(found) -> dict:
    """Search waypoints [x, y, yaw] (yaw wrapped like the trajectory's), their times and velocities."""
    wp = found.waypoints.copy()
    wp[:, 2] = wrap_angle(wp[:, 2])
    return {"waypoints": wp.tolist(), "times": found.times.tolist(), "velocities": found.velocities.tolist()}


def sample_json(traj, dt: float) -> dict:
    """The trajectory sampled every dt (world frame; yaw wrapped to [-pi, pi))."""
    t, p, v, a = traj.sample_uniform(dt)
    cols = {"t": t, "x": p[:, 0], "y": p[:, 1], "yaw": wrap_angle(p[:, 2]), "vx": v[:, 0], "vy": v[:, 1],
            "wz": v[:, 2], "ax": a[:, 0], "ay": a[:, 1], "alpha": a[:, 2]}
    return {k: np.round(np.asarray(c, dtype=float), 6).tolist() for k, c in cols.items()}


# ---- command line -------------------------------------------------------------------------------
def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="plan", description="Plan an agile [x, y, yaw] trajectory on a nav2 map.")
    ap.add_argument("--map", required=True, help="nav2 map_server YAML")
    ap.add_argument("--start", required=True, nargs=3, type=float, metavar=("X", "Y", "YAW"))
    ap.add_argument("--goal", required=True, nargs=3, type=float, metavar=("X", "Y", "YAW"))
    ap.add_argument("--params", help="parameter file (default config/planner.yaml, node 'planner')")
    ap.add_argument("--no-optimize", action="store_true", help="return the kinodynamic search trajectory (KD-T)")
    ap.add_argument("--no-yaw", action="store_true", help="tie yaw to the direction of travel (KDY-T / NOY-T)")
    ap.add_argument("--out", help="write the JSON here instead of stdout")
    ap.add_argument("--plot", help="draw map, EDF, expanded roadmap edges and the trajectory to this PNG")
    ap.add_argument("--dt", type=float, help="sampling step of the output trajectory (default plan_output_dt)")
    return ap


def main(argv=None) -> int:
    args = _parser().parse_args(argv)  # argparse exits 2 on malformed arguments
    try:
        params = load_params(args.params)
        if args.dt is not None:
            if not (args.dt > 0 and math.isfinite(args.dt)):
                raise BadInput(f"--dt must be a positive number, got {args.dt}")
            params["plan_output_dt"] = args.dt
        for name, vals in (("start", args.start), ("goal", args.goal)):
            if not all(math.isfinite(v) for v in vals):
                raise BadInput(f"--{name} must be three finite numbers, got {vals}")
        gm = GridMap.load_nav2(args.map, unknown_is_occupied=bool(params.get("map_unknown_is_occupied", True)))
        tk = time.perf_counter()
        from agile_nav.planning import kernels
        kernels.warm_up()  # load the compiled kernels from their disk cache, outside the search's time
        kernels_ms = (time.perf_counter() - tk) * 1e3
        t0 = time.perf_counter()
        result = plan_on_map(gm, args.start, args.goal, params, optimize=not args.no_optimize,
                             yaw=not args.no_yaw, keep_objects=bool(args.plot))
    except BadInput as e:
        print(f"plan: error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except ValueError as e:  # map file problems
        print(f"plan: error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    result["stats"]["total_ms"] = (time.perf_counter() - t0) * 1e3
    result["stats"]["kernels_load_ms"] = kernels_ms
    result["stats"]["start"] = result["stats"]["search"].get("process_start", "warm")  # cold: first plan here
    objects = result.pop("_objects", None)
    if args.plot and objects is not None:
        from agile_nav.planning.plot import plot_plan
        plot_plan(args.plot, objects, title=f"{Path(args.map).stem}: {result['reason']}")
    text = json.dumps(result, indent=1)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text)
        s = result["stats"]
        print(f"plan: {result['reason']}; search {s['search_ms']:.1f} ms, optimize {s['optimize_ms']:.1f} ms"
              + (f", duration {s['duration_s']:.2f} s" if "duration_s" in s else "") + f" -> {args.out}",
              file=sys.stderr)
    else:
        print(text)
    return EXIT_OK if result["ok"] else EXIT_NO_PLAN


if __name__ == "__main__":
    sys.exit(main())
