"""Compiled NTO cost: `costs.TrajectoryCost` (energy, time, the sampled penalties and the footprint's
clearance on the bilinear EDF) and its exact gradient in one pass over the samples.

The numpy code in `costs.py` stays the reference (`TrajectoryCost(..., compiled=False)`); the test
compares the two. Like `kernels`, the functions are cached on disk (`cache=True`) and `warm_up()` loads
(or, the first time on a machine, compiles) them ahead of the first plan.
"""
from __future__ import annotations

import math

import numba
import numpy as np

from agile_nav.planning.kernels import bilinear_corners

_jit = numba.njit(cache=True, nogil=True, fastmath=False)

# layout of the float parameter vector `prm` (built by costs.TrajectoryCost)
(P_LAMBDA_S, P_LAMBDA_C, P_LAMBDA_T, P_D_TH, P_SPEED_FLOOR_SQ, P_RHO_ELLIPSE, P_RHO_VELOCITY,
 P_RHO_ACCELERATION, P_RHO_CLEARANCE, P_RHO_HEADING, P_TIE_YAW, P_S2, P_S2_ELLIPSE, P_IX, P_IY,
 P_INV_V2, P_INV_A2, P_CLEAR_REQUIRED) = (0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 18, 21)
N_PARAMS = 22
# layout of the per-term sums (`terms` out of `trajectory_cost`)
TERM_NAMES = ("energy", "time", "ellipse", "heading", "velocity", "acceleration", "obstacle", "clearance")
(T_ENERGY, T_TIME, T_ELLIPSE, T_HEADING, T_VELOCITY, T_ACCELERATION, T_OBSTACLE, T_CLEARANCE) = range(8)


@_jit
def _distance_grad(x, y, values, sc, it):
    """DistanceField.query at one point: bilinear signed distance and its gradient; off the grid, the
    distance at the nearest grid point minus the distance to it, gradient pointing back in. NaN stays NaN
    (the clip sends it to index 0, never out of the table)."""
    u, v, uc, vc, fx, fy, d00, d01, d10, d11 = bilinear_corners(x, y, values, sc, it)
    a = d01 - d00
    b = d11 - d10
    low = d00 + fx * a
    high = d10 + fx * b
    d = low + fy * (high - low)
    gx = (a + fy * (b - a)) * sc[0]
    gy = (high - low) * sc[0]
    if u != uc or v != vc:
        ex = (u - uc) * sc[1]
        ey = (v - vc) * sc[1]
        dist = math.hypot(ex, ey)
        d = min(d, 0.0) - dist
        gx = -ex / dist
        gy = -ey / dist
    return d, gx, gy


@_jit
def _hinge_sq(h):
    """max(h, 0)^2 and its derivative."""
    if h > 0.0:
        return h * h, 2.0 * h
    return 0.0, 0.0


@_jit
def trajectory_cost(coeffs, T, prm, A, alpha, weights, e_fn, e_f, e_exp, R, values, sc, it, circles,
                    bound_only, stop_above):
    """(J, dJ/dc (N, 8, 3), partial dJ/dT (N,), term sums (8,)) of TrajectoryCost for coefficients
    coeffs (N, 8, 3) and durations T (N,). A (4, S, 8): d^d/dalpha^d alpha^k at the samples; e_fn, e_f,
    e_exp (8, 8): the energy Gram pattern. With bound_only, TrajectoryCost.lower_bound instead: energy,
    time and the box penalties, no gradient, returning early once above stop_above."""
    n_seg = T.shape[0]
    n_c = coeffs.shape[1]
    n_s = alpha.shape[0]
    n_circ = circles.shape[0]
    gc = np.zeros(coeffs.shape)
    gT = np.zeros(n_seg)
    terms = np.zeros(8)
    lam_s = prm[P_LAMBDA_S]
    lam_c = prm[P_LAMBDA_C]
    dth = prm[P_D_TH]
    inv_dth = 1.0 / dth
    rho_e = prm[P_RHO_ELLIPSE]
    rho_v = prm[P_RHO_VELOCITY]
    rho_a = prm[P_RHO_ACCELERATION]
    rho_c = prm[P_RHO_CLEARANCE]
    rho_h = prm[P_RHO_HEADING]
    tie_yaw = prm[P_TIE_YAW] != 0.0
    s2 = prm[P_S2]
    s2e = prm[P_S2_ELLIPSE]
    ix = prm[P_IX]
    iy = prm[P_IY]
    clear_required = prm[P_CLEAR_REQUIRED]

    # energy (closed form) and time
    e_total = 0.0
    tpow = np.empty(2 * n_c)
    for n in range(n_seg):
        tn = T[n]
        tpow[0] = 1.0
        for m in range(1, 2 * n_c):
            tpow[m] = tpow[m - 1] * tn
        e_seg = 0.0
        de_seg = 0.0
        for k in range(n_c):
            for d in range(3):
                qc = 0.0
                dqc = 0.0
                for m in range(n_c):
                    ex = e_exp[k, m]
                    qc += e_fn[k, m] * tpow[ex] * coeffs[n, m, d]
                    dqc += e_f[k, m] * tpow[ex - 1] * coeffs[n, m, d]
                rc = R[d] * coeffs[n, k, d]
                e_seg += rc * qc
                de_seg += rc * dqc
                gc[n, k, d] = 2.0 * lam_s * qc * R[d]
        e_total += e_seg
        gT[n] = lam_s * de_seg + prm[P_LAMBDA_T]
    terms[T_ENERGY] = lam_s * e_total
    t_sum = 0.0
    for n in range(n_seg):
        t_sum += T[n]
    terms[T_TIME] = prm[P_LAMBDA_T] * t_sum
    J = terms[T_ENERGY] + terms[T_TIME]
    if bound_only and J > stop_above:
        return J, gc, gT, terms

    D = np.empty((4, 3))      # p, v, a, jerk at one sample
    G = np.empty((3, 3))      # dL/d(p, v, a) at one sample
    scaled = np.empty((n_c, 3))
    tinv = np.empty(4)
    for n in range(n_seg):
        tn = T[n]
        tpow[0] = 1.0
        for m in range(1, n_c):
            tpow[m] = tpow[m - 1] * tn
        tinv[0] = 1.0
        for m in range(1, 4):
            tinv[m] = tinv[m - 1] / tn
        for k in range(n_c):
            for d in range(3):
                scaled[k, d] = coeffs[n, k, d] * tpow[k]
        for i in range(n_s):
            for r in range(4):
                for d in range(3):
                    acc = 0.0
                    for k in range(n_c):
                        acc += A[r, i, k] * scaled[k, d]
                    D[r, d] = acc * tinv[r]
            wt = weights[i] * tn
            vx = D[1, 0]
            vy = D[1, 1]
            th = D[0, 2]
            for r in range(3):
                for d in range(3):
                    G[r, d] = 0.0
            L = 0.0

            # box bounds per axis on v and a
            for d in range(3):
                pen, dpen = _hinge_sq(D[1, d] * D[1, d] * prm[P_INV_V2 + d] - s2)
                if dpen != 0.0:
                    L += rho_v * pen
                    terms[T_VELOCITY] += rho_v * pen * wt
                    G[1, d] += 2.0 * rho_v * dpen * D[1, d] * prm[P_INV_V2 + d]
                pen, dpen = _hinge_sq(D[2, d] * D[2, d] * prm[P_INV_A2 + d] - s2)
                if dpen != 0.0:
                    L += rho_a * pen
                    terms[T_ACCELERATION] += rho_a * pen * wt
                    G[2, d] += 2.0 * rho_a * dpen * D[2, d] * prm[P_INV_A2 + d]
            if bound_only:
                J += L * wt
                continue

            # ellipse (Eq. 7) on the body-frame velocity; d vbx/d th = vby, d vby/d th = -vbx
            c = math.cos(th)
            s = math.sin(th)
            vbx = c * vx + s * vy
            vby = c * vy - s * vx
            pen, dpen = _hinge_sq(vbx * vbx * ix + vby * vby * iy - s2e)
            gx = 2.0 * rho_e * ix * dpen * vbx
            gy = 2.0 * rho_e * iy * dpen * vby
            L += rho_e * pen
            terms[T_ELLIPSE] += rho_e * pen * wt
            if tie_yaw:  # lateral body velocity when yaw follows the direction of travel (NOY-T)
                heading = rho_h * iy * vby * vby
                L += heading
                terms[T_HEADING] += heading * wt
                gy += 2.0 * rho_h * iy * vby
            G[1, 0] += gx * c - gy * s
            G[1, 1] += gx * s + gy * c
            G[0, 2] += gx * vby - gy * vbx

            # obstacles, per footprint circle: Eq. 5 cost f_d(clearance) |v| and the clearance penalty
            speed = math.sqrt(vx * vx + vy * vy + prm[P_SPEED_FLOOR_SQ])
            fsum = 0.0
            for m in range(n_circ):
                bx = circles[m, 0]
                by = circles[m, 1]
                dist, ggx, ggy = _distance_grad(D[0, 0] + c * bx - s * by, D[0, 1] + s * bx + c * by,
                                                values, sc, it)
                clear = dist - circles[m, 2]
                g_clear = 0.0
                h = (dth - clear) * inv_dth
                if h > 0.0:
                    fsum += h * h * h
                    g_clear -= 3.0 * lam_c * inv_dth * h * h * speed
                pen, dpen = _hinge_sq((clear_required - clear) * inv_dth)
                if dpen != 0.0:
                    L += rho_c * pen
                    terms[T_CLEARANCE] += rho_c * pen * wt
                    g_clear -= rho_c * inv_dth * dpen
                if g_clear != 0.0:
                    G[0, 0] += g_clear * ggx
                    G[0, 1] += g_clear * ggy
                    G[0, 2] += g_clear * (ggx * (-s * bx - c * by) + ggy * (c * bx - s * by))
            if fsum > 0.0:
                obstacle = lam_c * fsum * speed
                L += obstacle
                terms[T_OBSTACLE] += obstacle * wt
                g_speed = lam_c * fsum / speed
                G[1, 0] += g_speed * vx
                G[1, 1] += g_speed * vy

            # quadrature: J += L w_i T; the samples move with T (t_i = alpha_i T), the weights scale with T
            J += L * wt
            gT[n] += L * weights[i]
            dt_acc = 0.0
            for r in range(3):
                for d in range(3):
                    G[r, d] *= wt
                    dt_acc += G[r, d] * D[r + 1, d]
            gT[n] += dt_acc * alpha[i]
            # dJ/dc[k] = sum_r T^(k - r) A[r, i, k] G_r
            for k in range(n_c):
                for d in range(3):
                    acc = 0.0
                    for r in range(3):
                        acc += A[r, i, k] * tinv[r] * G[r, d]
                    gc[n, k, d] += acc * tpow[k]
    return J, gc, gT, terms


# ---- MINCO (minco.Minco) and the whole objective of optimizer.NTOProblem -----------------------------
# The MINCO matrix M(T) (row order of minco._pattern) has its entries A(r, col) within
# -MINCO_KU <= r - col <= MINCO_KL; banded LU with partial pivoting (as LAPACK's dgbtrf) keeps L within
# MINCO_KL subdiagonals and U within MINCO_KL + MINCO_KU superdiagonals.
MINCO_KL, MINCO_KU = 5, 3


@_jit
def _minco_factor(T, fall):
    """Band storage ab (2 kl + ku + 1, n) of M(T), A(r, col) at ab[kl + ku + r - col, col], LU-factored in
    place with row pivots piv; ok False when singular."""
    kl, ku = MINCO_KL, MINCO_KU
    kv = kl + ku
    n_seg = T.shape[0]
    n = 8 * n_seg
    ab = np.zeros((2 * kl + ku + 1, n))
    for k in range(4):  # start state: k! c_{0,k}
        ab[kv, k] = fall[k, k]
    tp = np.empty(8)
    for j in range(n_seg):
        tp[0] = 1.0
        for m in range(1, 8):
            tp[m] = tp[m - 1] * T[j]
        col0 = 8 * j
        if j < n_seg - 1:
            r0 = 4 + 8 * j
            for i in range(8):  # waypoint: p_j(T_j) = q_j
                ab[kv + r0 - col0 - i, col0 + i] = tp[i]
            for k in range(7):  # continuity of derivative k
                r = r0 + 1 + k
                for i in range(k, 8):
                    ab[kv + r - col0 - i, col0 + i] = fall[k, i] * tp[i - k]
                ab[kv + r - col0 - 8 - k, col0 + 8 + k] = -fall[k, k]
        else:
            rt = n - 4
            for k in range(4):  # end state
                for i in range(k, 8):
                    ab[kv + rt + k - col0 - i, col0 + i] = fall[k, i] * tp[i - k]
    piv = np.empty(n, dtype=np.int64)
    ju = 0
    for j in range(n):
        km = min(kl, n - 1 - j)
        jp = 0
        best = abs(ab[kv, j])
        for i in range(1, km + 1):
            if abs(ab[kv + i, j]) > best:
                best = abs(ab[kv + i, j])
                jp = i
        piv[j] = j + jp
        if ab[kv + jp, j] == 0.0:
            return ab, piv, False
        ju = max(ju, min(j + ku + jp, n - 1))
        if jp != 0:  # swap rows j and j + jp over columns j..ju
            for c in range(j, ju + 1):
                t = ab[kv + j - c, c]
                ab[kv + j - c, c] = ab[kv + j + jp - c, c]
                ab[kv + j + jp - c, c] = t
        inv = 1.0 / ab[kv, j]
        for i in range(1, km + 1):
            ab[kv + i, j] *= inv
        for c in range(j + 1, ju + 1):
            u = ab[kv + j - c, c]
            if u != 0.0:
                for i in range(1, km + 1):
                    ab[kv + j + i - c, c] -= ab[kv + i, j] * u
    return ab, piv, True


@_jit
def _band_solve(ab, piv, b):
    """Solve M x = b (b (n, dim), in place) with the factors of _minco_factor."""
    kl, kv = MINCO_KL, MINCO_KL + MINCO_KU
    n, dim = b.shape
    for j in range(n - 1):
        l = piv[j]
        if l != j:
            for d in range(dim):
                t = b[l, d]
                b[l, d] = b[j, d]
                b[j, d] = t
        for i in range(1, min(kl, n - 1 - j) + 1):
            for d in range(dim):
                b[j + i, d] -= ab[kv + i, j] * b[j, d]
    for j in range(n - 1, -1, -1):
        for d in range(dim):
            b[j, d] /= ab[kv, j]
        for i in range(max(0, j - kv), j):
            for d in range(dim):
                b[i, d] -= ab[kv + i - j, j] * b[j, d]


@_jit
def _band_solve_transposed(ab, piv, b):
    """Solve M^T x = b (b (n, dim), in place): U^T, then L^T with the row swaps undone."""
    kl, kv = MINCO_KL, MINCO_KL + MINCO_KU
    n, dim = b.shape
    for j in range(n):
        for i in range(max(0, j - kv), j):
            for d in range(dim):
                b[j, d] -= ab[kv + i - j, j] * b[i, d]
        for d in range(dim):
            b[j, d] /= ab[kv, j]
    for j in range(n - 2, -1, -1):
        for i in range(1, min(kl, n - 1 - j) + 1):
            for d in range(dim):
                b[j, d] -= ab[kv + i, j] * b[j + i, d]
        l = piv[j]
        if l != j:
            for d in range(dim):
                t = b[l, d]
                b[l, d] = b[j, d]
                b[j, d] = t


@_jit
def minco_coeffs(head, tail, q, T, fall):
    """minco.Minco.solve: coefficients (N, 8, 3); ok False when M(T) is singular."""
    n_seg = T.shape[0]
    ab, piv, ok = _minco_factor(T, fall)
    b = np.zeros((8 * n_seg, 3))
    if ok:
        b[:4] = head
        for j in range(n_seg - 1):
            b[4 + 8 * j] = q[j]
        b[8 * n_seg - 4:] = tail
        _band_solve(ab, piv, b)
    return b.reshape(n_seg, 8, 3), ab, piv, ok


@_jit
def nto_objective(x, head, tail, fall, prm, A, alpha, weights, e_fn, e_f, e_exp, R, values, sc, it, circles,
                  bound_only, stop_above):
    """optimizer.NTOProblem: x = [inner waypoints (N-1, 3) flattened, log T (N,)] -> (status, J, dJ/dx).
    status 0: done; 1: log T out of (-9.2, 9.2) or NaN (J inf, gradient 0); 2: M(T) singular. With
    bound_only, J is TrajectoryCost.lower_bound and the gradient is not computed (zeros)."""
    n_seg = (x.shape[0] + 3) // 4
    nq = 3 * (n_seg - 1)
    grad = np.zeros(x.shape[0])
    tau = x[nq:]
    if not (tau.min() > -9.2 and tau.max() < 9.2):
        return 1, np.inf, grad
    T = np.exp(tau)
    coeffs, ab, piv, ok = minco_coeffs(head, tail, x[:nq].reshape(n_seg - 1, 3), T, fall)
    if not ok:
        return 2, np.nan, grad
    J, gc, gT, _ = trajectory_cost(coeffs, T, prm, A, alpha, weights, e_fn, e_f, e_exp, R, values, sc, it,
                                   circles, bound_only, stop_above)
    if bound_only:
        return 0, J, grad
    # adjoint of the MINCO solve (minco.Minco.propagate_grad): G = M^-T dJ/dc; dJ/dT_j -= G . (dM/dT_j c)
    G = gc.reshape(8 * n_seg, 3)
    _band_solve_transposed(ab, piv, G)
    tp = np.empty(8)
    deriv = np.empty((8, 3))  # derivatives 1..7 of segment j at T_j
    for j in range(n_seg):
        tp[0] = 1.0
        for m in range(1, 8):
            tp[m] = tp[m - 1] * T[j]
        for m in range(1, 8):
            for d in range(3):
                acc = 0.0
                for i in range(m, 8):
                    acc += fall[m, i] * tp[i - m] * coeffs[j, i, d]
                deriv[m, d] = acc
        acc = 0.0
        if j < n_seg - 1:  # waypoint row (position), then continuity rows of derivatives 0..6
            r0 = 4 + 8 * j
            for d in range(3):
                acc += G[r0, d] * deriv[1, d]
            for k in range(7):
                for d in range(3):
                    acc += G[r0 + 1 + k, d] * deriv[k + 1, d]
        else:  # end state rows: derivatives 0..3
            rt = 8 * n_seg - 4
            for k in range(4):
                for d in range(3):
                    acc += G[rt + k, d] * deriv[k + 1, d]
        gT[j] -= acc
    for j in range(n_seg - 1):
        for d in range(3):
            grad[3 * j + d] = G[4 + 8 * j, d]
    for j in range(n_seg):
        grad[nq + j] = gT[j] * T[j]
    return 0, J, grad


def warm_up() -> None:
    """Load (or compile) the kernel now with the argument types the optimizer passes."""
    from agile_nav.gridmap import DistanceField
    from agile_nav.planning.costs import TrajectoryCost
    from agile_nav.planning.footprint import Footprint
    from agile_nav.planning.optimizer import OptimizerConfig
    cost = TrajectoryCost(OptimizerConfig(nto_samples_per_segment=2), DistanceField(np.ones((4, 4)), 0.1, (0.0, 0.0)),
                          Footprint.from_rectangle())
    coeffs = np.zeros((1, 8, 3))
    coeffs[0, 1, 0] = 0.1
    T = np.ones(1)
    cost(coeffs, T)
    cost.lower_bound(coeffs, T)
    head = np.zeros((4, 3))
    tail = np.zeros((4, 3))
    tail[0, 0] = 1.0
    x = np.zeros(5)  # two segments
    cost.objective(x, head, tail, False)
    cost.objective(x, head, tail, True)
    minco_coeffs(head, tail, np.zeros((1, 3)), np.ones(2), cost.fall)
