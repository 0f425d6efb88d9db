"""A short time-ordered history of base poses, to find the pose at a scan's stamp.

Odometry and scans arrive on separate topics; lidar odometry even publishes the pose of a scan after
the scan. `PoseBuffer.lookup(t)` interpolates between the two poses around t (linear position, slerp
rotation), says "wait" when t is newer than every pose so far, and gives a reason when it cannot answer.
"""
from __future__ import annotations

from bisect import bisect_left
from collections import deque
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

WAIT = "wait"


@dataclass
class Lookup:
    pose: np.ndarray | None
    status: str = "ok"  # "ok", WAIT (pose not yet known), or a reason it never will be


class PoseBuffer:
    def __init__(self, horizon: float = 2.0, max_gap: float = 0.5, tolerance: float = 0.005):
        self.horizon = horizon  # seconds of history kept
        self.max_gap = max_gap  # largest gap between poses interpolated across
        self.tolerance = tolerance  # a pose this close in time counts as exact
        self._t: deque[float] = deque()
        self._T: deque[np.ndarray] = deque()

    def __len__(self) -> int:
        return len(self._t)

    @property
    def latest_time(self) -> float | None:
        return self._t[-1] if self._t else None

    def clear(self) -> None:
        self._t.clear()
        self._T.clear()

    def add(self, t: float, T: np.ndarray) -> bool:
        """Append a pose; an out-of-order one (time going back, e.g. a sim reset) restarts the history."""
        T = np.asarray(T, dtype=float)
        if not np.all(np.isfinite(T)):
            return False
        if self._t and t < self._t[-1]:
            self.clear()
        elif self._t and t == self._t[-1]:
            self._T[-1] = T
            return True
        self._t.append(t)
        self._T.append(T)
        while self._t and self._t[0] < t - self.horizon:
            self._t.popleft()
            self._T.popleft()
        return True

    def lookup(self, t: float) -> Lookup:
        if not self._t:
            return Lookup(None, WAIT)
        if t > self._t[-1] + self.tolerance:
            return Lookup(None, WAIT)
        if t < self._t[0] - self.tolerance:
            return Lookup(None, f"scan at {t:.3f} s is older than the odometry history ({self._t[0]:.3f} s)")
        i = bisect_left(self._t, t)
        for j in (i, i - 1):  # an exact (within tolerance) match
            if 0 <= j < len(self._t) and abs(self._t[j] - t) <= self.tolerance:
                return Lookup(self._T[j].copy())
        t0, t1 = self._t[i - 1], self._t[i]
        if t1 - t0 > self.max_gap:
            return Lookup(None, f"odometry gap of {t1 - t0:.2f} s around the scan at {t:.3f} s")
        a = (t - t0) / (t1 - t0)
        T0, T1 = self._T[i - 1], self._T[i]
        out = np.eye(4)
        out[:3, 3] = (1 - a) * T0[:3, 3] + a * T1[:3, 3]
        rots = Rotation.from_matrix(np.stack([T0[:3, :3], T1[:3, :3]]))
        out[:3, :3] = Slerp([0.0, 1.0], rots)(a).as_matrix()
        return Lookup(out)

    def nearest(self, t: float, max_dt: float) -> np.ndarray | None:
        """Interpolated pose at t when t lies inside the history, else the closest one within max_dt."""
        found = self.lookup(t)
        if found.pose is not None:
            return found.pose
        if not self._t:
            return None
        k = bisect_left(self._t, t)
        i = min((j for j in (k - 1, k) if 0 <= j < len(self._t)), key=lambda j: abs(self._t[j] - t))
        return self._T[i].copy() if abs(self._t[i] - t) <= max_dt else None
