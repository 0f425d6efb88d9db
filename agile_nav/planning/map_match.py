"""Does the navigation pose fit a known map? The mapping node builds its occupancy grid from the lidar at
the navigation pose; with a known map (a nav2 file), the obstacles it observed must lie on the known
map's obstacles. When the pose is wrong (a wrong initial pose, a bad relocalisation) they do not: walls
seen 1 m or 0.3 rad away from where the known map has them. Planning on the known map from that pose
would route the robot through real walls, so the planner holds instead and says why.

`map_fit` is the share of observed obstacle cells within `tolerance` of a known obstacle (inside one
counts): about 0.9-1 when the pose is right (lidar noise and the wall surface's cell), far lower when it
is off by more than the tolerance. Cells the known map does not cover are left out: nothing to compare.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agile_nav.gridmap import DistanceField
from agile_nav.params import param


@dataclass
class MapFitConfig:
    map_fit_min: float = param(0.7, "with a known map (static_map): share of the obstacle cells the mapping node "
                               "observed (map_topic) that must lie on the known map's obstacles; below it the "
                               "navigation pose does not fit the known map and the goal waits (0: no check)", ge=0, le=1)
    map_fit_tolerance: float = param(0.2, "an observed obstacle cell this close to a known obstacle fits [m]", gt=0)
    map_fit_min_cells: int = param(30, "observed obstacle cells needed before the fit is judged", ge=1)
    map_fit_occupied_percent: int = param(65, "a map_topic cell at least this occupied (percent) is an observed obstacle",
                                          ge=1, le=100)


@dataclass
class MapFit:
    fit: float  # share of observed obstacle cells on known obstacles (nan: none to judge)
    cells: int  # observed obstacle cells inside the known map

    def fits(self, cfg: MapFitConfig) -> bool | None:
        """True / False, or None when there is too little to judge."""
        if cfg.map_fit_min <= 0 or self.cells < cfg.map_fit_min_cells:
            return None
        return self.fit >= cfg.map_fit_min


def observed_obstacles(values: np.ndarray, resolution: float, origin_xy, occupied_percent: int) -> np.ndarray:
    """(N, 2) centres of the cells of an occupancy grid (int8 percent, -1 unknown, row 0 = lowest y) at
    least `occupied_percent` occupied."""
    i, j = np.nonzero(np.asarray(values) >= occupied_percent)
    return np.column_stack([origin_xy[0] + (j + 0.5) * resolution, origin_xy[1] + (i + 0.5) * resolution])


def map_fit(known: DistanceField, obstacles_xy: np.ndarray, tolerance: float) -> MapFit:
    """How well observed obstacle points fit the known map's signed distance field."""
    xy = np.asarray(obstacles_xy, dtype=np.float64).reshape(-1, 2)
    (x0, y0), (h, w) = known.origin_xy, known.shape
    r = known.resolution
    inside = ((xy[:, 0] >= x0) & (xy[:, 0] <= x0 + w * r) & (xy[:, 1] >= y0) & (xy[:, 1] <= y0 + h * r))
    xy = xy[inside]
    if len(xy) == 0:
        return MapFit(float("nan"), 0)
    return MapFit(float(np.mean(known.distance(xy) <= tolerance)), len(xy))
