"""Footholds (Raibert + capture-point feedback, kept within reach) and swing-foot curves.

Swing curve: minimum-jerk blend from the lift-off point to the foothold in x, y, z, plus a vertical
bump 64 s^3 (1 - s)^3 of the apex height; position, velocity and acceleration all start and end at
rest, so the foot lands with zero velocity.
"""
from __future__ import annotations

import numpy as np

GRAVITY = 9.81


def min_jerk(s):
    """Blend 10 s^3 - 15 s^4 + 6 s^5 and its first two derivatives with respect to s."""
    s = np.clip(s, 0.0, 1.0)
    return (10 * s**3 - 15 * s**4 + 6 * s**5, 30 * s**2 - 60 * s**3 + 30 * s**4, 60 * s - 180 * s**2 + 120 * s**3)


def bump(s):
    """64 s^3 (1 - s)^3: 0 at both ends with zero slope, 1 at s = 0.5."""
    s = np.clip(s, 0.0, 1.0)
    u = 1.0 - s
    return (64 * s**3 * u**3, 64 * (3 * s**2 * u**3 - 3 * s**3 * u**2),
            64 * (6 * s * u**3 - 18 * s**2 * u**2 + 6 * s**3 * u))


def swing_point(p0, p1, s, duration, apex):
    """Position, velocity, acceleration (world) of a swing from p0 to p1 at progress s in [0, 1]."""
    b, db, ddb = min_jerk(s)
    z, dz, ddz = bump(s)
    d = np.asarray(p1) - np.asarray(p0)
    up = np.array([0.0, 0.0, 1.0])
    pos = p0 + d * b + up * apex * z
    vel = (d * db + up * apex * dz) / duration
    acc = (d * ddb + up * apex * ddz) / duration**2
    return pos, vel, acc


def rotz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s], [s, c]])


def foothold(hip_xy, base_xy, v_xy, v_des_xy, wz_des, t_left, stance_time, height,
             k_feedback, reach, ground_z):
    """Foothold (world) for one foot landing after t_left seconds.

    hip_xy: the hip (thigh-joint) point now; the foothold is placed around where that hip will be at
    touch-down, half a stance ahead (Raibert), with capture-point feedback k (v - v_des) and the
    centrifugal term h/(2g) v x w, clamped to a box of half sizes `reach` around the hip.
    """
    r = rotz(wz_des * t_left) @ (np.asarray(hip_xy) - base_xy)
    hip_td = base_xy + np.asarray(v_des_xy) * t_left + r
    v = np.asarray(v_xy)
    offset = v * stance_time / 2.0 + k_feedback * (v - v_des_xy)
    offset += 0.5 * height / GRAVITY * np.array([v[1] * wz_des, -v[0] * wz_des])
    offset = np.clip(offset, -np.asarray(reach), np.asarray(reach))
    return np.array([hip_td[0] + offset[0], hip_td[1] + offset[1], ground_z])


class SwingPlanner:
    """Keeps each swing foot's lift-off point and gives its target for the current progress."""

    def __init__(self, apex: float, k_feedback: float, reach, ground_z: float, freeze_after: float = 0.75):
        self.apex = apex
        self.k_feedback = k_feedback
        self.reach = np.asarray(reach, dtype=float)
        self.ground_z = ground_z
        self.freeze_after = freeze_after
        self.start = np.zeros((4, 3))
        self.target = np.zeros((4, 3))
        self._was_swing = np.zeros(4, dtype=bool)

    def update(self, swing, progress, feet, hips, base_xy, v_xy, v_des_xy, wz_des, swing_time,
               stance_time, height):
        """Targets (pos, vel, acc) for every foot (rows of stance feet are unused)."""
        pos = feet.copy()
        vel = np.zeros((4, 3))
        acc = np.zeros((4, 3))
        for i in range(4):
            if not swing[i]:
                self._was_swing[i] = False
                continue
            if not self._was_swing[i]:
                self.start[i] = feet[i]
                self._was_swing[i] = True
            if progress[i] < self.freeze_after or not np.any(self.target[i]):
                t_left = (1.0 - progress[i]) * swing_time
                self.target[i] = foothold(hips[i, :2], base_xy, v_xy, v_des_xy, wz_des, t_left, stance_time,
                                          height, self.k_feedback, self.reach, self.ground_z)
            pos[i], vel[i], acc[i] = swing_point(self.start[i], self.target[i], progress[i], swing_time,
                                                 self.apex)
        return pos, vel, acc
