"""The search roadmap (Alg. 1 lines 1-5): one state per grid cell of size delta_g, perturbed uniformly by
up to delta_b, seeded so runs repeat; (ix, iy) indices give O(1) neighbour access.

The cells are anchored at the world origin and each perturbation is a hash of (global cell, seed), so a
local window that moves with the robot keeps the same states where windows overlap (stable replanning).
"""
from __future__ import annotations

import math

import numpy as np

from agile_nav.planning.footprint import Footprint
from agile_nav.gridmap import DistanceField


def neighbour_offsets(radius_cells: int) -> np.ndarray:
    """(K, 2) integer (dix, diy) with 0 < dix^2 + diy^2 <= radius^2, nearest first."""
    r = int(radius_cells)
    d = np.arange(-r, r + 1)
    dx, dy = np.meshgrid(d, d, indexing="ij")
    dx, dy = dx.ravel(), dy.ravel()
    keep = (dx * dx + dy * dy <= r * r) & ((dx != 0) | (dy != 0))
    off = np.column_stack([dx[keep], dy[keep]])
    return off[np.lexsort((off[:, 1], off[:, 0], (off ** 2).sum(axis=1)))]


def hash_uniform(ix, iy, seed: int, salt: int) -> np.ndarray:
    """Uniform [0, 1) numbers that depend only on (ix, iy, seed, salt) (splitmix64 finaliser)."""
    with np.errstate(over="ignore"):
        z = (np.asarray(ix, dtype=np.int64).astype(np.uint64) * np.uint64(0x9E3779B97F4A7C15)
             ^ np.asarray(iy, dtype=np.int64).astype(np.uint64) * np.uint64(0xC2B2AE3D27D4EB4F)
             ^ np.uint64((seed * 0x165667B19E3779F9 + salt * 0x27D4EB2F165667C5) % 2 ** 64))
        z ^= z >> np.uint64(30)
        z *= np.uint64(0xBF58476D1CE4E5B9)
        z ^= z >> np.uint64(27)
        z *= np.uint64(0x94D049BB133111EB)
        z ^= z >> np.uint64(31)
    return (z >> np.uint64(11)).astype(np.float64) * (1.0 / 2 ** 53)


class Roadmap:
    """States `xy[iy, ix]` on a grid of `cell` metres anchored at `origin`; `valid` marks states whose
    footprint cannot be free at any yaw removed (EDF below the footprint's inner radius + margin)."""

    def __init__(self, bounds, cell: float, bias: float, seed: int = 0):
        if not (cell > 0) or not (0 <= bias) :
            raise ValueError(f"roadmap needs cell > 0 and bias >= 0, got {cell}, {bias}")
        x0, y0, x1, y1 = (float(b) for b in bounds)
        self.cell = float(cell)
        self.bias = float(bias)
        gx0, gy0 = math.floor(x0 / cell + 1e-9), math.floor(y0 / cell + 1e-9)  # first global cell
        self.origin = (gx0 * cell, gy0 * cell)
        self.nx = max(1, int(math.ceil((x1 - self.origin[0]) / cell - 1e-9)))
        self.ny = max(1, int(math.ceil((y1 - self.origin[1]) / cell - 1e-9)))
        ix, iy = np.meshgrid(np.arange(self.nx) + gx0, np.arange(self.ny) + gy0)
        xy = np.empty((self.ny, self.nx, 2))
        xy[..., 0] = (ix + 0.5) * cell + (2.0 * hash_uniform(ix, iy, seed, 0) - 1.0) * bias
        xy[..., 1] = (iy + 0.5) * cell + (2.0 * hash_uniform(ix, iy, seed, 1) - 1.0) * bias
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
