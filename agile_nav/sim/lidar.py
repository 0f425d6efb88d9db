"""A Livox Mid-360-like lidar cast with `mujoco.mj_multiRay`.

Pattern: 360 deg horizontal, -7..52 deg vertical, non-repetitive (see `LidarPattern`): equal solid
angle per ray, successive scans fill in the gaps of earlier ones as the Mid-360's rosette does. Each ray
has a time offset in [0, scan_period) from the scan start.

Only geoms in the world's geom group (0) are seen, which hides the robot's own geometry (group 1).
Misses, hits closer than `min_range` and hits farther than `max_range` (MuJoCo's `cutoff` does not stop
hits on the infinite floor plane) are dropped.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

GOLDEN_ANGLE = math.pi * (3.0 - math.sqrt(5.0))
_GOLDEN_FRACTION = (math.sqrt(5.0) - 1.0) / 2.0
_PLASTIC_FRACTION = 0.7548776662466927  # 1 / plastic number: a second Weyl direction


@dataclass
class LidarSpec:
    rays: int = 10000
    min_elevation_deg: float = -7.0
    max_elevation_deg: float = 52.0
    min_range: float = 0.1
    max_range: float = 40.0
    range_noise: float = 0.02
    scan_period: float = 0.1


class LidarPattern:
    """Unit ray directions (lidar frame) and nominal time offsets of scan number k.

    Within a scan the rays form a Fibonacci lattice on the band of the field of view; scan k shifts the
    lattice by Weyl-sequence offsets in height and azimuth so scans never repeat. Rays are fired in a
    strided order (ray j at time j / N * period is lattice point (j * stride) mod N), so any slice of
    the scan period sweeps the whole field of view sparsely, like the Mid-360's rosette petals.
    """

    def __init__(self, spec: LidarSpec):
        if spec.rays < 1:
            raise ValueError(f"lidar rays must be >= 1, got {spec.rays}")
        if not spec.min_elevation_deg < spec.max_elevation_deg:
            raise ValueError("lidar min_elevation_deg must be below max_elevation_deg")
        self.spec = spec
        n = spec.rays
        stride = max(1, int(round(n * _GOLDEN_FRACTION)))
        while math.gcd(stride, n) != 1:
            stride += 1
        self._lattice = (np.arange(n) * stride % n).astype(float)  # lattice index of the j-th ray fired
        self._z0 = math.sin(math.radians(spec.min_elevation_deg))
        self._z1 = math.sin(math.radians(spec.max_elevation_deg))
        self.times = (np.arange(n) / n * spec.scan_period).astype(np.float32)

    def directions(self, k: int) -> np.ndarray:
        n = self.spec.rays
        i = self._lattice
        u = (i + (k * _GOLDEN_FRACTION) % 1.0) / n
        az = i * GOLDEN_ANGLE + 2.0 * math.pi * ((k * _PLASTIC_FRACTION) % 1.0)
        z = self._z0 + (self._z1 - self._z0) * u
        c = np.sqrt(1.0 - z * z)
        return np.column_stack([c * np.cos(az), c * np.sin(az), z])


class Lidar:
    """Casts the pattern from a site of a MuJoCo model; points come back in the site's frame."""

    def __init__(self, model: mujoco.MjModel, site: str, spec: LidarSpec, world_group: int = 0,
                 rng: np.random.Generator | None = None):
        self.model = model
        self.spec = spec
        self.pattern = LidarPattern(spec)
        self.site_id = model.site(site).id
        self.geomgroup = np.zeros(6, np.uint8)
        self.geomgroup[world_group] = 1
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.scan_index = 0
        n = spec.rays
        self._geomid = np.zeros(n, np.int32)
        self._dist = np.zeros(n, np.float64)
        self._cached_scan, self._cached_dirs = None, None

    def cast(self, data: mujoco.MjData, k: int | None = None, rays: slice = slice(None)
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Points (M, 3) float32 in the lidar frame, their time offsets (M,) and the ids of the geoms hit,
        for rays `rays` of scan `k` (default: the next scan), from the site's current pose."""
        if k is None:
            k = self.scan_index
            self.scan_index += 1
        if k != self._cached_scan:
            self._cached_dirs, self._cached_scan = self.pattern.directions(k), k
        local = self._cached_dirs[rays]
        times = self.pattern.times[rays]
        rot = data.site_xmat[self.site_id].reshape(3, 3)
        origin = data.site_xpos[self.site_id].copy()
        vec = np.ascontiguousarray(local @ rot.T).ravel()
        nray = len(local)
        geomid, dist = self._geomid[:nray], self._dist[:nray]
        mujoco.mj_multiRay(self.model, data, origin, vec, self.geomgroup, 1, -1, geomid, dist, None, nray,
                           self.spec.max_range)
        ok = (geomid >= 0) & (dist >= self.spec.min_range) & (dist <= self.spec.max_range)
        r = dist[ok]
        if self.spec.range_noise > 0:
            r = r + self.rng.normal(0.0, self.spec.range_noise, r.shape)
        points = (local[ok] * r[:, None]).astype(np.float32)
        return points, times[ok], geomid[ok].copy()
