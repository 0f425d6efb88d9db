"""Where to plan to when the goal is far away or beyond the known map: the local target of the replanner.

The online loop plans a receding horizon, not the whole way: searching and optimizing 30 m of corridor
takes ~0.6 s, a 6-8 m horizon a fraction of it. `GoalGuidance` ranks every coarse cell by a cost-to-go
toward the goal and picks, among the cells the robot can reach within `horizon` metres on the planning
map, the one with the least cost-to-go: the goal itself when it is that close, else the best points
toward it, ranked (a frontier point when the planning map treats unknown space as obstacle; the
replanner takes the first with a free pose near it). Reachable means through passages that clear the
footprint's inscribed circle by `passage_slack`: a door seen half, its far jamb still unknown and so
occupied, leaves a strip of millimetres the search cannot thread; it stays a frontier until seen.

Cost-to-go: Dijkstra on a coarse grid of the known obstacles only (a cell is open when some point in it
admits the footprint's inscribed circle, so narrow doors stay open) (unknown space is optimistic here, so
the ranking is not fooled by the edge of the known map), from a virtual source linked to the goal cell
(cost 0) and to every cell by `detour_factor` x its straight-line distance to the goal. A cell that
cannot reach the goal through known free space is thus still ranked by how close it gets; a goal outside
the map (factor 1) makes the ranking a straight-line one. The same links also cap the cost of a connected
cell at that factor x its straight distance, which leaves a basin in front of a wall whose way round is a
longer detour (a robot north of the doorway world's wall, the door 4.5 m away); `cap_detours=False` links
the virtual source only to cells that cannot reach the goal, so a connected cell's cost is its path
length and no such basin exists (the replanner's fallback when no target makes progress).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from agile_nav.planning.footprint import Footprint
from agile_nav.gridmap import DistanceField, GridMap

_NEIGHBOURS = ((0, 1), (1, 0), (1, 1), (1, -1))  # each undirected 8-neighbour pair once


@dataclass
class Target:
    pose: np.ndarray  # (3,) x, y, yaw to plan to
    final: bool  # True: the goal itself; False: an intermediate point toward it
    cost_to_go: float  # guidance cost-to-go of the target (m)
    path_distance: float  # coarse path distance from the start (m)


def grid_edges(traversable: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Both directions of every 8-neighbour edge between traversable cells: (src, dst, length)."""
    h, w = traversable.shape
    idx = np.arange(h * w).reshape(h, w)
    src, dst, lens = [], [], []
    for di, dj in _NEIGHBOURS:
        r0, r1 = 0, h - di
        c0, c1 = max(0, -dj), w - max(0, dj)
        a = idx[r0:r1, c0:c1]
        b = idx[r0 + di:r1 + di, c0 + dj:c1 + dj]
        keep = traversable[r0:r1, c0:c1] & traversable[r0 + di:r1 + di, c0 + dj:c1 + dj]
        a, b = a[keep], b[keep]
        length = cell * math.hypot(di, dj)
        src += [a, b]
        dst += [b, a]
        lens += [np.full(2 * len(a), length)]
    return np.concatenate(src), np.concatenate(dst), np.concatenate(lens)


def nearest_free_pose(edf: DistanceField, footprint: Footprint, pose, radius: float) -> np.ndarray | None:
    """The pose nearest to `pose` (same yaw) on the EDF's cell centres within `radius` whose footprint is
    free, or None. `pose` itself when it is free."""
    x, y, yaw = (float(v) for v in pose)
    if footprint.is_free(edf, x, y, yaw)[0]:
        return np.array([x, y, yaw])
    res = edf.resolution
    n = int(math.ceil(radius / res))
    d = np.arange(-n, n + 1) * res
    dx, dy = (a.ravel() for a in np.meshgrid(d, d))
    keep = np.hypot(dx, dy) <= radius
    dx, dy = dx[keep], dy[keep]
    order = np.argsort(np.hypot(dx, dy), kind="stable")
    cx, cy = x + dx[order], y + dy[order]
    free = footprint.is_free(edf, cx, cy, np.full(len(cx), yaw))
    if not free.any():
        return None
    k = int(np.argmax(free))
    return np.array([cx[k], cy[k], yaw])


class GoalGuidance:
    """Cost-to-go toward one goal on one map; `target(start, horizon)` picks the local target."""

    def __init__(self, gridmap: GridMap, edf: DistanceField, footprint: Footprint, goal, cell: float = 0.2,
                 detour_factor: float = 3.0, passage_slack: float = 0.0, cap_detours: bool = True):
        self.goal = np.asarray(goal, dtype=float).reshape(3)
        self.cell = float(cell)
        x0, y0, x1, y1 = gridmap.bounds
        self.origin = (x0, y0)
        self.w = max(1, int(math.ceil((x1 - x0) / cell - 1e-9)))
        self.h = max(1, int(math.ceil((y1 - y0) / cell - 1e-9)))
        xs = x0 + (np.arange(self.w) + 0.5) * cell
        ys = y0 + (np.arange(self.h) + 0.5) * cell
        gx, gy = np.meshgrid(xs, ys)
        self.centers = np.column_stack([gx.ravel(), gy.ravel()])
        # a cell counts when some point of it admits the footprint's inscribed circle (the search's own
        # precheck rule, guide.py): the EDF's best value over points 1/4 cell apart inside it, so doors
        # narrower than a coarse cell stay open (a 0.55 m door has a 6 cm strip of valid origins)
        need = float(footprint.inner_radius + footprint.margin)
        self._sub = (np.arange(4) + 0.5) / 4 * cell - 0.5 * cell
        # targets are chosen on the planning map only through passages with `passage_slack` to spare: a
        # door seen half (its far jamb still unknown, so occupied) can leave a strip of a few mm, which
        # the search cannot thread; the target then stays on this side until the lidar sees the door
        self.plannable = (self._block_max(edf) >= need + passage_slack).reshape(self.h, self.w)
        self._plan_graph = None
        self.cap_detours = bool(cap_detours)
        self._gridmap, self._unknown = gridmap, None
        self.guide_ok = self._guide(gridmap, need, detour_factor)

    def _sub_points(self) -> np.ndarray:
        """(h * w * 16, 2) a 4 x 4 lattice of points inside each coarse cell, cell by cell."""
        sx, sy = np.meshgrid(self._sub, self._sub)
        return (self.centers[:, None, :] + np.column_stack([sx.ravel(), sy.ravel()])[None]).reshape(-1, 2)

    def _block_max(self, edf: DistanceField) -> np.ndarray:
        """(h * w,) the EDF's largest value over a 4 x 4 lattice of points inside each coarse cell."""
        return edf.distance(self._sub_points()).reshape(len(self.centers), -1).max(axis=1)

    # ---- construction -------------------------------------------------------------------------
    def _guide(self, gridmap: GridMap, need: float, detour_factor: float) -> bool:
        known = gridmap.occupied if gridmap.unknown is None else gridmap.occupied & ~gridmap.unknown
        known_edf = DistanceField.from_gridmap(GridMap(known, gridmap.resolution, gridmap.origin_xy))
        trav = (self._block_max(known_edf) >= need).reshape(self.h, self.w)
        n = self.h * self.w
        src, dst, lens = grid_edges(trav, self.cell)
        gcell = self._cell_of(self.goal[:2])
        inside = gcell is not None
        straight = np.hypot(*(self.centers - self.goal[:2]).T)
        factor = detour_factor if inside else 1.0
        cand = np.flatnonzero(trav.ravel())
        if inside and not self.cap_detours:
            # the straight-line links only next to the goal (its own cell may be too tight to count) and
            # where the goal is out of reach
            near = cand[straight[cand] <= 1.5 * self.cell]
            dist = dijkstra(csr_matrix((lens, (src, dst)), shape=(n, n)), directed=True, indices=[gcell, *near],
                            min_only=True)
            cand = cand[~np.isfinite(dist[cand]) | (straight[cand] <= 1.5 * self.cell)]
        vsrc = [np.full(len(cand), n)]
        vdst = [cand]
        vlen = [factor * straight[cand] + 1e-6]
        if inside:
            vsrc.append([n]); vdst.append([gcell]); vlen.append([1e-6])
        graph = csr_matrix((np.concatenate([lens, *vlen]), (np.concatenate([src, *vsrc]), np.concatenate([dst, *vdst]))),
                           shape=(n + 1, n + 1))
        cost, pred = dijkstra(graph, directed=True, indices=n, return_predecessors=True)
        self.cost = cost[:n].reshape(self.h, self.w)
        self.pred = pred[:n]
        self._n = n
        return bool(np.isfinite(self.cost).any())

    def _cell_of(self, xy) -> int | None:
        j = int(math.floor((xy[0] - self.origin[0]) / self.cell))
        i = int(math.floor((xy[1] - self.origin[1]) / self.cell))
        if 0 <= i < self.h and 0 <= j < self.w:
            return i * self.w + j
        return None

    # ---- queries --------------------------------------------------------------------------------
    def cost_to_go(self, xy) -> float:
        k = self._cell_of(xy)
        return float(self.cost.ravel()[k]) if k is not None else float(np.hypot(*(np.asarray(xy)[:2] - self.goal[:2])))

    def target(self, start, horizon: float, final_reach: float | None = None, max_candidates: int = 1):
        """The local target from start (x, y, ...) within `horizon` m of coarse path distance on the
        planning map (the goal itself when it lies within `final_reach`, default 1.5 horizon, so no
        short last leg is left over); None when nothing is reachable. With max_candidates > 1, the
        intermediate targets come as a list, best first (the final goal stays a single Target)."""
        final_reach = 1.5 * horizon if final_reach is None else max(final_reach, horizon)
        start = np.asarray(start, dtype=float)
        s = self._start_cell(start[:2])
        if s is None:
            return None
        if self._plan_graph is None:
            src, dst, lens = grid_edges(self.plannable, self.cell)
            self._plan_graph = csr_matrix((lens, (src, dst)), shape=(self._n, self._n))
        dist = dijkstra(self._plan_graph, directed=True, indices=s, limit=final_reach + 1e-9)
        reach = np.isfinite(dist)
        if self._cell_of(self.goal[:2]) is not None and reach.any():
            # final when a reachable cell lies next to the goal (its own cell may be too tight to count)
            near = np.flatnonzero(reach & (np.hypot(*(self.centers - self.goal[:2]).T) <= 1.5 * self.cell))
            if len(near):
                return Target(self.goal.copy(), True, 0.0, float(dist[near].min()))
        reach &= dist <= horizon + 1e-9
        cost = np.where(reach, self.cost.ravel(), np.inf)
        # ties (e.g. a straight-line ranking beyond the map edge) go to the farther cell
        order = np.lexsort((-dist, cost)) if reach.any() else np.array([s])
        ranked = [int(k) for k in order[:max_candidates] if np.isfinite(cost[k])]
        if not ranked:
            return None
        out = [Target(np.array([*self.centers[k], self._heading(k)]), False, float(cost[k]), float(dist[k]))
               for k in ranked]
        return out if max_candidates > 1 else out[0]

    def way_unknown(self, start) -> bool:
        """The guidance's way from start to the goal crosses never-observed space (a coarse cell holding
        some): a map that fills in may open it or close it."""
        gm = self._gridmap
        if gm.unknown is None or not gm.unknown.any():
            return False
        if self._unknown is None:
            pts = self._sub_points()
            rc = gm.world_to_cell(pts)
            inside = gm.contains(pts)
            hit = np.zeros(len(pts), dtype=bool)
            hit[inside] = gm.unknown[rc[inside, 0], rc[inside, 1]]
            self._unknown = hit.reshape(len(self.centers), -1).any(axis=1)
        k = self._start_cell(np.asarray(start, dtype=float)[:2])
        while k is not None and 0 <= k < self._n:
            if self._unknown[k]:
                return True
            k = int(self.pred[k])
        return False

    def _start_cell(self, xy) -> int | None:
        """The planning cell of the start, or the nearest plannable one within 1 m."""
        k = self._cell_of(xy)
        flat = self.plannable.ravel()
        if k is not None and flat[k]:
            return k
        cand = np.flatnonzero(flat)
        if len(cand) == 0:
            return None
        d = np.hypot(*(self.centers[cand] - xy).T)
        j = int(np.argmin(d))
        return int(cand[j]) if d[j] <= 1.0 else None

    def _heading(self, k: int, steps: int = 3) -> float:
        """Direction of travel at cell k: toward the cell a few steps further down the cost-to-go."""
        xy = self.centers[k]
        cur = k
        for _ in range(steps):
            nxt = self.pred[cur]
            if nxt < 0 or nxt >= self._n:  # reached the virtual source: head straight for the goal
                break
            cur = int(nxt)
        d = (self.centers[cur] if cur != k else self.goal[:2]) - xy
        if cur == k or np.hypot(*d) < 1e-9:
            d = self.goal[:2] - xy
        return float(math.atan2(d[1], d[0]))
