"""Cost of the NTO (Eq. 3a) on MINCO coefficients, with its exact partial gradients dJ/dc and dJ/dT.

J = lambda_s * sum_j int u^T R u dt                        (Eq. 4, closed form; u = p^(energy_derivative))
  + lambda_c * sum_j sum_samples f_d(clearance) |v| dt      (Eq. 5, footprint circles on the signed EDF)
  + lambda_t * sum_j T_j                                    (Eq. 6)
  + penalties  rho * max(h, 0)^2 dt on the ellipse (Eq. 7, yaw from the trajectory), |v_x|, |v_y| <= v_max,
    |a_x|, |a_y| <= a_max, |w| <= w_max, |w_dot| <= w_dot_max (Eq. 3d), clearance >= footprint margin,
    and, when yaw is tied to the direction of travel (NOY-T), the lateral body velocity.

The sampled terms use K + 1 trapezoid samples at t = T_j * i / K of every segment: position/velocity/
acceleration/jerk = T^-d * (A_d @ (c * T^k)), with A_d precomputed. By default the cost and its gradient are
one compiled pass (`cost_kernels.trajectory_cost`); the numpy code below (`compiled=False`) is the reference.
"""
from __future__ import annotations

import numpy as np

from agile_nav.params import check_config
from agile_nav.planning import cost_kernels as ck
from agile_nav.planning.kernels import EdfTables
from agile_nav.planning.minco import FALL, NCOEF


def hinge_sq(h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """max(h, 0)^2 and its derivative."""
    hp = np.maximum(h, 0.0)
    return hp * hp, 2.0 * hp


class TrajectoryCost:
    """Evaluates the NTO cost for a fixed number of segments (the sampling matrices depend on K only)."""

    def __init__(self, cfg, edf, footprint, compiled: bool = True):
        self.cfg = cfg
        self.compiled = bool(compiled)
        self.edf = edf
        self.footprint = footprint
        check_config(cfg)  # the ranges in OptimizerConfig's field metadata and its validate()
        K = int(cfg.nto_samples_per_segment)
        alpha = np.arange(K + 1) / K
        self.alpha = alpha
        self.weights = np.full(K + 1, 1.0 / K)
        self.weights[[0, -1]] *= 0.5
        k = np.arange(NCOEF)
        # A[d, i, k] = d^d/dalpha^d alpha^k at alpha_i, for d = 0..3
        self.A = np.stack([FALL[d][None, :] * alpha[:, None] ** np.maximum(k - d, 0)[None, :] for d in range(4)])
        self.S = K + 1
        self._A_stack = self.A.reshape(4 * self.S, NCOEF)
        self._A3T = np.ascontiguousarray(self.A[:3].reshape(3 * self.S, NCOEF).T)
        self._k = np.arange(NCOEF, dtype=float)
        self._neg_d = -np.arange(4.0)
        self._d3 = np.arange(3.0)
        # energy Gram matrix pattern for u = p^(r)
        r = int(cfg.nto_energy_derivative)
        f = FALL[r]
        self._eF = np.outer(f, f)
        expo = k[:, None] + k[None, :] - 2 * r + 1
        self._eExp = np.maximum(expo, 1)
        self._eF = np.where(expo >= 1, self._eF, 0.0)
        self._eFn = self._eF / self._eExp
        self.R = np.array([1.0, 1.0, float(cfg.nto_energy_yaw_weight)])
        self._inv_v2 = 1.0 / np.square([cfg.nto_v_max, cfg.nto_v_max, cfg.nto_w_max])
        self._inv_a2 = 1.0 / np.square([cfg.nto_a_max, cfg.nto_a_max, cfg.nto_w_dot_max])
        self.clear_required = footprint.margin + cfg.nto_clearance_extra
        self._s2 = (1.0 - cfg.nto_constraint_margin) ** 2
        # the trotting trunk's body velocity ripples about the plan (p99 0.15 m/s forward, 0.25 m/s
        # sideways): in the doorway's 1.75 rad/s turn the tracked ellipse value exceeded the plan's by up
        # to 0.14 (0.24 on the flying trot), so the ellipse gets its own extra margin
        self._s2_ellipse = (1.0 - cfg.nto_constraint_margin - cfg.nto_ellipse_margin) ** 2
        self._ix, self._iy = 1.0 / cfg.nto_v_mx ** 2, 1.0 / cfg.nto_v_my ** 2
        if self.compiled:
            self._kernel_args = self._kernel_tables(edf, footprint)
            self.fall = np.ascontiguousarray(FALL, dtype=float)

    def _kernel_tables(self, edf, footprint) -> tuple:
        """The arrays `cost_kernels.trajectory_cost` reads after (coeffs, T), in its argument order."""
        cfg = self.cfg
        prm = np.zeros(ck.N_PARAMS)
        prm[[ck.P_LAMBDA_S, ck.P_LAMBDA_C, ck.P_LAMBDA_T, ck.P_D_TH]] = (
            cfg.nto_lambda_s, cfg.nto_lambda_c, cfg.nto_lambda_t, cfg.nto_d_th)
        prm[ck.P_SPEED_FLOOR_SQ] = cfg.nto_obstacle_speed_floor ** 2
        prm[[ck.P_RHO_ELLIPSE, ck.P_RHO_VELOCITY, ck.P_RHO_ACCELERATION, ck.P_RHO_CLEARANCE, ck.P_RHO_HEADING]] = (
            cfg.nto_rho_ellipse, cfg.nto_rho_velocity, cfg.nto_rho_acceleration, cfg.nto_rho_clearance,
            cfg.nto_rho_heading)
        prm[ck.P_TIE_YAW] = float(bool(cfg.nto_tie_yaw_to_heading))
        prm[[ck.P_S2, ck.P_S2_ELLIPSE, ck.P_IX, ck.P_IY]] = self._s2, self._s2_ellipse, self._ix, self._iy
        prm[ck.P_INV_V2:ck.P_INV_V2 + 3] = self._inv_v2
        prm[ck.P_INV_A2:ck.P_INV_A2 + 3] = self._inv_a2
        prm[ck.P_CLEAR_REQUIRED] = self.clear_required
        tab = EdfTables(edf, footprint)
        f64 = np.ascontiguousarray
        return (prm, f64(self.A), f64(self.alpha), f64(self.weights), f64(self._eFn), f64(self._eF),
                np.ascontiguousarray(self._eExp, dtype=np.int64), f64(self.R, dtype=float), tab.values, tab.scalars,
                tab.ints, tab.circles)

    def objective(self, x: np.ndarray, head: np.ndarray, tail: np.ndarray, bound_only: bool = False,
                  stop_above: float = np.inf):
        """The compiled optimizer.NTOProblem objective: MINCO solve, this cost (or, with bound_only, its
        lower bound) and the adjoint in one call -> (status, J, dJ/dx); see cost_kernels.nto_objective."""
        f64 = np.ascontiguousarray
        return ck.nto_objective(f64(x, dtype=float), f64(head, dtype=float), f64(tail, dtype=float), self.fall,
                                *self._kernel_args, bool(bound_only), float(stop_above))

    def _run_kernel(self, coeffs, T, bound_only: bool, stop_above: float):
        return ck.trajectory_cost(np.ascontiguousarray(coeffs, dtype=float), np.ascontiguousarray(T, dtype=float),
                                  *self._kernel_args, bound_only, float(stop_above))

    # ---- sampling -------------------------------------------------------------------------------
    def sample(self, coeffs: np.ndarray, T: np.ndarray, Tpow: np.ndarray | None = None) -> np.ndarray:
        """Derivatives 0..3 at the samples: (N, 4, S, dim). Tpow: T[:, None] ** k, if already at hand."""
        N = len(T)
        scaled = coeffs * (T[:, None] ** self._k if Tpow is None else Tpow)[:, :, None]
        D = (self._A_stack @ scaled).reshape(N, 4, self.S, coeffs.shape[2])
        return D * (T[:, None] ** self._neg_d)[:, :, None, None]

    # ---- the cost -------------------------------------------------------------------------------
    def __call__(self, coeffs: np.ndarray, T: np.ndarray, terms: dict | None = None):
        """(J, dJ/dc (N, 8, dim), partial dJ/dT (N,)); per-term values go into `terms` when given."""
        if not self.compiled:
            return self.reference(coeffs, T, terms)
        J, gc, gT, sums = self._run_kernel(coeffs, T, False, np.inf)
        if terms is not None:
            for name, val in zip(ck.TERM_NAMES, sums):
                if name != "heading" or self.cfg.nto_tie_yaw_to_heading:
                    terms[name] = float(val)
        return float(J), gc, gT

    def reference(self, coeffs: np.ndarray, T: np.ndarray, terms: dict | None = None):
        """`__call__` in numpy: the reference the compiled kernel is tested against."""
        cfg = self.cfg
        N = len(T)
        Tk = T[:, None, None]

        # energy (closed form): sum_d R_d c_d^T Q(T) c_d
        TQ = T[:, None, None] ** self._eExp
        Qc = (self._eFn * TQ) @ coeffs
        Rc = coeffs * self.R
        e_seg = np.einsum("nkd,nkd->n", Rc, Qc)
        de_dT = np.einsum("nkd,nkd->n", Rc, (self._eF * (TQ / Tk)) @ coeffs)
        J_energy = cfg.nto_lambda_s * e_seg.sum()
        gc = (2.0 * cfg.nto_lambda_s) * Qc * self.R
        gT = cfg.nto_lambda_s * de_dT + cfg.nto_lambda_t
        J_time = cfg.nto_lambda_t * T.sum()

        # sampled terms: L(p, v, a) integrated with weights w_i * T_j
        Tpow = T[:, None] ** self._k
        D = self.sample(coeffs, T, Tpow)
        p, v, a = D[:, 0], D[:, 1], D[:, 2]
        parts = {} if terms is not None else None
        L, G = self._integrand(p, v, a, parts)           # G: (N, 3, S, dim) = dL/d(p, v, a)
        wt = self.weights * T[:, None]                   # (N, S) quadrature weight
        J_samp = float((L * wt).sum())
        G *= wt[:, None, :, None]
        # partial dJ/dT: the samples move with T (t_i = alpha_i T) and the weights scale with T
        gT += L @ self.weights
        gT += np.einsum("nasd,nasd,s->n", G, D[:, 1:], self.alpha)
        # dJ/dc: sum_d T^(k-d) A_d^T G_d
        G *= (1.0 / T[:, None] ** self._d3)[:, :, None, None]
        H = self._A3T @ G.reshape(N, 3 * self.S, -1)
        gc += H * Tpow[:, :, None]

        J = J_energy + J_time + J_samp
        if terms is not None:
            terms["energy"] = J_energy
            terms["time"] = J_time
            for name, val in parts.items():
                terms[name] = float((val * wt).sum())
        return J, gc, gT

    def lower_bound(self, coeffs: np.ndarray, T: np.ndarray, stop_above: float = np.inf) -> float:
        """A lower bound of the cost J, much cheaper: energy, time and the box-bound penalties (every
        other term is >= 0). What the line search needs to reject the huge trial steps, whose cost is
        almost all |v| and |a| penalty. Returns early (energy and time only) once above `stop_above`."""
        if self.compiled:
            return float(self._run_kernel(coeffs, T, True, stop_above)[0])
        return self.reference_lower_bound(coeffs, T, stop_above)

    def reference_lower_bound(self, coeffs: np.ndarray, T: np.ndarray, stop_above: float = np.inf) -> float:
        """`lower_bound` in numpy (the reference)."""
        cfg = self.cfg
        TQ = T[:, None, None] ** self._eExp
        e_seg = np.einsum("nkd,nkd->n", coeffs * self.R, (self._eFn * TQ) @ coeffs)
        J = cfg.nto_lambda_s * e_seg.sum() + cfg.nto_lambda_t * T.sum()
        if J > stop_above:
            return float(J)
        D = self.sample(coeffs, T)
        wt = self.weights * T[:, None]
        for _, _, pen, _ in self._box_penalties(D[:, 1], D[:, 2], with_grad=False):
            if pen is not None:
                J += float((pen * wt).sum())
        return float(J)

    def _box_penalties(self, v, a, with_grad: bool):
        """Box bounds per axis: |v_xy| <= v_max, |w| <= w_max, |a_xy| <= a_max, |w_dot| <= w_dot_max:
        (name, derivative index, per-sample penalty (N, S) or None where no sample violates (exactly
        zero), its gradient w.r.t. v or a (or None))."""
        cfg = self.cfg
        for name, i, X, inv, rho in (("velocity", 1, v, self._inv_v2, cfg.nto_rho_velocity),
                                     ("acceleration", 2, a, self._inv_a2, cfg.nto_rho_acceleration)):
            h = X * X * inv - self._s2
            if not h.max() > 0.0:  # every hinge inactive: zero penalty and gradient, skip the work
                yield name, i, None, None
                continue
            pen, dpen = hinge_sq(h)
            yield name, i, rho * pen.sum(axis=-1), ((2.0 * rho) * dpen * X * inv if with_grad else None)

    def _integrand(self, p, v, a, parts: dict | None = None):
        """Per-sample cost L (N, S) and its gradient G (N, 3, S, 3) w.r.t. (p, v, a); the parts of L go
        into `parts` when given. A term whose hinge is inactive at every sample is exactly zero with a zero
        gradient, and is skipped."""
        cfg = self.cfg
        G = np.zeros((p.shape[0], 3) + p.shape[1:])
        Gp, Gv = G[:, 0], G[:, 1]
        shp = p.shape[:-1]
        vx, vy, th = v[..., 0], v[..., 1], p[..., 2]
        c, s = np.cos(th), np.sin(th)
        vbx = c * vx + s * vy
        vby = c * vy - s * vx

        # ellipse (Eq. 7): e = vbx^2/vmx^2 + vby^2/vmy^2 <= 1; d vbx/d th = vby, d vby/d th = -vbx
        ix, iy = self._ix, self._iy
        e = vbx * vbx * ix + vby * vby * iy - self._s2_ellipse
        active = e.max() > 0.0
        if active:
            pen, dpen = hinge_sq(e)
            L = cfg.nto_rho_ellipse * pen
            gx = (2.0 * cfg.nto_rho_ellipse * ix) * dpen * vbx          # dL/d vbx
            gy = (2.0 * cfg.nto_rho_ellipse * iy) * dpen * vby          # dL/d vby
        else:
            L = np.zeros(shp)
        if parts is not None:
            parts["ellipse"] = L
        # lateral body velocity when yaw follows the direction of travel (NOY-T)
        if cfg.nto_tie_yaw_to_heading:
            heading = cfg.nto_rho_heading * iy * vby * vby
            if parts is not None:
                parts["heading"] = heading
            L = L + heading
            gh = (2.0 * cfg.nto_rho_heading * iy) * vby
            if active:
                gy = gy + gh
            else:
                active, gx, gy = True, np.zeros(shp), 0.0 + gh
        if active:
            Gv[..., 0] = gx * c - gy * s
            Gv[..., 1] = gx * s + gy * c
            Gp[..., 2] = gx * vby - gy * vbx

        for name, i, pen, grad in self._box_penalties(v, a, with_grad=True):
            if parts is not None:
                parts[name] = np.zeros(shp) if pen is None else pen
            if pen is not None:
                L = L + pen
                G[:, i] += grad

        # obstacles, per footprint circle: Eq. 5 cost f_d(clearance) |v| and the hard clearance penalty
        clear, cgrad = self.footprint.circle_clearance(self.edf, p[..., 0].ravel(), p[..., 1].ravel(),
                                                       th.ravel(), with_grad=True, cos_sin=(c.ravel(), s.ravel()))
        dth = cfg.nto_d_th
        c_min = clear.min()
        g_clear = None
        if c_min < dth:  # else f_d is 0 at every sample
            h = np.maximum(dth - clear, 0.0) * (1.0 / dth)
            speed = np.sqrt(vx * vx + vy * vy + cfg.nto_obstacle_speed_floor ** 2).reshape(-1)
            fsum = (h * h * h).sum(axis=1)
            obstacle = (cfg.nto_lambda_c * fsum * speed).reshape(shp)
            L = L + obstacle
            g_speed = (cfg.nto_lambda_c * fsum / speed).reshape(shp)
            Gv[..., 0] += g_speed * vx
            Gv[..., 1] += g_speed * vy
            g_clear = (-3.0 * cfg.nto_lambda_c / dth) * h * h * speed[:, None]
        if parts is not None:
            parts["obstacle"] = obstacle if g_clear is not None else np.zeros(shp)
        if c_min < self.clear_required:  # else the clearance hinge is 0 at every sample
            pen, dpen = hinge_sq((self.clear_required - clear) * (1.0 / dth))
            clearance = (cfg.nto_rho_clearance * pen.sum(axis=1)).reshape(shp)
            L = L + clearance
            g_pen = (cfg.nto_rho_clearance / dth) * dpen
            g_clear = -g_pen if g_clear is None else g_clear - g_pen
        if parts is not None:
            parts["clearance"] = clearance if c_min < self.clear_required else np.zeros(shp)
        if g_clear is not None:  # d/d clearance of both terms
            Gp += np.einsum("mk,mkd->md", g_clear, cgrad).reshape(Gp.shape)
        return L, G
