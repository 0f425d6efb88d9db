"""Nonlinear single-rigid-body MPC (casadi), solved by real-time iteration: the alternative to `srb_mpc`.

Same state, inputs and result as `SrbMpc` (x = [roll, pitch, yaw (ZYX), p (3), w (3, world), v (3,
world)], the 4 foot forces in the world, `MpcResult`), but the model is not linearised:
    d rpy = E(rpy)^-1 w                     exact ZYX Euler rates (no small-angle approximation)
    d p   = v
    d w   = R I_B^-1 (R^T tau - w_B x I_B w_B),  w_B = R^T w      Euler's equations, body frame, nominal I_B
    d v   = sum_i f_i / m + g,               tau = sum_i r_i x f_i
integrated by RK4 over each step with the forces held. The lever arms r_i are foot minus the reference
CoM path at the middle of each step, held over it (`future_footholds`; the convex MPC takes the path at
the step's start, v dt / 2 behind, which made this MPC run a sideways turn 11% fast), a foot's later
stance in the horizon on its next foothold (the controller's `place`). Taken from the predicted CoM
instead (exact for a standing foot) they let the plan buy moments with a CoM shift: in a 1 m/s, 1 rad/s
turn it cut inside and ran 8% slow (gait-mean velocity RMSE 0.08 vs 0.016 m/s), 3% slow walking straight.
The gait's contact schedule drops the swing feet's forces; stance feet keep the convex MPC's friction
pyramid, normal-force bounds and joint torque rows.

The velocity safety constraint (Eq. 13) acts on the predicted body-frame velocities, v_B = R^T v and
w_Bz = (R^T w)_z, as h_s(x_k) <= s_k, s_k >= 0 with the exact L1 penalty rho s_k (rho =
`mpc.safety_slack_weight`): zero inside the safe set, the hard constraint whenever rho exceeds its
multiplier, and never an infeasible QP after a push.

Real-time iteration (multiple shooting, condensed; Gauss-Newton SQP plus h_s's curvature): each solve
shifts the previous plan (forces, states, h_s multipliers) to now, linearises every step about it from
the measured state (casadi, compiled C), condenses that into one dense QP in the stance forces
(proxsuite) and takes the full step: one SQP iteration per control cycle; repeated on one problem the
iterates reach the optimum ipopt finds. The shifted plan's yaw is put on the measured yaw's branch (it
wraps at +-pi), and a plan that ran away (`guess_max_tilt`, `guess_max_rate_error`) or preceded a failed
QP is not linearised about again: the next solve starts from the reference, as the first one does.
The linearisation is casadi C code compiled by the system compiler once and cached on disk
(`NmpcSettings.compile`, `cache_dir`), keyed by a hash of the source: built at first use (or by
`python -m agile_nav.control.nmpc`, which scripts/setup.sh runs); casadi's JIT runs as fast but compiles
again in every process (6 s here), the interpreter is 3.4x slower (0.83 ms).
"""
from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np
import proxsuite

from agile_nav.control.safety import SafetySettings
from agile_nav.control.srb_mpc import MpcResult, MpcSettings
from agile_nav.control.wbc import friction_pyramid
from agile_nav.params import param

G = 9.81
COMPILE_MODES = ("codegen", "jit", "none")


@dataclass
class NmpcSettings:
    """The nonlinear MPC's own settings; step length, period, weights, force bounds, QP iteration limit
    and the safety penalty are the convex MPC's (`mpc.*`), which mean the same here."""
    horizon: int = param(13, "nonlinear MPC steps of mpc.dt (13 x 0.04 s = 0.52 s)", ge=1)
    substeps: int = param(1, "RK4 substeps per MPC step", ge=1)
    eps_abs: float = param(1e-6, "proxsuite absolute tolerance of the nonlinear MPC's QP (scaled forces; at the "
                           "convex MPC's 1e-3 the iterates cycled where h_s binds; 1e-6 costs ~0.05 ms)", gt=0)
    iterations: int = param(1, "SQP iterations per solve (1: real-time iteration)", ge=1)
    compile: str = param("codegen", "how the rollout and its derivatives run: codegen (C by casadi, built by the "
                         "system compiler once, cached in cache_dir), jit (casadi's JIT, built in every process), "
                         "none (casadi's interpreter: no compiler needed, slower)", choices=COMPILE_MODES)
    compiler: str = param("cc", "C compiler for compile codegen / jit")
    compiler_flags: str = param("-O2", "C compiler optimisation flags")
    cache_dir: str = param("", "compiled NMPC code lives here (empty: $XDG_CACHE_HOME/agile_nav/nmpc, "
                           "else ~/.cache/agile_nav/nmpc)")
    torque_screen: float = param(0.6, "a stance foot's joint torque rows enter the QP when its torques at the "
                                 "linearisation exceed this fraction of the limit (the others are checked after "
                                 "the solve)", ge=0)
    safety_screen: float = param(0.3, "h_s rows enter the QP at steps where the linearisation's or the reference's "
                                 "h_s > -safety_screen * threshold (the others are checked after the solve)", ge=0)
    guess_max_tilt: float = param(0.6, "the previous plan is not linearised about again (the solve starts from the "
                                  "reference, as the first one does) when it tilts beyond this roll or pitch [rad] "
                                  "at any step: it ran away (walking at 1.15 m/s, turning at 1.75 rad/s, the plans "
                                  "kept within 0.12 rad; the one after a bad linearisation tilted 3.5, and linearised "
                                  "about it the iterates diverged and the robot fell)", gt=0)
    guess_max_rate_error: float = param(5.0, "... or when its angular velocity departs from the reference's by more "
                                        "than this [rad/s] at any step (in that turn within 1.3; 26 in the plan that "
                                        "ran away)", gt=0)


# ---------------------------------------------------------------------------------------------- model
def rot_zyx(rpy, xp=ca):
    """Rotation matrix R = Rz(yaw) Ry(pitch) Rx(roll) (body -> world) of casadi symbols, or of numbers
    with xp=np."""
    cr, sr = xp.cos(rpy[0]), xp.sin(rpy[0])
    cp, sp = xp.cos(rpy[1]), xp.sin(rpy[1])
    cy, sy = xp.cos(rpy[2]), xp.sin(rpy[2])
    rows = [[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr]]
    return ca.vertcat(*[ca.horzcat(*r) for r in rows]) if xp is ca else np.array(rows)


def srb_dynamics(mass: float, inertia_body: np.ndarray) -> ca.Function:
    """xdot = f(x, u, r): x (12) the MPC state, u (12) the foot forces (world), r (12) the feet's lever
    arms (world)."""
    x, u, arms = ca.SX.sym("x", 12), ca.SX.sym("u", 12), ca.SX.sym("r", 12)
    rpy, p, w, v = x[0:3], x[3:6], x[6:9], x[9:12]
    R = rot_zyx(rpy)
    cp, sp = ca.cos(rpy[1]), ca.sin(rpy[1])
    cy, sy = ca.cos(rpy[2]), ca.sin(rpy[2])
    a = (cy * w[0] + sy * w[1]) / cp          # roll rate (inverse of w = E(rpy) d rpy, ZYX)
    drpy = ca.vertcat(a, -sy * w[0] + cy * w[1], w[2] + sp * a)
    force, torque = ca.SX.zeros(3), ca.SX.zeros(3)
    for i in range(4):
        f = u[3 * i:3 * i + 3]
        force += f
        torque += ca.cross(arms[3 * i:3 * i + 3], f)
    I_b = ca.DM(inertia_body)
    wb = R.T @ w
    dwb = ca.solve(I_b, R.T @ torque - ca.cross(wb, I_b @ wb))
    dv = force / mass + ca.DM([0.0, 0.0, -G])
    return ca.Function("srb", [x, u, arms], [ca.vertcat(drpy, v, R @ dwb, dv)])


def rk4_step(f: ca.Function, dt: float, substeps: int) -> ca.Function:
    """(x_next, d x_next / d[x; u]) = step(x, u, r): RK4 over dt with the forces and lever arms held."""
    x, u, arms = ca.SX.sym("x", 12), ca.SX.sym("u", 12), ca.SX.sym("r", 12)
    h = dt / substeps
    xn = x
    for _ in range(substeps):
        k1 = f(xn, u, arms)
        k2 = f(xn + 0.5 * h * k1, u, arms)
        k3 = f(xn + 0.5 * h * k2, u, arms)
        k4 = f(xn + h * k3, u, arms)
        xn = xn + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    # one Jacobian in [x; u] (casadi's reverse mode over 12 outputs): half the code of two
    return ca.Function("step", [x, u, arms], [xn, ca.jacobian(xn, ca.vertcat(x, u))])


def safety_terms() -> ca.Function:
    """(h_s, d h_s / dx, L) of a state on its body-frame velocities r = (v_Bx, v_By, w_Bz), inputs x and
    c = [l1, ltheta, threshold]: h_s = r' diag(c_0, c_0, c_1) r - c_2, and L = sqrt(2 diag) dr/d(w, v)
    (the attitude's columns zero), whose L'L is h_s's Hessian in the velocities at this attitude:
    positive semidefinite. (With the attitude's columns, the Gauss-Newton Hessian of the r's, it would be
    wrong in the heading: |v_B,xy| does not depend on it, v_Bx and v_By do.)"""
    x, c = ca.SX.sym("x", 12), ca.SX.sym("c", 3)
    R = rot_zyx(x[0:3])
    vb, wb = R.T @ x[9:12], R.T @ x[6:9]
    r = ca.vertcat(vb[0], vb[1], wb[2])
    h = c[0] * (vb[0] ** 2 + vb[1] ** 2) + c[1] * wb[2] ** 2 - c[2]
    L = ca.diag(ca.sqrt(2 * ca.vertcat(c[0], c[0], c[1]))) @ ca.horzcat(ca.SX(3, 6), ca.jacobian(r, x[6:12]))
    return ca.Function("hs", [x, c], [h, ca.jacobian(h, x), L])


def condensed(mass, inertia_body, dt: float, horizon: int, substeps: int) -> ca.Function:
    """The multiple-shooting linearisation, condensed: one function of (x0, Xbar, U, feet, c).

    Stage k (k = 0..N-1) is linearised at (xbar_k, u_k), xbar_0 = x0 and xbar_k (k >= 1) = Xbar's rows
    (the previous plan's states, shifted): x_k+1 ~ f(xbar_k, u_k) + A_k (x_k - xbar_k) + B_k du_k.
    Out: X (12N) the states at steps 1..N for du = 0, J = dX/dU (12N, 12N), h (N) and Jh = dh/dU
    (N, 12N): h_s at steps 1..N linearised at xbar_k, with c = [l1, ltheta, threshold], and Lh = L_k
    dX_k/dU (3N, 12N): Lh_k' Lh_k is h_s's Hessian (in the velocities) in U at step k (`safety_terms`)."""
    N = horizon
    step = rk4_step(srb_dynamics(mass, inertia_body), dt, substeps)
    hs = safety_terms()
    x0, Xb = ca.MX.sym("x0", 12), ca.MX.sym("Xbar", 12 * N)
    U, F, c = ca.MX.sym("U", 12 * N), ca.MX.sym("feet", 12 * N), ca.MX.sym("c", 3)
    xbar = [x0] + ca.vertsplit(Xb, 12)
    x = x0                           # the linear prediction at du = 0
    X, rows, h, hrows, lrows = [], [], [], [], []
    prev = []                        # dx_k / du_j, j < k (blocks)
    zero = ca.MX(12, 12)
    for k in range(N):
        fk, AB = step(xbar[k], U[12 * k:12 * k + 12], F[12 * k:12 * k + 12])
        A, B = AB[:, :12], AB[:, 12:]
        xn = fk + A @ (x - xbar[k])
        blocks = [A @ b for b in prev] + [B]
        hk, dhk, Lk = hs(xbar[k + 1], c)
        X.append(xn)
        rows.append(ca.horzcat(*blocks, *([zero] * (N - k - 1))))
        h.append(hk + dhk @ (xn - xbar[k + 1]))
        hrows.append(ca.horzcat(*[dhk @ b for b in blocks], ca.MX(1, 12 * (N - k - 1))))
        lrows.append(ca.horzcat(*[Lk @ b for b in blocks], ca.MX(3, 12 * (N - k - 1))))
        prev, x = blocks, xn
    outs = (ca.vertcat(*X), ca.vertcat(*rows), ca.vertcat(*h), ca.vertcat(*hrows), ca.vertcat(*lrows))
    return ca.Function("nmpc_condensed", [x0, Xb, U, F, c], [ca.densify(e) for e in outs],
                       ["x0", "Xbar", "U", "feet", "c"], ["X", "J", "h", "Jh", "Lh"])


# ------------------------------------------------------------------------------------------ compiling
def default_cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "agile_nav" / "nmpc"


def compile_function(fn: ca.Function, settings: NmpcSettings) -> ca.Function:
    """`fn` as compiled code: `codegen` builds casadi's C once per source (hash) into the cache and loads
    it; `jit` has casadi compile it now; `none` returns it as it is (interpreted)."""
    mode = settings.compile
    if mode not in COMPILE_MODES:
        raise ValueError(f"nmpc.compile must be one of {', '.join(COMPILE_MODES)}, not {mode!r}")
    if mode == "none":
        return fn
    cc = shutil.which(settings.compiler)
    if cc is None:
        raise RuntimeError(f"nmpc.compile {mode} needs the C compiler {settings.compiler!r}, which is not on PATH "
                           "(install gcc, or set nmpc.compiler, or nmpc.compile none)")
    flags = settings.compiler_flags.split()
    if mode == "jit":
        return ca.Function(fn.name(), fn.mx_in(), fn.call(fn.mx_in()), fn.name_in(), fn.name_out(),
                           {"jit": True, "compiler": "shell", "jit_cleanup": True,
                            "jit_options": {"compiler": cc, "flags": flags}})
    cache = Path(settings.cache_dir) if settings.cache_dir else default_cache_dir()
    cache.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=cache) as tmp:
        src = Path(tmp) / f"{fn.name()}.c"
        gen = ca.CodeGenerator(src.name, {"with_header": False})
        gen.add(fn)
        gen.generate(tmp + os.sep)
        text = src.read_bytes()
        key = hashlib.sha256(text + " ".join([Path(cc).name, *flags]).encode()).hexdigest()[:16]
        lib = cache / f"{fn.name()}_{key}.so"
        if not lib.exists():
            out = Path(tmp) / "out.so"
            proc = subprocess.run([cc, *flags, "-fPIC", "-shared", str(src), "-o", str(out), "-lm"],
                                  capture_output=True, text=True)
            if proc.returncode != 0:
                raise RuntimeError(f"compiling the NMPC with {cc} failed:\n{proc.stderr[-2000:]}")
            os.replace(out, lib)  # atomic: processes compiling the same code at once each land a whole file
    return ca.external(fn.name(), str(lib))


def _safety_h(x, c) -> float:
    """h_s of a state x (12) on its body-frame velocities, c = [l1, ltheta, threshold]."""
    R = rot_zyx(x, np)
    vb, wb = R.T @ x[9:12], R.T @ x[6:9]
    return float(c[0] * (vb[0] ** 2 + vb[1] ** 2) + c[1] * wb[2] ** 2 - c[2])


class _Evaluator:
    """Calls a casadi Function through its buffer interface (no DM conversions): numpy in, numpy out
    (dense outputs, Fortran order, reused between calls)."""

    def __init__(self, fn: ca.Function):
        self.fn = fn
        self.ins = [np.zeros(fn.nnz_in(i)) for i in range(fn.n_in())]
        self.outs = [np.zeros(fn.size_out(i), order="F") for i in range(fn.n_out())]
        self.buf, self.trigger = fn.buffer()
        for i, a in enumerate(self.ins):
            self.buf.set_arg(i, memoryview(a))
        for i, a in enumerate(self.outs):
            self.buf.set_res(i, memoryview(a.reshape(-1, order="F")))

    def __call__(self, *args):
        for dst, a in zip(self.ins, args):
            dst[:] = np.ravel(a)
        self.trigger()
        return self.outs


def step_midpoints(com_path, n_steps: int) -> np.ndarray:
    """(n_steps, 3) the CoM path at the middle of each step: com_path holds it at the steps' starts (n_steps
    rows, the last step's end extrapolated linearly, or n_steps + 1 rows)."""
    path = np.asarray(com_path, dtype=float)
    if len(path) == n_steps:
        end = 2.0 * path[-1] - path[-2] if n_steps > 1 else path[-1]
        path = np.vstack([path, end])
    return 0.5 * (path[:n_steps] + path[1:n_steps + 1])


def future_footholds(contacts, feet_now, com_path, place) -> np.ndarray:
    """Lever arms (N, 4, 3) per step from the reference CoM com_path (N or N + 1, 3: at the steps' starts)
    at the middle of the step: the model holds a lever arm over the step, and foot minus the CoM at the
    step's start is v dt / 2 off its mean (1.1 cm at 0.55 m/s), which ran a 0.55 m/s, 1.5 rad/s sideways
    turn at 0.61 m/s (0.544 from the midpoint; but random commands' gait-mean vy RMSE rose 0.033 -> 0.055
    and the top speed fell 3.02 -> 2.42 m/s with it: issue 17, not settled). A foot's first stance in the
    horizon is where it stands (or, swinging now, its foothold) as given in feet_now (4, 3, world); a later
    stance, after another swing, is on `place(i, k)`: foot i's foothold (world) for a touch-down at step k."""
    contacts = np.asarray(contacts, dtype=bool)
    feet = np.repeat(np.asarray(feet_now, dtype=float)[None], len(contacts), axis=0)
    for i in range(4):
        col = contacts[:, i]
        touch = np.flatnonzero(col[1:] & ~col[:-1]) + 1           # touch-downs inside the horizon
        for j, k in enumerate(touch):
            if j > 0 or col[0]:                                   # not the current swing's landing
                feet[k:, i] = place(i, k)
    return feet - step_midpoints(com_path, len(contacts))[:, None, :]


# ---------------------------------------------------------------------------------------------- solver
class Nmpc:
    """Nonlinear SRB MPC with the `SrbMpc` interface. settings: the MPC settings with `horizon` the
    nonlinear one's (`NmpcSettings.horizon`, or `mpc.horizon_stand` for the standing instance); nmpc:
    this MPC's own settings; mu, torque_limit, safety: the controller's, as for `SrbMpc`."""

    def __init__(self, mass: float, inertia_body: np.ndarray, settings: MpcSettings, nmpc: NmpcSettings,
                 mu: float, torque_limit: float, safety: SafetySettings | None = None):
        if nmpc.substeps < 1 or nmpc.iterations < 1 or settings.horizon < 1:
            raise ValueError("nmpc.substeps, nmpc.iterations and the horizon must be >= 1")
        self.m = mass
        self.s, self.ns = settings, nmpc
        self.mu, self.torque_limit, self.safety = mu, torque_limit, safety
        fn = condensed(mass, inertia_body, settings.dt, settings.horizon, nmpc.substeps)
        self._eval = _Evaluator(compile_function(fn, nmpc))
        self._step = rk4_step(srb_dynamics(mass, inertia_body), settings.dt, nmpc.substeps)
        self.prev: MpcResult | None = None
        self.prev_time = 0.0
        self.prev_lambda = np.zeros(settings.horizon)  # the last plan's h_s multipliers, steps 1..N
        self.last_h = np.zeros(settings.horizon)      # h_s of the last plan (first order), steps 1..N
        self.qp_kind = ""                             # the last QP: plain, hard (h_s rows) or soft (slacks)
        self.guess_resets = 0                         # solves whose previous plan was dropped for the reference

    # ---- the model, for checks ----------------------------------------------------------------------
    def rollout(self, x0, forces, feet) -> np.ndarray:
        """(N, 12) states at steps 1..N of the nonlinear model under forces (N, 4, 3) and lever arms feet
        (N, 4, 3), both held over each step."""
        X, x = [], np.asarray(x0, dtype=float)
        for k in range(self.s.horizon):
            x = np.asarray(self._step(x, np.ravel(forces[k]), np.ravel(feet[k]))[0]).ravel()
            X.append(x)
        return np.array(X)

    def linearise(self, x0, Xbar, forces, feet, safety=(1.0, 0.0, 0.0)):
        """The compiled linearisation (see `condensed`): X (N, 12), J, h (N), Jh, Lh."""
        X, J, h, Jh, Lh = self._eval(x0, Xbar, forces, feet, safety)
        return X.reshape(-1, 12).copy(), J.copy(), h.ravel().copy(), Jh.copy(), Lh.copy()

    # ---- solving ------------------------------------------------------------------------------------
    def solve(self, t: float, x0: np.ndarray, x_ref: np.ndarray, contacts: np.ndarray, feet: np.ndarray,
              leg_jacobians: np.ndarray | None = None) -> MpcResult:
        """As `SrbMpc.solve`: x0 (12); x_ref (N, 12) targets for steps 1..N; contacts (N, 4) bool for steps
        0..N-1; feet (N, 4, 3) lever arms (foot minus the reference CoM) per step; leg_jacobians (4, 3, 3)
        for the torque limits."""
        t_start = time.perf_counter()
        s, h = self.s, self.safety
        N = s.horizon
        contacts = np.asarray(contacts[:N], dtype=bool)
        feet = np.asarray(feet[:N], dtype=float)
        use_safety = h is not None and h.constrains_mpc
        c = np.array([h.l1, h.ltheta, h.threshold]) if use_safety else np.zeros(3)
        forces, Xbar, lam, shifted = self._guess(t, x0, x_ref, contacts)
        if shifted and not self._plausible(Xbar, x_ref):
            self.guess_resets += 1
            forces, Xbar, lam, _ = self._cold_guess(x_ref, contacts)
        ok, status, active, h_lin = True, "PROXQP_SOLVED", False, np.zeros(N)
        for _ in range(self.ns.iterations):
            X, J, hs, Jh, Lh = self._eval(x0, Xbar, forces, feet, c)
            if not (np.all(np.isfinite(X)) and np.all(np.isfinite(J))):
                ok, status = False, "NONFINITE_LINEARISATION"
                break
            step = self._sqp_step(X.ravel(), J, hs.ravel(), Jh, Lh, lam, forces, x0, x_ref, contacts,
                                  leg_jacobians, c)
            if step is None:
                ok, status = False, self._status
                break
            forces, Xbar, active, h_lin, lam = step
        if ok:
            result = MpcResult(forces, np.vstack([x0, Xbar]), True, status, 0.0, active)
            self.prev, self.prev_time, self.last_h, self.prev_lambda = result, t, h_lin, lam
        else:
            # the next solve starts afresh: shifting this plan on (its states stale, or the cause of the
            # failure) kept the QP failing for 13 solves in a row, and the robot fell
            self.prev = None
            result = MpcResult(forces, np.tile(x0, (N + 1, 1)), False, status, 0.0, False)
        result.solve_ms = (time.perf_counter() - t_start) * 1e3
        return result

    def _guess(self, t, x0, x_ref, contacts):
        """Linearisation point: the previous plan shifted to now (forces and h_s multipliers at each
        step's midpoint, states interpolated, its yaw on the measured yaw's branch), else the reference;
        swing feet carry nothing, and feet without a force there (new stance, first solve) the weight
        shared over the stance feet; and whether it is the previous plan."""
        N, dt = self.s.horizon, self.s.dt
        if self.prev is None or t - self.prev_time >= N * dt:
            return self._cold_guess(x_ref, contacts)
        shift = (t - self.prev_time) / dt
        idx = np.clip(np.floor(shift + np.arange(N) + 0.5).astype(int), 0, N - 1)
        forces, lam = self.prev.forces[idx], self.prev_lambda[idx]
        pos = np.clip(shift + np.arange(1, N + 1), 0.0, N)
        j = np.minimum(pos.astype(int), N - 1)
        frac = (pos - j)[:, None]
        Xbar = (1.0 - frac) * self.prev.states[j] + frac * self.prev.states[j + 1]
        # the measured yaw wraps at +-pi, the plan's does not: 2 pi apart, the linearisation about it took
        # a 2 pi yaw error to first order (283 rad/s off in the predicted angular velocity) and the robot fell
        Xbar[:, 2] += 2.0 * np.pi * np.round((x0[2] - Xbar[0, 2]) / (2.0 * np.pi))
        return self._with_stance(forces, contacts), Xbar, lam, True

    def _plausible(self, Xbar, x_ref) -> bool:
        """The carried-over plan's states are fit to linearise about: finite, tilted within guess_max_tilt,
        angular velocity within guess_max_rate_error of the reference's. Linearised about a plan that ran
        away, the next plan ran further (pitch 3.5 rad, then 2.5e4 rad and numpy overflows)."""
        N = self.s.horizon
        return bool(np.all(np.isfinite(Xbar))
                    and np.abs(Xbar[:, 0:2]).max() <= self.ns.guess_max_tilt
                    and np.abs(Xbar[:, 6:9] - x_ref[:N, 6:9]).max() <= self.ns.guess_max_rate_error)

    def _cold_guess(self, x_ref, contacts):
        """Linearisation point without a previous plan: the reference, the weight on the stance feet."""
        N = self.s.horizon
        return self._with_stance(np.zeros((N, 4, 3)), contacts), np.array(x_ref[:N], dtype=float), np.zeros(N), False

    def _with_stance(self, forces, contacts):
        forces = np.where(contacts[:, :, None], forces, 0.0)
        empty = contacts & (forces[:, :, 2] <= 0.0)
        share = self.m * G / np.maximum(contacts.sum(axis=1), 1)
        forces[empty] = 0.0
        forces[..., 2] += np.where(empty, share[:, None], 0.0)
        return forces

    def _sqp_step(self, X, J, hs, Jh, Lh, lam, forces, x0, x_ref, contacts, leg_jacobians, c):
        """One SQP step: the QP in the absolute stance forces (scaled) about the linearisation (X, J, hs,
        Jh, Lh) at `forces`, its Hessian the cost's Gauss-Newton one plus lam (N, the h_s multipliers of
        the last plan) times h_s's (without it, full steps diverged where h_s binds hard). (forces,
        predicted states (N, 12), h_s active, h_s (N) of the plan to first order, the next multipliers),
        or None when no QP solved.

        Rows that cannot bind are left out and checked after the solve (added, and solved again, when
        broken): joint torque rows of feet below `torque_screen` of the limit at the linearisation, h_s
        rows where neither the linearisation's nor the reference's h_s is above -safety_screen *
        threshold. h_s rows are hard; the exact L1 penalty (slacks) takes over when that QP fails or the
        measured state is already unsafe."""
        s, ns = self.s, self.ns
        N = s.horizon
        sc = s.force_scale
        cols = np.flatnonzero(np.repeat(contacts.reshape(-1), 3))
        n_f = len(cols)
        Js = J[:, cols] * sc
        z0 = forces.reshape(-1)[cols] / sc
        w = np.tile(np.asarray(s.weights, dtype=float), N)
        JW = Js.T * w
        H = JW @ Js + s.force_weight * sc * sc * np.eye(n_f)
        g = JW @ (X - x_ref[:N].reshape(-1) - Js @ z0)
        n_feet = n_f // 3
        fric, f_lo, f_hi = friction_pyramid(n_feet, n_f, 0, self.mu, s.fz_max / sc)
        blocks, b_lo, b_hi, lazy = [fric], [f_lo], [f_hi], [np.zeros(len(f_lo), dtype=bool)]
        if leg_jacobians is not None and s.torque_limits and n_feet:
            legs = (cols[::3] % 12) // 3
            tq = np.zeros((3 * n_feet, n_f))
            i = 3 * np.arange(n_feet)[:, None, None]
            r3 = np.arange(3)
            tq[i + r3[None, :, None], i + r3[None, None, :]] = np.transpose(np.asarray(leg_jacobians)[legs],
                                                                            (0, 2, 1)) * sc  # J_leg^T
            lim = self.torque_limit - s.torque_margin
            blocks.append(tq)
            b_lo.append(np.full(3 * n_feet, -lim))
            b_hi.append(np.full(3 * n_feet, lim))
            lazy.append(np.abs(tq @ z0) < ns.torque_screen * lim)
        use_safety = bool(np.any(c))
        if use_safety:
            if np.any(lam > 0.0):                             # + (z - z0)' lam h_s'' (z - z0) / 2
                Ls = Lh[:, cols] * (sc * np.repeat(np.sqrt(np.maximum(lam, 0.0)), 3))[:, None]
                Hh = Ls.T @ Ls
                H, g = H + Hh, g - Hh @ z0
            Jhs = Jh[:, cols] * sc                            # h(z) ~ hs + Jhs (z - z0) <= 0
            v = x_ref[:N]
            h_ref = c[0] * (v[:, 9] ** 2 + v[:, 10] ** 2) + c[1] * v[:, 8] ** 2 - c[2]
            blocks.append(Jhs)
            b_lo.append(np.full(N, -1e20))
            b_hi.append(Jhs @ z0 - hs)
            lazy.append((hs <= -ns.safety_screen * c[2]) & (h_ref <= -ns.safety_screen * c[2]))
        C, lo, hi, lazy = np.vstack(blocks), np.concatenate(b_lo), np.concatenate(b_hi), np.concatenate(lazy)
        is_h = np.zeros(len(lo), dtype=bool)
        if use_safety:
            is_h[-N:] = True
        soft = use_safety and _safety_h(x0, c) > 0.0         # unsafe now: step 1 may not reach the safe set
        for _ in range(3):
            keep = ~lazy
            z = None
            if not soft:
                self.qp_kind = "hard" if use_safety else "plain"
                z, dual = self._qp(H, g, C[keep], lo[keep], hi[keep])
                if z is not None:
                    dual_h = dual[is_h[keep]]
            if z is None and use_safety:
                self.qp_kind = "soft"
                z, dual = self._soft_qp(H, g, C[keep & ~is_h], lo[keep & ~is_h], hi[keep & ~is_h],
                                        C[keep & is_h], hi[keep & is_h])
                if z is not None:                             # rows: the others, then the h_s rows
                    dual_h = dual[np.count_nonzero(keep & ~is_h):][:np.count_nonzero(keep & is_h)]
            if z is None:
                return None
            r = C[lazy] @ z[:n_f]
            broken = (r > hi[lazy] + ns.eps_abs) | (r < lo[lazy] - ns.eps_abs)
            if not np.any(broken):
                break
            lazy[np.flatnonzero(lazy)[broken]] = False
        out = np.zeros(12 * N)
        out[cols] = z[:n_f] * sc
        X_pred = (X + Js @ (z[:n_f] - z0)).reshape(N, 12)
        if not use_safety:
            return out.reshape(N, 4, 3), X_pred, False, np.zeros(N), np.zeros(N)
        h_plan = hs + Jhs @ (z[:n_f] - z0)
        kept = ~lazy[-N:]
        active = bool(np.any(z[n_f:] > 1e-4) or np.any(h_plan[kept] > -1e-3))
        dual = np.zeros(N)
        dual[kept] = np.maximum(dual_h, 0.0)
        return out.reshape(N, 4, 3), X_pred, active, h_plan, dual

    def _soft_qp(self, H, g, rows, lo, hi, Jh, h_bound):
        """The QP with h_s rows Jh z - s <= h_bound, s >= 0, and the exact penalty rho (s + s^2 / 2)."""
        n_f, m = H.shape[0], len(h_bound)
        rho = self.s.safety_slack_weight
        Hs = np.zeros((n_f + m, n_f + m))
        Hs[:n_f, :n_f] = H
        Hs[n_f:, n_f:] = rho * np.eye(m)
        C = np.zeros((rows.shape[0] + 2 * m, n_f + m))
        C[:rows.shape[0], :n_f] = rows
        C[rows.shape[0]:rows.shape[0] + m, :n_f] = Jh
        C[rows.shape[0]:, n_f:] = np.vstack([-np.eye(m), np.eye(m)])
        return self._qp(Hs, np.concatenate([g, np.full(m, rho)]), C,
                        np.concatenate([lo, np.full(m, -1e20), np.zeros(m)]),
                        np.concatenate([hi, h_bound, np.full(m, 1e20)]))

    def _qp(self, H, g, C, lo, hi):
        """proxsuite dense, a fresh QP (warm starts misbehaved on the convex MPC): (z, the rows'
        multipliers), or (None, None)."""
        s = self.s
        qp = proxsuite.proxqp.dense.QP(H.shape[0], 0, C.shape[0])
        qp.settings.eps_abs = self.ns.eps_abs
        qp.settings.eps_rel = 0.0
        qp.settings.max_iter = s.max_iter
        qp.settings.verbose = False
        qp.init(H, g, None, None, C, lo, hi)
        qp.solve()
        self._status = str(qp.results.info.status).split(".")[-1]
        z = qp.results.x
        if self._status != "PROXQP_SOLVED" or not np.all(np.isfinite(z)):
            return None, None
        return z.copy(), qp.results.z.copy()


def main(argv=None) -> int:
    """Build the compiled code of the controller's nonlinear MPCs now (or find it cached):
    `python -m agile_nav.control.nmpc` (scripts/setup.sh runs it, so no controller compiles at start-up)."""
    import argparse
    from dataclasses import replace

    from agile_nav.control.controller import Controller, ControllerConfig
    from agile_nav.params import config_path, load_config

    ap = argparse.ArgumentParser(description=main.__doc__.split("\n")[0])
    ap.add_argument("--params", default=None, help="controller YAML (default config/controller.yaml)")
    a = ap.parse_args(argv)
    path = Path(a.params or config_path("controller"))
    cfg = load_config(ControllerConfig, path, "controller") if path.exists() or a.params else ControllerConfig()
    t0 = time.perf_counter()
    Controller(replace(cfg, mpc_kind="nonlinear"))
    where = cfg.nmpc.cache_dir or default_cache_dir()
    print(f"nonlinear MPC code ready in {where} ({time.perf_counter() - t0:.1f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
