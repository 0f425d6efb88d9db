"""Minimum-acceleration-energy edges of the double integrator (Eq. 1), vectorised over many edges.

Per axis mu in {x, y, yaw}, fixed start position and velocity, fixed final position, free final velocity,
J = int_0^T a^2 dt. Pontryagin gives a(t) = alpha (t - T) (the costate of the velocity vanishes at a free
end), hence p(t) = p_i + v_i t + alpha (t^3 / 6 - T t^2 / 2), and p(T) = p_f gives
    alpha = -3 (p_f - p_i - v_i T) / T^3,      J = alpha^2 T^3 / 3,      v(T) = 3 (p_f - p_i) / (2 T) - v_i / 2.
(The paper's printed alpha, -(p_f - v_i T + p_i) / 3, is a typo.) With a fixed final velocity (the edge
into the goal, ending at rest) the minimiser is the cubic Hermite segment.

Edges are cubics in local time tau with ascending coefficients (E, 4, 3), as in PiecewisePolynomial.
"""
from __future__ import annotations

import math

import numpy as np

# 8-point Gauss-Legendre nodes/weights on [0, 1] for the arc length of a segment
_GL_X, _GL_W = np.polynomial.legendre.leggauss(8)
_GL_X = 0.5 * (_GL_X + 1.0)
_GL_W = 0.5 * _GL_W
_GL_VBASIS = _GL_X[:, None] ** np.arange(3)[None, :]  # [1, s, s^2] at the nodes
_GL_Q = (0.5 * _GL_X ** 2 - _GL_X)[None, :]  # s^2 / 2 - s at the nodes
_SAMPLE_BASIS: dict[int, np.ndarray] = {}  # n -> [1, s, s^2, s^3] at s = 0, 1/n, ..., 1


def reference_duration(dxy, dyaw, v_ref: float, w_ref: float, min_duration: float = 1e-3) -> np.ndarray:
    """T_ref = max(|dxy| / v_ref, |dyaw| / w_ref) with dyaw already wrapped; never below min_duration."""
    return np.maximum(np.maximum(np.asarray(dxy) / v_ref, np.abs(dyaw) / w_ref), min_duration)


def free_end_alpha(p0, v0, p1, T) -> np.ndarray:
    """alpha (E, 3) of Eq. (1) (corrected): p0, v0, p1 (E, 3), T (E,)."""
    T = np.asarray(T, dtype=float)[..., None]
    return -3.0 * (p1 - p0 - v0 * T) / T ** 3


def free_end_coeffs(p0, v0, p1, T) -> np.ndarray:
    """Cubic coefficients (E, 4, 3) of the free-final-velocity edge (p0, v0 may be (3,) for all edges)."""
    alpha = free_end_alpha(p0, v0, p1, T)
    out = np.empty(alpha.shape[:-1] + (4, 3))
    out[..., 0, :] = p0
    out[..., 1, :] = v0
    out[..., 2, :] = -0.5 * alpha * np.asarray(T, dtype=float)[..., None]
    out[..., 3, :] = alpha / 6.0
    return out


def fixed_end_coeffs(p0, v0, p1, v1, T) -> np.ndarray:
    """Cubic coefficients (E, 4, 3) of the minimum-energy edge with fixed final velocity (Hermite)."""
    T = np.asarray(T, dtype=float)[..., None]
    dp = p1 - p0
    out = np.empty(np.broadcast_shapes(np.shape(dp), np.shape(T))[:-1] + (4, 3))
    out[..., 0, :] = p0
    out[..., 1, :] = v0
    out[..., 2, :] = (3.0 * dp - (2.0 * v0 + v1) * T) / T ** 2
    out[..., 3, :] = (-2.0 * dp + (v0 + v1) * T) / T ** 3
    return out


def energy(coeffs, T) -> np.ndarray:
    """int_0^T |a|^2 dt summed over the axes, (E,), for cubic coefficients (E, 4, 3)."""
    T = np.asarray(T, dtype=float)[..., None]
    c2, c3 = coeffs[..., 2, :], coeffs[..., 3, :]
    per_axis = 4 * c2 ** 2 * T + 12 * c2 * c3 * T ** 2 + 12 * c3 ** 2 * T ** 3
    return per_axis.sum(axis=-1)


def end_state(coeffs, T) -> tuple[np.ndarray, np.ndarray]:
    """Position and velocity (E, 3) at tau = T."""
    T = np.asarray(T, dtype=float)[..., None]
    c0, c1, c2, c3 = (coeffs[..., i, :] for i in range(4))
    return c0 + T * (c1 + T * (c2 + T * c3)), c1 + T * (2 * c2 + 3 * T * c3)


def xy_arc_length(coeffs, T) -> np.ndarray:
    """Length (E,) of the xy curve, int_0^T |v_xy| dt by 8-point Gauss-Legendre."""
    T = np.asarray(T, dtype=float)
    # v(s T) = c1 + 2 c2 T s + 3 c3 T^2 s^2 at the nodes s, as one (8, 3) @ (3, 2E) product
    scaled = np.stack([coeffs[:, 1, :2], 2.0 * T[:, None] * coeffs[:, 2, :2],
                       3.0 * (T * T)[:, None] * coeffs[:, 3, :2]])  # (3, E, 2)
    v = (_GL_VBASIS @ scaled.reshape(3, -1)).reshape(len(_GL_X), -1, 2)
    speed = np.sqrt(v[..., 0] ** 2 + v[..., 1] ** 2)  # (8, E)
    return T * (_GL_W @ speed)


def free_end_xy_arc_length(dp_xy, v0_xy, T) -> np.ndarray:
    """xy_arc_length of free-end edges straight from their data (no coefficients): with a = alpha T^2,
    v(s T) = v0 + a (s^2 / 2 - s), a = -3 (dp - v0 T) / T. dp_xy (E, 2), v0_xy (2,) or (E, 2), T (E,)."""
    T = np.asarray(T, dtype=float)
    v0_xy = np.asarray(v0_xy, dtype=float)
    a = dp_xy - v0_xy * T[:, None]
    a *= (-3.0 / T)[:, None]
    v = a[:, :, None] * _GL_Q  # (E, 2, 8): both axes in one pass
    v += v0_xy[..., None]
    v *= v
    speed = v[:, 0]
    speed += v[:, 1]
    np.sqrt(speed, out=speed)
    return T * (speed @ _GL_W)


def sample_edge(coeffs, T: float, dt: float) -> np.ndarray:
    """Positions (S, D) of one cubic edge (coeffs (4, D)) at n + 1 equal steps <= dt, both ends included."""
    n = max(1, math.ceil(T / dt - 1e-9))
    basis = _SAMPLE_BASIS.get(n)
    if basis is None:
        s = np.linspace(0.0, 1.0, n + 1)
        basis = _SAMPLE_BASIS[n] = s[:, None] ** np.arange(4)[None, :]
    return basis @ (coeffs * np.array([[1.0], [T], [T * T], [T * T * T]]))


def heading_cubic(coeffs, T) -> np.ndarray:
    """(E, 4) yaw coefficients that follow the xy travel direction of each cubic edge (E, 4, >=2): the
    cubic Hermite through the direction atan2(v) and its rate (v x a) / |v|^2 at both ends. At rest the
    direction is that of the acceleration (starting: a, stopping: -a), else the chord; the rate is 0."""
    T = np.asarray(T, dtype=float)
    c1, c2, c3 = coeffs[:, 1, :2], coeffs[:, 2, :2], coeffs[:, 3, :2]
    Tc = T[:, None]
    v = (c1, c1 + Tc * (2 * c2 + 3 * Tc * c3))
    a = (2 * c2, 2 * c2 + 6 * Tc * c3)
    end = coeffs[:, 0, :2] + Tc * (c1 + Tc * (c2 + Tc * c3))
    chord = end - coeffs[:, 0, :2]
    heads, rates = [], []
    for vv, aa, sign in ((v[0], a[0], 1.0), (v[1], a[1], -1.0)):
        s2 = (vv ** 2).sum(axis=1)
        moving = s2 > 1e-8
        acc_dir = sign * aa
        use_acc = ~moving & ((acc_dir ** 2).sum(axis=1) > 1e-12)
        d = np.where(moving[:, None], vv, np.where(use_acc[:, None], acc_dir, chord))
        heads.append(np.arctan2(d[:, 1], d[:, 0]))
        rates.append(np.where(moving, (vv[:, 0] * aa[:, 1] - vv[:, 1] * aa[:, 0]) / np.maximum(s2, 1e-8), 0.0))
    h0 = heads[0]
    h1 = h0 + (heads[1] - h0 + np.pi) % (2 * np.pi) - np.pi
    r0, r1 = rates
    dh = h1 - h0
    k2 = (3 * dh - (2 * r0 + r1) * T) / T ** 2
    k3 = (-2 * dh + (r0 + r1) * T) / T ** 3
    return np.column_stack([h0, r0, k2, k3])
