"""References in absolute time for the online loop: what the replanner follows and publishes.

`TimedTrajectory` is a PiecewisePolynomial placed at an absolute start time; `BrakeTrajectory` slows any
reference down to a stop along its own path; `state_at` reads p, v, a, j of either; `as_polynomial`
turns any of them into 7th-order pieces (to prefix a new plan with exactly what was published);
`sample_reference` is what gets published (`sample_path` and `sample_velocities` what gets drawn) and
`first_collision` checks it against a new EDF.
"""
from __future__ import annotations

import math

import numpy as np

from agile_nav.planning.minco import NSTATE, Minco
from agile_nav.planning.trajectory import PiecewisePolynomial


class TimedTrajectory:
    """A PiecewisePolynomial starting at absolute time t0; held at its end afterwards."""

    def __init__(self, traj: PiecewisePolynomial, t0: float):
        self.traj, self.t0 = traj, float(t0)

    @property
    def t_end(self) -> float:
        return self.t0 + self.traj.duration

    def evaluate(self, t, order: int) -> np.ndarray:
        return self.evaluate_orders(t, (order,))[0]

    def evaluate_orders(self, t, orders) -> list[np.ndarray]:
        t = np.asarray(t, dtype=float).reshape(-1) - self.t0
        out = self.traj.evaluate_orders(t, orders)
        outside = (t < 0) | (t > self.traj.duration)
        if outside.any():
            for order, d in zip(orders, out):
                if order > 0:
                    d[outside] = 0.0  # at rest outside (every plan ends at rest)
        return out


class BrakeTrajectory:
    """Follow `base`'s path from t_start with the time scaling tau' = 1 - smoothstep((t - t_start) / T):
    p, v and a stay continuous at t_start and the robot is at rest on the path at t_start + T."""

    def __init__(self, base, t_start: float, duration: float):
        self.base, self.t_start, self.T = base, float(t_start), max(float(duration), 1e-3)

    @property
    def t_end(self) -> float:
        return self.t_start + self.T

    def evaluate(self, t, order: int) -> np.ndarray:
        return self.evaluate_orders(t, (order,))[0]

    def evaluate_orders(self, t, orders) -> list[np.ndarray]:
        t = np.asarray(t, dtype=float).reshape(-1)
        x = np.clip((t - self.t_start) / self.T, 0.0, 1.0)[:, None]
        before = (t < self.t_start)[:, None]
        tau = np.where(before, t[:, None], self.t_start + self.T * (x - x ** 3 + 0.5 * x ** 4))[:, 0]
        s = 1.0 - (3 * x ** 2 - 2 * x ** 3)  # d tau / dt
        s1 = -6 * x * (1 - x) / self.T
        s2 = -(6 - 12 * x) / self.T ** 2
        s = np.where(before, 1.0, s)
        s1 = np.where(before, 0.0, s1)
        s2 = np.where(before | (x >= 1.0), 0.0, s2)
        d = self.base.evaluate_orders(tau, range(max(orders) + 1))
        by_order = (lambda: d[0], lambda: d[1] * s, lambda: d[2] * s ** 2 + d[1] * s1,
                    lambda: d[3] * s ** 3 + 3 * d[2] * s * s1 + d[1] * s2)
        return [by_order[min(k, 3)]() for k in orders]


def state_at(plan, t: float) -> np.ndarray:
    """(4, 3) p, v, a, j of a reference at absolute time t."""
    return np.vstack(plan.evaluate_orders([t], range(NSTATE)))


def as_polynomial(plan, t0: float, t1: float, step: float = 0.1) -> PiecewisePolynomial:
    """Any reference on [t0, t1] as 7th-order pieces of about `step` s matching its p, v, a, j at every
    knot (exact for polynomials up to 7th order; a brake profile to well under a millimetre)."""
    n = max(1, int(math.ceil((t1 - t0) / step - 1e-9)))
    knots = np.linspace(t0, t1, n + 1)
    states = [state_at(plan, k) for k in knots]
    T = np.diff(knots)
    coeffs = [Minco(1, 3).solve(a, b, np.zeros((0, 3)), T[i:i + 1])[0] for i, (a, b) in enumerate(zip(states[:-1], states[1:]))]
    return PiecewisePolynomial(T, np.array(coeffs))


def sample_reference(plan, t: float, horizon: float, dt: float):
    """(t (N,), p, v, a (N, 3)) of a reference from t over `horizon` s every `dt` s, or None without one."""
    if plan is None:
        return None
    n = int(math.ceil(horizon / dt - 1e-9))
    ts = t + np.arange(n + 1) * dt
    return (ts, *plan.evaluate_orders(ts, (0, 1, 2)))


def sample_path(plan, t: float, dt: float = 0.1) -> np.ndarray | None:
    """(N, 3) poses of the rest of a reference from t every dt s, its end included (for /trajectory_path
    and markers), or None without one."""
    if plan is None:
        return None
    ts = np.append(np.arange(t, max(plan.t_end, t), dt), max(plan.t_end, t))
    return plan.evaluate(ts, 0)


def sample_velocities(plan, t: float, dt: float = 0.5) -> tuple[np.ndarray, np.ndarray] | None:
    """(poses (N, 3), velocities (N, 3)) of the rest of a reference from t every dt s (for the velocity
    markers), or None without one."""
    if plan is None:
        return None
    ts = np.arange(t, max(plan.t_end, t) + 1e-9, dt)
    p, v = plan.evaluate_orders(ts, (0, 1))
    return p, v


def first_collision(plan, t: float, edf, footprint, clearance: float, dt: float) -> float | None:
    """Absolute time of the first sample (every dt from t to the end) of `plan` whose footprint clearance is
    below `clearance` (or, while a reference that starts closer gets out, below its start's), or None. The EDF lower-bound screen (`Footprint.all_free_poses`) answers the usual
    case, a reference in free space, without the exact clearance of every sample."""
    if plan is None or t >= plan.t_end:
        return None
    ts = np.append(np.arange(t, plan.t_end, dt), plan.t_end)
    p = plan.evaluate(ts, 0)
    if footprint.margin >= clearance and footprint.all_free_poses(edf, p):
        return None
    clear = footprint.clearance(edf, p[:, 0], p[:, 1], p[:, 2])
    bad = np.flatnonzero(clear < footprint.required_clearance(clear, clearance))
    return float(ts[bad[0]]) if len(bad) else None
