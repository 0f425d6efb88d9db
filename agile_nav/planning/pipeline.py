"""The planning pipeline: map -> EDF -> kinodynamic search -> trajectory optimizer. One for the offline
`plan` CLI (`cli.plan_on_map`) and the planner node's online loop (`replanner.Replanner`).

    pipe = Pipeline(search_cfg, nto_cfg, footprint, yaw=True, optimize=True, map_resolution=0.05)
    pipe.set_map(gridmap, edf=None)     # the map at map_resolution, and its EDF: as given, or computed once
                                        # (a field published on the map's cells: `published_field`)
    plan = pipe.plan(start, goal, start_velocity=None, start_state=None, budgets=(None,))
    plan.search, plan.optimized, plan.trajectory, plan.iterations, plan.exception

`yaw=False` is the NOY-T switch (the paper's KDY-T / NOY-T): the search ties yaw to the direction of
travel, and so does the optimizer (`nto_tie_yaw_to_heading`); it is applied here and nowhere else.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from agile_nav.gridmap import DistanceField, GridMap
from agile_nav.planning import optimizer as nto
from agile_nav.planning.footprint import Footprint
from agile_nav.planning.search import KinodynamicSearch, SearchConfig, SearchResult
from agile_nav.planning.trajectory import PiecewisePolynomial


def published_field(values, resolution: float, origin_xy) -> DistanceField:
    """The planning EDF of a field published on a map's own cells (the mapping node's /edf, made with
    `DistanceField.from_gridmap` and cropped to the map): the published values, framed again by the
    one-cell obstacle ring that `from_gridmap` puts around a map (each ring cell one cell deeper than the
    map cell inside it), so every query inside the map runs the same arithmetic as on the field
    computed from the map, and the map edge stays a wall."""
    v = np.asarray(values, dtype=np.float64)
    if v.ndim != 2 or v.size == 0 or not np.all(np.isfinite(v)):
        raise ValueError(f"an EDF must be a non-empty 2-D array of finite distances, got shape {v.shape}")
    framed = np.pad(v, 1, mode="edge")
    framed[[0, -1], :] = np.minimum(framed[[0, -1], :] - resolution, -0.5 * resolution)
    framed[1:-1, [0, -1]] = np.minimum(framed[1:-1, [0, -1]] - resolution, -0.5 * resolution)
    return DistanceField(framed, resolution, (origin_xy[0] - resolution, origin_xy[1] - resolution))


def optimizer_config(cfg: nto.OptimizerConfig, yaw: bool) -> nto.OptimizerConfig:
    """The optimizer settings of a pipeline that plans yaw freely (yaw=True) or tied to the direction of
    travel (yaw=False: NOY-T)."""
    return cfg if yaw else dataclasses.replace(cfg, nto_tie_yaw_to_heading=True)


@dataclass
class Plan:
    search: SearchResult
    optimized: nto.OptimizationResult | None = None  # the optimizer's last result; None when it did not run
    iterations: int | None = None  # iteration limit of that run (None: the configuration's own)
    exception: Exception | None = None  # what the optimizer raised, when it did (the search result is kept)
    optimizing: bool = True

    @property
    def trajectory(self) -> PiecewisePolynomial | None:
        """The optimized trajectory when it passed the dense check; without optimizing, the search's."""
        if not self.search.ok:
            return None
        if not self.optimizing:
            return self.search.trajectory
        ok = self.optimized is not None and self.optimized.ok
        return self.optimized.trajectory if ok else None


class Pipeline:
    def __init__(self, search_cfg: SearchConfig | None = None, nto_cfg: nto.OptimizerConfig | None = None,
                 footprint: Footprint | None = None, yaw: bool = True, optimize: bool = True,
                 map_resolution: float | None = None):
        self.search_cfg = search_cfg or SearchConfig()
        self.yaw, self.optimizing = bool(yaw), bool(optimize)
        self.nto_cfg = optimizer_config(nto_cfg or nto.OptimizerConfig(), self.yaw)
        self.footprint = footprint or Footprint.from_rectangle()
        self.map_resolution = map_resolution
        self.gridmap: GridMap | None = None
        self.edf: DistanceField | None = None
        self._search: KinodynamicSearch | None = None

    # ---- map -> EDF -------------------------------------------------------------------------------
    def set_map(self, gridmap: GridMap, edf: DistanceField | None = None) -> None:
        """Plan on `gridmap` from now on, resampled to `map_resolution` when that is set and differs (a
        coarser cell is occupied where any cell it covers is). Its EDF: `edf` when given and the map was
        not resampled (it is no longer the resampled grid's), else computed from the map."""
        gm = gridmap if self.map_resolution is None else gridmap.resampled(self.map_resolution)
        if gm is not gridmap:
            edf = None
        self.gridmap = gm
        self.edf = edf if edf is not None else DistanceField.from_gridmap(gm)
        self._search = None

    @property
    def searcher(self) -> KinodynamicSearch:
        """The search on the current map (built on first use after each map; raises ValueError on bad
        settings)."""
        if self._search is None:
            if self.edf is None:
                raise ValueError("no map to plan on")
            self._search = KinodynamicSearch(self.edf, self.footprint, self.gridmap.bounds, self.search_cfg)
        return self._search

    # ---- search -> optimizer -----------------------------------------------------------------------
    def plan(self, start, goal, start_velocity=None, start_state: np.ndarray | None = None,
             budgets=(None,)) -> Plan:
        """Search from `start` (x, y, yaw) moving at `start_velocity` to `goal`, then optimize: with
        `start_state` (p, v, a, j rows) as the optimizer's start state, trying the iteration limits of
        `budgets` in turn (None: nto_max_iterations) until a result passes the dense check."""
        found = self.searcher.plan(start, goal, start_velocity=start_velocity, yaw=self.yaw)
        plan = Plan(found, optimizing=self.optimizing)
        if not found.ok or not self.optimizing:
            return plan
        for its in budgets:
            cfg = self.nto_cfg if its is None else dataclasses.replace(self.nto_cfg, nto_max_iterations=its)
            try:
                plan.optimized = nto.optimize(found, self.edf, self.footprint, cfg, start_state=start_state)
            except Exception as e:  # the caller decides: keep the search plan (CLI) or raise (replanner)
                plan.optimized, plan.exception = None, e
                break
            plan.iterations = its
            if plan.optimized.ok:
                break
        return plan
