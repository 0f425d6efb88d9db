"""Geometry before kinodynamics: where can the footprint's inscribed circle go at all, and which way.

Every pose of the footprint has its body origin at EDF >= inner radius + margin (the circle through the
middle of the body must be free, whatever the yaw), so a path of poses is, first of all, a path of that
circle. On the EDF's cell grid that is a necessary condition we can decide exactly and fast:

- a point whose bilinear EDF reaches `need` lies in an interpolation cell with a corner (a cell centre)
  at or above `need`, and that corner is within the 3 x 3 block around the point's nearest cell centre;
  so every continuous path of valid origins maps to an 8-connected chain of cells whose 3 x 3 maximum is
  >= need. `passable` labels those cells once per map (scipy, a few ms); start and goal in different
  components means no pose path exists (`goal_unreachable` without touching the roadmap);
- `GuideField` runs Dijkstra from the goal over the same cells (numba, `kernels.grid_dijkstra`), each
  step weighted up where the clearance is small, so its descent from the start (the guide path) keeps to
  the middle of doors and passages (close to the EDF's ridge, the medial axis). Its cost-to-go is the
  search's heuristic once the plain Alg. 1 try has failed, and its path seeds roadmap states through the
  narrow places (see search.KinodynamicSearch._guided).
"""
from __future__ import annotations

import math

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from agile_nav.gridmap import DistanceField
from agile_nav.planning import kernels
from agile_nav.planning.footprint import Footprint

_EIGHT = np.ones((3, 3), dtype=bool)


class Passable:
    """The 8-connected components of cells the footprint's inscribed circle can occupy (one per map)."""

    def __init__(self, edf: DistanceField, footprint: Footprint):
        self.edf = edf
        self.need = footprint.inner_radius + footprint.margin
        self.mask = ndimage.maximum_filter(edf.values, size=3, mode="nearest") >= self.need
        self.labels, self.count = ndimage.label(self.mask, structure=_EIGHT)

    def cell(self, xy) -> tuple[int, int]:
        """(row, col) of the cell centre nearest to xy, clipped into the grid."""
        e = self.edf
        h, w = e.values.shape
        c = int(np.clip(math.floor((xy[0] - e.origin_xy[0]) / e.resolution), 0, w - 1))
        r = int(np.clip(math.floor((xy[1] - e.origin_xy[1]) / e.resolution), 0, h - 1))
        return r, c

    def connected(self, a_xy, b_xy) -> bool:
        la, lb = self.labels[self.cell(a_xy)], self.labels[self.cell(b_xy)]
        return bool(la > 0 and la == lb)


class GuideField:
    """Clearance-weighted cost-to-go to the goal over the `Passable` cells, on blocks of 2 x 2 EDF cells
    (a block is passable when one of its cells is, with that cell's best clearance: 4x fewer cells for
    Dijkstra, still a superset of the pose paths), its guide path from a start, and heuristic look-ups."""

    def __init__(self, passable: Passable, goal_xy, clear_ref: float, clear_weight: float, block: int = 2):
        self.p = passable
        e = passable.edf
        self.k = int(block)
        self.res = e.resolution * self.k
        self.origin = np.array(e.origin_xy, dtype=float)
        h, w = e.values.shape
        hb, wb = -(-h // self.k), -(-w // self.k)
        pad = ((0, hb * self.k - h), (0, wb * self.k - w))
        clear = np.pad(np.where(passable.mask, e.values - passable.need, -np.inf), pad, constant_values=-np.inf)
        blocks = clear.reshape(hb, self.k, wb, self.k).transpose(0, 2, 1, 3).reshape(hb, wb, self.k * self.k)
        best = blocks.argmax(axis=2)
        clear = np.take_along_axis(blocks, best[..., None], axis=2)[..., 0]
        # the centre of each block's best cell: where the guide path runs (the ridge through a door)
        rows = np.arange(hb)[:, None] * self.k + best // self.k
        cols = np.arange(wb)[None, :] * self.k + best % self.k
        self._ridge = np.stack([e.origin_xy[0] + (cols + 0.5) * e.resolution,
                                e.origin_xy[1] + (rows + 0.5) * e.resolution], axis=-1)
        self.free = np.isfinite(clear)
        r, c = self.block_of(goal_xy)
        self.cost = kernels.grid_dijkstra(self.free, np.where(self.free, clear, 0.0), r, c, self.res,
                                          float(clear_ref), float(clear_weight))
        self.shape = self.cost.shape

    def block_of(self, xy) -> tuple[int, int]:
        r, c = self.p.cell(xy)
        return r // self.k, c // self.k

    def heuristic(self, xy) -> np.ndarray:
        """(N,) cost-to-go at points: the least finite value of the 2 x 2 block centres around each point
        plus the distance to that centre (inf where none is finite)."""
        xy = np.atleast_2d(np.asarray(xy, dtype=float))
        h, w = self.shape
        u = (xy - self.origin) / self.res - 0.5
        base = np.floor(u).astype(np.int64)
        best = np.full(len(xy), np.inf)
        for dc in (0, 1):
            for dr in (0, 1):
                c = np.clip(base[:, 0] + dc, 0, w - 1)
                r = np.clip(base[:, 1] + dr, 0, h - 1)
                centre = self.origin + (np.column_stack([c, r]) + 0.5) * self.res
                v = self.cost[r, c] + np.hypot(*(xy - centre).T)
                np.minimum(best, v, out=best)
        return best

    def path(self, start_xy, max_steps: int = 100000) -> np.ndarray:
        """(M, 2) world points of the steepest descent from the start's block to the goal, each at the
        centre of the EDF cell of largest clearance in its block (on the ridge through a door); empty
        when the start's block cannot reach the goal."""
        r, c = self.block_of(start_xy)
        if not math.isfinite(self.cost[r, c]):  # the nearest block may be just off the component
            rr, cc = np.meshgrid(np.arange(r - 1, r + 2), np.arange(c - 1, c + 2), indexing="ij")
            rr, cc = np.clip(rr.ravel(), 0, self.shape[0] - 1), np.clip(cc.ravel(), 0, self.shape[1] - 1)
            k = int(np.argmin(self.cost[rr, cc]))
            if not math.isfinite(self.cost[rr[k], cc[k]]):
                return np.zeros((0, 2))
            r, c = int(rr[k]), int(cc[k])
        blocks = kernels.descend(self.cost, r, c, max_steps)
        return self._ridge[blocks[:, 0], blocks[:, 1]]


def resample(points: np.ndarray, spacing: float) -> np.ndarray:
    """Points every `spacing` metres of arc length along a polyline (its ends included)."""
    if len(points) < 2:
        return points.copy()
    seg = np.hypot(*np.diff(points, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(1, int(math.ceil(s[-1] / spacing)))
    q = np.linspace(0.0, s[-1], n + 1)
    return np.column_stack([np.interp(q, s, points[:, 0]), np.interp(q, s, points[:, 1])])


def band_states(bounds, cell: float, seed: int, near_xy: np.ndarray, band: float, level: int) -> np.ndarray:
    """A perturbed grid of `cell` metres (Alg. 1's sampling, bias cell / 2) restricted to within `band`
    of the points near_xy (M, 2): the progressive densification around the guide path."""
    from agile_nav.planning.roadmap import Roadmap
    rm = Roadmap(bounds, cell, 0.5 * cell, seed + 7919 * level)
    xy = rm.flat_xy
    if len(near_xy) == 0:
        return np.zeros((0, 2))
    d, _ = cKDTree(near_xy).query(xy, distance_upper_bound=band)
    return xy[np.isfinite(d)]
