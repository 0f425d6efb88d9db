"""A plan drawn like the paper's Fig. 3 / Fig. 6: map, EDF, the expanded roadmap edges, the trajectory
with yaw arrows (and footprints) at intervals."""
from __future__ import annotations

import numpy as np


def plot_plan(path, objects: dict, title: str = "", arrow_dt: float = 0.5, ax=None):
    """Write a PNG of `objects` (the '_objects' of `plan_on_map(..., keep_objects=True)`: gridmap, edf,
    footprint, search, trajectory). With `ax` given, draws into it and writes nothing."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    gm, edf, fp = objects["gridmap"], objects["edf"], objects["footprint"]
    found, traj = objects.get("search"), objects.get("trajectory")
    own = ax is None
    if own:
        x0, y0, x1, y1 = gm.bounds
        aspect = (y1 - y0) / max(x1 - x0, 1e-9)
        fig, ax = plt.subplots(figsize=(12, max(3.0, 12 * aspect) + 0.8))
    ex0, ey0 = edf.origin_xy
    h, w = edf.shape
    extent = (ex0, ex0 + w * edf.resolution, ey0, ey0 + h * edf.resolution)
    im = ax.imshow(np.clip(edf.values, -0.5, 2.0), origin="lower", extent=extent, cmap="viridis", alpha=0.85)
    bx0, by0, bx1, by1 = gm.bounds
    ax.imshow(np.ma.masked_where(~gm.occupied, gm.occupied), origin="lower", extent=(bx0, bx1, by0, by1),
              cmap="gray_r", vmin=0, vmax=1)
    if found is not None and found.tree is not None and len(found.tree):
        for curve in found.tree:
            ax.plot(curve[:, 0], curve[:, 1], color="white", lw=0.4, alpha=0.6)
    if traj is not None:
        t = traj.uniform_times(0.02)
        p = traj.evaluate(t)
        ax.plot(p[:, 0], p[:, 1], color="red", lw=2, label=f"trajectory ({traj.duration:.2f} s)")
        ta = traj.uniform_times(max(arrow_dt, traj.duration / 30.0))  # at most ~30 arrows
        pa = traj.evaluate(ta)
        ax.quiver(pa[:, 0], pa[:, 1], np.cos(pa[:, 2]), np.sin(pa[:, 2]), color="orange", scale=25, width=0.003,
                  zorder=5, label="yaw")
        centers = fp.centers_world(pa[:, 0], pa[:, 1], pa[:, 2])
        for pose in centers:
            for (cx, cy), r in zip(pose, fp.circles[:, 2]):
                ax.add_patch(plt.Circle((cx, cy), r, fill=False, color="orange", lw=0.4, alpha=0.7))
    if found is not None and len(found.waypoints):
        wp = found.waypoints
        ax.plot(wp[:, 0], wp[:, 1], "o", color="cyan", ms=3, label="search waypoints")
    ax.set_xlim(gm.bounds[0], gm.bounds[2])
    ax.set_ylim(gm.bounds[1], gm.bounds[3])
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    if title:
        ax.set_title(title)
    ax.legend(loc="upper right", fontsize=8)
    if own:
        fig.colorbar(im, ax=ax, label="signed distance [m]", shrink=0.8)
        fig.tight_layout()
        fig.savefig(path, dpi=120)
        plt.close(fig)
    return ax
