"""Compiled inner loops of the search: edge expansion (OBVP targets, durations, arc lengths) and the lazy
edge collision check (footprint circles against the EDF along a cubic edge).

Why compiled: one expansion touches ~30 targets and one edge check ~100 poses, far too few for numpy to
amortise its per-call overhead (~35 and ~75 numpy calls each); with numba each is one call. The
functions repeat, pose by pose, exactly what `obvp`, `footprint` and `gridmap.DistanceField` compute
over arrays (tests compare them), and are cached on disk (`cache=True`), so only the first run on a
machine compiles (a few seconds); `warm_up()` does it ahead of time.
"""
from __future__ import annotations

import math

import numba
import numpy as np

# 8-point Gauss-Legendre nodes and weights on [0, 1] (as in obvp.xy_arc_length)
_x, _w = np.polynomial.legendre.leggauss(8)
GL_X = 0.5 * (_x + 1.0)
GL_W = 0.5 * _w
GL_Q = 0.5 * GL_X ** 2 - GL_X
TWO_PI = 2.0 * math.pi

_jit = numba.njit(cache=True, nogil=True, fastmath=False)


class EdfTables:
    """The arrays of a DistanceField and a Footprint the kernels read, gathered once per field."""

    def __init__(self, edf, footprint):
        self.values = edf._flat
        self.lower_pad = edf._lower_pad
        h, w = edf.values.shape
        # scalars: inv_res, res, origin x, y, u max, v max, lower shift x, y
        self.scalars = np.array([edf._inv_res, edf.resolution, edf.origin_xy[0], edf.origin_xy[1],
                                 edf._uvmax[0], edf._uvmax[1], edf._lower_shift[0], edf._lower_shift[1]])
        # ints: w, dj, di, ij max x, y, lower clip x, y, lower pad width
        self.ints = np.array([w, edf._dj, edf._di, edf._ijmax[0], edf._ijmax[1], edf._lower_clip[0],
                              edf._lower_clip[1], edf._lower_pad_w], dtype=np.int64)
        self.circles = np.ascontiguousarray(footprint.circles)
        self.need = np.ascontiguousarray(footprint._need)
        self.outer_need = float(footprint._outer_need)
        self.outer_radius = float(footprint.outer_radius)
        self.margin = float(footprint.margin)


@_jit
def _lower_bound(x, y, lower_pad, sc, it):
    u = x * sc[0] - sc[6]
    v = y * sc[0] - sc[7]
    if not (u == u and v == v):  # NaN: off the grid
        return -np.inf
    # truncation after the clip does what floor would: index 0 is the -inf ring around the table
    i = it[5] if u >= it[5] else (int(u) if u > 0.0 else 0)
    j = it[6] if v >= it[6] else (int(v) if v > 0.0 else 0)
    return lower_pad[j * it[7] + i]


@_jit
def bilinear_corners(x, y, values, sc, it):
    """The EDF cell of one point: (u, v) grid coordinates, (uc, vc) clipped to the grid, the fractions
    (fx, fy) and the four corner values. NaN clips to index 0, never out of the table (and stays NaN
    through u != uc)."""
    u = (x - sc[2]) * sc[0] - 0.5
    v = (y - sc[3]) * sc[0] - 0.5
    uc = u if u > 0.0 else 0.0
    vc = v if v > 0.0 else 0.0
    if uc > sc[4]:
        uc = sc[4]
    if vc > sc[5]:
        vc = sc[5]
    i = min(int(uc), it[3])
    j = min(int(vc), it[4])
    k = i + j * it[0]
    top = values.shape[0] - 1
    return (u, v, uc, vc, uc - i, vc - j, values[k], values[min(k + it[1], top)], values[min(k + it[2], top)],
            values[min(k + it[2] + it[1], top)])


@_jit
def _distance(x, y, values, sc, it):
    """Bilinear signed distance of DistanceField.distance at one point."""
    u, v, uc, vc, fx, fy, d00, d01, d10, d11 = bilinear_corners(x, y, values, sc, it)
    low = d00 + fx * (d01 - d00)
    high = d10 + fx * (d11 - d10)
    d = low + fy * (high - low)
    if u != uc or v != vc:
        ex = (u - uc) * sc[1]
        ey = (v - vc) * sc[1]
        d = min(d, 0.0) - math.sqrt(ex * ex + ey * ey)
    return d


@_jit
def _pose_free(x, y, yaw, values, lower_pad, sc, it, circles, need, outer_need):
    """Footprint.all_free_poses for one pose: origin screen, per-circle screen, then bilinear distance."""
    if not (x == x and y == y and yaw == yaw):
        return False
    if _lower_bound(x, y, lower_pad, sc, it) >= outer_need:
        return True
    c = math.cos(yaw)
    s = math.sin(yaw)
    for m in range(circles.shape[0]):
        bx = circles[m, 0]
        by = circles[m, 1]
        px = x + c * bx - s * by
        py = y + s * bx + c * by
        if _lower_bound(px, py, lower_pad, sc, it) >= need[m]:
            continue
        if not (_distance(px, py, values, sc, it) >= need[m]):
            return False
    return True


@_jit
def edge_free(coeffs, T, dt, values, lower_pad, sc, it, circles, need, outer_need, hull_need):
    """True when the footprint is free at every 0.01 s sample (n + 1 equal steps <= dt, ends included) of
    the cubic edge coeffs (4, 3) on [0, T]. First the Bezier hull screen: when the EDF at the hull's
    centre clears sqrt(2) x its radius + hull_need (outer radius + margin), every pose is free."""
    t3 = T / 3.0
    bx0 = coeffs[0, 0]
    by0 = coeffs[0, 1]
    bx1 = bx0 + coeffs[1, 0] * t3
    by1 = by0 + coeffs[1, 1] * t3
    bx2 = bx0 + 2.0 * coeffs[1, 0] * t3 + coeffs[2, 0] * T * t3
    by2 = by0 + 2.0 * coeffs[1, 1] * t3 + coeffs[2, 1] * T * t3
    bx3 = bx0 + T * (coeffs[1, 0] + T * (coeffs[2, 0] + T * coeffs[3, 0]))
    by3 = by0 + T * (coeffs[1, 1] + T * (coeffs[2, 1] + T * coeffs[3, 1]))
    cx = 0.5 * (min(min(bx0, bx1), min(bx2, bx3)) + max(max(bx0, bx1), max(bx2, bx3)))
    cy = 0.5 * (min(min(by0, by1), min(by2, by3)) + max(max(by0, by1), max(by2, by3)))
    r2 = max(max((bx0 - cx) ** 2 + (by0 - cy) ** 2, (bx1 - cx) ** 2 + (by1 - cy) ** 2),
             max((bx2 - cx) ** 2 + (by2 - cy) ** 2, (bx3 - cx) ** 2 + (by3 - cy) ** 2))
    if _lower_bound(cx, cy, lower_pad, sc, it) >= 1.4142135623730951 * math.sqrt(r2) + hull_need:
        return True
    n = max(1, math.ceil(T / dt - 1e-9))
    for q in range(n + 1):
        tau = T * (q / n)
        x = coeffs[0, 0] + tau * (coeffs[1, 0] + tau * (coeffs[2, 0] + tau * coeffs[3, 0]))
        y = coeffs[0, 1] + tau * (coeffs[1, 1] + tau * (coeffs[2, 1] + tau * coeffs[3, 1]))
        yaw = coeffs[0, 2] + tau * (coeffs[1, 2] + tau * (coeffs[2, 2] + tau * coeffs[3, 2]))
        if not _pose_free(x, y, yaw, values, lower_pad, sc, it, circles, need, outer_need):
            return False
    return True


@_jit
def poses_free(poses, values, lower_pad, sc, it, circles, need, outer_need):
    """Footprint.all_free_poses over poses (N, 3), stopping at the first collision."""
    for q in range(poses.shape[0]):
        if not _pose_free(poses[q, 0], poses[q, 1], poses[q, 2], values, lower_pad, sc, it, circles, need,
                          outer_need):
            return False
    return True


@_jit
def _edge_xy_length(dx, dy, v0x, v0y, t, at_rest, gl_w, gl_q, gl_x):
    """xy arc length of one OBVP edge over (dx, dy) in time t from velocity (v0x, v0y), Gauss-Legendre."""
    acc = 0.0
    if at_rest:
        # ending at rest (Hermite): v(s T) = v0 + 2 c2 T s + 3 c3 T^2 s^2
        c2x = (3.0 * dx - 2.0 * v0x * t) / (t * t)
        c2y = (3.0 * dy - 2.0 * v0y * t) / (t * t)
        c3x = (-2.0 * dx + v0x * t) / (t * t * t)
        c3y = (-2.0 * dy + v0y * t) / (t * t * t)
        for g in range(gl_w.shape[0]):
            s = gl_x[g]
            vx = v0x + 2.0 * c2x * t * s + 3.0 * c3x * t * t * s * s
            vy = v0y + 2.0 * c2y * t * s + 3.0 * c3y * t * t * s * s
            acc += gl_w[g] * math.sqrt(vx * vx + vy * vy)
    else:
        # free end: v(s T) = v0 + a (s^2 / 2 - s), a = -3 (dp - v0 T) / T
        ax = (dx - v0x * t) * (-3.0 / t)
        ay = (dy - v0y * t) * (-3.0 / t)
        for g in range(gl_w.shape[0]):
            vx = v0x + ax * gl_q[g]
            vy = v0y + ay * gl_q[g]
            acc += gl_w[g] * math.sqrt(vx * vx + vy * vy)
    return t * acc


@_jit
def connect(p_n, v_n, targets_xy, inv_v, inv_w, last_is_goal, goal_yaw, gl_w, gl_q, gl_x):
    """search.connect: OBVP edges from (p_n, v_n) to every target (K, 2) -> target states (K, 3),
    durations (K,), wrapped yaw changes (K,), xy arc lengths (K,). goal_yaw NaN: the goal keeps the
    direction-from-parent rule. The goal edge (last, with last_is_goal) ends at rest."""
    k = targets_xy.shape[0]
    yaw0 = p_n[2]
    p1 = np.empty((k, 3))
    T = np.empty(k)
    dyaw = np.empty(k)
    length = np.empty(k)
    v0x = v_n[0]
    v0y = v_n[1]
    for e in range(k):
        dx = targets_xy[e, 0] - p_n[0]
        dy = targets_xy[e, 1] - p_n[1]
        dist = math.sqrt(dx * dx + dy * dy)
        if dist < 1e-9:
            a = 0.0  # a target on top of the parent keeps its yaw
        else:
            a = (math.atan2(dy, dx) - (yaw0 - math.pi)) % TWO_PI - math.pi
        if last_is_goal and e == k - 1 and goal_yaw == goal_yaw:
            a = (goal_yaw - yaw0 + math.pi) % TWO_PI - math.pi
        dyaw[e] = a
        p1[e, 0] = targets_xy[e, 0]
        p1[e, 1] = targets_xy[e, 1]
        p1[e, 2] = a + yaw0
        t = max(max(dist * inv_v, abs(a) * inv_w), 1e-3)
        T[e] = t
        length[e] = _edge_xy_length(dx, dy, v0x, v0y, t, last_is_goal and e == k - 1, gl_w, gl_q, gl_x)
    return p1, T, dyaw, length


@_jit
def connect_yaw(p_n, v_n, targets, inv_v, inv_w, last_at_rest, gl_w, gl_q, gl_x):
    """`connect` with the targets' yaws given (targets (K, 3): x, y, yaw): the yaw change is the wrapped
    difference to the parent's yaw, the target state's yaw is parent yaw + that change (continuous). The
    last edge ends at rest with last_at_rest (the goal edge). Returns the same four arrays as `connect`."""
    k = targets.shape[0]
    yaw0 = p_n[2]
    p1 = np.empty((k, 3))
    T = np.empty(k)
    dyaw = np.empty(k)
    length = np.empty(k)
    v0x = v_n[0]
    v0y = v_n[1]
    for e in range(k):
        dx = targets[e, 0] - p_n[0]
        dy = targets[e, 1] - p_n[1]
        dist = math.sqrt(dx * dx + dy * dy)
        a = (targets[e, 2] - yaw0 + math.pi) % TWO_PI - math.pi
        dyaw[e] = a
        p1[e, 0] = targets[e, 0]
        p1[e, 1] = targets[e, 1]
        p1[e, 2] = a + yaw0
        t = max(max(dist * inv_v, abs(a) * inv_w), 1e-3)
        T[e] = t
        length[e] = _edge_xy_length(dx, dy, v0x, v0y, t, last_at_rest and e == k - 1, gl_w, gl_q, gl_x)
    return p1, T, dyaw, length


@_jit
def grid_dijkstra(free, clear, goal_r, goal_c, res, clear_ref, clear_weight):
    """Cost-to-go (H, W) from every cell of the 8-connected grid `free` (H, W) bool to the goal cell:
    each step costs its length x (1 + clear_weight x max(0, clear_ref - clear) / clear_ref) at the cell
    it enters (clear: clearance (H, W) in metres), so paths keep to the middle of narrow passages.
    Cells that cannot reach the goal (or are not free) get inf. A binary heap with lazy deletion."""
    h, w = free.shape
    n = h * w
    cost = np.full(n, np.inf)
    flat_free = free.ravel()
    flat_clear = clear.ravel()
    g0 = goal_r * w + goal_c
    if not flat_free[g0]:
        return cost.reshape(h, w)
    cap = 8 * n + 1
    hk = np.empty(min(cap, 4 * n + 16))
    hv = np.empty(hk.shape[0], dtype=np.int64)
    size = 0
    cost[g0] = 0.0
    hk[0] = 0.0
    hv[0] = g0
    size = 1
    dr = np.array([-1, -1, -1, 0, 0, 1, 1, 1])
    dc = np.array([-1, 0, 1, -1, 1, -1, 0, 1])
    dl = np.array([1.4142135623730951, 1.0, 1.4142135623730951, 1.0, 1.0, 1.4142135623730951, 1.0,
                   1.4142135623730951]) * res
    inv_ref = 1.0 / clear_ref
    while size > 0:
        key = hk[0]
        u = hv[0]
        # pop: move the last entry to the root and sift down
        size -= 1
        if size > 0:
            lk = hk[size]
            lv = hv[size]
            i = 0
            while True:
                c = 2 * i + 1
                if c >= size:
                    break
                if c + 1 < size and hk[c + 1] < hk[c]:
                    c += 1
                if hk[c] < lk:
                    hk[i] = hk[c]
                    hv[i] = hv[c]
                    i = c
                else:
                    break
            hk[i] = lk
            hv[i] = lv
        if key > cost[u]:
            continue
        ur = u // w
        uc = u - ur * w
        for m in range(8):
            r = ur + dr[m]
            cc = uc + dc[m]
            if r < 0 or r >= h or cc < 0 or cc >= w:
                continue
            v = r * w + cc
            if not flat_free[v]:
                continue
            pen = clear_ref - flat_clear[v]
            fac = 1.0 + (clear_weight * pen * inv_ref if pen > 0.0 else 0.0)
            nk = key + dl[m] * fac
            if nk < cost[v]:
                cost[v] = nk
                if size >= hk.shape[0]:  # grow the heap
                    hk2 = np.empty(2 * hk.shape[0])
                    hv2 = np.empty(2 * hk.shape[0], dtype=np.int64)
                    hk2[:size] = hk[:size]
                    hv2[:size] = hv[:size]
                    hk = hk2
                    hv = hv2
                # push: sift up
                i = size
                size += 1
                while i > 0:
                    p = (i - 1) // 2
                    if hk[p] > nk:
                        hk[i] = hk[p]
                        hv[i] = hv[p]
                        i = p
                    else:
                        break
                hk[i] = nk
                hv[i] = v
    return cost.reshape(h, w)


@_jit
def descend(cost, r0, c0, max_steps):
    """Cells (M, 2) (row, col) of the steepest descent on the cost-to-go grid from (r0, c0) to its zero
    (the goal); stops early at a cell with no lower neighbour or after max_steps."""
    h, w = cost.shape
    out = np.empty((max_steps + 1, 2), dtype=np.int64)
    r, c = r0, c0
    out[0, 0] = r
    out[0, 1] = c
    k = 1
    while k <= max_steps and cost[r, c] > 0.0:
        best = cost[r, c]
        br, bc = -1, -1
        for dr in range(-1, 2):
            for dc in range(-1, 2):
                rr = r + dr
                cc = c + dc
                if (dr == 0 and dc == 0) or rr < 0 or rr >= h or cc < 0 or cc >= w:
                    continue
                if cost[rr, cc] < best:
                    best = cost[rr, cc]
                    br, bc = rr, cc
        if br < 0:
            break
        r, c = br, bc
        out[k, 0] = r
        out[k, 1] = c
        k += 1
    return out[:k]


def connect_edges(p_n, v_n, targets_xy, inv_v: float, inv_w: float, last_is_goal: bool = False,
                  goal_yaw: float | None = None):
    """`connect` with plain-Python arguments."""
    return connect(np.asarray(p_n, dtype=float), np.asarray(v_n, dtype=float),
                   np.ascontiguousarray(targets_xy, dtype=float), float(inv_v), float(inv_w), bool(last_is_goal),
                   math.nan if goal_yaw is None else float(goal_yaw), GL_W, GL_Q, GL_X)


def warm_up() -> None:
    """Compile (or load from the disk cache) every kernel now, not inside the first plan (the optimizer's
    `cost_kernels` and the `lbfgs` two-loop too)."""
    from agile_nav.planning.footprint import Footprint
    from agile_nav.gridmap import DistanceField
    edf = DistanceField(np.ones((4, 4)), 0.1, (0.0, 0.0))
    tab = EdfTables(edf, Footprint.from_rectangle())
    coeffs = np.zeros((4, 3))
    coeffs[0, :2] = 0.2
    edge_free(coeffs, 0.1, 0.01, tab.values, tab.lower_pad, tab.scalars, tab.ints, tab.circles, tab.need,
              tab.outer_need, tab.outer_need)
    poses_free(np.zeros((1, 3)), tab.values, tab.lower_pad, tab.scalars, tab.ints, tab.circles, tab.need,
               tab.outer_need)
    connect_edges(np.zeros(3), np.zeros(3), np.ones((2, 2)), 1.0, 1.0, True, 0.0)
    connect_yaw(np.zeros(3), np.zeros(3), np.ones((2, 3)), 1.0, 1.0, True, GL_W, GL_Q, GL_X)
    free = np.ones((3, 3), dtype=np.bool_)
    cost = grid_dijkstra(free, np.ones((3, 3)), 1, 1, 0.1, 0.5, 1.0)
    descend(cost, 0, 0, 4)
    from agile_nav.planning import cost_kernels, lbfgs
    cost_kernels.warm_up()
    lbfgs.warm_up()
