"""Kinodynamic LazyPRM* (Alg. 1): A* over the perturbed-grid roadmap with OBVP edges (Eq. 1), the yaw-aware
edge cost of Eq. (2) and lazy collision checking.

Lazy means an edge is collision-checked only when it is popped from the open set, i.e. when its child
would be closed through it: candidates are pushed unchecked with their cost, so most edges that are
generated are never checked. A node's state (yaw, velocity) is fixed by the edge that closes it.

Heuristic: the Euclidean distance to the goal. It is admissible and consistent because every edge costs at
least its chord. A yaw term lambda_yaw * wrap(goal_yaw - yaw)^2 would not be: a total turn D spread over
n edges costs only lambda_yaw * D^2 / n, and n is unbounded (perturbed neighbours can be arbitrarily close),
so the only yaw lower bound valid for every path is 0.
"""
from __future__ import annotations

import heapq
import itertools
import math
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from agile_nav.geometry import wrap_angle
from agile_nav.params import check_config
from agile_nav.planning import guide, kernels, obvp
from agile_nav.planning.footprint import Footprint
from agile_nav.gridmap import DistanceField, GridMap
from agile_nav.planning.roadmap import Roadmap, neighbour_offsets
from agile_nav.planning.trajectory import PiecewisePolynomial


@dataclass
class SearchConfig:
    search_grid_size: float = field(default=0.4, metadata={"help": "roadmap cell size delta_g (m)", "gt": 0})
    search_grid_bias: float = field(default=0.2, metadata={"help": "max uniform perturbation delta_b of a roadmap state (m)", "ge": 0})
    search_neighbor_radius: int = field(default=3, metadata={"help": "neighbours within this many cells are connected", "ge": 1})
    search_lambda_yaw: float = field(default=0.06, metadata={"help": "weight of the squared yaw change in the edge cost, Eq. 2", "ge": 0})
    search_v_ref: float = field(default=1.2, metadata={"help": "reference linear speed for edge durations (m/s)", "gt": 0})
    search_w_ref: float = field(default=1.2, metadata={"help": "reference yaw rate for edge durations (rad/s)", "gt": 0})
    search_max_iterations: int = field(default=1200, metadata={"help": "max nodes closed (A* pops) before giving up", "ge": 1})
    search_collision_dt: float = field(default=0.01, metadata={"help": "time step of the footprint check along an edge (s)", "gt": 0})
    search_seed: int = field(default=0, metadata={"help": "seed of the roadmap perturbation", "ge": 0})
    search_goal_snap_radius: float = field(default=0.5, metadata={"help": "a goal in collision moves to the nearest safe roadmap state within this radius (m)", "ge": 0})
    search_shortcut: bool = field(default=True, metadata={"help": "after A*, join path nodes by single collision-free OBVP edges where that lowers the Eq. 2 cost (straighter, fewer segments)"})
    search_precheck: bool = field(default=True, metadata={"help": "answer goal_unreachable at once when no 8-connected chain of EDF cells admits the footprint's inscribed circle from start to goal (a necessary condition, see guide.py)"})
    search_complete: bool = field(default=True, metadata={"help": "when Alg. 1 on the perturbed grid fails, run the guided search: yaw hypotheses per state, guide-path states, clearance-weighted grid cost-to-go as heuristic, densification rounds"})
    search_yaw_bins: int = field(default=8, metadata={"help": "guided search: a roadmap state holds one node per yaw bin of 2 pi / bins (several yaw and velocity hypotheses per state)", "ge": 1})
    search_guide_clearance: float = field(default=0.3, metadata={"help": "guide path: clearance above the inscribed circle's need (m) below which a grid step costs more", "gt": 0})
    search_guide_weight: float = field(default=3.0, metadata={"help": "guide path: extra cost factor of a step at zero clearance (keeps the guide on the passages' middle)", "ge": 0})
    search_guide_spacing: float = field(default=0.15, metadata={"help": "guided search: spacing of the roadmap states seeded along the guide path (m)", "gt": 0})
    search_grid_skip_detour: float = field(default=1.25, metadata={"help": "skip the Alg. 1 try (go to the guided search) when the guide path is longer than this times the straight line", "gt": 0})
    search_grid_skip_strip: float = field(default=0.2, metadata={"help": "skip the Alg. 1 try when the guide path's narrowest strip of valid body origins is narrower than this (m; a door of about 0.44 m + this)", "ge": 0})
    search_grid_recheck: float = field(default=1.0, metadata={"help": "when the Alg. 1 trajectory takes longer than this times the guide path's length at search_v_ref (Alg. 1's grid took a detour the guide avoids), also run the guided search and keep the shorter; 0: never", "ge": 0})
    search_heuristic_weight: float = field(default=1.0, metadata={"help": "guided search: weight of the guide cost-to-go in f = g + w h", "ge": 0})
    search_guided_iterations: int = field(default=4000, metadata={"help": "guided search: max nodes closed per densification round", "ge": 1})
    search_densify_rounds: int = field(default=2, metadata={"help": "guided search: rounds that halve the cell of an extra perturbed grid around the guide path when a round fails", "ge": 0})
    search_densify_band: float = field(default=1.0, metadata={"help": "guided search: the extra grid covers points within this distance of the guide path (m)", "gt": 0})
    search_cpu_limit: float = field(default=0.0, metadata={"help": "give up (iteration_limit) after this many CPU seconds of one search call; 0: no limit (the online replanner sets its own, replanner_search_cpu_limit)", "ge": 0})


_PLANS_IN_PROCESS = 0  # plans made in this process: the first is "cold" (first calls, caches empty)


class Reason:
    OK = "ok"
    GOAL_MOVED = "goal_moved"  # still ok: the goal was in collision and moved to a safe roadmap state
    INVALID_INPUT = "invalid_input"
    START_OUTSIDE_MAP = "start_outside_map"
    GOAL_OUTSIDE_MAP = "goal_outside_map"
    START_IN_COLLISION = "start_in_collision"
    GOAL_IN_COLLISION = "goal_in_collision"
    UNREACHABLE = "goal_unreachable"
    ITERATION_LIMIT = "iteration_limit"


@dataclass
class SearchResult:
    ok: bool
    reason: str
    waypoints: np.ndarray  # (M, 3) x, y, yaw (yaw continuous, unwrapped)
    times: np.ndarray  # (M,) time of each waypoint from the start
    velocities: np.ndarray  # (M, 3)
    trajectory: PiecewisePolynomial | None  # the piecewise cubic KD-T
    stats: dict = field(default_factory=dict)
    tree: np.ndarray | None = None  # (E, S, 2) xy samples of every edge that closed a node (for plots)


class KinodynamicSearch:
    """Plans [x, y, yaw] from a start state to a goal pose on one map. Build once per map; `plan` many times."""

    def __init__(self, edf: DistanceField, footprint: Footprint, bounds, config: SearchConfig | None = None):
        self.cfg = config or SearchConfig()
        check_config(self.cfg)  # the ranges in SearchConfig's field metadata
        self.edf = edf
        self.footprint = footprint
        self.bounds = tuple(float(b) for b in bounds)
        self.roadmap = Roadmap(self.bounds, self.cfg.search_grid_size, self.cfg.search_grid_bias,
                               self.cfg.search_seed).prune(edf, footprint)
        self._tables = kernels.EdfTables(edf, footprint)
        self._cpu_t0 = 0.0  # thread CPU time at the start of the current plan() call
        self._start_relief = None  # (start xy, need reduction) while planning out of a start inside the margin
        self.offsets = neighbour_offsets(self.cfg.search_neighbor_radius)
        self._offsets_with_self = np.vstack([[0, 0], self.offsets])
        rm = self.roadmap
        # neighbour table (cells, K) of flat indices; out-of-grid entries point to the sentinel size + 2
        self._cell_x = np.tile(np.arange(rm.nx), rm.ny)
        self._cell_y = np.repeat(np.arange(rm.ny), rm.nx)
        cx = self._cell_x[:, None] + self.offsets[None, :, 0]
        cy = self._cell_y[:, None] + self.offsets[None, :, 1]
        inside = (cx >= 0) & (cx < rm.nx) & (cy >= 0) & (cy < rm.ny)
        self._nbr = np.where(inside, cy * rm.nx + cx, rm.size + 2)
        # the map's inscribed-circle components (the precheck's and the guide's grid), built with the map
        self._passable = guide.Passable(edf, footprint) if self.cfg.search_precheck else None

    def _passable_cells(self) -> guide.Passable:
        if getattr(self, "_passable", None) is None:
            self._passable = guide.Passable(self.edf, self.footprint)
        return self._passable

    @classmethod
    def from_gridmap(cls, gm: GridMap, footprint: Footprint, config: SearchConfig | None = None):
        return cls(DistanceField.from_gridmap(gm), footprint, gm.bounds, config)

    # ---- public ---------------------------------------------------------------------------------
    def plan(self, start, goal, start_velocity=None, yaw: bool = True) -> SearchResult:
        """Search from start (x, y, yaw) with start_velocity (vx, vy, wz; default rest) to goal (x, y, yaw).
        yaw=False ties yaw to the direction of travel (the paper's KDY-T)."""
        t0 = time.perf_counter()
        self._cpu_t0 = time.thread_time()
        global _PLANS_IN_PROCESS
        stats: dict = {"yaw_planned": bool(yaw), "process_start": "cold" if _PLANS_IN_PROCESS == 0 else "warm"}
        _PLANS_IN_PROCESS += 1
        try:
            start = np.asarray(start, dtype=float).reshape(3)
            goal = np.asarray(goal, dtype=float).reshape(3)
            v0 = np.zeros(3) if start_velocity is None else np.asarray(start_velocity, dtype=float).reshape(3)
        except (TypeError, ValueError):
            return self._fail(Reason.INVALID_INPUT, "start, goal and start velocity must be 3 numbers each", stats, t0)
        if not (np.all(np.isfinite(start)) and np.all(np.isfinite(goal)) and np.all(np.isfinite(v0))):
            return self._fail(Reason.INVALID_INPUT, "start, goal or start velocity is not finite", stats, t0)
        x0, y0, x1, y1 = self.bounds
        if not (x0 <= start[0] < x1 and y0 <= start[1] < y1):
            return self._fail(Reason.START_OUTSIDE_MAP, f"start {start[:2].tolist()} is outside the map {list(self.bounds)}", stats, t0)
        if not (x0 <= goal[0] < x1 and y0 <= goal[1] < y1):
            return self._fail(Reason.GOAL_OUTSIDE_MAP, f"goal {goal[:2].tolist()} is outside the map {list(self.bounds)}", stats, t0)
        fp, edf = self.footprint, self.edf
        start_clear = float(fp.clearance(edf, start[0], start[1], start[2])[0])
        if start_clear < 0.0:
            return self._fail(Reason.START_IN_COLLISION, f"start footprint clearance {start_clear:.3f} m < 0", stats, t0)
        # a start inside the margin (the map grew around a standing robot): edges leaving it need only
        # not get closer than it is (Footprint.required_clearance; the dense check holds them to it)
        self._start_relief = (start[:2].copy(), max(0.0, fp.margin - start_clear + 1e-3)) if start_clear < fp.margin else None
        if self._start_relief is not None:
            stats["start_clearance_m"] = start_clear
        reason = Reason.OK
        if not fp.is_free(edf, goal[0], goal[1], goal[2])[0]:
            rm = self.roadmap
            k = rm.nearest_valid(goal, self.cfg.search_goal_snap_radius, lambda idx: fp.is_free(
                edf, rm.flat_xy[idx, 0], rm.flat_xy[idx, 1], np.full(len(idx), goal[2])))
            if k is None:
                return self._fail(Reason.GOAL_IN_COLLISION, f"goal footprint collides and no safe roadmap state lies within {self.cfg.search_goal_snap_radius} m", stats, t0)
            moved = rm.flat_xy[k]
            stats["goal_requested"] = goal.tolist()
            stats["goal_moved_m"] = float(np.hypot(*(moved - goal[:2])))
            stats["message"] = f"goal in collision, moved {stats['goal_moved_m']:.3f} m to a safe roadmap state"
            goal = np.array([moved[0], moved[1], goal[2]])
            reason = Reason.GOAL_MOVED
        stats["goal_used"] = goal.tolist()
        cfg = self.cfg
        if cfg.search_precheck:
            tp = time.perf_counter()
            connected = self._passable_cells().connected(start, goal)
            stats["precheck_ms"] = (time.perf_counter() - tp) * 1e3
            if not connected:
                stats["stage"] = "precheck"
                return self._fail(Reason.UNREACHABLE, "no passage for the footprint's inscribed circle joins start "
                                  "and goal (EDF grid connectivity)", stats, t0)
        guided = None
        if cfg.search_complete and cfg.search_precheck:
            # the guide first: where the way is much longer than the straight line (walls in the way) or
            # runs through a passage narrower than search_grid_skip_strip for the body's origin, Alg. 1's
            # perturbed grid with its straight-line heuristic is known to fail (the 42-map suite of
            # scripts/bench_search.py): go to the guided search at once
            guided = self._guide_for(start, goal, stats)
            if guided is not None and (guided["ratio"] > cfg.search_grid_skip_detour
                                       or guided["strip"] < cfg.search_grid_skip_strip):
                stats["grid_try"] = {"reason": "skipped", "ms": 0.0,
                                     "why": f"guide {guided['ratio']:.2f} x the straight line, narrowest strip "
                                            f"{guided['strip']:.3f} m"}
                return self._guided(start, v0, goal, yaw, reason, None, t0, guided, stats)
        found = self._search(start, v0, goal, yaw, reason, stats, t0)
        if found.ok and guided is not None and cfg.search_grid_recheck > 0:
            budget = cfg.search_grid_recheck * guided["length"] / cfg.search_v_ref
            if found.trajectory.duration > budget:
                return self._recheck(start, v0, goal, yaw, reason, found, t0, guided, budget)
        if found.ok or not cfg.search_complete or found.reason not in (Reason.UNREACHABLE, Reason.ITERATION_LIMIT):
            found.stats.setdefault("stage", "grid")
            return found
        return self._guided(start, v0, goal, yaw, reason, found, t0, guided, found.stats)

    def _guide_for(self, start, goal, stats) -> dict | None:
        """The guide field to the goal and its path from the start, with the path's detour ratio (length /
        straight distance) and the width of its narrowest strip of valid body origins (2 x (EDF - need))."""
        cfg = self.cfg
        tg = time.perf_counter()
        field_ = guide.GuideField(self._passable_cells(), goal[:2], cfg.search_guide_clearance,
                                  cfg.search_guide_weight)
        gpath = field_.path(start[:2])
        stats["guide_ms"] = (time.perf_counter() - tg) * 1e3
        if len(gpath) == 0:
            return None
        gpath = np.vstack([start[:2], gpath, goal[:2]])
        length = float(np.sum(np.hypot(*np.diff(gpath, axis=0).T)))
        need = self.footprint.inner_radius + self.footprint.margin
        strip = 2.0 * (float(self.edf.distance(gpath[1:-1]).min()) - need) if len(gpath) > 2 else math.inf
        stats["guide_length_m"] = length
        stats["guide_strip_m"] = strip
        straight = max(float(np.hypot(*(goal[:2] - start[:2]))), 1e-9)
        return {"field": field_, "path": gpath, "ratio": length / straight, "strip": strip, "length": length}

    def _recheck(self, start, v0, goal, plan_yaw, reason, found: SearchResult, t0, guided: dict,
                 budget: float) -> SearchResult:
        """Alg. 1 found a trajectory slower than the guide path walked at v_ref: its perturbed grid and
        straight-line heuristic went round the wrong side of something. The guided search (geodesic
        heuristic) runs too, and the shorter trajectory is kept (the 38-map suite: 7 grid answers over
        the budget, all 7 shortened, e.g. a cave 11.36 -> 10.72 s)."""
        stats = dict(found.stats)
        alt = self._guided(start, v0, goal, plan_yaw, reason, None, t0, guided, stats)
        check = {"grid_duration_s": found.trajectory.duration, "budget_s": budget,
                 "guided_duration_s": alt.trajectory.duration if alt.ok else None,
                 "guided_reason": alt.reason, "ms": (time.perf_counter() - t0) * 1e3}
        if alt.ok and alt.trajectory.duration < found.trajectory.duration:
            alt.stats["grid_try"] = {"reason": found.reason, "why": "slower than the guide", **check}
            alt.stats["stage"] = "guided"
            return alt
        found.stats["stage"] = "grid"
        found.stats["recheck"] = check
        found.stats["search_ms"] = check["ms"]
        return found

    # ---- the A* loop ----------------------------------------------------------------------------
    def _search(self, start, v0, goal, plan_yaw, reason, stats, t0) -> SearchResult:
        cfg, rm = self.cfg, self.roadmap
        n_rm = rm.size
        START, GOAL = n_rm, n_rm + 1  # n_rm + 2: the always-closed sentinel of the neighbour table
        xy = np.vstack([rm.flat_xy, start[:2], goal[:2], [0.0, 0.0]])
        # per state [x, y, h]: one gather per expansion for the targets and their heuristic
        xyh = np.empty((n_rm + 3, 3))
        xyh[:, :2] = xy
        xyh[:, 2] = np.hypot(xy[:, 0] - goal[0], xy[:, 1] - goal[1])
        state_p = np.zeros((n_rm + 3, 3))
        state_v = np.zeros((n_rm + 3, 3))
        closed = np.ones(n_rm + 3, dtype=bool)
        closed[:n_rm] = ~rm.valid  # invalid states are never candidates
        closed[GOAL] = False
        g_closed = np.full(n_rm + 3, np.inf)
        # roadmap cells (and the start) from which the goal is a neighbour
        gx, gy = rm.cell_of(goal)
        sx, sy = rm.cell_of(start)
        r2 = cfg.search_neighbor_radius ** 2
        near_goal = np.zeros(n_rm + 3, dtype=bool)
        near_goal[:n_rm] = ((self._cell_x - gx) ** 2 + (self._cell_y - gy) ** 2 <= r2)
        near_goal[START] = (sx - gx) ** 2 + (sy - gy) ** 2 <= r2
        cx, cy = sx + self._offsets_with_self[:, 0], sy + self._offsets_with_self[:, 1]
        inside = (cx >= 0) & (cx < rm.nx) & (cy >= 0) & (cy < rm.ny)
        start_nbrs = (cy * rm.nx + cx)[inside]
        arrival = {}  # node -> (expansion id, row, cubic coefficients (4, 3)): the edge that closed it
        expansions = []  # per expansion: parent, target states (k, 3), durations (k,)
        lam, inv_v, inv_w = cfg.search_lambda_yaw, 1.0 / cfg.search_v_ref, 1.0 / cfg.search_w_ref
        connect_kernel, gl = kernels.connect, (kernels.GL_W, kernels.GL_Q, kernels.GL_X)
        goal_yaw = float(goal[2]) if plan_yaw else math.nan
        heap = []
        counts = {"iterations": 0, "expanded": 0, "edges_generated": 0, "edges_checked": 0, "edges_in_collision": 0}
        nbr_table = self._nbr

        def expand(n: int, g_n: float):
            idx = start_nbrs if n == START else nbr_table[n]
            idx = idx[~closed[idx]]
            to_goal = near_goal[n]
            if to_goal:
                idx = np.append(idx, GOAL)
            k = len(idx)
            if k == 0:
                return
            targets = xyh[idx]
            p1, T, dyaw, length = connect_kernel(state_p[n], state_v[n], targets[:, :2], inv_v, inv_w,
                                                 to_goal, goal_yaw, *gl)
            g = g_n + lam * dyaw * dyaw + length
            f = g + targets[:, 2]
            eid = len(expansions)
            expansions.append((n, p1, T.tolist()))
            counts["expanded"] += 1
            counts["edges_generated"] += k
            push = heapq.heappush
            # entries (f, -g, child, expansion, row): equal f prefers the deeper node
            for entry in zip(f.tolist(), (-g).tolist(), idx.tolist(), itertools.repeat(eid, k), range(k)):
                push(heap, entry)

        state_p[START], state_v[START] = start, v0
        closed[START] = True
        g_closed[START] = 0.0
        expand(START, 0.0)
        counts["iterations"] = 1
        result_reason = None
        while True:
            if not heap:
                result_reason = Reason.UNREACHABLE
                break
            f, neg_g, c, eid, j = heapq.heappop(heap)
            if closed[c]:
                continue
            if counts["iterations"] >= cfg.search_max_iterations or (
                    cfg.search_cpu_limit > 0 and counts["iterations"] % 64 == 0 and self._over_cpu_limit()):
                result_reason = Reason.ITERATION_LIMIT
                break
            counts["iterations"] += 1
            parent, p1_all, T_all = expansions[eid]
            T = T_all[j]
            p1 = p1_all[j]
            rows = _edge_rows(state_p[parent].tolist(), state_v[parent].tolist(), p1.tolist(), T, c == GOAL)
            counts["edges_checked"] += 1
            if not self._edge_free(rows, T, plan_yaw):
                counts["edges_in_collision"] += 1
                continue
            closed[c] = True
            g_closed[c] = -neg_g
            arrival[c] = (eid, j, np.array(rows))
            state_p[c] = p1
            _, c1, c2, c3 = rows
            t2, t3 = 2.0 * T, 3.0 * T * T
            state_v[c] = [v + t2 * a + t3 * b for v, a, b in zip(c1, c2, c3)]
            if c == GOAL:
                break
            expand(c, -neg_g)
        stats.update(counts)
        stats["roadmap_states"] = int(n_rm)
        stats["roadmap_valid"] = int(rm.valid.sum())
        stats["tree_size"] = len(arrival)
        tree = self._tree(arrival, expansions)
        if result_reason is not None:
            msg = ("open set empty: the goal cannot be reached on the roadmap" if result_reason == Reason.UNREACHABLE
                   else f"iteration limit {cfg.search_max_iterations} reached")
            res = self._fail(result_reason, msg, stats, t0)
            res.tree = tree
            return res
        return self._build_result(GOAL, START, arrival, expansions, state_p, state_v, g_closed, plan_yaw,
                                  reason, stats, t0, tree)

    # ---- the guided, complete search (after Alg. 1 has failed) -----------------------------------
    def _guided(self, start, v0, goal, plan_yaw, reason, first: SearchResult | None, t0, guided: dict | None,
                stats: dict) -> SearchResult:
        """Lazy A* like Alg. 1, on a richer graph, with a better heuristic:
        - nodes are (roadmap state, yaw bin): a state keeps one arrival per bin of its yaw, so a later
          arrival with another yaw (and velocity) is not lost when the first one closes the state;
        - every expansion offers each neighbour with three yaws: the travel direction (Alg. 1 l. 21), its
          reverse (walking backwards) and the parent's yaw (walking sideways); Eq. 2 prices them;
        - states: the perturbed grid, plus states every search_guide_spacing along the guide path (the
          clearance-weighted grid path through the passages' middle), plus, when a round fails, a
          perturbed grid of half the cell within search_densify_band of the guide path (again halved
          for each further round);
        - heuristic: the guide field's cost-to-go (geodesic: knows walls and doors).
        OBVP edges (Eq. 1), the Eq. 2 cost and the lazy footprint check are those of Alg. 1."""
        cfg, rm = self.cfg, self.roadmap
        if first is not None:
            stats["grid_try"] = {k: stats.pop(k) for k in ("iterations", "expanded", "edges_generated",
                                                           "edges_checked", "edges_in_collision", "tree_size",
                                                           "message") if k in stats}
            stats["grid_try"]["reason"] = first.reason
            stats["grid_try"]["ms"] = (time.perf_counter() - t0) * 1e3
        if guided is None:
            guided = self._guide_for(start, goal, stats)
        if guided is None:
            stats["stage"] = "guided"
            return self._fail(Reason.UNREACHABLE, "the guide field does not reach the start", stats, t0)
        field_, gpath = guided["field"], guided["path"]
        need = self.footprint.inner_radius + self.footprint.margin
        levels = [(rm.flat_xy[rm.valid], cfg.search_grid_size)]
        seeded = guide.resample(gpath, cfg.search_guide_spacing)[1:-1]
        levels.append((seeded[self.edf.distance(seeded) >= need] if len(seeded) else seeded,
                       cfg.search_guide_spacing))
        totals = {"iterations": 0, "expanded": 0, "edges_generated": 0, "edges_checked": 0, "edges_in_collision": 0}
        result_reason = Reason.UNREACHABLE
        for rnd in range(cfg.search_densify_rounds + 1):
            if rnd > 0:
                cell = cfg.search_grid_size / 2 ** rnd
                extra = guide.band_states(self.bounds, cell, cfg.search_seed, gpath, cfg.search_densify_band, rnd)
                extra = extra[self.edf.distance(extra) >= need] if len(extra) else extra
                levels.append((extra, cell))
            xy = np.vstack([lv[0] for lv in levels])
            radius = np.concatenate([np.full(len(lv[0]), cfg.search_neighbor_radius * lv[1]) for lv in levels])
            trees, offs, o = [], [], 0
            for pts, cell in levels:
                trees.append((cKDTree(pts) if len(pts) else None, o, cfg.search_neighbor_radius * cell))
                o += len(pts)
            out = self._guided_round(start, v0, goal, plan_yaw, xy, trees, field_, totals, stats)
            stats["rounds"] = rnd + 1
            stats["roadmap_states"] = int(len(xy))
            if out is not None and out[0] == "ok":
                _, coeffs, durations, g_goal, states = out
                stats.update(totals)
                stats["stage"] = "guided"
                return self._guided_result(coeffs, durations, g_goal, states, v0, plan_yaw, reason, stats, t0)
            result_reason = out[0] if out is not None else Reason.UNREACHABLE
            del radius
            if cfg.search_cpu_limit > 0 and self._over_cpu_limit():
                stats["cpu_limited"] = True
                break
        stats.update(totals)
        stats["stage"] = "guided"
        msg = (f"guided search failed after {stats['rounds']} rounds ({result_reason}"
               + (f", CPU limit {cfg.search_cpu_limit} s" if stats.get("cpu_limited") else "") + ")")
        return self._fail(result_reason, msg, stats, t0)

    def _guided_round(self, start, v0, goal, plan_yaw, xy, trees, field_, totals, stats):
        """One lazy A* over (state, yaw bin) nodes; ('ok', coeffs, durations, cost, node states) or
        (reason,)."""
        cfg = self.cfg
        n = len(xy)
        B = max(1, int(cfg.search_yaw_bins))
        GOAL, START = n * B, n * B + 1
        h_state = cfg.search_heuristic_weight * field_.heuristic(xy) if n else np.zeros(0)
        closed = np.zeros(n * B + 2, dtype=bool)
        state_p = np.zeros((n * B + 2, 3))
        state_v = np.zeros((n * B + 2, 3))
        g_closed = np.full(n * B + 2, np.inf)
        parent_of = np.full(n * B + 2, -1, dtype=np.int64)
        rows_of: dict = {}
        goal_r = cfg.search_neighbor_radius * cfg.search_grid_size
        lam, inv_v, inv_w = cfg.search_lambda_yaw, 1.0 / cfg.search_v_ref, 1.0 / cfg.search_w_ref
        gl = (kernels.GL_W, kernels.GL_Q, kernels.GL_X)
        bin_w = 2.0 * math.pi / B
        expansions = []
        heap = []
        modes = (0.0, math.pi) if plan_yaw else (0.0,)

        def neighbours(p):
            out = []
            for tree, off, r in trees:
                if tree is not None:
                    out.extend(off + k for k in tree.query_ball_point(p, r))
            return np.asarray(out, dtype=np.int64)

        def expand(node, g_n):
            p_n, v_n = state_p[node], state_v[node]
            idx = neighbours(p_n[:2])
            d = xy[idx] - p_n[:2]
            far = np.einsum("ij,ij->i", d, d) > 1e-12
            idx, d = idx[far], d[far]
            travel = np.arctan2(d[:, 1], d[:, 0])
            yaws = [travel + m for m in modes]
            if plan_yaw:
                yaws.append(np.full(len(idx), p_n[2]))
            tgt_idx = np.tile(idx, len(yaws))
            yaw = np.concatenate(yaws) if yaws else np.zeros(0)
            b = np.floor(((yaw + math.pi) % (2 * math.pi)) / bin_w).astype(np.int64) % B
            nodes = tgt_idx * B + b
            keep = ~closed[nodes]
            nodes, tgt_idx, yaw = nodes[keep], tgt_idx[keep], yaw[keep]
            # one candidate per target node: the first (travel, then reverse, then keep)
            nodes, first = np.unique(nodes, return_index=True)
            tgt_idx, yaw = tgt_idx[first], yaw[first]
            to_goal = bool(np.hypot(*(goal[:2] - p_n[:2])) <= goal_r) and not closed[GOAL]
            targets = np.column_stack([xy[tgt_idx], yaw]) if len(nodes) else np.zeros((0, 3))
            if to_goal:
                gyaw = goal[2] if plan_yaw else math.atan2(goal[1] - p_n[1], goal[0] - p_n[0])
                targets = np.vstack([targets, [goal[0], goal[1], gyaw]])
                nodes = np.append(nodes, GOAL)
            k = len(nodes)
            if k == 0:
                return
            p1, T, dyaw, length = kernels.connect_yaw(p_n, v_n, np.ascontiguousarray(targets), inv_v, inv_w,
                                                      to_goal, *gl)
            g = g_n + lam * dyaw * dyaw + length
            h = np.zeros(k)
            h[:len(tgt_idx)] = h_state[tgt_idx]
            f = g + h
            eid = len(expansions)
            expansions.append((node, p1, T.tolist()))
            totals["expanded"] += 1
            totals["edges_generated"] += k
            push = heapq.heappush
            for entry in zip(f.tolist(), (-g).tolist(), nodes.tolist(), itertools.repeat(eid, k), range(k)):
                if entry[0] < math.inf:
                    push(heap, entry)

        state_p[START], state_v[START] = start, v0
        closed[START] = True
        g_closed[START] = 0.0
        expand(START, 0.0)
        its = 0
        while True:
            if not heap:
                return (Reason.UNREACHABLE,)
            f, neg_g, c, eid, j = heapq.heappop(heap)
            if closed[c]:
                continue
            if its >= cfg.search_guided_iterations or (
                    cfg.search_cpu_limit > 0 and its % 64 == 0 and self._over_cpu_limit()):
                return (Reason.ITERATION_LIMIT,)
            its += 1
            totals["iterations"] += 1
            parent, p1_all, T_all = expansions[eid]
            T = T_all[j]
            rows = _edge_rows(state_p[parent].tolist(), state_v[parent].tolist(), p1_all[j].tolist(), T, c == GOAL)
            totals["edges_checked"] += 1
            if not self._edge_free(rows, T, plan_yaw):
                totals["edges_in_collision"] += 1
                continue
            closed[c] = True
            g_closed[c] = -neg_g
            parent_of[c] = parent
            rows_of[c] = (rows, T)
            state_p[c] = p1_all[j]
            _, c1, c2, c3 = rows
            state_v[c] = [v + 2.0 * T * a + 3.0 * T * T * bb for v, a, bb in zip(c1, c2, c3)]
            if c == GOAL:
                chain = [GOAL]
                while chain[-1] != START:
                    chain.append(int(parent_of[chain[-1]]))
                chain.reverse()
                coeffs = np.array([rows_of[q][0] for q in chain[1:]])
                durations = np.array([rows_of[q][1] for q in chain[1:]])
                return "ok", coeffs, durations, float(g_closed[GOAL]), state_p[chain].copy()
            expand(c, -neg_g)

    def _guided_result(self, coeffs, durations, cost, states, v0, plan_yaw, reason, stats, t0) -> SearchResult:
        stats["path_cost"] = cost
        split = False
        if self.cfg.search_shortcut and len(states) > 2:
            s_coeffs, s_durations, s_cost, stats["shortcut_checks"] = self._shortcut_keep_yaw(states, v0, plan_yaw)
            if s_coeffs is not None and s_cost < cost - 1e-9:
                stats["search_path_cost"], stats["search_segments"] = cost, len(durations)
                stats["search_duration_s"] = float(durations.sum())
                coeffs, durations, stats["path_cost"], split = s_coeffs, s_durations, s_cost, True
        if split:
            coeffs, durations = split_segments(coeffs, durations, self._piece_time())
        traj = PiecewisePolynomial(durations, coeffs)
        if not plan_yaw:
            traj = heading_from_travel(traj)
        stats["duration_s"] = traj.duration
        stats["segments"] = traj.num_segments
        stats["search_ms"] = (time.perf_counter() - t0) * 1e3
        return SearchResult(True, reason, traj.knot_states(0), traj.knot_times, traj.knot_states(1), traj, stats)

    def _greedy_shortcut(self, start, v0, m: int, plan_yaw: bool, connect_to):
        """The shortcut loop of `_shortcut` and `_shortcut_keep_yaw`: from each kept node i, the farthest
        later node j that one collision-free edge `connect_to(p, v, j, last)` reaches becomes the next."""
        cfg = self.cfg
        p, v = np.array(start, dtype=float), np.array(v0, dtype=float)
        coeffs, durations, cost, checks, i = [], [], 0.0, 0, 0
        while i < m:
            for j in range(m, i, -1):
                last = j == m
                p1, T, dyaw, length = connect_to(p, v, j, last)
                rows = _edge_rows(p.tolist(), v.tolist(), p1[0].tolist(), float(T[0]), last)
                checks += 1
                if plan_yaw:
                    free = self._edge_free(rows, float(T[0]), True)
                else:  # check the travel-direction yaw of the pieces the output will have
                    pieces, piece_t = split_segments([rows], [float(T[0])], self._piece_time())
                    free = all(self._edge_free(c, t, False) for c, t in zip(pieces, piece_t.tolist()))
                if free:
                    break
            else:
                return None, None, math.inf, checks
            t = float(T[0])
            coeffs.append(rows)
            durations.append(t)
            cost += cfg.search_lambda_yaw * float(dyaw[0]) ** 2 + float(length[0])
            _, c1, c2, c3 = rows
            p = p1[0]
            v = np.array([a + 2.0 * t * b + 3.0 * t * t * c for a, b, c in zip(c1, c2, c3)])
            i = j
        return np.array(coeffs), np.array(durations), cost, checks

    def _shortcut_keep_yaw(self, states, v0, plan_yaw: bool):
        """Greedy shortcutting like `_shortcut`, but each target keeps the yaw the guided search found for
        it (a door may need a yaw the travel direction would not give). Returns (coeffs, durations, cost,
        checks), coeffs None when some step has no collision-free edge (the A* path is then kept)."""
        cfg = self.cfg
        inv_v, inv_w = 1.0 / cfg.search_v_ref, 1.0 / cfg.search_w_ref
        gl = (kernels.GL_W, kernels.GL_Q, kernels.GL_X)
        tg = np.ascontiguousarray(states, dtype=float)
        m = len(states) - 1
        return self._greedy_shortcut(states[0], v0, m, plan_yaw, lambda p, v, j, last: kernels.connect_yaw(
            p, v, tg[j:j + 1], inv_v, inv_w, last, *gl))

    # ---- pieces ---------------------------------------------------------------------------------
    def _over_cpu_limit(self) -> bool:
        return time.thread_time() - self._cpu_t0 > self.cfg.search_cpu_limit

    def _edge_free(self, rows, T: float, plan_yaw: bool) -> bool:
        # rows: the cubic coefficients (4, 3) as nested lists (see _edge_rows); kernels.edge_free screens
        # with the edge's Bezier hull, then samples the footprint every search_collision_dt
        coeffs = np.array(rows)
        if not plan_yaw:  # check the yaw the output will have: the travel-direction cubic
            coeffs[:, 2] = obvp.heading_cubic(coeffs[None], np.array([T]))[0]
        tab = self._tables
        need, outer = tab.need, tab.outer_need
        relief = self._start_relief
        if relief is not None and abs(coeffs[0, 0] - relief[0][0]) < 1e-9 and abs(coeffs[0, 1] - relief[0][1]) < 1e-9:
            need, outer = need - relief[1], outer - relief[1]  # an edge out of a start inside the margin
        return kernels.edge_free(coeffs, T, self.cfg.search_collision_dt, tab.values, tab.lower_pad, tab.scalars,
                                 tab.ints, tab.circles, need, outer, outer)

    def _build_result(self, goal_node, start_node, arrival, expansions, state_p, state_v, g_closed,
                      plan_yaw, reason, stats, t0, tree) -> SearchResult:
        chain = [goal_node]
        while chain[-1] != start_node:
            chain.append(expansions[arrival[chain[-1]][0]][0])
        chain.reverse()
        coeffs = np.array([arrival[n][2] for n in chain[1:]])
        durations = np.array([expansions[arrival[n][0]][2][arrival[n][1]] for n in chain[1:]])
        stats["path_cost"] = float(g_closed[goal_node])
        split = False
        if self.cfg.search_shortcut and len(chain) > 2:
            s_coeffs, s_durations, s_cost, stats["shortcut_checks"] = self._shortcut(
                state_p[chain], state_v[chain[0]], plan_yaw)
            if s_coeffs is not None and s_cost < stats["path_cost"] - 1e-9:
                stats["search_path_cost"], stats["search_segments"] = stats["path_cost"], len(durations)
                stats["search_duration_s"] = float(durations.sum())
                coeffs, durations, stats["path_cost"], split = s_coeffs, s_durations, s_cost, True
        if split:  # the same curve, long edges cut into pieces no longer than a regular edge, so the
            # waypoints stay as dense as the roadmap's (the optimizer's initial guess)
            coeffs, durations = split_segments(coeffs, durations, self._piece_time())
        traj = PiecewisePolynomial(durations, coeffs)
        if not plan_yaw:
            traj = heading_from_travel(traj)
        times = traj.knot_times
        waypoints, velocities = traj.knot_states(0), traj.knot_states(1)
        stats["duration_s"] = traj.duration
        stats["segments"] = traj.num_segments
        stats["search_ms"] = (time.perf_counter() - t0) * 1e3
        return SearchResult(True, reason, waypoints, times, velocities, traj, stats, tree)

    def _piece_time(self) -> float:
        """Duration of the longest regular edge: a straight one across the neighbour radius."""
        return self.cfg.search_neighbor_radius * self.cfg.search_grid_size / self.cfg.search_v_ref

    def _shortcut(self, states, v0, plan_yaw: bool):
        """Greedy shortcutting of the A* path: from each kept node, the farthest later path node that one
        collision-free edge reaches (built by the search's own rules: OBVP from the current state, yaw =
        direction from the parent, the goal edge at rest with the goal's yaw) becomes the next node.
        states (M, 3): the path's node states, start first, goal last. Returns (coeffs (E, 4, 3),
        durations (E,), Eq. 2 cost, edge checks); coeffs and durations are None when a re-timed edge
        collides (the A* path is then kept)."""
        cfg = self.cfg
        inv_v, inv_w = 1.0 / cfg.search_v_ref, 1.0 / cfg.search_w_ref
        goal_yaw = float(states[-1, 2]) if plan_yaw else math.nan
        gl = (kernels.GL_W, kernels.GL_Q, kernels.GL_X)
        xy = np.ascontiguousarray(states[:, :2])
        m = len(states) - 1
        return self._greedy_shortcut(states[0], v0, m, plan_yaw, lambda p, v, j, last: kernels.connect(
            p, v, xy[j:j + 1], inv_v, inv_w, last, goal_yaw, *gl))

    @staticmethod
    def _tree(arrival, expansions, samples: int = 8) -> np.ndarray:
        if not arrival:
            return np.zeros((0, samples + 1, 2))
        coeffs = np.array([c for _, _, c in arrival.values()])
        T = np.array([expansions[e][2][j] for e, j, _ in arrival.values()])
        tau = T[:, None] * np.linspace(0, 1, samples + 1)[None, :]
        pts = sum(coeffs[:, i, None, :2] * tau[..., None] ** i for i in range(4))
        return pts

    def _fail(self, reason, message, stats, t0) -> SearchResult:
        stats["message"] = message
        stats["search_ms"] = (time.perf_counter() - t0) * 1e3
        return SearchResult(False, reason, np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)), None, stats)


def connect(p_n, v_n, targets_xy, inv_v: float, inv_w: float, last_is_goal: bool = False,
            goal_yaw: float | None = None):
    """OBVP edges from the state (p_n, v_n) to every target (K, 2), without building them: (target states
    (K, 3), T (K,), wrapped yaw change (K,), xy arc length (K,)). A target's yaw is the direction from p_n
    (Alg. 1 l. 21); with last_is_goal the last target is the goal: it takes goal_yaw (if given) and its
    edge ends at rest."""
    k = len(targets_xy)
    yaw0 = float(p_n[2])
    d = targets_xy - p_n[:2]
    dx, dy = d.T
    dist = np.sqrt(dx * dx + dy * dy)
    dyaw = np.arctan2(dy, dx)
    dyaw -= yaw0 - math.pi
    dyaw %= 2 * math.pi
    dyaw -= math.pi
    if dist.min() < 1e-9:
        dyaw[dist < 1e-9] = 0.0  # a target on top of the parent keeps its yaw
    if last_is_goal and goal_yaw is not None:
        dyaw[-1] = wrap_angle(goal_yaw - yaw0)
    p1 = np.empty((k, 3))
    p1[:, :2] = targets_xy
    np.add(dyaw, yaw0, out=p1[:, 2])
    T = dist * inv_v
    np.maximum(T, np.abs(dyaw) * inv_w, out=T)
    np.maximum(T, 1e-3, out=T)
    length = obvp.free_end_xy_arc_length(d, v_n[:2], T)
    if last_is_goal:
        c = edge_coeffs(p_n, v_n, p1[-1], T[-1], at_rest=True)
        length[-1] = obvp.xy_arc_length(c[None], T[-1:])[0]
    return p1, T, dyaw, length


def edge_coeffs(p_n, v_n, p1, T: float, at_rest: bool = False) -> np.ndarray:
    """Cubic coefficients (4, 3) of one edge: free final velocity (Eq. 1), or ending at rest (Hermite)."""
    return np.array(_edge_rows(*(np.asarray(a, dtype=float).tolist() for a in (p_n, v_n, p1)), float(T), at_rest))


def _edge_rows(p_n, v_n, p1, T: float, at_rest: bool):
    """edge_coeffs as 4 lists of 3 floats, from lists: plain Python on the 3 axes beats numpy's per-call
    overhead for a single edge."""
    if at_rest:
        T2, T3 = T * T, T * T * T
        c2 = [(3.0 * (pf - p0) - 2.0 * v0 * T) / T2 for p0, v0, pf in zip(p_n, v_n, p1)]
        c3 = [(-2.0 * (pf - p0) + v0 * T) / T3 for p0, v0, pf in zip(p_n, v_n, p1)]
    else:
        T3 = T * T * T
        alpha = [-3.0 * ((pf - p0) - v0 * T) / T3 for p0, v0, pf in zip(p_n, v_n, p1)]
        c2 = [-0.5 * a * T for a in alpha]
        c3 = [a / 6.0 for a in alpha]
    return [p_n, v_n, c2, c3]


def split_segments(coeffs, durations, max_duration: float):
    """The same piecewise cubic (coeffs (E, 4, D), durations (E,)) with every segment longer than
    max_duration cut into equal pieces (Taylor re-expansion at each cut, so the curve is unchanged)."""
    out_c, out_t = [], []
    for c, T in zip(np.asarray(coeffs, dtype=float), np.asarray(durations, dtype=float)):
        k = max(1, math.ceil(T / max_duration - 1e-9))
        h = T / k
        for q in range(k):
            a = q * h
            out_c.append([c[0] + a * (c[1] + a * (c[2] + a * c[3])), c[1] + a * (2 * c[2] + 3 * a * c[3]),
                          c[2] + 3 * a * c[3], c[3]])
            out_t.append(h)
    return np.array(out_c), np.array(out_t)


def path_cost(start, via_xy, goal, cfg: SearchConfig | None = None, start_velocity=None) -> dict:
    """Eq. (2) summed along start -> via points -> goal, with the edges the search would build:
    {'total', 'yaw', 'length', 'trajectory'}."""
    cfg = cfg or SearchConfig()
    p = np.asarray(start, dtype=float).copy()
    v = np.zeros(3) if start_velocity is None else np.asarray(start_velocity, dtype=float)
    targets = [np.asarray(q, dtype=float)[:2] for q in via_xy] + [np.asarray(goal, dtype=float)[:2]]
    yaw_cost = length = 0.0
    segs, durs = [], []
    for i, q in enumerate(targets):
        last = i == len(targets) - 1
        p1, T, dyaw, ln = connect(p, v, q[None], 1 / cfg.search_v_ref, 1 / cfg.search_w_ref, last_is_goal=last,
                                  goal_yaw=float(goal[2]) if last else None)
        c = edge_coeffs(p, v, p1[0], T[0], at_rest=last)[None]
        yaw_cost += cfg.search_lambda_yaw * float(dyaw[0] ** 2)
        length += float(ln[0])
        pe, ve = obvp.end_state(c, T)
        p, v = pe[0], ve[0]
        segs.append(c[0])
        durs.append(T[0])
    return {"total": yaw_cost + length, "yaw": yaw_cost, "length": length,
            "trajectory": PiecewisePolynomial(durs, segs)}


def heading_from_travel(traj: PiecewisePolynomial) -> PiecewisePolynomial:
    """The trajectory with its yaw axis replaced by the travel-direction cubics of obvp.heading_cubic,
    made continuous across segments (KDY-T: yaw tied to the direction of travel)."""
    coeffs = traj.coeffs.copy()
    yaw = obvp.heading_cubic(coeffs, traj.durations)
    # shift each segment by 2 pi multiples so yaw is continuous at the knots
    end = yaw[:, 0] + traj.durations * (yaw[:, 1] + traj.durations * (yaw[:, 2] + traj.durations * yaw[:, 3]))
    for j in range(1, len(yaw)):
        yaw[j, 0] += 2 * np.pi * np.round((end[j - 1] - yaw[j, 0]) / (2 * np.pi))
        end[j] = yaw[j, 0] + traj.durations[j] * (yaw[j, 1] + traj.durations[j] * (yaw[j, 2] + traj.durations[j] * yaw[j, 3]))
    coeffs[:, :, 2] = 0.0
    coeffs[:, :4, 2] = yaw
    return PiecewisePolynomial(traj.durations, coeffs)
