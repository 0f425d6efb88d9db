"""Nonlinear trajectory optimization (the paper's NTO, Section II-C) over MINCO waypoints and durations.

`optimize(initial, edf, footprint, cfg)` turns a search result (or waypoints, or a trajectory) into a
smooth, time-optimal 7th-order trajectory whose body-frame velocity stays inside the ellipse of Eq. 7;
`reoptimize_window(trajectory, t_now, edf, footprint, cfg, k)` re-optimizes the next k segments with
the state (p, v, a, j) at t_now fixed, for the planner's 10 Hz loop. Both return an
`OptimizationResult` whose trajectory has passed the dense feasibility check, or says that it did not.

Steps: initial guess -> L-BFGS (or another solver, see `nto_solver`) on x = [inner waypoints, log T]
-> dense 0.01 s check -> repair (clearance: re-optimize with heavier obstacle weights; speed limits:
stretch the time of the violating segments, then re-optimize against tighter limits with heavier
penalties) -> check again. Bad configuration raises ValueError; bad data gives ok=False with a reason.
"""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np

from agile_nav.ellipse import PAPER_V_MX, PAPER_V_MY
from agile_nav.planning.cost_kernels import minco_coeffs
from agile_nav.planning.costs import TrajectoryCost
from agile_nav.planning.feasibility import FeasibilityReport, check_trajectory
from agile_nav.planning.lbfgs import lbfgs
from agile_nav.planning.minco import NCOEF, NSTATE, Minco, derivatives_at_end
from agile_nav.planning.trajectory import PiecewisePolynomial, concat

SOLVERS = ("lbfgs", "nlopt_mma", "nlopt_lbfgs", "scipy_lbfgsb")


@dataclass
class OptimizerConfig:
    # limits (paper Fig. 6)
    nto_v_mx: float = field(default=PAPER_V_MX, metadata={"help": "ellipse semi-axis: max forward body velocity, m/s", "gt": 0})
    nto_v_my: float = field(default=PAPER_V_MY, metadata={"help": "ellipse semi-axis: max lateral body velocity, m/s", "gt": 0})
    nto_v_max: float = field(default=1.2, metadata={"help": "max |v_x|, |v_y| per world axis, m/s", "gt": 0})
    nto_w_max: float = field(default=1.8, metadata={"help": "max |yaw rate|, rad/s", "gt": 0})
    nto_a_max: float = field(default=1.6, metadata={"help": "max |a_x|, |a_y| per world axis, m/s^2", "gt": 0})
    nto_w_dot_max: float = field(default=2.4, metadata={"help": "max |yaw acceleration|, rad/s^2", "gt": 0})
    # cost weights (authors' release)
    nto_lambda_s: float = field(default=0.1, metadata={"help": "weight of the control energy (Eq. 4)", "ge": 0})
    nto_lambda_c: float = field(default=10.0, metadata={"help": "weight of the obstacle cost (Eq. 5)", "ge": 0})
    nto_lambda_t: float = field(default=100.0, metadata={"help": "weight of the total duration (Eq. 6)", "ge": 0})
    nto_d_th: float = field(default=0.5, metadata={"help": "obstacle cost threshold on footprint clearance, m", "gt": 0})
    nto_energy_derivative: int = field(default=2, metadata={
        "help": "u in Eq. 4 is this derivative of [x, y, yaw] (2: acceleration, the paper's input)", "ge": 1, "le": 4})
    nto_energy_yaw_weight: float = field(default=10.0, metadata={
        "help": "R entry of yaw (x and y have 1): 10 halves needless yaw wobble at ~0.1% duration", "ge": 0})
    nto_obstacle_speed_floor: float = field(default=0.1, metadata={
        "help": "m/s added (in quadrature) to the speed weighting Eq. 5 so slow parts keep a gradient", "ge": 0})
    # penalties of the inequality constraints
    nto_rho_ellipse: float = field(default=1e4, metadata={"help": "penalty weight of the ellipse (Eq. 7)", "ge": 0})
    nto_rho_velocity: float = field(default=1e4, metadata={"help": "penalty weight of |v| and |w| bounds", "ge": 0})
    nto_rho_acceleration: float = field(default=1e4, metadata={"help": "penalty weight of |a| and |w_dot| bounds", "ge": 0})
    nto_rho_clearance: float = field(default=1e5, metadata={"help": "penalty weight of clearance < margin", "ge": 0})
    nto_rho_heading: float = field(default=1e3, metadata={
        "help": "weight of lateral body velocity when yaw is tied to the direction of travel", "ge": 0})
    nto_constraint_margin: float = field(default=0.03, metadata={
        "help": "optimize against (1 - this) x each limit so sampling leaves room for the dense check", "ge": 0})
    nto_ellipse_margin: float = field(default=0.13, metadata={
        "help": "further margin on the ellipse only: the plan stays inside (1 - constraint margin - this) "
                "x the ellipse, room for the trot's body-velocity ripple (p99 0.15 m/s forward, 0.25 sideways)", "ge": 0})
    nto_clearance_extra: float = field(default=0.03, metadata={
        "help": "the clearance penalty starts this far (m) above the footprint margin", "ge": 0})
    nto_tie_yaw_to_heading: bool = field(default=False, metadata={
        "help": "NOY-T: yaw follows the direction of travel instead of being free"})
    # numerics
    nto_samples_per_segment: int = field(default=16, metadata={"help": "cost samples per segment (K + 1 used)", "ge": 2})
    nto_solver: str = field(default="lbfgs", metadata={"help": "lbfgs | nlopt_mma | nlopt_lbfgs | scipy_lbfgsb", "choices": SOLVERS})
    nto_max_iterations: int = field(default=200, metadata={"help": "solver iteration limit (0: the initial guess, checked and repaired but not optimized)", "ge": 0})
    nto_lbfgs_memory: int = field(default=16, metadata={"help": "correction pairs kept by the L-BFGS solvers", "ge": 1})
    nto_g_tol: float = field(default=1e-5, metadata={"help": "stop when |grad|_inf <= g_tol max(1, |x|_inf)", "ge": 0})
    nto_f_rel_tol: float = field(default=1e-6, metadata={"help": "stop when the cost stalls (relative, 3 its)", "ge": 0})
    nto_min_segment_duration: float = field(default=0.05, metadata={"help": "shortest initial segment, s", "gt": 0})
    nto_window_segments: int = field(default=5, metadata={"help": "segments re-optimized by reoptimize_window", "ge": 1})
    nto_window_max_iterations: int = field(default=30, metadata={
        "help": "iteration limit of reoptimize_window (it starts from the followed, already optimized trajectory)", "ge": 1})
    nto_window_f_rel_tol: float = field(default=1e-4, metadata={
        "help": "stall tolerance of reoptimize_window: stop once the window barely improves", "ge": 0})
    # dense check and repair
    nto_check_dt: float = field(default=0.01, metadata={"help": "sampling step of the feasibility check, s", "gt": 0})
    nto_check_tolerance: float = field(default=1e-3, metadata={"help": "relative tolerance on every limit", "ge": 0})
    nto_check_clearance_tolerance: float = field(default=1e-3, metadata={"help": "clearance tolerance, m", "ge": 0})
    nto_check_state_tolerance: float = field(default=1e-6, metadata={"help": "start/goal/continuity tolerance", "ge": 0})
    nto_repair_rounds: int = field(default=4, metadata={"help": "check/repair rounds before giving up", "ge": 0})

    def validate(self) -> None:
        """Rules between fields (each field's range is in its metadata; `agile_nav.params.check`)."""
        if not self.nto_constraint_margin + self.nto_ellipse_margin < 0.5:
            raise ValueError(f"nto_constraint_margin + nto_ellipse_margin must be < 0.5, got "
                             f"{self.nto_constraint_margin!r} + {self.nto_ellipse_margin!r}")


@dataclass
class OptimizationResult:
    ok: bool
    reason: str
    trajectory: PiecewisePolynomial | None
    feasibility: FeasibilityReport | None
    stats: dict = field(default_factory=dict)


class NTOProblem:
    """x = [inner waypoints (N-1, 3) flattened, tau (N,)], T = exp(tau); start/end states fixed."""

    def __init__(self, head: np.ndarray, tail: np.ndarray, n_seg: int, edf, footprint, cfg: OptimizerConfig,
                 compiled: bool = True):
        self.head = np.ascontiguousarray(head, dtype=float)
        self.tail = np.ascontiguousarray(tail, dtype=float)
        self.n_seg = n_seg
        self._minco = None
        # compiled: MINCO solve, cost and adjoint in one kernel call (cost_kernels.nto_objective); else the
        # numpy reference (Minco + TrajectoryCost.reference)
        self.compiled = bool(compiled)
        self.cost = TrajectoryCost(cfg, edf, footprint, compiled=self.compiled)
        self.nq = 3 * (n_seg - 1)
        self.evaluations = 0

    @property
    def minco(self) -> Minco:
        """The numpy MINCO system (built on first use: the compiled path does not need it)."""
        if self._minco is None:
            self._minco = Minco(self.n_seg, 3)
        return self._minco

    def coefficients(self, q: np.ndarray, T: np.ndarray) -> np.ndarray:
        """MINCO coefficients (N, 8, 3) of inner waypoints q and durations T."""
        if not self.compiled:
            return Minco(self.n_seg, 3).solve(self.head, self.tail, q, T)
        c, _, _, ok = minco_coeffs(self.head, self.tail, np.ascontiguousarray(q, dtype=float),
                                   np.ascontiguousarray(T, dtype=float), self.cost.fall)
        if not ok:
            raise np.linalg.LinAlgError(f"MINCO system singular; durations {T}")
        return c

    def pack(self, q: np.ndarray, T: np.ndarray) -> np.ndarray:
        return np.concatenate([np.asarray(q, float).ravel(), np.log(T)])

    def unpack(self, x: np.ndarray):
        return x[: self.nq].reshape(-1, 3), np.exp(x[self.nq:])

    def __call__(self, x: np.ndarray):
        """(J, dJ/dx)."""
        self.evaluations += 1
        if self.compiled:
            status, J, g = self.cost.objective(x, self.head, self.tail)
            if status == 2:
                raise np.linalg.LinAlgError(f"MINCO system singular; durations {np.exp(x[self.nq:])}")
            return J, g
        tau = x[self.nq:]
        if not (tau.min() > -9.2 and tau.max() < 9.2):  # 1e-4 s < T < 1e4 s (and not NaN)
            return np.inf, np.zeros_like(x)
        q, T = x[: self.nq].reshape(-1, 3), np.exp(tau)
        c = self.minco.solve(self.head, self.tail, q, T)
        J, gc, gT = self.cost(c, T)
        gq, gT, _, _ = self.minco.propagate_grad(gc, gT)
        return J, np.concatenate([gq.ravel(), gT * T])

    def lower_bound(self, x: np.ndarray, stop_above: float = np.inf) -> float:
        """A cheap lower bound of J(x) (see TrajectoryCost.lower_bound), for the line search."""
        if self.compiled:
            status, J, _ = self.cost.objective(x, self.head, self.tail, True, stop_above)
            if status == 2:
                raise np.linalg.LinAlgError(f"MINCO system singular; durations {np.exp(x[self.nq:])}")
            return J
        tau = x[self.nq:]
        if not (tau.min() > -9.2 and tau.max() < 9.2):
            return np.inf
        T = np.exp(tau)
        return self.cost.lower_bound(self.minco.solve(self.head, self.tail, x[: self.nq].reshape(-1, 3), T), T,
                                     stop_above)

    def terms(self, x: np.ndarray) -> dict:
        q, T = self.unpack(x)
        out = {}
        self.cost(self.coefficients(q, T), T, out)
        return out

    def trajectory(self, x: np.ndarray) -> PiecewisePolynomial:
        q, T = self.unpack(x)
        return PiecewisePolynomial(T, self.coefficients(q, T))


def run_solver(problem: NTOProblem, x0: np.ndarray, cfg: OptimizerConfig) -> tuple[np.ndarray, dict]:
    """Minimise `problem` from x0 with cfg.nto_solver; returns x and solver stats."""
    if cfg.nto_solver == "lbfgs":
        r = lbfgs(problem, x0, max_iterations=cfg.nto_max_iterations, memory=cfg.nto_lbfgs_memory,
                  g_tol=cfg.nto_g_tol, f_rel_tol=cfg.nto_f_rel_tol, lower_bound=problem.lower_bound)
        return r.x, {"iterations": r.iterations, "solver_reason": r.reason, "cost": float(r.f)}
    if cfg.nto_solver == "scipy_lbfgsb":
        from scipy.optimize import minimize
        r = minimize(problem, x0, jac=True, method="L-BFGS-B",
                     options={"maxiter": cfg.nto_max_iterations, "maxcor": cfg.nto_lbfgs_memory,
                              "gtol": cfg.nto_g_tol, "ftol": cfg.nto_f_rel_tol})
        return r.x, {"iterations": int(r.nit), "solver_reason": str(r.message), "cost": float(r.fun)}
    if cfg.nto_solver in ("nlopt_mma", "nlopt_lbfgs"):
        import nlopt
        alg = nlopt.LD_MMA if cfg.nto_solver == "nlopt_mma" else nlopt.LD_LBFGS
        opt = nlopt.opt(alg, len(x0))
        best = {"f": np.inf, "x": x0.copy()}

        def f(x, grad):
            J, g = problem(x)
            if grad.size:
                grad[:] = g
            if J < best["f"]:
                best["f"], best["x"] = J, x.copy()
            return float(J) if np.isfinite(J) else 1e30
        opt.set_min_objective(f)
        if alg == nlopt.LD_LBFGS:
            opt.set_vector_storage(cfg.nto_lbfgs_memory)
        opt.set_maxeval(cfg.nto_max_iterations)
        opt.set_ftol_rel(cfg.nto_f_rel_tol)
        # MMA needs bounds to place its asymptotes: a box around the initial guess
        lo, hi = x0.copy(), x0.copy()
        lo[: problem.nq] -= 5.0; hi[: problem.nq] += 5.0
        lo[problem.nq:] -= 3.0; hi[problem.nq:] += 1.0
        opt.set_lower_bounds(lo); opt.set_upper_bounds(hi)
        try:
            opt.optimize(x0.copy())
            reason = f"nlopt code {opt.last_optimize_result()}"
        except (nlopt.RoundoffLimited, RuntimeError, ValueError) as e:
            reason = f"nlopt stopped: {type(e).__name__}"
        return best["x"], {"iterations": int(opt.get_numevals()), "solver_reason": reason, "cost": float(best["f"])}
    raise ValueError(f"unknown solver {cfg.nto_solver!r}; choose one of {SOLVERS}")


# ---- initial guesses ----------------------------------------------------------------------------
def boundary_states(traj: PiecewisePolynomial) -> tuple[np.ndarray, np.ndarray]:
    """(4, 3) start and end states (p, v, a, j) of a trajectory."""
    head = np.stack([traj.evaluate([0.0], k)[0] for k in range(NSTATE)])
    tail = derivatives_at_end(traj.coeffs[-1:], traj.durations[-1:], NSTATE - 1)[0]
    return head, tail


def initial_guess(initial, cfg: OptimizerConfig):
    """(head (4,3), tail (4,3), inner waypoints (N-1,3), durations (N,)) from a SearchResult, an
    OptimizationResult, a PiecewisePolynomial, or waypoints (M, 3) (times from half the limits)."""
    if isinstance(initial, OptimizationResult):
        initial = initial.trajectory
    if isinstance(initial, PiecewisePolynomial):
        head, tail = boundary_states(initial)
        knots = initial.knot_states(0)
        return head, tail, knots[1:-1].copy(), initial.durations.copy()
    if hasattr(initial, "waypoints") and getattr(initial, "times", None) is not None:
        wp = np.array(initial.waypoints, dtype=float)
        times = np.asarray(initial.times, dtype=float)
        T = np.diff(times)
        vel = getattr(initial, "velocities", None)
        v0 = np.asarray(vel, float)[0] if vel is not None and len(vel) else np.zeros(3)
    else:
        wp = np.array(initial, dtype=float)
        if wp.ndim != 2 or wp.shape[1] != 3:
            raise ValueError(f"waypoints must be (M, 3) [x, y, yaw], got shape {wp.shape}")
        T = None
        v0 = np.zeros(3)
    if len(wp) < 2 or not np.all(np.isfinite(wp)):
        raise ValueError("the initial guess needs at least two finite waypoints")
    wp[:, 2] = np.unwrap(wp[:, 2])
    if T is None:
        step = np.diff(wp, axis=0)
        T = np.maximum(np.max(np.abs(step[:, :2]), axis=1) / (0.5 * cfg.nto_v_max),
                       np.abs(step[:, 2]) / (0.5 * cfg.nto_w_max))
    T = np.maximum(np.asarray(T, float), cfg.nto_min_segment_duration)
    head = np.zeros((NSTATE, 3)); head[0] = wp[0]; head[1] = v0
    tail = np.zeros((NSTATE, 3)); tail[0] = wp[-1]
    return head, tail, wp[1:-1], T


# ---- the entry points ---------------------------------------------------------------------------
def optimize(initial, edf, footprint, cfg: OptimizerConfig | None = None,
             start_state: np.ndarray | None = None) -> OptimizationResult:
    """Optimize from a search result / trajectory / waypoints with the start and goal states fixed.

    start_state (k <= 4, 3): p, v, a, j to start from instead of the initial guess's (a replan from the
    state of the trajectory being followed keeps continuity up to jerk); its position replaces the first
    waypoint. Yaw is tied to the direction of travel (NOY-T) with cfg.nto_tie_yaw_to_heading, which the
    planning pipeline sets for a search planned without yaw (`pipeline.optimizer_config`)."""
    cfg = cfg or OptimizerConfig()
    t0 = time.perf_counter()
    try:
        head, tail, q, T = initial_guess(initial, cfg)
        if start_state is not None:
            st = np.asarray(start_state, dtype=float).reshape(-1, 3)
            if len(st) > NSTATE or not np.all(np.isfinite(st)):
                raise ValueError(f"start_state must be up to {NSTATE} finite rows of (x, y, yaw), got {st.shape}")
            head[: len(st)] = st
    except (ValueError, TypeError) as e:
        return OptimizationResult(False, f"bad initial guess: {e}", None, None, {"optimize_ms": 0.0})
    res = solve_and_repair(head, tail, q, T, edf, footprint, cfg)
    res.stats["optimize_ms"] = (time.perf_counter() - t0) * 1e3
    return res


def solve_and_repair(head, tail, q, T, edf, footprint, cfg: OptimizerConfig) -> OptimizationResult:
    """Solve, check densely, repair; the result says whether the final check passed."""
    problem = NTOProblem(head, tail, len(T), edf, footprint, cfg)
    x0 = problem.pack(q, T)
    x, st = run_solver(problem, x0, cfg)
    stats = {"solver": cfg.nto_solver, "segments": len(T), **st, "repairs": []}
    traj = problem.trajectory(x)
    rep = check_trajectory(traj, edf, footprint, cfg, head, tail)
    weights = cfg
    speed_limits = ("ellipse", "velocity", "omega", "acceleration", "omega_dot")
    safety = 1.0 + max(cfg.nto_constraint_margin, 0.01)
    stretched, evaluations = False, 0
    for _ in range(cfg.nto_repair_rounds):
        if rep.ok:
            break
        if "clearance" in rep.violations:
            # heavier penalties, from the current solution
            weights = dataclasses.replace(weights, nto_rho_clearance=weights.nto_rho_clearance * 10,
                                          nto_lambda_c=weights.nto_lambda_c * 3,
                                          nto_clearance_extra=weights.nto_clearance_extra + 0.02)
            evaluations += problem.evaluations
            problem = NTOProblem(head, tail, len(T), edf, footprint, weights)
            x, st = run_solver(problem, x, weights)
            stats["iterations"] += st["iterations"]
            stats["repairs"].append("reoptimize (clearance)")
        elif any(k in rep.violations for k in speed_limits) and not stretched:
            # stretch the time of the segments that are too fast (MINCO keeps continuity and the end states);
            # exact when all segments stretch and the ends are at rest, approximate otherwise
            q_, T_ = problem.unpack(x)
            ratio = rep.segment_speed_ratio
            stretch = np.where(ratio > 1.0, ratio * safety, 1.0)
            x = problem.pack(q_, T_ * stretch)
            stretched = True
            stats["repairs"].append(f"time scaling x{stretch.max():.3f} on {int((stretch > 1).sum())} segments")
        elif any(k in rep.violations for k in speed_limits):
            # stretching did not do it (e.g. a fixed moving start state): re-optimize against tighter limits
            # with heavier penalties, from the current solution
            excess = max(v for k, v in rep.violations.items() if k in speed_limits)
            weights = dataclasses.replace(
                weights, nto_rho_ellipse=weights.nto_rho_ellipse * 10, nto_rho_velocity=weights.nto_rho_velocity * 10,
                nto_rho_acceleration=weights.nto_rho_acceleration * 10,
                nto_constraint_margin=min(weights.nto_constraint_margin + excess + 0.01, 0.3))
            evaluations += problem.evaluations
            problem = NTOProblem(head, tail, len(T), edf, footprint, weights)
            x, st = run_solver(problem, x, weights)
            stats["iterations"] += st["iterations"]
            stats["repairs"].append(f"reoptimize (limits, margin {weights.nto_constraint_margin:.3f})")
        else:  # continuity / end states: nothing a repair can change
            break
        traj = problem.trajectory(x)
        rep = check_trajectory(traj, edf, footprint, cfg, head, tail)
    stats.update(evaluations=evaluations + problem.evaluations, duration_s=rep.duration_s, max_ellipse=rep.max_ellipse,
                 min_clearance_m=rep.min_clearance_m, max_lateral_velocity=rep.max_lateral_velocity,
                 terms=problem.terms(x))
    reason = "optimized" if rep.ok else f"trajectory fails the feasibility check: {rep.summary()}"
    return OptimizationResult(rep.ok, reason, traj, rep, stats)


def reoptimize_window(trajectory: PiecewisePolynomial, t_now: float, edf, footprint,
                      cfg: OptimizerConfig | None = None, k: int | None = None) -> OptimizationResult:
    """Re-optimize the k segments after t_now with the state (p, v, a, j) at t_now and at the window's
    end fixed; the rest of `trajectory` is appended unchanged. The result's time 0 is t_now."""
    cfg = cfg or OptimizerConfig()
    k = cfg.nto_window_segments if k is None else int(k)
    t0 = time.perf_counter()
    if not np.isfinite(t_now) or k < 1:
        return OptimizationResult(False, f"bad window request t_now={t_now!r}, k={k!r}", None, None, {})
    t_now = float(np.clip(t_now, 0.0, trajectory.duration))
    knots = trajectory.knot_times
    i0 = int(trajectory.segment_index([t_now])[0])
    first_end = i0 + 1
    if knots[first_end] - t_now < cfg.nto_min_segment_duration and first_end < trajectory.num_segments:
        first_end += 1  # a sliver left of the current segment: merge it into the next one
    end = min(first_end + k - 1, trajectory.num_segments)
    inner_knots = np.arange(first_end, end)
    T = np.diff(np.concatenate([[t_now], knots[inner_knots], [knots[end]]]))
    if T[0] < 1e-3:
        return OptimizationResult(False, "t_now is at the end of the trajectory", None, None, {})
    head = np.stack([trajectory.evaluate([t_now], j)[0] for j in range(NSTATE)])
    tail = derivatives_at_end(trajectory.coeffs[end - 1:end], trajectory.durations[end - 1:end], NSTATE - 1)[0]
    q = trajectory.knot_states(0)[inner_knots]
    res = solve_and_repair(head, tail, q, T, edf, footprint,
                           dataclasses.replace(cfg, nto_max_iterations=cfg.nto_window_max_iterations,
                                               nto_f_rel_tol=cfg.nto_window_f_rel_tol))
    res.stats.update(t_offset=t_now, window_segments=len(T), window_feasible=res.ok)
    if res.trajectory is not None and end < trajectory.num_segments:
        if trajectory.coeffs.shape[1] > NCOEF:
            raise ValueError(f"cannot splice a window into a trajectory of order {trajectory.order} > {NCOEF - 1}")
        # a lower-order rest (e.g. the cubic search trajectory) is padded to 7th order
        rest = PiecewisePolynomial(trajectory.durations[end:], trajectory.coeffs[end:])
        res.trajectory = concat(res.trajectory, rest)
        # what is handed out is the spliced trajectory: check all of it (the map may have changed beyond
        # the window too), so the planner knows when only a global replan helps
        rep = check_trajectory(res.trajectory, edf, footprint, cfg, start_state=head)
        res.feasibility = rep
        res.stats.update(duration_s=rep.duration_s, max_ellipse=rep.max_ellipse, min_clearance_m=rep.min_clearance_m,
                         max_lateral_velocity=rep.max_lateral_velocity)
        if res.ok and not rep.ok:
            res.ok = False
            res.reason = f"window optimized, but the trajectory after it fails the feasibility check: {rep.summary()}"
    res.stats["optimize_ms"] = (time.perf_counter() - t0) * 1e3
    return res
