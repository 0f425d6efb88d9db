"""Probabilistic 2D occupancy (log-odds) from lidar scans, and its signed EDF.

`OccupancyGrid` is a bounded grid (row 0 = lowest y, like nav_msgs/OccupancyGrid and `GridMap`).
Each scan marks the cells of its endpoints inside a height band as hits and the cells its beams cross
inside that band as misses (each cell at most once per scan, hits win), with clamped log-odds so a
removed obstacle fades after a few scans. Beams are clipped to the square local window around the
robot (the paper's 6 m perception radius) and to the grid; nothing outside the grid is stored.
`LocalMapper` is the pipeline the node drives: lidar extrinsic, trunk-relative height band, window.

The occupancy policy (`occupied_percent`, `unknown_is_occupied`) is the mapping node's, and the planner
plans on the EDF made under it (`/edf`): an obstacle is an observed cell whose /map value is at least
`occupied_percent`, or (by default) a never-observed cell.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from agile_nav.geometry import pose_matrix
from agile_nav.gridmap import DistanceField, GridMap
from agile_nav.params import check_config
from agile_nav.robot import model as robot


def logit(p: float) -> float:
    return float(np.log(p / (1.0 - p)))


@dataclass
class MappingConfig:
    resolution: float = field(default=0.05, metadata={"help": "grid cell size (m)", "gt": 0})
    bounds: list = field(default_factory=lambda: [-5.0, -10.0, 35.0, 10.0], metadata={
        "help": "global grid extent [xmin, ymin, xmax, ymax] in the map frame (m); the grid never grows", "len": 4})
    p_hit: float = field(default=0.7, metadata={"help": "occupancy probability of a cell holding a beam endpoint", "gt": 0, "lt": 1})
    p_miss: float = field(default=0.4, metadata={"help": "occupancy probability of a cell a beam passes through", "gt": 0, "lt": 1})
    p_min: float = field(default=0.12, metadata={"help": "lower clamp of the cell probability", "gt": 0, "lt": 1})
    p_max: float = field(default=0.95, metadata={
        "help": "upper clamp of the cell probability (bounds how long a removed obstacle lingers)", "gt": 0, "lt": 1})
    # the occupancy policy: which cells are obstacles in the EDF (/map carries the probability itself)
    occupied_percent: int = field(default=51, metadata={
        "help": "obstacle: an observed cell whose /map value (occupancy probability in percent, rounded) is at "
                "or above this", "ge": 1, "le": 100})
    unknown_is_occupied: bool = field(default=True, metadata={
        "help": "never-observed cells are obstacles in the EDF (the planner reaches unknown space through "
                "frontier targets)"})
    z_min: float = field(default=-0.2, metadata={
        "help": "lowest point height relative to the trunk that counts (m); below is ground"})
    z_max: float = field(default=0.5, metadata={
        "help": "highest point height relative to the trunk that counts (m); above is overhang"})
    local_radius: float = field(default=6.0, metadata={
        "help": "half side of the square local window around the robot that scans update (m)", "gt": 0})
    surface_offset: float = field(default=0.01, metadata={
        "help": "the EDF puts obstacle surfaces this far inside the outer edge of their cells (m, below half a "
                "cell so every obstacle cell keeps a negative value): a beam endpoint lies anywhere in its cell, "
                "half a cell in on average, so edges narrowed every door by a cell (a 0.55 m door mapped 0.45 m; "
                "0.47 m with 1 cm). Not more: the 0.5 x 0.3 m footprint does not hold the swinging legs, and at 2 cm "
                "a thigh brushed the doorway's jamb in 1 of 2 missions", "ge": 0})
    clear_margin: float = field(default=0.05, metadata={
        "help": "beams stop clearing this far before their endpoint (m), so a hit does not erase its own wall", "ge": 0})
    lidar_extrinsic: list = field(default_factory=lambda: list(robot.LIDAR_EXTRINSIC), metadata={
        "help": "pose of lidar_link in base_link [x, y, z, roll, pitch, yaw] (m, rad); default: the a1.xml site "
                "(agile_nav/robot/model.py)", "len": 6})

    def validate(self) -> None:
        """Rules between fields (each field's range is in its metadata; `agile_nav.params.check`)."""
        xmin, ymin, xmax, ymax = self.bounds
        if not (xmin < xmax and ymin < ymax):
            raise ValueError(f"bounds {self.bounds} must be [xmin, ymin, xmax, ymax] with min < max")
        if not self.p_min < self.p_miss < 0.5 < self.p_hit < self.p_max:
            raise ValueError("need 0 < p_min < p_miss < 0.5 < p_hit < p_max < 1")
        if not self.z_min < self.z_max:
            raise ValueError(f"z_min {self.z_min} must be below z_max {self.z_max}")
        if not self.surface_offset < self.resolution / 2:
            raise ValueError(f"surface_offset {self.surface_offset} must be below half a cell ({self.resolution / 2})")


@dataclass
class UpdateStats:
    points: int = 0  # finite points received
    hits: int = 0  # endpoints marked occupied
    outside_grid: int = 0  # endpoints in the height band that fall outside the grid (ignored)
    outside_window: int = 0  # endpoints in the band beyond the local window (beam clipped, no hit)
    free_cells: int = 0
    hit_cells: int = 0


class OccupancyGrid:
    """Log-odds occupancy over a fixed extent."""

    def __init__(self, cfg: MappingConfig):
        check_config(cfg)  # the ranges in MappingConfig's field metadata and its validate()
        xmin, ymin, xmax, ymax = (float(v) for v in cfg.bounds)
        self.cfg = cfg
        self.resolution = float(cfg.resolution)
        self.origin_xy = (xmin, ymin)
        self.width = int(round((xmax - xmin) / self.resolution))
        self.height = int(round((ymax - ymin) / self.resolution))
        self.l_hit, self.l_miss = logit(cfg.p_hit), logit(cfg.p_miss)
        self.l_min, self.l_max = logit(cfg.p_min), logit(cfg.p_max)
        self.clear()

    def clear(self) -> None:
        self.log_odds = np.zeros((self.height, self.width), dtype=np.float32)
        self.observed = np.zeros((self.height, self.width), dtype=bool)

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        x0, y0 = self.origin_xy
        return x0, y0, x0 + self.width * self.resolution, y0 + self.height * self.resolution

    # ---- update ---------------------------------------------------------------------------------
    def update(self, sensor_xyz, points_xyz, z_band: tuple[float, float],
               window: tuple[float, float, float, float]) -> UpdateStats:
        """Integrate one scan: beams from `sensor_xyz` (3,) to `points_xyz` (N, 3), both in the map frame;
        only the parts of beams inside the height band `z_band` and the `window` (xmin, ymin, xmax, ymax)
        count."""
        s = np.asarray(sensor_xyz, dtype=np.float64)
        p = np.asarray(points_xyz, dtype=np.float64).reshape(-1, 3)
        p = p[np.all(np.isfinite(p), axis=1)]
        st = UpdateStats(points=len(p))
        if len(p) == 0 or not np.all(np.isfinite(s)):
            return st
        zlo, zhi = z_band
        in_band = (p[:, 2] >= zlo) & (p[:, 2] <= zhi)
        gx0, gy0, gx1, gy1 = self.bounds
        in_grid = (p[:, 0] >= gx0) & (p[:, 0] < gx1) & (p[:, 1] >= gy0) & (p[:, 1] < gy1)
        wx0, wy0, wx1, wy1 = window
        in_window = (p[:, 0] >= wx0) & (p[:, 0] <= wx1) & (p[:, 1] >= wy0) & (p[:, 1] <= wy1)
        st.outside_grid = int(np.count_nonzero(in_band & ~in_grid))
        st.outside_window = int(np.count_nonzero(in_band & in_grid & ~in_window))
        hit = in_band & in_grid & in_window
        st.hits = int(np.count_nonzero(hit))

        box = (max(gx0, wx0), max(gy0, wy0), min(gx1, wx1) - 1e-6, min(gy1, wy1) - 1e-6)
        free_idx = self._beam_cells(s, p, hit, (zlo, zhi), box)
        hit_idx = self._cells(p[hit, 0], p[hit, 1])
        free = np.zeros(self.log_odds.size, dtype=bool)
        free[free_idx] = True
        hits = np.zeros(self.log_odds.size, dtype=bool)
        hits[hit_idx] = True
        free &= ~hits
        flat = self.log_odds.ravel()
        flat[free] += self.l_miss
        flat[hits] += self.l_hit
        np.clip(flat, self.l_min, self.l_max, out=flat)
        obs = self.observed.ravel()
        obs |= free
        obs |= hits
        st.free_cells, st.hit_cells = int(free.sum()), int(hits.sum())
        return st

    def _cells(self, x, y) -> np.ndarray:
        col = ((x - self.origin_xy[0]) / self.resolution).astype(np.int64)
        row = ((y - self.origin_xy[1]) / self.resolution).astype(np.int64)
        return row * self.width + col

    def _beam_cells(self, s, p, hit, z_band, box) -> np.ndarray:
        """Flat indices of the cells crossed by the in-band, in-box part of every beam (with repeats)."""
        zlo, zhi = z_band
        d = p - s
        # height band: z(t) = s_z + t d_z
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (zlo - s[2]) / d[:, 2]
            t2 = (zhi - s[2]) / d[:, 2]
        flat_beam = np.abs(d[:, 2]) < 1e-9
        inside = (s[2] >= zlo) & (s[2] <= zhi)
        ta = np.where(flat_beam, 0.0 if inside else np.inf, np.maximum(0.0, np.minimum(t1, t2)))
        tb = np.where(flat_beam, 1.0 if inside else -np.inf, np.minimum(1.0, np.maximum(t1, t2)))
        # the 2D box (Liang-Barsky, per axis)
        for axis, lo, hi in ((0, box[0], box[2]), (1, box[1], box[3])):
            with np.errstate(divide="ignore", invalid="ignore"):
                u1 = (lo - s[axis]) / d[:, axis]
                u2 = (hi - s[axis]) / d[:, axis]
            still = np.abs(d[:, axis]) < 1e-12
            ok = (s[axis] >= lo) & (s[axis] <= hi)
            ta = np.where(still, np.where(ok, ta, np.inf), np.maximum(ta, np.minimum(u1, u2)))
            tb = np.where(still, np.where(ok, tb, -np.inf), np.minimum(tb, np.maximum(u1, u2)))
        length = np.hypot(d[:, 0], d[:, 1])
        # stop short of the endpoint of a hit so the beam does not clear the wall it hit
        with np.errstate(divide="ignore", invalid="ignore"):
            t_stop = 1.0 - self.cfg.clear_margin / length
        tb = np.where(hit, np.minimum(tb, t_stop), tb)
        keep = (tb > ta) & (length > 1e-9)
        if not keep.any():
            return np.empty(0, dtype=np.int64)
        a = s[:2] + ta[keep, None] * d[keep, :2]
        b = s[:2] + tb[keep, None] * d[keep, :2]
        # beams ending in the same cell from the same start cell clear the same cells: keep one
        key = self._cells(a[:, 0], a[:, 1]) * self.log_odds.size + self._cells(b[:, 0], b[:, 1])
        _, first = np.unique(key, return_index=True)
        a, b = a[first], b[first]
        # march in cell units, one cell per step (a diagonal may skip a corner cell; later scans get it)
        a_c = ((a - self.origin_xy) / self.resolution).astype(np.float32)
        seg = ((b - a) / self.resolution).astype(np.float32)
        seg_len = np.hypot(seg[:, 0], seg[:, 1])
        n = seg_len.astype(np.int64) + 2  # both ends included
        step = seg / np.maximum(n - 1, 1).astype(np.float32)[:, None]
        beam = np.repeat(np.arange(len(n), dtype=np.int32), n)
        k = np.arange(len(beam), dtype=np.int32) - np.repeat((np.cumsum(n) - n).astype(np.int32), n)
        k = k.astype(np.float32)
        col = (a_c[beam, 0] + k * step[beam, 0]).astype(np.int32)
        row = (a_c[beam, 1] + k * step[beam, 1]).astype(np.int32)
        np.clip(col, 0, self.width - 1, out=col)  # float32 rounding at the far grid edge
        np.clip(row, 0, self.height - 1, out=row)
        row *= np.int32(self.width)
        row += col
        return row

    # ---- read-out -------------------------------------------------------------------------------
    def probabilities(self) -> np.ndarray:
        return 1.0 / (1.0 + np.exp(-self.log_odds))

    def ros_values(self) -> np.ndarray:
        """int8 (H, W) as nav_msgs/OccupancyGrid wants: -1 unknown, else probability in percent."""
        out = np.rint(100.0 * self.probabilities()).astype(np.int8)
        out[~self.observed] = -1
        return out

    def occupied(self, values: np.ndarray | None = None) -> np.ndarray:
        """bool (H, W): observed cells that are obstacles under the policy (`occupied_percent` of their /map
        value); `values` = `ros_values()` when already at hand."""
        values = self.ros_values() if values is None else values
        return values >= self.cfg.occupied_percent

    def to_gridmap(self, values: np.ndarray | None = None) -> GridMap:
        """The grid under the occupancy policy (obstacles: occupied cells, and never-observed ones with
        unknown_is_occupied; `unknown`: never observed), made from the /map values exactly as a reader of
        /map makes it (`GridMap.from_occupancy`); `values` = `ros_values()` when already at hand."""
        values = self.ros_values() if values is None else values
        return GridMap.from_occupancy(values, self.resolution, self.origin_xy, self.cfg.occupied_percent,
                                      unknown_is_occupied=self.cfg.unknown_is_occupied)

    def distance_field(self, values: np.ndarray | None = None) -> DistanceField:
        """The signed EDF of `to_gridmap(values)` (with its border ring; `edf_on_grid` crops it), its
        surfaces `surface_offset` inside the obstacle cells' edges."""
        edf = DistanceField.from_gridmap(self.to_gridmap(values))
        if self.cfg.surface_offset == 0.0:
            return edf
        return DistanceField(edf.values + self.cfg.surface_offset, edf.resolution, edf.origin_xy)


def edf_on_grid(edf: DistanceField, grid: OccupancyGrid) -> np.ndarray:
    """The EDF's values on exactly the cells of `grid` (the EDF may carry a border ring)."""
    off_c = int(round((grid.origin_xy[0] - edf.origin_xy[0]) / grid.resolution))
    off_r = int(round((grid.origin_xy[1] - edf.origin_xy[1]) / grid.resolution))
    return edf.values[off_r:off_r + grid.height, off_c:off_c + grid.width]


class LocalMapper:
    """Scans in lidar_link + base_link pose in the map frame -> global grid updated in the local window."""

    def __init__(self, cfg: MappingConfig | None = None):
        self.cfg = cfg or MappingConfig()
        self.grid = OccupancyGrid(self.cfg)
        self.base_from_lidar = pose_matrix(self.cfg.lidar_extrinsic)
        self.scans = 0
        self.outside_grid_total = 0

    def window(self, xy) -> tuple[float, float, float, float]:
        r = self.cfg.local_radius
        return xy[0] - r, xy[1] - r, xy[0] + r, xy[1] + r

    def integrate(self, points_lidar, map_from_base: np.ndarray) -> UpdateStats:
        """Add one scan (N, 3) in lidar_link taken with base_link at `map_from_base` (4x4)."""
        T = np.asarray(map_from_base, dtype=np.float64) @ self.base_from_lidar
        pts = np.asarray(points_lidar, dtype=np.float64).reshape(-1, 3)
        return self._update(pts @ T[:3, :3].T + T[:3, 3], map_from_base)

    def integrate_timed(self, points_lidar, times, pose_at, slices: int = 10) -> UpdateStats | None:
        """Add a scan whose points were measured over time, each in lidar_link at its own time (a
        spinning or rosette lidar on a moving robot): points are placed with the base pose
        `pose_at(t)` (4x4 or None) at their time offset t, in `slices` time slices; beams start
        at the lidar's pose in the middle of the scan. None when a pose is missing."""
        pts = np.asarray(points_lidar, dtype=np.float64).reshape(-1, 3)
        t = np.asarray(times, dtype=np.float64).reshape(-1)
        if len(t) != len(pts) or not np.all(np.isfinite(t)):
            return None
        t0, t1 = (float(t.min()), float(t.max())) if len(t) else (0.0, 0.0)
        edges = np.linspace(t0, t1, slices + 1)
        which = np.clip(np.searchsorted(edges, t, side="right") - 1, 0, slices - 1)
        pts_map = np.empty_like(pts)
        for k in range(slices):
            sel = which == k
            if not sel.any():
                continue
            base = pose_at(0.5 * (edges[k] + edges[k + 1]))
            if base is None:
                return None
            T = np.asarray(base, dtype=np.float64) @ self.base_from_lidar
            pts_map[sel] = pts[sel] @ T[:3, :3].T + T[:3, 3]
        mid = pose_at(0.5 * (t0 + t1))
        return None if mid is None else self._update(pts_map, mid)

    def _update(self, pts_map: np.ndarray, map_from_base: np.ndarray) -> UpdateStats:
        origin = (np.asarray(map_from_base, dtype=np.float64) @ self.base_from_lidar)[:3, 3]
        trunk_z = float(map_from_base[2, 3])
        st = self.grid.update(origin, pts_map, (trunk_z + self.cfg.z_min, trunk_z + self.cfg.z_max),
                              self.window(map_from_base[:2, 3]))
        self.scans += 1
        self.outside_grid_total += st.outside_grid
        return st

    def distance_field(self) -> DistanceField:
        return self.grid.distance_field()
