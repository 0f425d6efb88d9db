"""The search roadmap (Alg. 1 lines 1-5): one state per grid cell of size delta_g, perturbed uniformly by
up to delta_b with a seeded generator, so runs repeat and (ix, iy) indices give O(1) neighbour access."""
from __future__ import annotations

import math

import numpy as np

from agile_nav.planning.footprint import Footprint
from agile_nav.planning.gridmap import DistanceField


def neighbour_offsets(radius_cells: int) -> np.ndarray:
    """(K, 2) integer (dix, diy) with 0 < dix^2 + diy^2 <= radius^2, nearest first."""
    r = int(radius_cells)
    d = np.arange(-r, r + 1)
    dx, dy = np.meshgrid(d, d, indexing="ij")
    dx, dy = dx.ravel(), dy.ravel()
    keep = (dx * dx + dy * dy <= r * r) & ((dx != 0) | (dy != 0))
    off = np.column_stack([dx[keep], dy[keep]])
    return off[np.lexsort((off[:, 1], off[:, 0], (off ** 2).sum(axis=1)))]


class Roadmap:
    """States `xy[iy, ix]` on a grid of `cell` metres anchored at `origin`; `valid` marks states whose
    footprint cannot be free at any yaw removed (EDF below the footprint's inner radius + margin)."""

    def __init__(self, bounds, cell: float, bias: float, seed: int = 0):
        if not (cell > 0) or not (0 <= bias) :
            raise ValueError(f"roadmap needs cell > 0 and bias >= 0, got {cell}, {bias}")
        x0, y0, x1, y1 = (float(b) for b in bounds)
        self.cell = float(cell)
        self.bias = float(bias)
        self.origin = (x0, y0)
        self.nx = max(1, int(math.ceil((x1 - x0) / cell - 1e-9)))
        self.ny = max(1, int(math.ceil((y1 - y0) / cell - 1e-9)))
        rng = np.random.default_rng(seed)
        ix, iy = np.meshgrid(np.arange(self.nx), np.arange(self.ny))
        jitter = rng.uniform(-1.0, 1.0, (self.ny, self.nx, 2)) * bias
        xy = np.empty((self.ny, self.nx, 2))
        xy[..., 0] = x0 + (ix + 0.5) * cell + jitter[..., 0]
        xy[..., 1] = y0 + (iy + 0.5) * cell + jitter[..., 1]
        # keep every state inside the map so the roadmap never proposes an out-of-map point
        xy[..., 0] = np.clip(xy[..., 0], x0, np.nextafter(x1, x0))
        xy[..., 1] = np.clip(xy[..., 1], y0, np.nextafter(y1, y0))
        self.xy = xy
        self.flat_xy = xy.reshape(-1, 2)
        self.valid = np.ones(self.ny * self.nx, dtype=bool)

    @property
    def size(self) -> int:
        return self.nx * self.ny

    def prune(self, edf: DistanceField, footprint: Footprint) -> "Roadmap":
        """Mark states that collide at every yaw invalid (one EDF query for the whole roadmap)."""
        d = edf.distance(self.flat_xy)
        self.valid = d >= footprint.inner_radius + footprint.margin
        return self

    def cell_of(self, xy) -> tuple[int, int]:
        """(ix, iy) of the grid cell holding a point (clamped into the grid)."""
        ix = int(np.clip(math.floor((xy[0] - self.origin[0]) / self.cell), 0, self.nx - 1))
        iy = int(np.clip(math.floor((xy[1] - self.origin[1]) / self.cell), 0, self.ny - 1))
        return ix, iy

    def index(self, ix, iy):
        return iy * self.nx + ix

    def nearest_valid(self, xy, radius: float, accept) -> int | None:
        """Flat index of the valid state nearest to xy within radius for which accept(indices) -> bool
        array is true, or None."""
        r_cells = int(math.ceil(radius / self.cell)) + 1
        ix, iy = self.cell_of(xy)
        xs = np.arange(max(0, ix - r_cells), min(self.nx, ix + r_cells + 1))
        ys = np.arange(max(0, iy - r_cells), min(self.ny, iy + r_cells + 1))
        gx, gy = np.meshgrid(xs, ys)
        idx = self.index(gx.ravel(), gy.ravel())
        idx = idx[self.valid[idx]]
        dist = np.hypot(*(self.flat_xy[idx] - np.asarray(xy[:2])).T)
        idx, dist = idx[dist <= radius], dist[dist <= radius]
        if len(idx) == 0:
            return None
        order = np.argsort(dist, kind="stable")
        ok = accept(idx[order])
        return int(idx[order][np.argmax(ok)]) if ok.any() else None
