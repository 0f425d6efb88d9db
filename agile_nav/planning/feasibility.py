"""Dense (every 0.01 s) check of every NTO constraint on a finished trajectory.

Penalties can leave small violations, so the optimizer's output is only handed out with this report:
ellipse of Eq. 7 (yaw from the trajectory), |v_x|, |v_y| <= v_max, |w| <= w_max, |a_x|, |a_y| <= a_max,
|w_dot| <= w_dot_max, footprint clearance >= margin, continuity of derivatives 0..3 at the junctions, and
the exact start and goal states.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from agile_nav.ellipse import VelocityEllipse
from agile_nav.geometry import angle_diff, world_to_body_xy
from agile_nav.planning.minco import derivatives_at_end, derivatives_at_start

CONTINUITY_ORDERS = 4  # position, velocity, acceleration, jerk


@dataclass
class FeasibilityReport:
    ok: bool
    violations: dict = field(default_factory=dict)   # constraint -> worst excess beyond its tolerance
    duration_s: float = 0.0
    max_ellipse: float = 0.0
    max_lateral_velocity: float = 0.0                 # max |v_By|, m/s
    max_speed_xy: float = 0.0                         # max(|v_x|, |v_y|), m/s
    max_acc_xy: float = 0.0
    max_omega: float = 0.0
    max_omega_dot: float = 0.0
    min_clearance_m: float = math.inf                 # footprint clearance (margin not subtracted)
    continuity_error: float = 0.0
    start_error: float = 0.0
    goal_error: float = 0.0
    # per-segment worst time-scale ratio (>1 means too fast), used to repair by stretching time
    segment_speed_ratio: np.ndarray | None = None
    segment_clear_violation: np.ndarray | None = None
    start_violates: list = field(default_factory=list)  # limits the (fixed) start state already breaks

    def summary(self) -> str:
        bad = ", ".join(f"{k} {v:.3g}" for k, v in self.violations.items()) or "none"
        if self.start_violates:
            bad += f" (the fixed start state already violates {', '.join(self.start_violates)})"
        return (f"{'feasible' if self.ok else 'INFEASIBLE'}: T {self.duration_s:.2f} s, ellipse "
                f"{self.max_ellipse:.3f}, |v| {self.max_speed_xy:.2f}, |a| {self.max_acc_xy:.2f}, |w| "
                f"{self.max_omega:.2f}, |w_dot| {self.max_omega_dot:.2f}, clearance {self.min_clearance_m:.3f} m; "
                f"violations: {bad}")


def check_trajectory(traj, edf, footprint, cfg, start_state: np.ndarray | None = None,
                     goal_state: np.ndarray | None = None, dt: float | None = None) -> FeasibilityReport:
    """Check `traj` (PiecewisePolynomial over x, y, yaw) against the limits in `cfg` (OptimizerConfig).

    start_state / goal_state: (k, 3) rows p, v, a, (j) that the ends must match exactly (yaw compared
    wrapped). Limits pass with a relative tolerance cfg.nto_check_tolerance; clearance must be >= margin -
    cfg.nto_check_clearance_tolerance (a trajectory that starts inside the margin must not get closer
    than its start until it is out: `Footprint.required_clearance`).
    """
    dt = cfg.nto_check_dt if dt is None else dt
    tol = cfg.nto_check_tolerance
    t = np.union1d(traj.uniform_times(dt), traj.knot_times)
    p, v, a = traj.sample(t)
    seg = traj.segment_index(t)
    rep = FeasibilityReport(ok=True, duration_s=traj.duration)
    viol = rep.violations

    vbx, vby = world_to_body_xy(v[:, 0], v[:, 1], p[:, 2])
    ell = VelocityEllipse(cfg.nto_v_mx, cfg.nto_v_my).value(vbx, vby)
    ratios = {
        "ellipse": np.sqrt(ell),
        "velocity": np.max(np.abs(v[:, :2]), axis=1) / cfg.nto_v_max,
        "omega": np.abs(v[:, 2]) / cfg.nto_w_max,
        "acceleration": np.sqrt(np.max(np.abs(a[:, :2]), axis=1) / cfg.nto_a_max),
        "omega_dot": np.sqrt(np.abs(a[:, 2]) / cfg.nto_w_dot_max),
    }
    rep.max_ellipse = float(ell.max())
    rep.max_lateral_velocity = float(np.abs(vby).max())
    rep.max_speed_xy = float(np.abs(v[:, :2]).max())
    rep.max_acc_xy = float(np.abs(a[:, :2]).max())
    rep.max_omega = float(np.abs(v[:, 2]).max())
    rep.max_omega_dot = float(np.abs(a[:, 2]).max())
    worst = np.zeros(traj.num_segments)
    for name, r in ratios.items():
        # ellipse / acceleration ratios are square roots (time-scale factors): compare the quantity itself
        q = r * r if name in ("ellipse", "acceleration", "omega_dot") else r
        if q.max() - 1.0 > tol:
            viol[name] = float(q.max() - 1.0)
            if q[0] - 1.0 > tol:
                rep.start_violates.append(name)
        np.maximum.at(worst, seg, r)
    rep.segment_speed_ratio = worst

    clear = footprint.clearance(edf, p[:, 0], p[:, 1], p[:, 2])
    rep.min_clearance_m = float(clear.min())
    short = footprint.required_clearance(clear, footprint.margin) - clear
    if short.max() > cfg.nto_check_clearance_tolerance:
        viol["clearance"] = float(short.max())
    cv = np.zeros(traj.num_segments)
    np.maximum.at(cv, seg, short)
    rep.segment_clear_violation = cv

    if traj.num_segments > 1:
        left = derivatives_at_end(traj.coeffs[:-1], traj.durations[:-1], CONTINUITY_ORDERS - 1)
        right = derivatives_at_start(traj.coeffs[1:], CONTINUITY_ORDERS - 1)
        scale = 1.0 + np.abs(left)
        rep.continuity_error = float((np.abs(left - right) / scale).max())
        if rep.continuity_error > cfg.nto_check_state_tolerance:
            viol["continuity"] = rep.continuity_error

    def state_error(actual, want):
        want = np.asarray(want, float)
        k = min(len(want), len(actual))
        d = actual[:k] - want[:k]
        d[0, 2] = angle_diff(actual[0, 2], want[0, 2])
        return float(np.abs(d).max())

    if start_state is not None:
        act = derivatives_at_start(traj.coeffs[:1], 3)[0]
        rep.start_error = state_error(act, start_state)
        if rep.start_error > cfg.nto_check_state_tolerance:
            viol["start_state"] = rep.start_error
    if goal_state is not None:
        act = derivatives_at_end(traj.coeffs[-1:], traj.durations[-1:], 3)[0]
        rep.goal_error = state_error(act, goal_state)
        if rep.goal_error > cfg.nto_check_state_tolerance:
            viol["goal_state"] = rep.goal_error
    rep.ok = not viol
    return rep
