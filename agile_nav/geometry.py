"""Small geometry helpers shared by every room: angle wrapping, quaternion <-> yaw / rpy, poses.

Quaternions here are (w, x, y, z) unless a name says otherwise (ROS messages are x, y, z, w;
Pinocchio is x, y, z, w; MuJoCo is w, x, y, z).
"""
from __future__ import annotations

import numpy as np


def wrap_angle(a):
    """Wrap an angle (scalar or array) to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def angle_diff(a, b):
    """Shortest signed difference a - b, wrapped to [-pi, pi)."""
    return wrap_angle(np.asarray(a) - np.asarray(b))


def quat_from_yaw(yaw: float) -> np.ndarray:
    """(w, x, y, z) of a pure rotation about z."""
    return np.array([np.cos(yaw / 2.0), 0.0, 0.0, np.sin(yaw / 2.0)])


def yaw_from_quat(w: float, x: float, y: float, z: float) -> float:
    """Yaw (z of the z-y-x Euler sequence) of a unit quaternion."""
    return float(np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


def quat_from_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """(w, x, y, z) of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    return np.array([
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ])


def rpy_from_quat(w: float, x: float, y: float, z: float) -> np.ndarray:
    """(roll, pitch, yaw) of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.array([roll, pitch, yaw])


def rot_from_quat(w: float, x: float, y: float, z: float) -> np.ndarray:
    """3x3 rotation matrix of a unit quaternion (w, x, y, z)."""
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def world_to_body_xy(vx, vy, yaw):
    """Rotate planar world-frame vectors into the body frame of heading yaw (Eq. 7's R(theta))."""
    c, s = np.cos(yaw), np.sin(yaw)
    return c * vx + s * vy, -s * vx + c * vy


def pose_matrix(values) -> np.ndarray:
    """4x4 from [x, y, yaw] or [x, y, z, roll, pitch, yaw]."""
    v = [float(a) for a in values]
    if len(v) == 3:
        v = [v[0], v[1], 0.0, 0.0, 0.0, v[2]]
    if len(v) != 6 or not np.all(np.isfinite(v)):
        raise ValueError("pose must be 3 ([x, y, yaw]) or 6 ([x, y, z, roll, pitch, yaw]) finite numbers, "
                         f"got {np.asarray(values).tolist()!r}")
    T = np.eye(4)
    T[:3, :3] = rot_from_quat(*quat_from_rpy(v[3], v[4], v[5]))
    T[:3, 3] = v[:3]
    return T
