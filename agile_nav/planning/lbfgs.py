"""A small L-BFGS with the Lewis-Overton weak-Wolfe line search (bisection / doubling).

Lewis & Overton (2013) showed this line search keeps BFGS working on functions that are only piecewise
smooth, which is what the hinge penalties of the NTO are; it needs no interpolation, so it is also cheap.

An optional `lower_bound(x, stop_above) <= f(x)` that is cheaper than `fun` lets the line search reject a
trial step whose bound already fails the sufficient-decrease test without the full evaluation (the bound
may stop refining once above `stop_above`); the accepted steps, and so the result, are the same as without
it (rejected trials still count as evaluations).

The two-loop recursion is compiled (numba, cached on disk like `kernels`; `warm_up()` loads it).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def _direction(g, S, Y, rho, start, count):
    """-H g by the two-loop recursion over the `count` correction pairs S[i], Y[i], rho[i] held in the
    ring buffers from slot `start` (oldest) on; no pairs: -g scaled to unit length at most."""
    memory, n = S.shape
    d = -g
    if count == 0:
        norm = math.sqrt(g @ g)
        return d / max(1.0, norm)
    alphas = np.empty(count)
    for t in range(count - 1, -1, -1):
        i = (start + t) % memory
        al = rho[i] * (S[i] @ d)
        alphas[t] = al
        d -= al * Y[i]
    newest = (start + count - 1) % memory
    d *= (S[newest] @ Y[newest]) / (Y[newest] @ Y[newest])
    for t in range(count):
        i = (start + t) % memory
        be = rho[i] * (Y[i] @ d)
        d += (alphas[t] - be) * S[i]
    return d


def warm_up() -> None:
    """Load (or compile) the two-loop kernel now."""
    _direction(np.ones(2), np.ones((2, 2)), np.ones((2, 2)), np.ones(2), 0, 1)


@dataclass
class LbfgsResult:
    x: np.ndarray
    f: float
    iterations: int
    evaluations: int
    reason: str


def lbfgs(fun, x0: np.ndarray, max_iterations: int = 200, memory: int = 8, g_tol: float = 1e-5,
          f_rel_tol: float = 1e-6, past: int = 3, c1: float = 1e-4, c2: float = 0.9,
          max_linesearch: int = 40, max_evaluations: int | None = None, lower_bound=None) -> LbfgsResult:
    """Minimise fun(x) -> (f, g). Stops when ||g||_inf <= g_tol * max(1, ||x||_inf), when the cost
    decreased by less than f_rel_tol (relative) over the last `past` iterations, at max_iterations, or
    after max_evaluations calls of fun (default 3 per iteration: bounds the time of hard problems)."""
    max_evaluations = 3 * max_iterations + 20 if max_evaluations is None else max_evaluations
    x = np.array(x0, dtype=float)
    f, g = fun(x)
    nev = 1
    if not np.isfinite(f):
        return LbfgsResult(x, f, 0, nev, "non-finite cost at the initial guess")
    n, memory = len(x), int(memory)
    S, Y, RHO = np.empty((max(memory, 1), n)), np.empty((max(memory, 1), n)), np.empty(max(memory, 1))
    start = count = 0  # correction pairs: ring buffer slots start (oldest) .. start + count - 1
    history = [f]
    for it in range(1, max_iterations + 1):
        if np.max(np.abs(g)) <= g_tol * max(1.0, np.max(np.abs(x))):
            return LbfgsResult(x, f, it - 1, nev, "gradient tolerance")
        g = np.ascontiguousarray(g, dtype=float)
        d = _direction(g, S, Y, RHO, start, count)
        gd = g @ d
        if gd >= 0:  # not a descent direction (curvature info went bad): restart from steepest descent
            start = count = 0
            d = _direction(g, S, Y, RHO, 0, 0)
            gd = g @ d
        # Lewis-Overton weak Wolfe line search
        lo, hi, t = 0.0, np.inf, 1.0
        accepted = screened = False
        for _ in range(max(1, min(max_linesearch, max_evaluations - nev))):
            xn = x + t * d
            nev += 1
            threshold = f + c1 * t * gd
            # bound only where a rejection is likely (the uncurved first step, or bisecting after a too-long
            # step): a step that is accepted would pay for the bound on top of the evaluation. The bound's
            # own rounding is far below 1e-9 relative, so a screened step fails the test for sure.
            screened = (lower_bound is not None and (not count or np.isfinite(hi))
                        and lower_bound(xn, threshold * 1.000001) * (1.0 - 1e-9) > threshold)
            if screened:
                hi = t
                t = 0.5 * (lo + hi)
                continue
            fn, gn = fun(xn)
            if not np.isfinite(fn) or fn > threshold:
                hi = t
            elif gn @ d < c2 * gd:
                lo = t
            else:
                accepted = True
                break
            t = 0.5 * (lo + hi) if np.isfinite(hi) else 2.0 * lo
        if screened:  # the last trial was only bounded: its value decides below
            fn, gn = fun(xn)
        if not accepted and not (np.isfinite(fn) and fn < f):  # else take the progress we have
            return LbfgsResult(x, f, it, nev, "evaluation limit" if nev >= max_evaluations else "line search failed")
        s, y = xn - x, gn - g
        sy = s @ y
        if memory > 0 and sy > 1e-12 * (y @ y):
            slot = (start + count) % memory
            S[slot], Y[slot], RHO[slot] = s, y, 1.0 / sy
            if count < memory:
                count += 1
            else:  # the oldest pair made room
                start = (start + 1) % memory
        x, f, g = xn, fn, gn
        history.append(f)
        if len(history) > past and (history[-1 - past] - f) <= f_rel_tol * max(1.0, abs(f)):
            return LbfgsResult(x, f, it, nev, "cost converged")
        if nev >= max_evaluations:
            return LbfgsResult(x, f, it, nev, "evaluation limit")
    return LbfgsResult(x, f, max_iterations, nev, "iteration limit")
