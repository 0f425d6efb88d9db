"""Single-rigid-body MPC on stance-foot forces, condensed to one dense QP solved by proxsuite.

State x = [roll, pitch, yaw, p (3), w (3, world), v (3, world)]; input the 4 foot forces (world).
Orientation is nonlinear in the model; each solve linearises it about the reference yaw at every
horizon step (Euler rates = Rz(yaw_k)^T w, world inertia Rz I Rz^T), which is one real-time
iteration of the nonlinear problem (the reference yaw is re-anchored at the measured yaw each solve).
The discretisation is exact for a constant input over a step (the linear model is a double integrator).

Velocity safety constraint (paper, Sec. II-D-2; `agile_nav.control.safety`), optional:
    h_s = l_1 (v_Bx^2 + v_By^2) + l_th w_B^2 - h_th <= 0        (v_B: planar body velocity, w_B: yaw rate)
|v_B| = |v_xy| (a rotation), so h_s is a convex quadratic of the state. In the QP it is the tangent
half-space of the ellipsoid {h_s <= 0} at the radial projection of the previous solution's predicted
velocity (the reference's, on the first solve) onto its boundary: a supporting plane, so it never cuts
into the safe set and it cuts off the predicted velocity whenever that is unsafe. Re-linearised every
solve (RTI). Softened with a heavily weighted slack per step so a push never makes the QP infeasible.

The friction coefficient and the joint torque limit are the controller's (`ControllerConfig.mu`,
`.torque_limit`), shared with the WBC, and the safety settings are shared with the reference clamp:
they are passed in, not settings of the MPC's own.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import proxsuite

from agile_nav.control.safety import SafetySettings, safety_value  # noqa: F401 - safety_value: re-exported
from agile_nav.control.wbc import friction_pyramid
from agile_nav.params import param

GRAVITY = np.array([0.0, 0.0, -9.81])


@dataclass
class MpcSettings:
    period: float = param(0.01, "MPC re-solve period [s] (0.01 = 100 Hz)", gt=0)
    period_stand: float = param(0.02, "MPC re-solve period while standing [s] (4 feet = twice the QP size; 0.04 oscillated)", gt=0)
    horizon: int = param(10, "MPC steps", ge=1)
    horizon_stand: int = param(5, "MPC steps while standing (all feet down: a short horizon suffices)", ge=1)
    dt: float = param(0.04, "MPC step length [s]", gt=0)
    weights: list = param([20.0, 20.0, 10.0, 2.0, 2.0, 50.0, 0.5, 0.5, 0.5, 1.0, 1.0, 1.0],
                          "MPC state weights: roll pitch yaw, x y z, wx wy wz, vx vy vz", len=12, ge=0)
    force_weight: float = param(1e-5, "MPC weight on squared foot forces", ge=0)
    fz_max: float = param(150.0, "max normal force per foot in the MPC [N]", gt=0)
    torque_limits: bool = param(True, "fold joint torque limits into the MPC force bounds (current leg Jacobians)")
    torque_margin: float = param(2.0, "the MPC's force bounds keep joint torques this far below the limit [N m]", ge=0)
    force_scale: float = param(60.0, "QP variables are forces / this [N] (conditioning)", gt=0)
    eps_abs: float = param(1e-3, "proxsuite absolute tolerance of the MPC QP (in scaled forces)", gt=0)
    max_iter: int = param(200, "proxsuite iterations per MPC solve at most", ge=1)
    safety_slack_weight: float = param(1e4, "weight of the slack that softens the safety constraint h_s", ge=0)


@dataclass
class MpcResult:
    forces: np.ndarray        # (N, 4, 3) planned foot forces, world
    states: np.ndarray        # (N + 1, 12) predicted states (row 0 = measured)
    ok: bool
    status: str
    solve_ms: float
    safety_active: bool


def skew(r):
    return np.array([[0, -r[2], r[1]], [r[2], 0, -r[0]], [-r[1], r[0], 0]])


def rotz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class SrbMpc:
    """Condensed SRB MPC. `solve(...)` builds and solves a fresh QP (warm starts misbehaved here).
    mu: friction coefficient; torque_limit: joint torque limit [N m]; safety: the velocity safety
    constraint (None, or not `constrains_mpc`: none)."""

    def __init__(self, mass: float, inertia_body: np.ndarray, settings: MpcSettings, mu: float,
                 torque_limit: float, safety: SafetySettings | None = None):
        self.m = mass
        self.I_body = np.asarray(inertia_body)
        self.I_body_inv = np.linalg.inv(self.I_body)
        self.s = settings
        self.mu, self.torque_limit, self.safety = mu, torque_limit, safety
        self.prev: MpcResult | None = None
        self.prev_time = 0.0

    def _step_matrices(self, yaw, r_feet):
        """Exact zero-order-hold (A, B, c) for one step at heading yaw, lever arms r_feet (4, 3)."""
        dt = self.s.dt
        Rz = rotz(yaw)
        Ac = np.zeros((12, 12))
        Ac[0:3, 6:9] = Rz.T
        Ac[3:6, 9:12] = np.eye(3)
        I_inv = Rz @ self.I_body_inv @ Rz.T
        Bc = np.zeros((12, 12))
        for i in range(4):
            Bc[6:9, 3 * i:3 * i + 3] = I_inv @ skew(r_feet[i])
            Bc[9:12, 3 * i:3 * i + 3] = np.eye(3) / self.m
        A = np.eye(12) + Ac * dt
        B = Bc * dt + 0.5 * dt * dt * Ac @ Bc
        gc = np.zeros(12)
        gc[9:12] = GRAVITY
        c = gc * dt + 0.5 * dt * dt * Ac @ gc
        return A, B, c

    def solve(self, t: float, x0: np.ndarray, x_ref: np.ndarray, contacts: np.ndarray,
              feet: np.ndarray, leg_jacobians: np.ndarray | None = None) -> MpcResult:
        """x0 (12); x_ref (N, 12) targets for steps 1..N; contacts (N, 4) bool for steps 0..N-1;
        feet (N, 4, 3) lever arms (foot minus CoM) per step; leg_jacobians (4, 3, 3) d foot / d q_leg
        for the torque limits."""
        t_start = time.perf_counter()
        s = self.s
        N = s.horizon
        W = np.tile(np.asarray(s.weights, dtype=float), N)

        # condensed prediction X = Phi x0 + G U + C (rows: steps 1..N)
        Phi = np.zeros((12 * N, 12))
        G = np.zeros((12 * N, 12 * N))
        C = np.zeros(12 * N)
        A_prev = np.eye(12)
        for k in range(N):
            A, B, c = self._step_matrices(x_ref[k, 2], feet[k])
            rows = slice(12 * k, 12 * k + 12)
            if k > 0:
                G[rows, :12 * k] = A @ G[12 * (k - 1):12 * k, :12 * k]
                A_prev = A @ A_prev
                C[rows] = A @ C[12 * (k - 1):12 * k] + c
            else:
                A_prev = A
                C[rows] = c
            G[rows, 12 * k:12 * k + 12] = B
            Phi[rows] = A_prev

        # decision variables: stance-foot forces only, scaled f = force_scale * u
        cols = np.flatnonzero(np.repeat(contacts[:N].reshape(-1), 3))
        n_f = len(cols)
        use_safety = self.safety is not None and self.safety.constrains_mpc
        n_sl = N if use_safety else 0
        n = n_f + n_sl
        sc = s.force_scale
        Gs = G[:, cols] * sc
        err0 = Phi @ x0 + C - x_ref[:N].reshape(-1)
        H = np.zeros((n, n))
        g = np.zeros(n)
        GW = Gs.T * W
        H[:n_f, :n_f] = GW @ Gs + s.force_weight * sc * sc * np.eye(n_f)
        g[:n_f] = GW @ err0

        rows_C = []
        lo = []
        hi = []
        # friction pyramid and normal-force bounds, per stance foot and step
        n_feet = n_f // 3
        fric, lo_f, hi_f = friction_pyramid(n_feet, n, 0, self.mu, s.fz_max / sc)
        rows_C.append(fric)
        lo.append(lo_f)
        hi.append(hi_f)
        # joint torque limits: |J_leg^T f| <= tau_max - margin (the leg's current Jacobian)
        if leg_jacobians is not None and s.torque_limits:
            foot_of = (cols[::3] % 12) // 3
            tq = np.zeros((3 * n_feet, n))
            for j, leg in enumerate(foot_of):
                tq[3 * j:3 * j + 3, 3 * j:3 * j + 3] = leg_jacobians[leg].T * sc
            lim = (self.torque_limit - s.torque_margin) * np.ones(3 * n_feet)
            rows_C.append(tq)
            lo.append(-lim)
            hi.append(lim)
        safety_active = False
        if use_safety:
            sf, slo, shi = self._safety_rows(t, x_ref, Phi @ x0 + C, Gs, n_f, n)
            rows_C.append(sf)
            lo.append(slo)
            hi.append(shi)
            slack_rows = np.zeros((n_sl, n))
            slack_rows[:, n_f:] = np.eye(n_sl)
            rows_C.append(slack_rows)       # slack >= 0
            lo.append(np.zeros(n_sl))
            hi.append(np.full(n_sl, 1e20))
            H[n_f:, n_f:] = s.safety_slack_weight * np.eye(n_sl)
            g[n_f:] = s.safety_slack_weight
        Cm = np.vstack(rows_C)
        l = np.concatenate(lo)
        u = np.concatenate(hi)

        qp = proxsuite.proxqp.dense.QP(n, 0, Cm.shape[0])
        qp.settings.eps_abs = s.eps_abs
        qp.settings.eps_rel = 0.0
        qp.settings.max_iter = s.max_iter
        qp.settings.verbose = False
        qp.init(H, g, None, None, Cm, l, u)
        qp.solve()
        status = str(qp.results.info.status).split(".")[-1]
        ok = status == "PROXQP_SOLVED" and np.all(np.isfinite(qp.results.x))
        if ok:
            z = qp.results.x
            full = np.zeros(12 * N)
            full[cols] = z[:n_f] * sc
            forces = full.reshape(N, 4, 3)
            X = np.vstack([x0, (Phi @ x0 + C + Gs @ z[:n_f]).reshape(N, 12)])
            if use_safety:
                safety_active = bool(np.any(z[n_f:] > 1e-4) or np.any(sf @ z - shi > -1e-3))
            result = MpcResult(forces, X, True, status, 0.0, safety_active)
        else:
            result = self._fallback(t, x0, contacts, status)
        result.solve_ms = (time.perf_counter() - t_start) * 1e3
        if ok:
            self.prev, self.prev_time = result, t
        return result

    def _safety_rows(self, t, x_ref, x_free, Gs, n_f, n):
        """Tangent half-spaces of {h_s <= 0} on the predicted (vx, vy, wz) at steps 1..N, plus slack."""
        s, h = self.s, self.safety
        N = s.horizon
        lin = self._linearisation_points(t, x_ref)
        rows = np.zeros((N, n))
        hi = np.zeros(N)
        for k in range(N):
            vx, vy, wz = lin[k]
            qv = h.l1 * (vx * vx + vy * vy) + h.ltheta * wz * wz
            if qv < 1e-9:
                hi[k] = 1e20
                continue
            scale = np.sqrt(h.threshold / qv)
            grad = 2.0 * np.array([h.l1 * vx, h.l1 * vy, h.ltheta * wz]) * scale
            sel = np.zeros(12)
            sel[[9, 10, 8]] = grad  # x = [..., wz at 8, vx at 9, vy at 10]
            r = slice(12 * k, 12 * k + 12)
            rows[k, :n_f] = sel @ Gs[r]
            rows[k, n_f + k] = -1.0
            hi[k] = 2.0 * h.threshold - sel @ x_free[r]
        return rows, np.full(N, -1e20), hi

    def _linearisation_points(self, t, x_ref):
        """(N, 3) (vx, vy, wz) per step: the previous prediction shifted to now, else the reference."""
        N = self.s.horizon
        pts = x_ref[:N][:, [9, 10, 8]].copy()
        if self.prev is not None:
            shift = int(round((t - self.prev_time) / self.s.dt))
            X = self.prev.states[1:]
            for k in range(N):
                j = min(k + shift, N - 1)
                pts[k] = X[j, [9, 10, 8]]
        return pts

    def _fallback(self, t, x0, contacts, status) -> MpcResult:
        """Previous plan shifted to now (swing feet zeroed); gravity split over stance feet if none."""
        N = self.s.horizon
        if self.prev is not None:
            shift = int(round((t - self.prev_time) / self.s.dt))
            idx = np.minimum(np.arange(N) + shift, N - 1)
            forces = self.prev.forces[idx].copy()
        else:
            forces = np.zeros((N, 4, 3))
            n_st = np.maximum(contacts.sum(axis=1), 1)
            forces[:, :, 2] = (self.m * 9.81 / n_st)[:, None]
        forces[~contacts[:N]] = 0.0
        return MpcResult(forces, np.tile(x0, (N + 1, 1)), False, status, 0.0, False)
