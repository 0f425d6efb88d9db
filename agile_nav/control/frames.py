"""The planner's frame in the controller's: a trajectory planned on the navigation pose (lidar odometry,
a map) is tracked on the controller's own state (the leg + IMU estimate), and the two drift apart.

`FrameAlignment` keeps a short history of the controller's poses; each navigation pose, matched to the
controller's pose at its stamp, gives the planar transform T with controller_pose = T * nav_pose, which
maps the planner's trajectories into the controller's frame. Small changes of T (the two odometries'
noise and slow drift) are blended in; a change beyond `jump_distance` / `jump_yaw` (a relocalisation, a
drift correction, a wrong initial pose) is taken at once and reported, so the planner, which sees the jump
in its own pose, and the controller agree again.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from agile_nav.geometry import angle_diff
from agile_nav.params import param


@dataclass
class AlignmentSettings:
    blend: float = param(0.2, "share of a small change of the navigation-to-controller transform taken per navigation pose", gt=0, le=1)
    jump_distance: float = param(0.3, "a move of the robot's mapped position beyond this when the transform changes is a "
                                      "pose jump: taken at once, reported [m]", ge=0)
    jump_yaw: float = param(0.2, "a change of the transform's yaw beyond this is a pose jump [rad]", ge=0)
    history: float = param(2.0, "controller poses kept to match navigation poses by stamp [s]", gt=0)
    max_match_gap: float = param(0.02, "a navigation pose whose stamp lies this far from every kept controller pose is ignored [s]", gt=0)


def compose(a, b) -> np.ndarray:
    """Planar a * b of (x, y, yaw) poses."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return np.array([a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], a[2] + b[2]])


def inverse(a) -> np.ndarray:
    c, s = math.cos(a[2]), math.sin(a[2])
    return np.array([-c * a[0] - s * a[1], s * a[0] - c * a[1], -a[2]])


class FrameAlignment:
    def __init__(self, settings: AlignmentSettings | None = None):
        self.s = settings or AlignmentSettings()
        self.T: np.ndarray | None = None  # controller_pose = T * nav_pose; None until the first match
        self.jumps = 0
        self.last_jump = (0.0, 0.0)  # (distance m, yaw rad) of the latest jump
        self._poses: deque = deque()  # (t, x, y, yaw) of the controller

    def record(self, t: float, pose) -> None:
        """The controller's pose (x, y, yaw) at time t, in time order."""
        self._poses.append((float(t), float(pose[0]), float(pose[1]), float(pose[2])))
        while self._poses and self._poses[0][0] < t - self.s.history:
            self._poses.popleft()

    def update(self, t: float, nav_pose) -> str | None:
        """A navigation pose at stamp t: updates T; returns a message when it was a jump (or ignored)."""
        if not self._poses or not np.all(np.isfinite(nav_pose)):
            return None if self._poses else "no controller pose yet"
        times = np.fromiter((p[0] for p in self._poses), float, len(self._poses))
        k = int(np.argmin(np.abs(times - t)))
        if abs(times[k] - t) > self.s.max_match_gap:
            return f"navigation pose at {t:.3f} s matches no controller pose (nearest {times[k]:.3f} s): ignored"
        own = np.array(self._poses[k][1:])
        nav_pose = np.asarray(nav_pose, float)
        T_new = compose(own, inverse(nav_pose))
        if self.T is None:
            self.T = T_new
            return None
        # the jump is where the robot moves, not T's translation: that also turns with T's yaw, about the
        # navigation frame's origin, so a 0.02 rad noise 20 m out read as a 0.4 m "jump"
        d = float(np.hypot(*(own[:2] - compose(self.T, nav_pose)[:2])))
        dyaw = float(angle_diff(T_new[2], self.T[2]))
        if d > self.s.jump_distance or abs(dyaw) > self.s.jump_yaw:
            self.T = T_new
            self.jumps += 1
            self.last_jump = (d, dyaw)
            return f"navigation pose jumped {d:.2f} m / {dyaw:.2f} rad against the controller's estimate"
        a = self.s.blend
        self.T = np.array([self.T[0] + a * (T_new[0] - self.T[0]), self.T[1] + a * (T_new[1] - self.T[1]),
                           self.T[2] + a * dyaw])
        return None

    def to_controller(self, p: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Trajectory samples p (N, 3) [x, y, yaw] and world velocities v (N, 3) from the navigation frame
        into the controller's (unchanged before the first match)."""
        if self.T is None:
            return p, v
        c, s = math.cos(self.T[2]), math.sin(self.T[2])
        R = np.array([[c, -s], [s, c]])
        p2, v2 = np.array(p, float), np.array(v, float)
        p2[:, :2] = p2[:, :2] @ R.T + self.T[:2]
        p2[:, 2] += self.T[2]
        v2[:, :2] = v2[:, :2] @ R.T
        return p2, v2
