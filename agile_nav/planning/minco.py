"""MINCO-style parameterisation of a piecewise 7th-order polynomial trajectory (s = 4).

Given the start and end states (position, velocity, acceleration, jerk), the inner waypoints q_j and the
segment durations T_j, the coefficients are the unique solution of one banded linear system M(T) c = b(q):
start/end states, the waypoint positions, and continuity of derivatives 0..6 at every junction (so the
trajectory is C^6, which includes the required position..jerk continuity). This eliminates the equality
constraints of Eq. (3e) exactly; the optimizer's free variables are q and tau = log T (Eq. 6).

`propagate_grad` is the adjoint of that solve: from dJ/dc and the partial dJ/dT it returns the exact
dJ/dq, dJ/dT (and dJ/d start/end state) by one transposed banded solve with the same LU factors.

Coefficient layout everywhere: `coeffs[j, i, d]` multiplies t**i on segment j for dimension d, with t the
local time in [0, T_j].
"""
from __future__ import annotations

import math
from functools import lru_cache
from math import factorial

import numpy as np
from scipy.linalg import lapack

ORDER = 7                 # polynomial degree
NCOEF = ORDER + 1         # coefficients per segment and dimension
NSTATE = 4                # fixed boundary derivatives: p, v, a, j
KL, KU = 11, 3            # band widths of M for the row/column ordering below


def falling(i: int, k: int) -> float:
    """i! / (i - k)!  (the k-th derivative factor of t**i), 0 when k > i."""
    return float(factorial(i) // factorial(i - k)) if k <= i else 0.0


# FALL[k, i] = i!/(i-k)!, EXP[k, i] = i - k (clamped at 0 where FALL is 0)
FALL = np.array([[falling(i, k) for i in range(NCOEF)] for k in range(NCOEF + 1)])
EXP = np.array([[max(i - k, 0) for i in range(NCOEF)] for k in range(NCOEF + 1)])


def derivative_rows(T: np.ndarray, kmax: int = NCOEF) -> np.ndarray:
    """B[j, k, i] = d^k/dt^k t**i at t = T_j, for k = 0..kmax (shape (N, kmax+1, 8))."""
    T = np.asarray(T, float)
    return FALL[None, : kmax + 1] * T[:, None, None] ** EXP[None, : kmax + 1]


@lru_cache(maxsize=64)
def _pattern(N: int):
    """Sparsity pattern of M for N segments (cached: building it is a Python loop). Returns band
    storage indices, which entries are constants / basis values B[seg, k, i], the waypoint rows, and
    the rows whose entries depend on T_j (with their segment and derivative order)."""
    n = NCOEF * N
    rows, cols = [], []
    # each entry is a constant (seg_idx -1) or the basis value B[seg_idx, der_k, coef_i] at T_seg
    const_val, seg_idx, der_k, coef_i = [], [], [], []
    for k in range(NSTATE):                       # start state: k! c_{0,k}
        rows.append(k); cols.append(k); const_val.append(falling(k, k))
        seg_idx.append(-1); der_k.append(0); coef_i.append(0)
    for j in range(N - 1):
        r0 = NSTATE + NCOEF * j
        for i in range(NCOEF):                    # waypoint: p_j(T_j) = q_j
            rows.append(r0); cols.append(NCOEF * j + i); const_val.append(0.0)
            seg_idx.append(j); der_k.append(0); coef_i.append(i)
        for k in range(NCOEF - 1):                # continuity of derivative k = 0..6
            r = r0 + 1 + k
            for i in range(k, NCOEF):
                rows.append(r); cols.append(NCOEF * j + i); const_val.append(0.0)
                seg_idx.append(j); der_k.append(k); coef_i.append(i)
            rows.append(r); cols.append(NCOEF * (j + 1) + k); const_val.append(-falling(k, k))
            seg_idx.append(-1); der_k.append(0); coef_i.append(0)
    rt = n - NSTATE
    for k in range(NSTATE):                       # end state
        for i in range(k, NCOEF):
            rows.append(rt + k); cols.append(NCOEF * (N - 1) + i); const_val.append(0.0)
            seg_idx.append(N - 1); der_k.append(k); coef_i.append(i)
    rows, cols = np.array(rows), np.array(cols)
    seg_idx = np.array(seg_idx)
    is_var = seg_idx >= 0
    wp_rows = NSTATE + NCOEF * np.arange(N - 1)    # rows of b holding the inner waypoints
    # for dJ/dT_j: the rows whose entries depend on T_j and the derivative order they hold
    # (junction j: waypoint row has k=0, continuity rows k=0..6; last segment: tail rows k=0..3)
    tr_rows, tr_seg, tr_k = [], [], []
    for j in range(N - 1):
        r0 = NSTATE + NCOEF * j
        tr_rows.append(r0); tr_seg.append(j); tr_k.append(0)
        for k in range(NCOEF - 1):
            tr_rows.append(r0 + 1 + k); tr_seg.append(j); tr_k.append(k)
    for k in range(NSTATE):
        tr_rows.append(rt + k); tr_seg.append(N - 1); tr_k.append(k)
    return (KL + KU + rows - cols, cols, is_var, np.array(const_val), seg_idx[is_var], np.array(der_k)[is_var],
            np.array(coef_i)[is_var], wp_rows, np.array(tr_rows), np.array(tr_seg), np.array(tr_k))


class Minco:
    """Banded MINCO system for `n_seg` segments of `dim` dimensions.

    Call `solve(head, tail, q, T)` (keeps the LU factors), then `propagate_grad(...)` for the adjoint.
    """

    def __init__(self, n_seg: int, dim: int = 3):
        if n_seg < 1:
            raise ValueError("MINCO needs at least one segment")
        self.n_seg, self.dim = n_seg, dim
        self.n = NCOEF * n_seg
        self._lu = None
        self._piv = None
        self.T = None
        self.coeffs = None
        (self._band_r, self._band_c, self._is_var, self._const, self._var_seg, self._var_k, self._var_i,
         self.wp_rows, self._tr_rows, self._tr_seg, self._tr_k) = _pattern(n_seg)
        # flat indices: the band matrix entries that depend on T, and where they come from in
        # derivative_rows(T, NCOEF) (N, 9, 8); the constant entries are written once into a template
        ncol = self.n
        self._ab_template = np.zeros((2 * KL + KU + 1, ncol))
        const = ~self._is_var
        self._ab_template[self._band_r[const], self._band_c[const]] = self._const[const]
        self._ab_var = self._band_r[self._is_var] * ncol + self._band_c[self._is_var]
        self._B_var = (self._var_seg * (NCOEF + 1) + self._var_k) * NCOEF + self._var_i
        self._B = None

    def solve(self, head: np.ndarray, tail: np.ndarray, q: np.ndarray, T: np.ndarray) -> np.ndarray:
        """Coefficients (N, 8, dim) for start/end states head, tail (4, dim), inner waypoints q (N-1, dim)
        and durations T (N,)."""
        T = np.asarray(T, float)
        N, dim = self.n_seg, self.dim
        B = derivative_rows(T, NCOEF)  # rows 0..7 fill M; row 8 serves propagate_grad
        ab = self._ab_template.copy()
        ab.reshape(-1)[self._ab_var] = B.reshape(-1)[self._B_var]
        lu, piv, info = lapack.dgbtrf(ab, KL, KU, overwrite_ab=1)
        if info != 0:
            raise np.linalg.LinAlgError(f"MINCO system singular (info {info}); durations {T}")
        rhs = np.zeros((self.n, dim))
        rhs[:NSTATE] = head
        rhs[self.wp_rows] = q
        rhs[self.n - NSTATE:] = tail
        c, info = lapack.dgbtrs(lu, KL, KU, rhs, piv)
        self._lu, self._piv, self.T, self._B = lu, piv, T, B
        self.coeffs = c.reshape(N, NCOEF, dim)
        return self.coeffs

    def propagate_grad(self, grad_c: np.ndarray, grad_T: np.ndarray):
        """Adjoint of `solve`: (dJ/dq (N-1, dim), dJ/dT (N,), dJ/dhead (4, dim), dJ/dtail (4, dim)) from
        the partials dJ/dc (N, 8, dim) and dJ/dT (N,) at fixed c."""
        if self._lu is None:
            raise RuntimeError("call solve() first")
        G, info = lapack.dgbtrs(self._lu, KL, KU, grad_c.reshape(self.n, self.dim), self._piv, trans=1)
        # dM/dT_j c: row holding B[j, k, :] contributes B[j, k+1, :] . c_j (the (k+1)-th derivative at T_j)
        D = np.einsum("jki,jid->jkd", self._B[:, 1:], self.coeffs)  # D[j, k] = p^(k+1)
        contrib = np.einsum("rd,rd->r", G[self._tr_rows], D[self._tr_seg, self._tr_k])
        gT = np.asarray(grad_T, float) - np.bincount(self._tr_seg, contrib, minlength=self.n_seg)
        return G[self.wp_rows], gT, G[:NSTATE], G[self.n - NSTATE:]


def derivatives_at_end(coeffs: np.ndarray, durations: np.ndarray, kmax: int) -> np.ndarray:
    """(N, kmax+1, dims) derivatives at the end of every segment, for any polynomial order."""
    n = coeffs.shape[1]
    out = np.zeros((coeffs.shape[0], kmax + 1, coeffs.shape[2]))
    for k in range(min(kmax, n - 1) + 1):
        i = np.arange(k, n)
        f = np.array([math.perm(ii, k) for ii in i], float)
        out[:, k] = np.einsum("ni,nid->nd", f[None] * durations[:, None] ** (i - k)[None], coeffs[:, k:])
    return out


def derivatives_at_start(coeffs: np.ndarray, kmax: int) -> np.ndarray:
    """(N, kmax+1, dims) derivatives at the start of every segment: k! c_k."""
    n = coeffs.shape[1]
    out = np.zeros((coeffs.shape[0], kmax + 1, coeffs.shape[2]))
    for k in range(min(kmax, n - 1) + 1):
        out[:, k] = coeffs[:, k] * math.factorial(k)
    return out
