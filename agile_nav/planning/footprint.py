"""The robot's yaw-aware footprint: a few body-frame circles checked against the signed EDF.

One implementation used by the search, the optimizer, the planner node and the report: clearance of a
pose = min over circles of (EDF at the circle centre - circle radius); free when clearance >= margin.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from agile_nav.gridmap import DistanceField


@dataclass
class FootprintConfig:
    # the A1's legs, not only its trunk: standing, the rear knees (thigh geoms) reach 0.33 m behind the base at
    # 0.14 m to the side; the 0.5 m rectangle's circles left them 4.7 cm outside, so a plan at the 5 cm margin
    # passed a door frame 3 mm from a knee, and doorway missions hit it (RL_thigh). 0.68 m in 5 circles covers
    # them by 1 cm, keeps a circle centred on the base (the inscribed circle the precheck and the guidance use)
    # and is narrower than 3 circles of 0.5 m were (radius 0.165 m against 0.172)
    footprint_length: float = field(default=0.68, metadata={
        "help": "robot rectangle length along body x (m), centred on the base; covers the legs", "gt": 0})
    footprint_width: float = field(default=0.3, metadata={"help": "robot rectangle width along body y (m)", "gt": 0})
    footprint_circles: int = field(default=5, metadata={"help": "circles covering the rectangle", "ge": 1})
    footprint_margin: float = field(default=0.05, metadata={"help": "safety margin: free when clearance >= this (m)", "ge": 0})


class Footprint:
    """Circles (K, 3) = [x, y, r] in the body frame (x forward), plus a safety margin in metres."""

    def __init__(self, circles, margin: float = 0.0):
        circles = np.asarray(circles, dtype=float).reshape(-1, 3)
        if len(circles) == 0 or np.any(circles[:, 2] < 0) or not np.all(np.isfinite(circles)):
            raise ValueError(f"footprint needs at least one circle with finite centre and radius >= 0")
        if not (math.isfinite(margin) and margin >= 0):
            raise ValueError(f"footprint margin must be >= 0, got {margin!r}")
        self.circles = circles
        self.margin = float(margin)
        # The bilinear EDF changes by at most |dx| + |dy| <= sqrt(2) |dp| between two points, so a pose
        # whose body origin has EDF >= outer_radius + margin is free for every yaw, and one with
        # EDF < inner_radius + margin collides for every yaw.
        reach = np.sqrt(2.0) * np.hypot(circles[:, 0], circles[:, 1])
        self.outer_radius = float(np.max(reach + circles[:, 2]))
        self.inner_radius = float(max(0.0, np.max(circles[:, 2] - reach)))
        # cos * _rot_c + sin * _rot_s = R(yaw) b for every circle, interleaved (x0, y0, x1, ...)
        self._rot_c = np.column_stack([circles[:, 0], circles[:, 1]]).ravel()  # (bx, by)
        self._rot_s = np.column_stack([-circles[:, 1], circles[:, 0]]).ravel()  # (-by, bx)
        self._need = circles[:, 2] + self.margin
        self._outer_need = self.outer_radius + self.margin

    @classmethod
    def from_rectangle(cls, length: float | None = None, width: float | None = None, n_circles: int | None = None,
                       margin: float | None = None) -> "Footprint":
        """`n_circles` equal circles along x covering a length x width rectangle centred on the body; what is
        not given is FootprintConfig's default (the robot's footprint)."""
        d = FootprintConfig()
        length = d.footprint_length if length is None else length
        width = d.footprint_width if width is None else width
        n_circles = d.footprint_circles if n_circles is None else n_circles
        margin = d.footprint_margin if margin is None else margin
        if length <= 0 or width <= 0 or n_circles < 1:
            raise ValueError("footprint rectangle needs length > 0, width > 0 and at least one circle")
        piece = length / n_circles
        xs = -length / 2 + piece / 2 + piece * np.arange(n_circles)
        r = math.hypot(piece / 2, width / 2)
        return cls(np.column_stack([xs, np.zeros(n_circles), np.full(n_circles, r)]), margin)

    @classmethod
    def from_config(cls, cfg: FootprintConfig) -> "Footprint":
        return cls.from_rectangle(cfg.footprint_length, cfg.footprint_width, cfg.footprint_circles,
                                  cfg.footprint_margin)

    def centers_world(self, x, y, yaw) -> np.ndarray:
        """(N, K, 2) world positions of the circle centres for N poses."""
        yaw = np.asarray(yaw, dtype=float).reshape(-1)
        return self._centers(x, y, np.cos(yaw)[:, None], np.sin(yaw)[:, None])

    def _centers(self, x, y, c, s) -> np.ndarray:
        """centers_world from cos and sin of the yaws (N, 1) each."""
        x, y = (np.asarray(a, dtype=float).reshape(-1) for a in (x, y))
        bx, by = self.circles[:, 0][None, :], self.circles[:, 1][None, :]
        out = np.empty((len(x), len(self.circles), 2))
        out[:, :, 0] = x[:, None] + c * bx - s * by
        out[:, :, 1] = y[:, None] + s * bx + c * by
        return out

    def circle_clearance(self, edf: DistanceField, x, y, yaw, with_grad: bool = False, cos_sin=None):
        """Per-circle clearance (N, K) = EDF(centre) - r; with `with_grad`, also d/d(x, y, yaw) (N, K, 3).
        cos_sin: (cos(yaw), sin(yaw)) (N,) each, when the caller has them already."""
        yaw = np.asarray(yaw, dtype=float).reshape(-1)
        if cos_sin is None:
            cos_sin = np.cos(yaw), np.sin(yaw)
        c, s = cos_sin[0][:, None], cos_sin[1][:, None]
        centers = self._centers(x, y, c, s)
        n, k = centers.shape[:2]
        if not with_grad:
            return edf.distance(centers.reshape(-1, 2)).reshape(n, k) - self.circles[:, 2][None, :]
        d, g = edf.query(centers.reshape(-1, 2))
        clear = d.reshape(n, k) - self.circles[:, 2][None, :]
        g = g.reshape(n, k, 2)
        bx, by = self.circles[:, 0][None, :], self.circles[:, 1][None, :]
        dcx = -s * bx - c * by  # d(centre)/d(yaw)
        dcy = c * bx - s * by
        grad = np.empty((n, k, 3))
        grad[:, :, 0] = g[:, :, 0]
        grad[:, :, 1] = g[:, :, 1]
        grad[:, :, 2] = g[:, :, 0] * dcx + g[:, :, 1] * dcy
        return clear, grad

    def clearance(self, edf: DistanceField, x, y, yaw) -> np.ndarray:
        """(N,) min over circles of EDF(centre) - r (margin not subtracted)."""
        return self.circle_clearance(edf, x, y, yaw).min(axis=1)

    def clearance_and_grad(self, edf: DistanceField, x, y, yaw) -> tuple[np.ndarray, np.ndarray]:
        """(N,) clearance and (N, 3) its gradient w.r.t. (x, y, yaw), taken from the closest circle."""
        clear, grad = self.circle_clearance(edf, x, y, yaw, with_grad=True)
        k = np.argmin(clear, axis=1)
        rows = np.arange(len(k))
        return clear[rows, k], grad[rows, k]

    @staticmethod
    def required_clearance(clear: np.ndarray, clearance: float, tolerance: float = 1e-3) -> np.ndarray:
        """(N,) the clearance each sample of a motion must keep, given its clearances `clear` in time order:
        `clearance`, except while a motion that starts closer (a map that grew around a standing robot)
        has not yet got out to it; there it must not get closer than it started (less `tolerance`). A
        start below 0 is in collision: nothing is relaxed."""
        need = np.full(len(clear), float(clearance))
        if len(clear) and 0.0 <= clear[0] < clearance:
            out = np.flatnonzero(clear >= clearance)
            k = int(out[0]) if len(out) else len(clear)
            need[:k] = clear[0] - tolerance
        return need

    def is_free(self, edf: DistanceField, x, y, yaw) -> np.ndarray:
        """(N,) True where clearance >= margin."""
        return self.clearance(edf, x, y, yaw) >= self.margin

    def all_free(self, edf: DistanceField, x, y, yaw) -> bool:
        """True when every pose is free (same answer as `is_free(...).all()`, cheaper); see `all_free_poses`."""
        x, y, yaw = (np.asarray(a, dtype=float).reshape(-1) for a in (x, y, yaw))
        return self.all_free_poses(edf, np.column_stack([x, y, yaw]))

    def all_free_poses(self, edf: DistanceField, poses: np.ndarray) -> bool:
        """`all_free` of poses (N, 3) [x, y, yaw]. Screens with the EDF's lower bound: at the body origin
        (clearing the outer radius means free at any yaw), then at the circle centres; only circles the
        bound cannot clear get the bilinear distance."""
        poses = np.asarray(poses, dtype=float)
        if not np.isfinite(poses).all():  # a NaN yaw would pass the origin screen below
            return False
        near = edf.lower_bound(poses[:, :2]) < self._outer_need
        n_near = np.count_nonzero(near)  # (cheaper than .any() on small arrays)
        if not n_near:
            return True
        p = poses if n_near == len(poses) else poses[near]
        yaw = p[:, 2]
        c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
        k = len(self.circles)
        # circle centres (n, K, 2): p + R(yaw) b
        centers = (c * self._rot_c + s * self._rot_s).reshape(-1, k, 2) + p[:, None, :2]
        unsure = edf.lower_bound(centers.reshape(-1, 2)).reshape(-1, k) < self._need
        if not np.count_nonzero(unsure):
            return True
        return bool(np.all(edf.distance(centers[unsure]) >= self._need[np.nonzero(unsure)[1]]))
