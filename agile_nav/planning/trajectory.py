"""Piecewise polynomials over [x, y, yaw]: the common trajectory type of the search and the optimizer.

Segment j lasts durations[j]; on it p(t) = sum_i coeffs[j, i] * tau^i with tau = t - t_j the local time
(ascending powers, any order). Yaw is continuous (unwrapped); wrap it for display only.
"""
from __future__ import annotations

import math

import numpy as np


_POWERS = [np.arange(n, dtype=float) for n in range(17)]  # exponents 0..n-1 of the local time
_FACTORS: dict[tuple[int, int], np.ndarray] = {}


def _falling_factors(n: int, order: int) -> np.ndarray:
    """(n - order,) i! / (i - order)! for i = order..n-1 (cached)."""
    f = _FACTORS.get((n, order))
    if f is None:
        f = _FACTORS[(n, order)] = np.array([math.perm(i + order, order) for i in range(n - order)], dtype=float)
    return f


class PiecewisePolynomial:
    def __init__(self, durations, coeffs):
        durations = np.asarray(durations, dtype=float).reshape(-1)
        coeffs = np.asarray(coeffs, dtype=float)
        if coeffs.ndim == 2:  # single segment
            coeffs = coeffs[None]
        if coeffs.ndim != 3 or coeffs.shape[0] != len(durations) or len(durations) == 0:
            raise ValueError(f"coeffs must be (segments, order + 1, dims) with one duration per segment, "
                             f"got coeffs {coeffs.shape} and {len(durations)} durations")
        if np.any(durations < 0) or not np.all(np.isfinite(durations)) or not np.all(np.isfinite(coeffs)):
            raise ValueError("durations must be finite and >= 0, coefficients finite")
        self.durations = durations
        self.coeffs = coeffs
        self.knot_times = np.concatenate([[0.0], np.cumsum(durations)])

    # ---- shape ----------------------------------------------------------------------------------
    @property
    def duration(self) -> float:
        return float(self.knot_times[-1])

    @property
    def num_segments(self) -> int:
        return len(self.durations)

    @property
    def order(self) -> int:
        return self.coeffs.shape[1] - 1

    @property
    def dims(self) -> int:
        return self.coeffs.shape[2]

    # ---- evaluation -----------------------------------------------------------------------------
    def segment_index(self, t) -> np.ndarray:
        """Segment of each time (times outside [0, duration] map to the first/last segment)."""
        t = np.asarray(t, dtype=float).reshape(-1)
        seg = np.searchsorted(self.knot_times, t, side="right") - 1
        return np.minimum(np.maximum(seg, 0, out=seg), self.num_segments - 1, out=seg)  # = np.clip, cheaper

    def evaluate(self, t, order: int = 0) -> np.ndarray:
        """(N, dims) `order`-th time derivative at times t; t is clamped to [0, duration]."""
        return self.evaluate_orders(t, (order,))[0]

    def evaluate_orders(self, t, orders) -> list[np.ndarray]:
        """[evaluate(t, k) for k in orders], sharing the segment lookup and the powers of the local time."""
        t = np.asarray(t, dtype=float).reshape(-1)
        t = np.minimum(np.maximum(t, 0.0), self.duration)
        seg = self.segment_index(t)
        tau = t - self.knot_times[seg]
        n = self.order + 1
        basis = tau[:, None] ** (_POWERS[n] if n < len(_POWERS) else np.arange(n, dtype=float))[None, :]
        coeffs = self.coeffs[seg]  # (N, n, dims)
        out = []
        for order in orders:
            if order >= n:
                out.append(np.zeros((len(t), self.dims)))
                continue
            # d^order/dtau^order tau^i = i! / (i - order)! tau^(i - order)
            c = coeffs[:, order:, :] * _falling_factors(n, order)[None, :, None]  # (N, n - order, dims)
            out.append(np.einsum("nk,nkd->nd", basis[:, :n - order], c))
        return out

    def sample(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity, acceleration (N, dims) at times t."""
        p, v, a = self.evaluate_orders(t, (0, 1, 2))
        return p, v, a

    def sample_jerk(self, t) -> np.ndarray:
        return self.evaluate(t, 3)

    def uniform_times(self, dt: float) -> np.ndarray:
        """0, dt, 2 dt, ... and the final time."""
        if not (dt > 0):
            raise ValueError(f"dt must be > 0, got {dt!r}")
        n = int(math.floor(self.duration / dt + 1e-9))
        t = np.arange(n + 1) * dt
        if self.duration - t[-1] > 1e-9:
            t = np.append(t, self.duration)
        return t

    def sample_uniform(self, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(t, p, v, a) every dt from 0 to the end (the end included)."""
        t = self.uniform_times(dt)
        p, v, a = self.sample(t)
        return t, p, v, a

    def knot_states(self, order: int = 0) -> np.ndarray:
        """(segments + 1, dims) derivative `order` at the knots (segment starts and the end)."""
        return self.evaluate(self.knot_times, order)

    # ---- construction ---------------------------------------------------------------------------
    @classmethod
    def from_cubic_hermite(cls, times, positions, velocities) -> "PiecewisePolynomial":
        """C1 piecewise cubic through knot positions (M, dims) and velocities (M, dims) at times (M,)."""
        times = np.asarray(times, dtype=float)
        p = np.asarray(positions, dtype=float)
        v = np.asarray(velocities, dtype=float)
        h = np.diff(times)
        if np.any(h <= 0):
            raise ValueError("knot times must increase")
        hh = h[:, None]
        dp = p[1:] - p[:-1]
        c2 = (3 * dp - (2 * v[:-1] + v[1:]) * hh) / hh ** 2
        c3 = (-2 * dp + (v[:-1] + v[1:]) * hh) / hh ** 3
        return cls(h, np.stack([p[:-1], v[:-1], c2, c3], axis=1))

    def to_dict(self) -> dict:
        return {"durations": self.durations.tolist(), "coeffs": self.coeffs.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> "PiecewisePolynomial":
        return cls(d["durations"], d["coeffs"])

    def __repr__(self) -> str:
        return (f"PiecewisePolynomial(segments={self.num_segments}, order={self.order}, "
                f"duration={self.duration:.3f} s)")


def crop(traj: PiecewisePolynomial, a: float, b: float) -> PiecewisePolynomial:
    """The part of `traj` on [a, b] (local times) as a trajectory starting at 0 (Taylor-shifted)."""
    a, b = max(0.0, a), min(traj.duration, b)
    i0 = int(traj.segment_index([a])[0])
    i1 = max(i0, int(traj.segment_index([b])[0]))
    if i1 > i0 and b - traj.knot_times[i1] < 1e-9:
        i1 -= 1  # b on a knot: the next segment contributes nothing
    coeffs = traj.coeffs[i0:i1 + 1].copy()
    shift = a - traj.knot_times[i0]
    n = coeffs.shape[1]
    binom = np.array([[math.comb(i, k) * shift ** (i - k) if i >= k else 0.0 for i in range(n)] for k in range(n)])
    coeffs[0] = binom @ coeffs[0]
    starts = traj.knot_times[i0:i1 + 1].copy()
    ends = traj.knot_times[i0 + 1:i1 + 2].copy()
    starts[0], ends[-1] = a, b
    return PiecewisePolynomial(np.maximum(ends - starts, 0.0), coeffs)


def concat(first: PiecewisePolynomial, second: PiecewisePolynomial) -> PiecewisePolynomial:
    """`second` appended after `first` (time 0 of `second` at the end of `first`), padded to the higher order."""
    n = max(first.order, second.order) + 1
    pad = lambda c: np.concatenate([c, np.zeros((c.shape[0], n - c.shape[1], c.shape[2]))], axis=1)
    return PiecewisePolynomial(np.concatenate([first.durations, second.durations]),
                               np.concatenate([pad(first.coeffs), pad(second.coeffs)]))
