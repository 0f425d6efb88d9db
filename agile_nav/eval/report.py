"""`report BAG [--world W] [--goal X Y YAW] [--out DIR]`: the paper's Table I metrics and Fig. 6-style
figures from a recorded mission.

Writes `report.json`, `report.md` and PNGs (`path.png`: map, driven path, references and yaw arrows;
`velocities.png`: speed and yaw rate over time; `ellipse.png`: body-frame velocity against the
ellipse; `safety.png`: the velocity safety constraint h_s over time and the share of control steps it
was active in, from the controller's /diagnostics, `controller_safety`). The ellipse is the planner's, from its /diagnostics in the bag (`ellipse_v_mx`, `ellipse_v_my`),
or the planner's defaults when the bag has none; the report says which. A bag that lacks a topic gives
a clear message and whatever can still be computed.
Exit 0 with a report, 2 on bad input (no such bag).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from agile_nav.ellipse import VelocityEllipse
from agile_nav.eval.metrics import TIMED_NODES, MissionData, mission_metrics

SAFETY_KEYS = ("h_s", "safety_active_steps", "control_steps")  # what a controller diagnostic needs for h_s


def _num(v, default=float("nan")) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return default


def _flag(v) -> bool | None:
    """A boolean as /diagnostics spells it (str(True)), else None."""
    return {"true": True, "false": False}.get(str(v).lower())


def _accumulate(counts: np.ndarray) -> np.ndarray:
    """A counter reported over time, summed across restarts (a value below the last one: counting anew)."""
    steps = np.diff(counts, prepend=0.0)
    return np.cumsum(np.where(steps >= 0, steps, counts))


def controller_safety(d: MissionData) -> dict | None:
    """The velocity safety constraint over the mission, from the controller's /diagnostics (h_s of the
    measured state at its last MPC solve, the control steps and solves run on a plan with h_s active):
    {"t", "h_s", "active_fraction" (per reporting interval), the cumulative "active_steps",
    "control_steps"} as arrays, and a summary; with the weights reported, also h_s of the recorded
    ground-truth twist ("driven_t", "driven_h_s"). None when the controller reported no h_s."""
    rows = [s for s in d.diagnostics_of("controller") if all(k in s.values for k in SAFETY_KEYS)]
    if not rows:
        return None
    t = np.array([s.t for s in rows])
    h = np.array([_num(s.values["h_s"]) for s in rows])
    active = _accumulate(np.array([_num(s.values["safety_active_steps"], 0.0) for s in rows]))
    steps = _accumulate(np.array([_num(s.values["control_steps"], 0.0) for s in rows]))
    solves = _accumulate(np.array([_num(s.values.get("safety_active_solves"), 0.0) for s in rows]))
    plans = _accumulate(np.array([_num(s.values.get("mpc_plans"), 0.0) for s in rows]))
    d_steps, d_active = np.diff(steps, prepend=0.0), np.diff(active, prepend=0.0)
    fresh = d_steps > 0  # the 1 Hz timer repeats a report when no step ran since
    fraction = np.where(fresh, d_active / np.maximum(d_steps, 1.0), np.nan)
    last = rows[-1].values
    out = {"t": t, "h_s": h, "active_fraction": fraction, "active_steps": active, "control_steps": steps,
           "summary": {
               "mpc_constraint": _flag(last.get("safety_mpc_constraint")),
               "clamp_cmd_vel": _flag(last.get("safety_clamp_cmd_vel")),
               "active_steps": int(active[-1]), "control_steps": int(steps[-1]),
               "active_fraction": float(active[-1] / steps[-1]) if steps[-1] > 0 else None,
               "active_solves": int(solves[-1]), "mpc_plans": int(plans[-1]),
               "first_active_s": float(t[np.argmax(d_active > 0)]) if np.any(d_active > 0) else None,
               "max_h_s_at_solves": max(_num(s.values.get("h_s_max"), -np.inf) for s in rows),
           }}
    weights = [_num(last.get(k)) for k in ("h_s_l1", "h_s_ltheta", "h_s_threshold")]
    if np.all(np.isfinite(weights)) and len(d.t):
        l1, lth, th = weights
        out["driven_t"] = d.t
        out["driven_h_s"] = l1 * (d.twist[:, 0] ** 2 + d.twist[:, 1] ** 2) + lth * d.twist[:, 2] ** 2 - th
        out["summary"]["max_h_s_driven"] = float(np.max(out["driven_h_s"]))
        out["summary"]["driven_unsafe_fraction"] = float(np.mean(out["driven_h_s"] > 0))
    if not np.isfinite(out["summary"]["max_h_s_at_solves"]):
        out["summary"]["max_h_s_at_solves"] = None
    return out


def safety_figure(sf: dict, out: Path) -> Path:
    """h_s over time (the controller's at its solves, and of the recorded twist) above the share of
    control steps with h_s active in each reporting interval."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(10, 5), sharex=True)
    if "driven_t" in sf:
        ax.plot(sf["driven_t"], sf["driven_h_s"], lw=0.6, alpha=0.6, label="of the driven twist (ground truth, raw)")
    ax.plot(sf["t"], sf["h_s"], "o-", ms=3, lw=1, label="controller, measured state at its MPC solve")
    ax.axhline(0.0, color="k", lw=0.6)
    ax.set_ylabel("h_s (> 0: unsafe)")
    ax.legend(fontsize=8, loc="upper right")
    ax.grid(alpha=0.3)
    sm = sf["summary"]
    ax.set_title(f"velocity safety constraint: MPC constraint {sm['mpc_constraint']}, cmd_vel clamp "
                 f"{sm['clamp_cmd_vel']}; active in {sm['active_steps']} of {sm['control_steps']} control steps")
    ax2.step(sf["t"], np.nan_to_num(sf["active_fraction"]), where="pre", color="tab:red")
    ax2.set_ylim(-0.05, 1.05)
    ax2.set_ylabel("h_s active\n(share of steps)")
    ax2.set_xlabel("time [s]")
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    path = out / "safety.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path

TABLE_COLUMNS = [("time_s", "time [s]"), ("v_ave_mps", "v_ave [m/s]"), ("w_ave_radps", "w_ave [rad/s]"),
                 ("v_max_mps", "v_max [m/s]"), ("w_max_radps", "w_max [rad/s]")]


def world_clearance_fn(world_name: str):
    """Footprint clearance to the world's own obstacles (not the robot's map), for the report."""
    from agile_nav.planning.footprint import Footprint
    from agile_nav.gridmap import DistanceField, GridMap
    from agile_nav.sim.world import World
    world = World.load(world_name)
    occ, origin = world.rasterize(0.05)
    edf = DistanceField.from_gridmap(GridMap(occ.astype(bool), 0.05, origin))
    fp = Footprint.from_rectangle()

    def clearance(pose: np.ndarray) -> np.ndarray:
        return fp.clearance(edf, pose[:, 0], pose[:, 1], pose[:, 2])

    return world, edf, clearance


def markdown(m: dict, bag: str) -> str:
    lines = ["# agile_nav mission report", "", f"bag: `{bag}`", ""]
    if m.get("missing_topics"):
        lines += [f"**missing topics:** {', '.join(m['missing_topics'])} (metrics that need them are "
                  "not computed)", ""]
    lines += ["| " + " | ".join(c for _, c in TABLE_COLUMNS) + " |",
              "|" + "---|" * len(TABLE_COLUMNS),
              "| " + " | ".join(format_value(m.get(k)) for k, _ in TABLE_COLUMNS) + " |", ""]
    rows = [("success", m.get("success")), ("reached goal", m.get("reached")), ("falls", m.get("falls")),
            ("collisions", m.get("collisions")), ("min clearance [m]", m.get("min_clearance_m")),
            ("max body-frame ellipse value", m.get("max_ellipse")),
            ("velocity ellipse [m/s]", _ellipse_text(m.get("ellipse"))),
            ("max lateral body velocity [m/s]", m.get("max_lateral_body_velocity_mps")),
            ("path length [m]", m.get("path_length_m")),
            ("final position error [m]", m.get("final_position_error_m")),
            ("final yaw error [rad]", m.get("final_yaw_error_rad")),
            ("planner final state", m.get("planner_final_state")),
            ("odometry error at the end [m]", m.get("odometry_final_error_m"))]
    for k, v in sorted((m.get("estimator") or {}).items()):
        rows.append((f"estimator {k}", v))
    env = m.get("identified_envelope") or {}
    for k in ("beyond_fraction", "p99_ratio", "max_ratio"):
        if k in env:
            rows.append((f"driven speed / measured safe speed: {k}", env[k]))
    sm = m.get("safety_constraint")
    if sm:
        share = f" ({100 * sm['active_fraction']:.1f} %)" if sm.get("active_fraction") is not None else ""
        rows += [("h_s switches: MPC constraint / cmd_vel clamp", f"{sm['mpc_constraint']} / {sm['clamp_cmd_vel']}"),
                 ("h_s active: control steps", f"{sm['active_steps']} of {sm['control_steps']}{share}"),
                 ("h_s active: MPC solves", f"{sm['active_solves']} of {sm['mpc_plans']}"),
                 ("h_s first active at [s]", sm.get("first_active_s")),
                 ("max h_s, measured state at the MPC solves", sm.get("max_h_s_at_solves")),
                 ("max h_s of the driven twist (raw)", sm.get("max_h_s_driven"))]
    for group in TIMED_NODES:
        for k, v in sorted((m.get(group) or {}).items()):
            rows.append((f"{group} {k}", v))
    lines += ["| figure | value |", "|---|---|"] + [f"| {k} | {format_value(v)} |" for k, v in rows if v is not None]
    if m.get("note"):
        lines += ["", m["note"]]
    return "\n".join(lines) + "\n"


def _ellipse_text(e: dict | None) -> str | None:
    return None if not e else f"{e['v_mx']:g} x {e['v_my']:g} ({e['source']})"


def format_value(v, spec: str = ".4g") -> str:
    """A table cell: '-' for missing, yes/no for booleans, floats with `spec`."""
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:{spec}}"
    return str(v)


def figures(d: MissionData, m: dict, out: Path, ellipse: VelocityEllipse, world=None, edf=None) -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    written = []
    if len(d.t) < 2:
        return written
    # map with driven path, references, yaw arrows (Fig. 6 a-c)
    fig, ax = plt.subplots(figsize=(10, 5))
    if edf is not None:
        xmin, ymin, xmax, ymax = world.bounds
        occ, _ = world.rasterize(0.05)
        ax.imshow(occ, origin="lower", extent=(xmin, xmax, ymin, ymax), cmap="Greys", vmin=0, vmax=1.5)
    for i, (_, p, _) in enumerate(d.references[::10]):
        ax.plot(p[:, 0], p[:, 1], color="tab:orange", lw=0.8, alpha=0.5,
                label="references (every 10th)" if i == 0 else None)
    for _, plan in d.plans[-1:]:
        ax.plot(plan[:, 0], plan[:, 1], "o--", color="tab:green", ms=3, lw=0.8, label="last search plan")
    ax.plot(d.pose[:, 0], d.pose[:, 1], color="tab:blue", lw=1.5, label="driven (ground truth)")
    step = max(1, len(d.t) // 40)
    ax.quiver(d.pose[::step, 0], d.pose[::step, 1], np.cos(d.pose[::step, 2]), np.sin(d.pose[::step, 2]),
              color="tab:blue", scale=30, width=0.003)
    if m.get("goal"):
        gx, gy, gyaw = m["goal"]
        ax.plot(gx, gy, "r*", ms=12, label="goal")
        ax.quiver([gx], [gy], [np.cos(gyaw)], [np.sin(gyaw)], color="r", scale=20)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title(f"driven path: {format_value(m.get('time_s'))} s, v_max {format_value(m.get('v_max_mps'))} m/s")
    fig.tight_layout()
    written.append(out / "path.png")
    fig.savefig(written[-1], dpi=120)
    plt.close(fig)
    # velocities over time
    fig, axs = plt.subplots(3, 1, figsize=(10, 6), sharex=True)
    for ax, k, lab in zip(axs, range(3), ["v_Bx [m/s]", "v_By [m/s]", "w_z [rad/s]"]):
        ax.plot(d.t, d.twist[:, k], lw=1, label="ground truth")
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3)
    axs[-1].set_xlabel("sim time [s]")
    fig.tight_layout()
    written.append(out / "velocities.png")
    fig.savefig(written[-1], dpi=120)
    plt.close(fig)
    # body-frame velocity against the ellipse
    fig, ax = plt.subplots(figsize=(5, 5))
    th = np.linspace(0, 2 * np.pi, 200)
    v_mx, v_my = ellipse.v_mx, ellipse.v_my
    ax.plot(v_mx * np.cos(th), v_my * np.sin(th), "k--", label=f"ellipse {v_mx:g} x {v_my:g} m/s")
    ax.plot(d.twist[:, 0], d.twist[:, 1], ".", ms=1.5, alpha=0.5, label="driven (body frame)")
    ax.set_xlabel("v_Bx [m/s]")
    ax.set_ylabel("v_By [m/s]")
    ax.set_aspect("equal")
    ax.legend(fontsize=8)
    ax.set_title(f"max ellipse value {format_value(m.get('max_ellipse'))}")
    fig.tight_layout()
    written.append(out / "ellipse.png")
    fig.savefig(written[-1], dpi=120)
    plt.close(fig)
    return written


def envelope_figure(d: MissionData, m: dict, out: Path, summary_path: Path) -> Path | None:
    """The mission's driven body twists on the envelope `identify` measured (its --summary JSON), and
    how far beyond the measured safe speeds they went (m["identified_envelope"])."""
    from agile_nav.eval import identify
    summary = json.loads(Path(summary_path).read_text())
    if not isinstance(summary, dict) or not {"lines", "fit"} <= set(summary):
        raise ValueError(f"{summary_path}: not an `identify --summary` JSON (needs 'lines' and 'fit')")
    m["identified_envelope"] = {"summary": str(summary_path), **identify.driven_against_envelope(summary["lines"], d.twist)}
    if len(d.t) < 2:
        return None
    identify.plot({"lines": summary["lines"]}, summary["fit"], str(out / "envelope.png"), driven=d.twist)
    return out / "envelope.png"


def make_report(bag: Path, out: Path, world: str | None = None, goal=None, envelope: Path | None = None) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    d = MissionData.from_bag(bag)
    w = edf = clearance = None
    if world:
        w, edf, clearance = world_clearance_fn(world)
        if goal is None and not d.goals:
            goal = w.goal
    m = mission_metrics(d, goal, clearance_fn=clearance)  # the planner's ellipse, as the bag says
    m["bag"] = str(bag)
    m["world"] = world
    ellipse = VelocityEllipse(m["ellipse"]["v_mx"], m["ellipse"]["v_my"])
    m["figures"] = [str(p) for p in figures(d, m, out, ellipse, w, edf)]
    sf = controller_safety(d)
    if sf is not None:
        m["safety_constraint"] = sf["summary"]
        m["figures"].append(str(safety_figure(sf, out)))
    if envelope is not None:
        fig = envelope_figure(d, m, out, envelope)
        m["figures"] += [str(fig)] if fig else []
    (out / "report.json").write_text(json.dumps(m, indent=2, default=str))
    (out / "report.md").write_text(markdown(m, str(bag)))
    return m


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="report", description=__doc__.split("\n\n")[0])
    p.add_argument("bag", type=Path)
    p.add_argument("--world", help="world name or YAML, for clearance to its obstacles and the map")
    p.add_argument("--goal", nargs=3, type=float, metavar=("X", "Y", "YAW"))
    p.add_argument("--out", type=Path, help="output directory (default: <bag>_report)")
    p.add_argument("--envelope", type=Path, metavar="SUMMARY.json",
                   help="the envelope `identify --summary` measured (e.g. docs/identify/summary.json): draw the "
                        "driven body twists on it (envelope.png) and report how far beyond it they went")
    a = p.parse_args(argv)
    if a.envelope is not None and not a.envelope.is_file():
        print(f"report: --envelope {a.envelope}: no such file", file=sys.stderr)
        return 2
    if not (a.bag / "metadata.yaml").exists():
        print(f"report: {a.bag} is not a rosbag2 bag (no metadata.yaml)", file=sys.stderr)
        return 2
    out = a.out or a.bag.with_name(a.bag.name + "_report")
    try:
        m = make_report(a.bag, out, a.world, a.goal, a.envelope)
    except ValueError as e:
        print(f"report: {e}", file=sys.stderr)
        return 2
    for t in m.get("missing_topics", []):
        print(f"report: the bag has no {t}; metrics that need it are not computed", file=sys.stderr)
    print((out / "report.md").read_text())
    print(f"report: {out / 'report.json'}, {out / 'report.md'}, figures: {', '.join(m['figures']) or 'none'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
