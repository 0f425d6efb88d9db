#!/usr/bin/env python3
"""The paper's Fig. 6 on the `doorway` world: KD-T (search), KDY-T (search, yaw = direction of travel),
NO-T (optimized), NOY-T (optimized, yaw tied to the direction of travel).

Prints duration, max ellipse value (Eq. 7), max lateral body velocity, min footprint clearance and the
dense feasibility verdict of each, and draws the four trajectories with yaw arrows and their body
velocities against the ellipse.

    .venv/bin/python scripts/doorway_experiment.py [--png doorway_experiment.png] [--world doorway]
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

# one BLAS thread: the small matrices here gain nothing from threads, and on 2 shared cores OpenBLAS
# threads made scipy's L-BFGS-B 7x slower (set before numpy is imported)
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

from agile_nav.ellipse import VelocityEllipse  # noqa: E402
from agile_nav.geometry import world_to_body_xy  # noqa: E402
from agile_nav.planning.feasibility import check_trajectory  # noqa: E402
from agile_nav.planning.footprint import Footprint  # noqa: E402
from agile_nav.gridmap import DistanceField, GridMap  # noqa: E402
from agile_nav.planning.optimizer import OptimizerConfig, optimize  # noqa: E402
from agile_nav.planning.pipeline import optimizer_config  # noqa: E402
from agile_nav.planning.search import KinodynamicSearch, SearchConfig  # noqa: E402
from agile_nav.sim.world import World  # noqa: E402

# Fig. 6: v_ref 0.8 m/s, w_ref 1.2 rad/s; the limits are OptimizerConfig's defaults (Fig. 6 too)
SEARCH_CFG = SearchConfig(search_v_ref=0.8, search_w_ref=1.2)


def run(world_name: str, overrides: dict):
    world = World.load(world_name)
    occ, origin = world.rasterize(0.05)
    gm = GridMap(occ.astype(bool), 0.05, origin)
    edf = DistanceField.from_gridmap(gm)
    fp = Footprint.from_rectangle()
    search = KinodynamicSearch(edf, fp, gm.bounds, SEARCH_CFG)
    rows = {}
    for yaw in (True, False):
        sr = search.plan(world.start, world.goal, yaw=yaw)
        if not sr.ok:
            raise SystemExit(f"search failed ({'yaw' if yaw else 'no yaw'}): {sr.reason} {sr.stats.get('message', '')}")
        cfg = optimizer_config(OptimizerConfig(**overrides), yaw)
        t0 = time.perf_counter()
        res = optimize(sr, edf, fp, cfg)
        opt_ms = (time.perf_counter() - t0) * 1e3
        kd, no = ("KD-T", "NO-T") if yaw else ("KDY-T", "NOY-T")
        rows[kd] = dict(traj=sr.trajectory, report=check_trajectory(sr.trajectory, edf, fp, cfg),
                        ms=sr.stats.get("search_ms", float("nan")))
        rows[no] = dict(traj=res.trajectory, report=res.feasibility, ms=opt_ms, result=res)
    return world, gm, edf, fp, rows


def print_table(rows, cfg: OptimizerConfig):
    print(f"doorway, parameters (Fig. 6 unless overridden): v_mx {cfg.nto_v_mx}, v_my {cfg.nto_v_my}, v_max {cfg.nto_v_max}, w_max {cfg.nto_w_max}, "
          f"a_max {cfg.nto_a_max}, w_dot_max {cfg.nto_w_dot_max}; search v_ref {SEARCH_CFG.search_v_ref}, "
          f"w_ref {SEARCH_CFG.search_w_ref}")
    hdr = (f"{'trajectory':<8} {'duration s':>10} {'max ellipse':>11} {'max |v_By|':>10} {'min clear m':>11} "
           f"{'max|v| xy':>9} {'max|a| xy':>9} {'max|w|':>7} {'max|dw|':>7} {'ms':>7}  dense check")
    print(hdr)
    print("-" * len(hdr))
    for name in ("NO-T", "NOY-T", "KD-T", "KDY-T"):
        r = rows[name]["report"]
        verdict = "pass" if r.ok else "FAIL: " + ", ".join(f"{k} {v:.2f}" for k, v in r.violations.items())
        print(f"{name:<8} {r.duration_s:>10.2f} {r.max_ellipse:>11.3f} {r.max_lateral_velocity:>10.3f} "
              f"{r.min_clearance_m:>11.3f} {r.max_speed_xy:>9.2f} {r.max_acc_xy:>9.2f} {r.max_omega:>7.2f} "
              f"{r.max_omega_dot:>7.2f} {rows[name]['ms']:>7.0f}  {verdict}")
    print("paper: NO-T 12 s, KD-T 21.26 s (ms: search time for KD, optimize time for NO)")


def plot(path, world, gm, edf, fp, rows, cfg: OptimizerConfig):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Ellipse

    names = ("NO-T", "NOY-T", "KD-T", "KDY-T")
    fig, axes = plt.subplots(3, 4, figsize=(22, 13), gridspec_kw={"height_ratios": [1.1, 1.0, 0.8]})
    x0, y0, x1, y1 = gm.bounds
    for col, name in enumerate(names):
        traj, rep = rows[name]["traj"], rows[name]["report"]
        t, p, v, _ = traj.sample_uniform(0.01)
        ax = axes[0, col]
        ax.imshow(np.clip(edf.values, -0.2, 1.5), origin="lower", cmap="gray",
                  extent=(edf.origin_xy[0], edf.origin_xy[0] + edf.values.shape[1] * edf.resolution,
                          edf.origin_xy[1], edf.origin_xy[1] + edf.values.shape[0] * edf.resolution))
        speed = np.hypot(v[:, 0], v[:, 1])
        sc = ax.scatter(p[:, 0], p[:, 1], c=speed, s=3, cmap="viridis", vmin=0, vmax=cfg.nto_v_max * np.sqrt(2))
        k = np.searchsorted(t, np.arange(0.0, traj.duration, 0.5))
        ax.quiver(p[k, 0], p[k, 1], np.cos(p[k, 2]), np.sin(p[k, 2]), color="tab:red", scale=25, width=0.004)
        for i in k[::2]:  # footprint outline every second arrow
            centers = fp.centers_world(p[i, 0], p[i, 1], p[i, 2])[0]
            for (cx, cy), r in zip(centers, fp.circles[:, 2]):
                ax.add_patch(plt.Circle((cx, cy), r, fill=False, lw=0.4, color="tab:orange"))
        ax.plot(*world.start[:2], "g^", ms=9)
        ax.plot(*world.goal[:2], "r*", ms=12)
        ax.set_xlim(x0, x1); ax.set_ylim(y0, y1); ax.set_aspect("equal")
        ax.set_title(f"{name}: {rep.duration_s:.2f} s, {'feasible' if rep.ok else 'infeasible'}")
        if col == 3:
            fig.colorbar(sc, ax=ax, fraction=0.03, label="|v| m/s")

        vbx, vby = world_to_body_xy(v[:, 0], v[:, 1], p[:, 2])
        ax = axes[1, col]
        ax.add_patch(Ellipse((0, 0), 2 * cfg.nto_v_mx, 2 * cfg.nto_v_my, fill=False, lw=2, color="tab:red"))
        ax.add_patch(plt.Rectangle((-cfg.nto_v_max, -cfg.nto_v_max), 2 * cfg.nto_v_max, 2 * cfg.nto_v_max, fill=False,
                                   ls="--", color="gray"))
        ax.scatter(vbx, vby, c=t, s=3, cmap="plasma")
        ax.set_xlim(-2.6, 2.6); ax.set_ylim(-1.6, 1.6); ax.set_aspect("equal")
        ax.set_xlabel("v_Bx m/s"); ax.set_ylabel("v_By m/s")
        ax.set_title(f"body velocity vs ellipse: max {rep.max_ellipse:.2f}, max |v_By| {rep.max_lateral_velocity:.2f}")

        ax = axes[2, col]
        ax.plot(t, v[:, 0], label="v_x"); ax.plot(t, v[:, 1], label="v_y"); ax.plot(t, v[:, 2], label="w")
        ax.plot(t, VelocityEllipse(cfg.nto_v_mx, cfg.nto_v_my).value(vbx, vby), "k", lw=1, label="ellipse")
        ax.axhline(1.0, color="k", ls=":", lw=0.8)
        ax.set_xlabel("t s"); ax.legend(loc="lower right", fontsize=8); ax.grid(alpha=0.3)
    fig.suptitle("doorway (paper Fig. 6): optimized (NO) vs search (KD), yaw free vs yaw = direction of travel (Y)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--world", default="doorway")
    ap.add_argument("--png", default="doorway_experiment.png")
    ap.add_argument("--v-max", type=float, default=OptimizerConfig().nto_v_max,
                    help="per-axis speed bound (Fig. 6: 1.2); a larger one lets the ellipse be the binding limit")
    args = ap.parse_args(argv)
    overrides = {"nto_v_max": args.v_max}
    world, gm, edf, fp, rows = run(args.world, overrides)
    cfg = OptimizerConfig(**overrides)
    print_table(rows, cfg)
    if args.png:
        plot(args.png, world, gm, edf, fp, rows, cfg)
        print(f"figure: {Path(args.png).resolve()}")
    return 0 if rows["NO-T"]["report"].ok and rows["NOY-T"]["report"].ok else 1


if __name__ == "__main__":
    sys.exit(main())
