#!/usr/bin/env python3
"""The paper's velocity safety constraint h_s = l_1 (v_Bx^2 + v_By^2) + l_th w^2 - h_th < 0 in the MPC, off and on.

Both runs of a command have the cmd_vel clamp off (`safety.clamp_cmd_vel` false), so the only
difference is the MPC constraint (`safety.mpc_constraint`), in the convex MPC, the nonlinear one or
both. Each command is run in MuJoCo (in-process harness, ground-truth state) for several seeds; the
table gives falls, when, the gait-cycle mean body twist reached, its largest h_s and the fraction of
control steps whose MPC plan had h_s active (bound, or its slack used). Each command is labelled by
whether it lies within the planner's limits (its ellipse nto_v_mx x nto_v_my, per-axis nto_v_max,
which a turning body sweeps through every heading, and nto_w_max) and the reference manager's cmd_vel
limits; a command beyond the latter is run with those widened, and says so.

    .venv/bin/python scripts/safety_constraint_demo.py [--mpc convex|nonlinear|both] [--seeds 0 1 2]
        [--command VX VY WZ ...] [--duration 6] [--jobs 2] [--out demo.json] [--plot demo.png]

What it showed (2026-12-17; 6 s runs; seeds 0 and 1, plus 2 where 3 runs are counted; the JSON of each run
re-tabled with --table-from; 2 shared cores under heavy load, so no timing is quoted):

    command vx vy wz   h_s cmd where        mpc       h_s    fell       at [s]    vx    vy    wz  pk vx  pk wz max h_s active
    1.15 0.00 1.75       -0.76 planner      convex    off     0/2            -  0.99 -0.16  1.75   1.01   1.82   -0.97   0.00
    1.15 0.00 1.75       -0.76 planner      convex    on      0/2            -  0.99 -0.17  1.75   1.01   1.81   -0.97   0.01
    1.15 0.00 1.75       -0.76 planner      nonlinear off     1/2          2.3  1.01 -0.18  1.97   1.08   3.23    6.32   0.00
    1.15 0.00 1.75       -0.76 planner      nonlinear on      1/2          2.4  0.99 -0.13  1.66   1.07   1.82   -0.87   0.11
    1.50 0.00 2.00        0.45 cmd_vel only convex    off     0/3            -  1.26 -0.22  1.99   1.28   2.08   -0.12   0.00
    1.50 0.00 2.00        0.45 cmd_vel only convex    on      0/3            -  1.19 -0.22  2.00   1.20   2.08   -0.30   0.90
    1.50 0.00 2.00        0.45 cmd_vel only nonlinear off     0/3            -  1.31 -0.23  1.99   1.34   2.07    0.02   0.00
    1.50 0.00 2.00        0.45 cmd_vel only nonlinear on      0/1            -  1.05 -0.17  1.96   1.22   2.20   -0.24   0.82
    1.80 0.00 2.50        2.12 beyond both  convex    off     0/2            -  1.38 -0.26  2.49   1.42   2.57    1.05   0.00
    1.80 0.00 2.50        2.12 beyond both  convex    on      0/2            -  1.03 -0.15  2.50   1.06   2.57    0.01   0.91
    1.80 0.00 2.50        2.12 beyond both  nonlinear off     0/2            -  1.37 -0.35  2.48   1.48   2.60    1.19   0.00
    1.80 0.00 2.50        2.12 beyond both  nonlinear on      1/2          4.2  0.87 -0.27  2.47   1.05   2.64    0.13   0.88
    2.20 0.00 3.00        4.54 beyond both  convex    off     1/2          3.4  1.12 -0.42  2.97   1.45   3.22    2.56   0.00
    2.20 0.00 3.00        4.54 beyond both  convex    on      0/2            -  0.55  0.08  2.93   0.72   3.00    0.19   0.91
    2.20 0.00 3.00        4.54 beyond both  nonlinear off     2/2      3.4,1.6  1.12 -0.31  2.80   1.33   3.22    1.78   0.00
    2.20 0.00 3.00        4.54 beyond both  nonlinear on      2/2      2.1,1.6  0.73 -0.15  2.51   0.76   3.15    2.46   0.40
    2.50 0.00 4.00        8.05 beyond both  convex    off     2/2      3.4,5.4  0.62 -0.31  3.70   1.05   4.18    3.96   0.00
    2.50 0.00 4.00        8.05 beyond both  convex    on      2/2      4.2,5.8  0.31  0.00  2.95   0.57   3.18    0.43   0.89
    2.50 0.00 4.00        8.05 beyond both  nonlinear off     2/2      3.8,1.5  0.61 -0.34  4.05   0.90   4.07    5.20   0.00
    2.50 0.00 4.00        8.05 beyond both  nonlinear on      2/2      1.3,1.6  0.42 -0.11  2.26   0.61   3.29    1.84   0.40

- No command within the planner's limits shows what the issue asks: with the default weights their whole
  box is inside the safe set (a constant turn is held to |v| <= 1.2 m/s by the per-axis bound: h_s <=
  1.44 + 0.3 * 1.8^2 - 3 = -0.59; straight at 45 deg to the world axes, 1.70 m/s: -0.12), so h_s on is a
  no-op there (active 0-1 % of steps, convex). The nonlinear MPC fell there once in two seeds either way.
- Within the cmd_vel limits but beyond the planner's (1.5, 0, 2.0; h_s +0.45): no fall either way; the
  constraint binds in 80-90 % of the steps and costs 0.07-0.26 m/s of forward speed.
- Beyond both (labelled): the convex MPC at (2.2, 0, 3.0) fell in 1 of 2 seeds with h_s off (3.4 s) and
  in none with it on (it trades speed, 0.55 m/s, for the yaw rate); at (2.5, 0, 4.0) it fell either way.
  The nonlinear MPC with h_s on fell as often or sooner than without it at every command beyond both.
"""
from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a source checkout

from agile_nav.eval.harness import Profile, load_controller_config, run
from agile_nav.params import replace_leaves

# (vx, vy, wz) body twists: the planner's turning corner (inside h_s's safe set with the default weights),
# the reference manager's corner (beyond the planner's speed while turning) and three beyond both
DEFAULT_COMMANDS = [(1.15, 0.0, 1.75), (1.5, 0.0, 2.0), (1.8, 0.0, 2.5), (2.2, 0.0, 3.0), (2.5, 0.0, 4.0)]
SAMPLE_EVERY = 25  # control steps between samples of the h_s time series (0.05 s)


def planner_limits() -> dict:
    """The limits the planner's trajectories keep to (config/planner.yaml over its defaults)."""
    from agile_nav.params import from_dict
    from agile_nav.planning.cli import load_params
    from agile_nav.planning.optimizer import OptimizerConfig

    cfg = from_dict(OptimizerConfig, load_params(), strict=False)
    return {"v_mx": cfg.nto_v_mx, "v_my": cfg.nto_v_my, "v_max": cfg.nto_v_max, "w_max": cfg.nto_w_max}


def within_planner(cmd, lim) -> bool:
    vx, vy, wz = cmd
    in_ellipse = (vx / lim["v_mx"]) ** 2 + (vy / lim["v_my"]) ** 2 <= 1.0
    # a turning body points its velocity along every world axis in turn: the per-axis bound caps the speed;
    # without a turn the run starts at yaw 0, so body axes are world axes
    speed_ok = (np.hypot(vx, vy) if abs(wz) > 1e-9 else max(abs(vx), abs(vy))) <= lim["v_max"]
    return bool(in_ellipse and speed_ok and abs(wz) <= lim["w_max"])


def within_reference(cmd, ref) -> bool:
    vx, vy, wz = cmd
    return bool((vx / ref.v_max_x) ** 2 + (vy / ref.v_max_y) ** 2 <= 1.0 + 1e-9 and abs(wz) <= ref.w_max)


def run_one(job) -> dict:
    """One closed-loop run: job = (command, mpc kind, constraint on, seed, duration)."""
    cmd, kind, on, seed, duration = job
    base = load_controller_config()
    ref = base.reference
    widen = {} if within_reference(cmd, ref) else {
        "reference.v_max_x": max(ref.v_max_x, abs(cmd[0]) + 0.1), "reference.v_max_y": max(ref.v_max_y, abs(cmd[1]) + 0.1),
        "reference.w_max": max(ref.w_max, abs(cmd[2]) + 0.1)}
    cfg = replace_leaves(base, {"mpc_kind": kind, "safety.enabled": True, "safety.clamp_cmd_vel": False,
                                "safety.mpc_constraint": on, **widen})
    h = cfg.safety
    series = {"t": [], "h_s": [], "active": []}

    def sample(sim, ctl, source):
        if ctl.control_steps % SAMPLE_EVERY == 0:
            _, quat, v_world, w_body = sim.base_state()
            series["t"].append(round(float(sim.time), 4))
            series["h_s"].append(round(h.value(np.asarray(v_world[:2]), w_body[2]), 4))  # |v| is frame-free
            series["active"].append(bool(ctl.safety_active))

    m = run(Profile(f"hs_{'on' if on else 'off'}", duration, lambda t: cmd, settle=1.0), cfg, seed=seed,
            on_step=sample)
    first = next((t for t, a in zip(series["t"], series["active"]) if a), None)
    return {"command": list(cmd), "mpc": kind, "constraint": on, "seed": seed, "widened_cmd_vel_limits": bool(widen),
            "fell": m["fell"], "fall_time": m["fall_time"], "fall_reason": m["fall_reason"],
            "mean_v": m["mean_v"], "peak_vx_1s": m["max_forward_speed_1s"], "peak_wz_1s": m["max_yaw_rate_1s"],
            "max_h_s": m["max_h_s"], "active_fraction": m["safety_active_fraction"], "first_active_s": first,
            "mpc_ms_p50": m["mpc_ms_p50"], "series": series}


def table(rows, lim, ref, h) -> str:
    out = [f"h_s = {h.l1:g} |v|^2 + {h.ltheta:g} w^2 - {h.threshold:g}; planner: ellipse {lim['v_mx']:g} x {lim['v_my']:g}, "
           f"|v| per axis <= {lim['v_max']:g}, |w| <= {lim['w_max']:g}; cmd_vel: ellipse {ref.v_max_x:g} x {ref.v_max_y:g}, "
           f"|w| <= {ref.w_max:g}; cmd_vel clamp off in every run",
           "mean: gait-cycle mean body twist over t >= 1 s (until a fall), averaged over seeds; peak: best 1 s mean, "
           "max over seeds; max h_s: of the gait-cycle mean twist, max over seeds; active: fraction of control steps "
           "on a plan with h_s active, mean over seeds",
           f"{'command vx vy wz':18s}{'h_s cmd':>8s} {'where':13s}{'mpc':10s}{'h_s':5s}{'fell':>6s}{'at [s]':>13s}"
           f"{'vx':>6s}{'vy':>6s}{'wz':>6s}{'pk vx':>7s}{'pk wz':>7s}{'max h_s':>8s}{'active':>7s}"]
    keys = []
    for r in rows:
        k = (tuple(r["command"]), r["mpc"], r["constraint"])
        if k not in keys:
            keys.append(k)
    for cmd, kind, on in keys:
        rs = [r for r in rows if (tuple(r["command"]), r["mpc"], r["constraint"]) == (cmd, kind, on)]
        fell = [r for r in rs if r["fell"]]
        at = ",".join(f"{r['fall_time']:.1f}" for r in fell) or "-"
        mv = np.nanmean([r["mean_v"] for r in rs], axis=0)
        where = ("planner" if within_planner(cmd, lim) else "cmd_vel only" if within_reference(cmd, ref)
                 else "beyond both")
        out.append(f"{'%.2f %.2f %.2f' % cmd:18s}{h.l1 * (cmd[0] ** 2 + cmd[1] ** 2) + h.ltheta * cmd[2] ** 2 - h.threshold:8.2f} "
                   f"{where:13s}{kind:10s}{'on' if on else 'off':5s}{f'{len(fell)}/{len(rs)}':>6s}{at:>13s}"
                   f"{mv[0]:6.2f}{mv[1]:6.2f}{mv[2]:6.2f}{max(r['peak_vx_1s'] for r in rs):7.2f}"
                   f"{max(r['peak_wz_1s'] for r in rs):7.2f}{max(r['max_h_s'] for r in rs):8.2f}"
                   f"{np.mean([r['active_fraction'] for r in rs]):7.2f}")
    return "\n".join(out)


def plot(rows, path):
    """h_s of the measured twist over time, off (dashed) and on (solid), one panel per command and MPC; the
    steps with h_s active marked at the bottom."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    panels = sorted({(tuple(r["command"]), r["mpc"]) for r in rows})
    fig, axs = plt.subplots(len(panels), 1, figsize=(9, 2.2 * len(panels)), sharex=True, squeeze=False)
    for ax, (cmd, kind) in zip(axs[:, 0], panels):
        for r in rows:
            if (tuple(r["command"]), r["mpc"]) != (cmd, kind) or r["seed"] != min(x["seed"] for x in rows):
                continue
            s = r["series"]
            ax.plot(s["t"], s["h_s"], "-" if r["constraint"] else "--", lw=0.8,
                    label=f"MPC h_s {'on' if r['constraint'] else 'off'}" + (f", fell at {r['fall_time']:.1f} s" if r["fell"] else ""))
            if r["constraint"]:
                t_act = np.asarray(s["t"])[np.asarray(s["active"], dtype=bool)]
                ax.plot(t_act, np.full(len(t_act), ax.get_ylim()[0]), "|", color="tab:red", ms=6, label="h_s active")
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set_ylabel("h_s")
        ax.set_title(f"cmd {cmd}, {kind} MPC (seed {min(x['seed'] for x in rows)})", fontsize=9)
        ax.legend(fontsize=7, loc="upper right")
    axs[-1, 0].set_xlabel("sim time [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


class _Serial:
    """ProcessPoolExecutor's map, in this process (--jobs 1)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    @staticmethod
    def map(fn, items):
        return map(fn, items)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--mpc", choices=["convex", "nonlinear", "both"], default="both")
    ap.add_argument("--command", type=float, nargs=3, action="append", metavar=("VX", "VY", "WZ"),
                    help="body twist command (repeatable; default: the sweep in DEFAULT_COMMANDS)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--duration", type=float, default=6.0, help="sim seconds per run")
    ap.add_argument("--jobs", type=int, default=1, help="runs in parallel (processes)")
    ap.add_argument("--out", default=None, help="write every run (with its h_s time series) as JSON here")
    ap.add_argument("--plot", default=None, help="PNG of h_s over time, off and on, per command and MPC")
    ap.add_argument("--table-from", nargs="+", default=None, metavar="JSON",
                    help="run nothing: the table (and --plot) of runs saved by --out (several files: merged)")
    a = ap.parse_args(argv)
    base = load_controller_config()
    if a.table_from:
        rows = [r for f in a.table_from for r in json.loads(Path(f).read_text())]
        order = {c: i for i, c in enumerate(DEFAULT_COMMANDS)}
        rows.sort(key=lambda r: (order.get(tuple(r["command"]), len(order)), r["command"], r["mpc"] != "convex",
                                 r["constraint"], r["seed"]))
        print(table(rows, planner_limits(), base.reference, base.safety))
        if a.plot:
            plot(rows, a.plot)
        return 0
    commands = [tuple(c) for c in a.command] if a.command else DEFAULT_COMMANDS
    kinds = ["convex", "nonlinear"] if a.mpc == "both" else [a.mpc]
    jobs = [(c, k, on, s, a.duration) for c in commands for k in kinds for on in (False, True) for s in a.seeds]
    rows = []
    with ProcessPoolExecutor(a.jobs) if a.jobs > 1 else _Serial() as pool:
        for r in pool.map(run_one, jobs):  # in submission order, each as it is done
            rows.append(r)
            print(f"done {len(rows)}/{len(jobs)}: {r['command']} {r['mpc']} h_s {'on' if r['constraint'] else 'off'} "
                  f"seed {r['seed']}: fell {r['fell']} at {r['fall_time']}, max h_s {r['max_h_s']:.2f}, "
                  f"active {r['active_fraction']:.2f}", file=sys.stderr, flush=True)
            if a.out:
                Path(a.out).write_text(json.dumps(rows, indent=1))
    print(table(rows, planner_limits(), base.reference, base.safety))
    if a.plot:
        plot(rows, a.plot)
    return 0


if __name__ == "__main__":
    sys.exit(main())
