"""Occupancy maps in nav2 map_server format and the signed Euclidean distance field (EDF) over them.

`GridMap` stores a boolean occupancy grid with row 0 at the lowest y (world-aligned, unlike the image
file whose first row is the top). `DistanceField` answers signed distances in metres (negative inside
obstacles) with bilinear interpolation and its analytic gradient; anything outside the map is obstacle.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import yaml

# nav2 map_saver's trinary pixel values and thresholds.
_PGM_OCCUPIED, _PGM_FREE, _PGM_UNKNOWN = 0, 254, 205
_SAVE_OCCUPIED_THRESH, _SAVE_FREE_THRESH = 0.65, 0.196  # 205 (unknown) -> 0.196 stays unknown


@dataclass
class MapConfig:
    map_unknown_is_occupied: bool = field(default=True, metadata={"help": "treat unknown map cells as obstacles"})
    map_edf_resolution: float = field(default=0.05, metadata={
        "help": "cell size (m) of the EDF; a map of another resolution is resampled (coarser: any occupied)", "gt": 0})


@dataclass
class GridMap:
    """Boolean occupancy grid. `occupied[i, j]` is the cell whose lower-left corner is
    origin + (j, i) * resolution (row i = y, column j = x, row 0 = lowest y)."""

    occupied: np.ndarray
    resolution: float
    origin_xy: tuple[float, float] = (0.0, 0.0)
    unknown: np.ndarray | None = None  # cells that were unknown in the source (already folded into occupied)

    def __post_init__(self):
        self.occupied = np.ascontiguousarray(self.occupied, dtype=bool)
        if self.occupied.ndim != 2 or self.occupied.size == 0:
            raise ValueError(f"occupancy grid must be a non-empty 2-D array, got shape {self.occupied.shape}")
        if not (math.isfinite(self.resolution) and self.resolution > 0):
            raise ValueError(f"map resolution must be a positive number, got {self.resolution!r}")
        self.resolution = float(self.resolution)
        ox, oy = (float(v) for v in self.origin_xy)
        if not (math.isfinite(ox) and math.isfinite(oy)):
            raise ValueError(f"map origin must be finite, got {self.origin_xy!r}")
        self.origin_xy = (ox, oy)
        if self.unknown is not None:
            self.unknown = np.asarray(self.unknown, dtype=bool)

    # ---- geometry -------------------------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int]:
        return self.occupied.shape

    @property
    def size_xy(self) -> tuple[float, float]:
        h, w = self.occupied.shape
        return w * self.resolution, h * self.resolution

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) in metres."""
        sx, sy = self.size_xy
        return self.origin_xy[0], self.origin_xy[1], self.origin_xy[0] + sx, self.origin_xy[1] + sy

    def contains(self, xy) -> np.ndarray:
        """True where points (N, 2) lie inside the map extent."""
        xy = np.atleast_2d(np.asarray(xy, dtype=float))
        x0, y0, x1, y1 = self.bounds
        return (xy[:, 0] >= x0) & (xy[:, 0] < x1) & (xy[:, 1] >= y0) & (xy[:, 1] < y1)

    def world_to_cell(self, xy) -> np.ndarray:
        """(N, 2) integer (row, col) of points; may lie outside the grid."""
        xy = np.atleast_2d(np.asarray(xy, dtype=float))
        col = np.floor((xy[:, 0] - self.origin_xy[0]) / self.resolution).astype(int)
        row = np.floor((xy[:, 1] - self.origin_xy[1]) / self.resolution).astype(int)
        return np.stack([row, col], axis=1)

    def cell_centers(self) -> tuple[np.ndarray, np.ndarray]:
        """x of every column, y of every row (cell centres)."""
        h, w = self.occupied.shape
        xs = self.origin_xy[0] + (np.arange(w) + 0.5) * self.resolution
        ys = self.origin_xy[1] + (np.arange(h) + 0.5) * self.resolution
        return xs, ys

    def resampled(self, resolution: float) -> "GridMap":
        """The same extent on cells of `resolution`; a new cell is occupied (unknown) when any source cell
        it overlaps is, so coarsening never removes an obstacle."""
        # relative: OccupancyGrid stores the resolution as float32 (0.05 -> 0.0500000007)
        if abs(resolution - self.resolution) <= 1e-6 * self.resolution:
            return self
        h, w = self.occupied.shape
        sx, sy = self.size_xy
        nw, nh = max(1, int(math.ceil(sx / resolution - 1e-9))), max(1, int(math.ceil(sy / resolution - 1e-9)))

        def spans(n_new, n_old):
            lo = np.floor(np.arange(n_new) * resolution / self.resolution + 1e-9).astype(int)
            hi = np.ceil((np.arange(n_new) + 1) * resolution / self.resolution - 1e-9).astype(int)
            return np.clip(lo, 0, n_old - 1), np.clip(np.maximum(hi, lo + 1), 1, n_old)

        r0, r1 = spans(nh, h)
        c0, c1 = spans(nw, w)

        def any_in(mask):
            s = np.zeros((h + 1, w + 1), dtype=np.int64)  # 2-D prefix sums: any() over every block at once
            s[1:, 1:] = np.cumsum(np.cumsum(mask, axis=0), axis=1)
            tot = s[r1][:, c1] - s[r0][:, c1] - s[r1][:, c0] + s[r0][:, c0]
            return tot > 0

        unknown = any_in(self.unknown) if self.unknown is not None else None
        return GridMap(any_in(self.occupied), resolution, self.origin_xy, unknown)

    # ---- construction ---------------------------------------------------------------------------
    @classmethod
    def from_occupancy(cls, values, resolution: float, origin_xy=(0.0, 0.0), occupied_threshold: int = 50,
                       unknown_is_occupied: bool = True) -> "GridMap":
        """From nav_msgs/OccupancyGrid-style int values (H, W): -1 unknown, 0..100 probability."""
        values = np.asarray(values)
        unknown = values < 0
        occupied = values >= occupied_threshold
        if unknown_is_occupied:
            occupied = occupied | unknown
        return cls(occupied, resolution, origin_xy, unknown)

    @classmethod
    def load_nav2(cls, yaml_path: str | os.PathLike, unknown_is_occupied: bool = True) -> "GridMap":
        """Read a nav2 map_server YAML + image (PGM/PNG/...): image, resolution, origin, negate,
        occupied_thresh, free_thresh, mode (trinary | scale | raw). Raises ValueError on a bad file."""
        yaml_path = Path(yaml_path)
        try:
            with open(yaml_path) as f:
                meta = yaml.safe_load(f)
        except (OSError, yaml.YAMLError) as e:
            raise ValueError(f"cannot read map file {yaml_path}: {e}") from e
        if not isinstance(meta, dict):
            raise ValueError(f"map file {yaml_path} is not a YAML mapping")
        for key in ("image", "resolution", "origin"):
            if key not in meta:
                raise ValueError(f"map file {yaml_path} misses the '{key}' key")
        image_path = Path(str(meta["image"]))
        if not image_path.is_absolute():
            image_path = yaml_path.parent / image_path
        img = cv2.imread(str(image_path), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise ValueError(f"cannot read map image {image_path}")
        origin = meta["origin"]
        if not isinstance(origin, (list, tuple)) or len(origin) < 2:
            raise ValueError(f"map origin must be [x, y, yaw], got {origin!r}")
        if len(origin) > 2 and abs(float(origin[2])) > 1e-9:
            raise ValueError(f"rotated map origins (yaw {origin[2]}) are not supported")
        mode = str(meta.get("mode", "trinary"))
        negate = bool(int(meta.get("negate", 0)))
        occ_th = float(meta.get("occupied_thresh", 0.65))
        free_th = float(meta.get("free_thresh", 0.25))
        values = occupancy_from_image(img, mode, negate, occ_th, free_th)
        values = np.flipud(values)  # image row 0 is the top (highest y)
        return cls.from_occupancy(values, float(meta["resolution"]), (float(origin[0]), float(origin[1])),
                                  occupied_threshold=50, unknown_is_occupied=unknown_is_occupied)

    def save_nav2(self, yaml_path: str | os.PathLike, image_format: str = "pgm") -> Path:
        """Write YAML + trinary image (occupied 0, free 254, unknown 205) like nav2's map_saver."""
        yaml_path = Path(yaml_path)
        image_path = yaml_path.with_suffix("." + image_format.lower().lstrip("."))
        img = np.full(self.occupied.shape, _PGM_FREE, dtype=np.uint8)
        img[self.occupied] = _PGM_OCCUPIED
        if self.unknown is not None:
            img[self.unknown] = _PGM_UNKNOWN
        yaml_path.parent.mkdir(parents=True, exist_ok=True)
        if not cv2.imwrite(str(image_path), np.flipud(img)):
            raise OSError(f"cannot write map image {image_path}")
        meta = {
            "image": image_path.name,
            "mode": "trinary",
            "resolution": self.resolution,
            "origin": [self.origin_xy[0], self.origin_xy[1], 0.0],
            "negate": 0,
            "occupied_thresh": _SAVE_OCCUPIED_THRESH,
            "free_thresh": _SAVE_FREE_THRESH,
        }
        with open(yaml_path, "w") as f:
            yaml.safe_dump(meta, f, sort_keys=False)
        return yaml_path


def occupancy_from_image(img: np.ndarray, mode: str, negate: bool, occupied_thresh: float,
                         free_thresh: float) -> np.ndarray:
    """nav2 map_server's pixel -> occupancy rule: int8 (H, W), -1 unknown, 0..100 (image row order)."""
    if mode not in ("trinary", "scale", "raw"):
        raise ValueError(f"map mode must be trinary, scale or raw, got {mode!r}")
    img = np.asarray(img)
    alpha = None
    if img.ndim == 3:
        if img.shape[2] == 4:
            alpha = img[:, :, 3]
        img = img[:, :, :3].mean(axis=2)  # nav2 averages the colour channels
    maxval = 65535.0 if img.dtype == np.uint16 else 255.0
    if mode == "raw":
        v = np.asarray(img, dtype=np.int32)
        return np.where(v > 100, -1, v).astype(np.int8)
    shade = np.asarray(img, dtype=float) / maxval
    occ = shade if negate else 1.0 - shade
    out = np.full(occ.shape, -1, dtype=np.int8)
    out[occ > occupied_thresh] = 100
    out[occ < free_thresh] = 0
    if mode == "scale":
        mid = (occ >= free_thresh) & (occ <= occupied_thresh)
        scaled = 99.0 * (occ - free_thresh) / max(occupied_thresh - free_thresh, 1e-12)
        out[mid] = np.clip(np.rint(scaled[mid]), 0, 99).astype(np.int8)
        if alpha is not None:  # scale mode: transparent pixels are unknown
            out[alpha < 255] = -1
    return out


class DistanceField:
    """Signed distance (m) to the obstacle boundary, sampled at cell centres: +d in free space, -d inside
    obstacles, 0 on the boundary between a free and an occupied cell. The map edge is an obstacle."""

    def __init__(self, values: np.ndarray, resolution: float, origin_xy: tuple[float, float]):
        # values (H, W) at the centres of the cells of a grid with lower-left corner origin_xy
        self.values = np.ascontiguousarray(values, dtype=np.float64)
        self.resolution = float(resolution)
        self.origin_xy = (float(origin_xy[0]), float(origin_xy[1]))
        h, w = self.values.shape
        self._inv_res = 1.0 / self.resolution
        self._flat = self.values.ravel()
        self._w = w
        self._origin = np.array(self.origin_xy)
        self._uvmax = np.array([w - 1.0, h - 1.0])
        # a 1-cell-wide grid has no second column/row to interpolate with: reuse the first
        self._dj, self._di = (1 if w > 1 else 0), (w if h > 1 else 0)
        self._ijmax = np.array([max(w - 2, 0), max(h - 2, 0)], dtype=np.intp)
        # per interpolation cell the min of its 4 corner samples: a lower bound of the bilinear distance
        # anywhere in that cell, for cheap screening (one gather instead of four)
        vals = self.values
        if h > 1 and w > 1:
            lower = np.minimum(np.minimum(vals[:-1, :-1], vals[:-1, 1:]), np.minimum(vals[1:, :-1], vals[1:, 1:]))
        else:
            lower = np.full((max(h - 1, 1), max(w - 1, 1)), vals.min())
        self._lower = np.ascontiguousarray(lower)
        self._lower_flat = self._lower.ravel()
        self._lower_w = self._lower.shape[1]
        self._lower_max = (self._lower.shape[1] - 1, self._lower.shape[0] - 1)
        self._lower_pad = np.pad(self._lower, 1, constant_values=-np.inf).ravel()
        self._lower_pad_w = self._lower.shape[1] + 2
        self._lower_stride = np.array([1, self._lower_pad_w], dtype=np.intp)  # (col, row) -> flat index
        self._lower_clip = np.array([self._lower.shape[1] + 1, self._lower.shape[0] + 1], dtype=np.intp)
        self._lower_shift = self._origin * self._inv_res + 0.5 - 1.0  # uv - 1 -> padded index
        self._corners = None
        self._stride = np.array([1, w], dtype=np.intp)  # (col, row) -> flat index

    @classmethod
    def from_gridmap(cls, gm: GridMap) -> "DistanceField":
        # A ring of occupied cells around the map makes the map edge a wall.
        occ = np.pad(gm.occupied, 1, constant_values=True)
        free = (~occ).astype(np.uint8)
        # distance of every free cell to the nearest occupied cell centre, and vice versa; -0.5 cell puts
        # the zero level on the shared cell edge
        d_out = cv2.distanceTransform(free, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        d_in = cv2.distanceTransform(1 - free, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        signed = np.where(free > 0, d_out - 0.5, -(d_in - 0.5)) * gm.resolution
        if not free.any():  # distanceTransform of an all-zero mask is 0: everything is obstacle
            signed = np.full(occ.shape, -gm.resolution, dtype=float)
        origin = (gm.origin_xy[0] - gm.resolution, gm.origin_xy[1] - gm.resolution)
        return cls(signed.astype(np.float64), gm.resolution, origin)

    @property
    def shape(self) -> tuple[int, int]:
        return self.values.shape

    def query(self, xy) -> tuple[np.ndarray, np.ndarray]:
        """Signed distance (N,) and its gradient (N, 2) at world points xy (N, 2), bilinear in the cell
        centres. Outside the grid: the distance at the nearest grid point minus the distance to it,
        gradient pointing back into the map."""
        return self._interpolate(xy, True)

    def distance(self, xy) -> np.ndarray:
        """Signed distance only (same as `query(xy)[0]`, cheaper)."""
        return self._interpolate(xy, False)[0]

    def lower_bound(self, xy) -> np.ndarray:
        """(N,) a lower bound of `distance(xy)`, cheaper; points off the interpolation grid get -inf."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        # one -inf ring around the table catches everything off the grid (and NaN) after the clip; index 0
        # is that ring, so truncation toward zero (astype) does what floor would: (-1, 0) -> 0 either way
        u = xy * self._inv_res
        u -= self._lower_shift
        ij = u.astype(np.intp)
        np.minimum(ij, self._lower_clip, out=ij)  # ufuncs: np.clip costs more
        np.maximum(ij, 0, out=ij)
        return self._lower_pad[ij @ self._lower_stride]

    def lower_bound_at(self, x: float, y: float) -> float:
        """Scalar `lower_bound` in plain Python (no array overhead)."""
        u = (x - self.origin_xy[0]) * self._inv_res - 0.5
        v = (y - self.origin_xy[1]) * self._inv_res - 0.5
        j, i = math.floor(u), math.floor(v)
        if j < 0 or i < 0 or j > self._lower_max[0] or i > self._lower_max[1]:
            return -math.inf
        return float(self._lower_flat[i * self._lower_w + j])

    def _corner_table(self) -> np.ndarray:
        """(H * W, 4) the 4 samples d00, d01, d10, d11 of the interpolation cell at each flat index, so a
        query gathers once instead of four times (built on the first query)."""
        if self._corners is None:
            f = self._flat
            k = np.arange(len(f))
            top = len(f) - 1
            self._corners = np.stack([f, f[np.minimum(k + self._dj, top)], f[np.minimum(k + self._di, top)],
                                      f[np.minimum(k + (self._di + self._dj), top)]], axis=1)
        return self._corners

    def _interpolate(self, xy, with_grad: bool):
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        uv = (xy - self._origin) * self._inv_res - 0.5  # continuous (col, row) of the cell centres
        # = np.clip without its overhead; fmin/fmax send NaN to a grid point (then `clipped`: distance NaN)
        uvc = np.fmin(np.fmax(uv, 0.0), self._uvmax)
        ij = np.minimum(uvc.astype(np.intp), self._ijmax)  # the last index pulled back so +1 stays inside
        frac = uvc - ij
        fx, fy = frac[:, 0], frac[:, 1]
        d00, d01, d10, d11 = self._corner_table()[ij @ self._stride].T
        a = d01 - d00
        b = d11 - d10
        low = d00 + fx * a
        high = d10 + fx * b
        d = low + fy * (high - low)
        grad = None
        if with_grad:
            grad = np.empty((len(d), 2))
            grad[:, 0] = (a + fy * (b - a)) * self._inv_res
            grad[:, 1] = (high - low) * self._inv_res
        clipped = uv != uvc
        if clipped.any():
            outside = clipped.any(axis=1)
            e = (uv[outside] - uvc[outside]) * self.resolution
            dist = np.hypot(e[:, 0], e[:, 1])
            d[outside] = np.minimum(d[outside], 0.0) - dist
            if with_grad:
                grad[outside] = -e / dist[:, None]
        return d, grad
