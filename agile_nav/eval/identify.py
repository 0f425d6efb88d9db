"""Identify the robot's own motion envelope: drive it through the controller in the in-process harness
over body-frame velocity directions, speeds and yaw rates, then fit the planner's velocity ellipse
(Eq. 7), its ripple margin, the yaw-rate envelope and the safety constraint h_s (Sec. II-D-2).

    identify --out overlay.yaml [--cache identify.json] [--plot envelope.png] [--directions 16]
        [--speeds 0.25 0.5 ...] [--yaw-rates 0 1 2 ...] [--seeds 0 1] [--torque-limit 33.5] [--fit-only]

What is measured is what the robot *can* do, not what it is allowed to: every trial runs with the
controller's command limits lifted (`LIFTED_LIMITS`: the cmd_vel ellipse reference.v_max_x/v_max_y and
reference.w_max set far beyond reach, the velocity safety constraint off in the MPC and the cmd_vel
clamp). The acceleration ramps, the MPC's torque-aware force bounds and the gait choice (auto: the
controller picks trot or flying trot) stay as they are.

Per trial (a constant body twist, held; the seed drives the sensor noise of the sim and so the
estimator): fell, tracking error of the gait-cycle mean and of the raw twist, in-stride ripple (raw
minus gait-cycle mean, p99 per body axis), torque margin (1 - p99 of the largest |joint torque| / limit)
and the gait used. A speed is tracked *safely* when every seed passes `SafeThresholds`. Along each line
(direction, yaw rate) speeds are tried in ascending order until `stop_after_unsafe` unsafe speeds in a
row; the line's safe speed is the last speed before the first unsafe one ("censored" when the grid's top
speed was still safe). Trials are cached in a JSON file keyed by trial and robot setup: an interrupted
run resumes where it stopped.

Fits (`fit`): v_mx, v_my by least squares of the ellipse's radius to the per-direction safe speeds,
then shrunk inside all of them ("inscribed", the default: the least-squares ellipse of our A1-class
model, 2.33 x 1.43 m/s, lay up to 0.35 m/s beyond a measured safe speed, and a clutter mission planned
with it fell at 1.41 m/s sideways; "ls" keeps it); nto_ellipse_margin from the measured p99 in-stride
ripple at those speeds, in ellipse units, less the optimizer's constraint margin; the yaw envelope is
the safe speed per yaw rate along `yaw_directions`; h_s with l1 = 1 through the forward line's boundary
points (inscribed by default: it allows no speed measured unsafe; least squares also reported);
nto_w_max and reference.w_max the highest yaw rate safe on the spot, but no more than h_s allows at
rest: a planner turning faster than the controller's safety constraint lets it is tracked by neither.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import sys
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from agile_nav.ellipse import PAPER_V_MX, PAPER_V_MY

# the command limits lifted for identification (ControllerConfig overrides)
LIFTED_LIMITS = {"reference.v_max_x": 100.0, "reference.v_max_y": 100.0, "reference.w_max": 100.0,
                 "safety.enabled": False}


@dataclass
class SafeThresholds:
    """When a trial counts as tracked safely (all must hold)."""
    max_track_err: float = 0.15       # planar RMSE of the gait-cycle mean twist, m/s: at most this ...
    max_track_err_rel: float = 0.10   # ... or this fraction of the commanded speed, whichever is larger
    max_yaw_err: float = 0.25         # yaw-rate RMSE of the gait-cycle mean, rad/s: at most this ...
    max_yaw_err_rel: float = 0.10     # ... or this fraction of the commanded yaw rate
    min_torque_margin: float = 0.02   # 1 - p99(max |tau|) / limit: >= this (the motors not saturated 1 % of the time)
    min_height: float = 0.18          # trunk never below this, m (a stumble short of a fall)


@dataclass
class Grid:
    directions: int | list = 16   # body-frame directions: a count, evenly spaced from 0 (forward), or a list of deg
    speeds: list = field(default_factory=lambda: [0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0])
    yaw_rates: list = field(default_factory=lambda: [1.5, 3.0, 4.5, 6.0])  # > 0; 0 is the translational sweep
    yaw_directions: list = field(default_factory=lambda: [0.0, 90.0])            # deg: lines swept at each yaw rate
    seeds: list = field(default_factory=lambda: [0, 1])
    duration: float = 4.0       # s per trial
    settle: float = 2.0         # s excluded at the start (the ramp, the gait switch)
    stop_after_unsafe: int = 1  # unsafe speeds in a row that end a line
    refine: int = 1             # bisection steps between the last safe and the first unsafe speed


@dataclass
class Robot:
    """What is identified: the controller config overrides (names as the node's parameters) and the
    sim's motor torque limit (the controller is told the same limit)."""
    torque_limit: float | None = None
    controller_overrides: dict = field(default_factory=dict)
    state_source: str | None = None   # None: the controller's default (estimator)


def trial_key(setup_hash: str, direction_deg: float, speed: float, yaw_rate: float, seed: int) -> str:
    return f"{setup_hash}|d{direction_deg:.2f}|v{speed:.3f}|w{yaw_rate:.3f}|s{int(seed)}"


def setup_hash(robot: Robot, grid: Grid) -> str:
    """Identifies what changes a trial's outcome: the robot and the trial timing (not the grid's extent)."""
    text = json.dumps({"robot": asdict(robot), "duration": grid.duration, "settle": grid.settle}, sort_keys=True)
    return hashlib.sha1(text.encode()).hexdigest()[:10]


# ---- one trial ----------------------------------------------------------------------------------

def controller_config(robot: Robot):
    from agile_nav.eval.harness import load_controller_config

    overrides = dict(robot.controller_overrides)
    if robot.torque_limit is not None:
        overrides["torque_limit"] = robot.torque_limit
    if robot.state_source is not None:
        overrides["state_source"] = robot.state_source
    overrides.update(LIFTED_LIMITS)
    return load_controller_config(None, overrides)


def run_trial(robot: Robot, direction_deg: float, speed: float, yaw_rate: float, seed: int,
              duration: float, settle: float) -> dict:
    """One closed-loop trial at a constant body twist; the harness's metrics plus ripple, torque margin
    and gait, all of the sim's true motion."""
    from agile_nav.eval.harness import Profile, run
    from agile_nav.geometry import rpy_from_quat, world_to_body_xy

    cfg = controller_config(robot)
    a = math.radians(direction_deg)
    cmd = (speed * math.cos(a), speed * math.sin(a), yaw_rate)
    limit = cfg.torque_limit
    log_t, log_v, log_tau, gaits = [], [], [], {}

    def on_step(sim, ctl, source):
        _, quat, v_world, w_body = sim.base_state()
        yaw = rpy_from_quat(*quat)[2]
        log_t.append(sim.time)
        log_v.append((*world_to_body_xy(v_world[0], v_world[1], yaw), w_body[2]))
        log_tau.append(float(np.max(np.abs(sim.joint_state().tau))))
        if sim.time >= settle:
            name = ctl.gait.gait.name
            gaits[name] = gaits.get(name, 0) + 1

    profile = Profile(f"identify_d{direction_deg:g}_v{speed:g}_w{yaw_rate:g}", duration, lambda t: cmd, settle=settle)
    sim_overrides = {"torque_limit": limit} if robot.torque_limit is not None else None
    m = run(profile, cfg, seed=seed, sim_overrides=sim_overrides, on_step=on_step)
    t, v, tau = np.asarray(log_t), np.asarray(log_v), np.asarray(log_tau)
    window = max(1, int(round(cfg.gait_period / cfg.control_dt)))
    after = t >= settle
    out = {k: m[k] for k in ("fell", "fall_time", "fall_reason", "rmse_lin", "rmse_vx", "rmse_vy", "rmse_wz",
                             "rmse_lin_raw", "rmse_wz_raw", "mean_v", "min_height", "duration_s")}
    out.update(direction_deg=direction_deg, speed=speed, yaw_rate=yaw_rate, seed=seed, command=list(cmd),
               torque_limit=limit, gait=max(gaits, key=gaits.get) if gaits else "none")
    if len(t) > window and np.count_nonzero(after) > window:
        kernel = np.ones(window) / window
        mean = np.column_stack([np.convolve(v[:, i], kernel, mode="same") for i in range(3)])
        inner = after.copy()
        inner[: window // 2] = False
        inner[len(t) - window // 2:] = False
        ripple = np.abs(v - mean)[inner]
        out["ripple_p99"] = [float(x) for x in np.percentile(ripple, 99, axis=0)]
        out["torque_margin"] = float(1.0 - np.percentile(tau[after], 99) / limit)
        out["torque_peak_ratio"] = float(np.max(tau[after]) / limit)
        # raw body twist samples after settling (decimated) for the ellipse ripple margin
        out["raw_v"] = np.round(v[inner][::10], 4).tolist()
    else:  # fell (or too short) before anything could be measured
        out["ripple_p99"] = [float("nan")] * 3
        out["torque_margin"] = float("nan")
        out["torque_peak_ratio"] = float("nan")
        out["raw_v"] = []
    return out


def is_safe(trial: dict, th: SafeThresholds) -> tuple[bool, str]:
    """(safe, reason) of one trial under the thresholds."""
    if trial["fell"]:
        return False, f"fell: {trial['fall_reason']}"
    checks = (
        (trial["rmse_lin"], max(th.max_track_err, th.max_track_err_rel * trial["speed"]), "tracking error"),
        (trial["rmse_wz"], max(th.max_yaw_err, th.max_yaw_err_rel * abs(trial["yaw_rate"])), "yaw-rate error"),
    )
    for value, limit, what in checks:
        if not (value <= limit):
            return False, f"{what} {value:.3f} > {limit:.3f}"
    if not (trial["torque_margin"] >= th.min_torque_margin):
        return False, f"torque margin {trial['torque_margin']:.3f} < {th.min_torque_margin}"
    if not (trial["min_height"] >= th.min_height):
        return False, f"trunk height {trial['min_height']:.3f} < {th.min_height}"
    return True, "safe"


# ---- the sweep ----------------------------------------------------------------------------------

class TrialCache:
    """JSON file {"trials": {key: trial}}, rewritten atomically after a trial when `write_every` s have
    passed since the last write (every closed-loop trial takes longer), and by `flush`."""

    def __init__(self, path: str | None, write_every: float = 2.0):
        self.path = path
        self.write_every = write_every
        self.trials: dict = {}
        self._written = -math.inf
        self._dirty = False
        if path and os.path.exists(path):
            with open(path) as f:
                self.trials = json.load(f).get("trials", {})

    def get(self, key):
        return self.trials.get(key)

    def put(self, key, trial) -> None:
        self.trials[key] = trial
        self._dirty = True
        if time.monotonic() - self._written >= self.write_every:
            self.flush()

    def flush(self) -> None:
        if self.path and self._dirty:
            tmp = self.path + ".tmp"
            with open(tmp, "w") as f:
                json.dump({"trials": self.trials}, f)
            os.replace(tmp, self.path)
        self._dirty = False
        self._written = time.monotonic()


def lines_of(grid: Grid) -> list[tuple[float, float]]:
    """(direction_deg, yaw_rate) of every line the sweep walks up in speed."""
    if isinstance(grid.directions, int):
        directions = [360.0 * i / grid.directions for i in range(grid.directions)]
    else:
        directions = [float(d) % 360.0 for d in grid.directions]
    lines = [(d, 0.0) for d in directions]
    lines += [(float(d), float(w)) for w in grid.yaw_rates for d in grid.yaw_directions]
    return lines


def speeds_of(grid: Grid, yaw_rate: float) -> list[float]:
    speeds = sorted(float(s) for s in grid.speeds if s > 0)
    return ([0.0] if yaw_rate > 0 else []) + speeds  # with a yaw rate, turning on the spot comes first


def identify(robot: Robot | None = None, grid: Grid | None = None, thresholds: SafeThresholds | None = None,
             cache_path: str | None = None, progress=None, trial_fn=None) -> dict:
    """Run (or resume) the sweep; returns {"lines": [...], "trials": [...], "setup": ...}.
    `progress(text)` gets one line per trial; `trial_fn` replaces `run_trial` (tests)."""
    robot, grid, thresholds = robot or Robot(), grid or Grid(), thresholds or SafeThresholds()
    trial_fn = trial_fn or run_trial
    cache = TrialCache(cache_path)
    h = setup_hash(robot, grid)
    lines = lines_of(grid)
    per_line = [(len(speeds_of(grid, w)) + grid.refine) * len(grid.seeds) for _, w in lines]
    bound = sum(per_line)
    results, trials = [], []
    try:
        _sweep(grid, robot, thresholds, cache, h, lines, per_line, bound, progress, trial_fn, results, trials)
    finally:
        cache.flush()
    return {"setup": {"hash": h, "robot": asdict(robot), "grid": asdict(grid), "thresholds": asdict(thresholds),
                      "lifted_limits": LIFTED_LIMITS},
            "lines": results, "trials": trials, "_cache": cache.trials, "_hash": h}


def _sweep(grid, robot, thresholds, cache, h, lines, per_line, bound, progress, trial_fn, results, trials):
    done, ran, t0 = 0, 0, time.perf_counter()
    for line_index, (direction, yaw_rate) in enumerate(lines):
        speeds = speeds_of(grid, yaw_rate)
        tried = []

        def speed_safe(speed):
            """All seeds safe at this speed (stops at the first failing seed)."""
            nonlocal done, ran
            for seed in grid.seeds:
                d = direction if speed > 0 else 0.0  # turning on the spot: one trial for every direction
                key = trial_key(h, d, speed, yaw_rate, seed)
                trial = cache.get(key)
                if trial is None:
                    trial = trial_fn(robot, d, speed, yaw_rate, seed, grid.duration, grid.settle)
                    cache.put(key, trial)
                    ran += 1
                done += 1
                ok, why = is_safe(trial, thresholds)
                trials.append({**{k: v for k, v in trial.items() if k != "raw_v"}, "safe": ok, "why": why})
                if progress is not None:
                    el = time.perf_counter() - t0
                    eta = el / ran * max(0, bound - done) if ran else 0.0
                    progress(f"[{done:4d}/<={bound}] dir {direction:6.1f} deg  v {speed:4.2f}  w {yaw_rate:4.2f}  "
                             f"seed {seed}: {why} (rmse {trial['rmse_lin']:.3f}, gait {trial['gait']})  "
                             f"elapsed {el / 60:5.1f} min, at most {eta / 60:5.1f} min left")
                if not ok:
                    tried.append((speed, False))
                    return False, why
            tried.append((speed, True))
            return True, "safe"

        safe_speed, first_unsafe, unsafe_run, reason = None, None, 0, ""
        for speed in speeds:
            safe, why = speed_safe(speed)
            if safe:
                unsafe_run = 0
                if first_unsafe is None:
                    safe_speed = speed
            else:
                unsafe_run += 1
                if first_unsafe is None:
                    first_unsafe, reason = speed, why
                if unsafe_run >= grid.stop_after_unsafe:
                    break
        # bisection between the last safe and the first unsafe speed
        lo = safe_speed if safe_speed is not None else 0.0
        for _ in range(grid.refine if first_unsafe is not None and (safe_speed is not None or yaw_rate == 0) else 0):
            mid = round(0.5 * (lo + first_unsafe), 3)
            if mid <= lo or mid >= first_unsafe:
                break
            safe, why = speed_safe(mid)
            if safe:
                lo = safe_speed = mid
            else:
                first_unsafe, reason = mid, why
        done = sum(per_line[:line_index + 1])  # what the early stop skipped counts as done
        results.append({"direction_deg": direction, "yaw_rate": yaw_rate,
                        "safe_speed": safe_speed,             # None: not even the lowest speed was safe
                        "first_unsafe": first_unsafe, "censored": first_unsafe is None,
                        "reason": reason, "tried": tried})


# ---- fits ---------------------------------------------------------------------------------------

def ellipse_radius(theta, v_mx, v_my):
    """Distance from the centre to the ellipse along body direction theta."""
    c, s = np.cos(theta), np.sin(theta)
    return 1.0 / np.sqrt((c / v_mx) ** 2 + (s / v_my) ** 2)


def fit_ellipse(theta, r) -> dict:
    """Least squares of the ellipse radius to the speeds r at directions theta (rad): the linear fit of
    r^2 (cos^2 / a^2 + sin^2 / b^2) = 1 starts a nonlinear fit of the radius itself."""
    from scipy.optimize import least_squares

    theta, r = np.asarray(theta, float), np.asarray(r, float)
    if len(r) < 2:
        raise ValueError("the ellipse fit needs at least 2 directions")
    A = np.column_stack([(r * np.cos(theta)) ** 2, (r * np.sin(theta)) ** 2])
    p, *_ = np.linalg.lstsq(A, np.ones(len(r)), rcond=None)
    a0 = 1.0 / math.sqrt(p[0]) if p[0] > 0 else float(np.max(r))
    b0 = 1.0 / math.sqrt(p[1]) if p[1] > 0 else float(np.max(r))
    sol = least_squares(lambda x: ellipse_radius(theta, *np.exp(x)) - r, np.log([a0, b0]))
    v_mx, v_my = (float(x) for x in np.exp(sol.x))
    res = ellipse_radius(theta, v_mx, v_my) - r
    inscribed = float(np.min(r / ellipse_radius(theta, v_mx, v_my)))
    return {"v_mx": v_mx, "v_my": v_my, "rms_residual": float(np.sqrt(np.mean(res ** 2))),
            "max_over": float(np.max(res)), "inscribed_scale": inscribed}


def fit_safety_constraint(v, w, mode: str = "inscribed", w_spin: float | None = None) -> dict:
    """h_s = l1 |v|^2 + ltheta w^2 - h_th from the boundary points (v_i, w_i) of the safe set, with l1 = 1
    (h_s's scale is free). mode "ls": least squares of v_i^2 = h_th - ltheta w_i^2 (through the middle of
    the points: it allows more than was measured safe where the boundary is not of this form);
    "inscribed": of the sets {h_s <= 0} that allow no speed above any v_i at its w_i, the one of largest
    area in the (|v|, w) plane (h_th / sqrt(ltheta)), found over h_th in (0, max v_i^2], and that turns on
    the spot no faster than `w_spin` (the highest yaw rate measured safe there) when given."""
    v, w = np.asarray(v, float), np.asarray(w, float)
    if len(v) < 2 or np.ptp(w) == 0:
        raise ValueError("the h_s fit needs boundary points at 2 or more yaw rates")
    A = np.column_stack([np.ones(len(v)), -w ** 2])
    (h_th, ltheta), *_ = np.linalg.lstsq(A, v ** 2, rcond=None)
    if not (h_th > 0 and ltheta > 0):  # degenerate: through the extremes instead
        h_th = float(np.max(v) ** 2)
        ltheta = h_th / float(np.max(w) ** 2)
    if mode == "inscribed":
        turning = w > 0
        wall = v[~turning].min() ** 2 if np.any(~turning) else np.inf  # no speed above the w = 0 point
        best = None
        for th in np.linspace(1e-3, min(wall, float(np.max(v) ** 2 + np.max(w) ** 2)), 2000):
            lt = float(np.max((th - v[turning] ** 2) / w[turning] ** 2))
            if w_spin is not None and w_spin > 0:
                lt = max(lt, th / w_spin ** 2)
            lt = max(lt, 1e-6)
            area = th / math.sqrt(lt)
            if best is None or area > best[0]:
                best = (area, th, lt)
        _, h_th, ltheta = best
    elif mode != "ls":
        raise ValueError(f"h_s fit mode must be ls or inscribed, not {mode!r}")
    res = np.sqrt(np.maximum(h_th - ltheta * w ** 2, 0.0)) - v
    return {"l1": 1.0, "ltheta": float(ltheta), "threshold": float(h_th), "mode": mode,
            "rms_speed_residual": float(np.sqrt(np.mean(res ** 2))), "max_speed_over": float(np.max(res))}


def ripple_margin(raw_v_by_direction: dict, v_mx: float, v_my: float, quantile: float = 99.0) -> dict:
    """In ellipse units: how far the raw (in-stride) body velocity rises above its commanded level at
    the highest safe speed of each direction. `raw_v_by_direction`: {deg: (command (vx, vy), raw (n, 2))}.
    Returns the worst direction's p<quantile> excess of sqrt(ellipse value) and the per-direction values."""
    excess = {}
    for d, (cmd, raw) in raw_v_by_direction.items():
        raw = np.asarray(raw, float)
        if raw.size == 0:
            continue
        level = math.sqrt((cmd[0] / v_mx) ** 2 + (cmd[1] / v_my) ** 2)
        rho = np.sqrt((raw[:, 0] / v_mx) ** 2 + (raw[:, 1] / v_my) ** 2)
        excess[d] = float(np.percentile(rho, quantile) - level)
    return {"ripple": max(excess.values()) if excess else float("nan"), "per_direction": excess}


def fit(result: dict, constraint_margin: float = 0.03, ripple_quantile: float = 99.0,
        ellipse_fit: str = "inscribed", safety_fit: str = "inscribed") -> dict:
    """The planner's and controller's parameters from an `identify` result (see module doc)."""
    lines = result["lines"]
    trans = [ln for ln in lines if ln["yaw_rate"] == 0.0]
    usable = [ln for ln in trans if ln["safe_speed"] is not None]
    bounded = [ln for ln in usable if not ln["censored"]]
    use = bounded if len(bounded) >= 2 else usable  # censored directions only when nothing else is left
    out: dict = {"directions_without_safe_speed": [ln["direction_deg"] for ln in trans if ln["safe_speed"] is None],
                 "directions_censored": [ln["direction_deg"] for ln in trans if ln["censored"]]}
    theta = np.radians([ln["direction_deg"] for ln in use])
    r = np.array([ln["safe_speed"] for ln in use])
    el = fit_ellipse(theta, r)
    if ellipse_fit == "inscribed":
        el["v_mx"] *= el["inscribed_scale"]
        el["v_my"] *= el["inscribed_scale"]
    out["ellipse"] = {**el, "fit": ellipse_fit}
    # ripple at the highest safe speed of each direction (the raw twist of all its seeds' trials)
    cache, h = result["_cache"], result["_hash"]
    seeds = result["setup"]["grid"]["seeds"]
    raw_by_dir = {}
    for ln in usable:
        d, s = ln["direction_deg"], ln["safe_speed"]
        raws = [cache[trial_key(h, d, s, 0.0, seed)]["raw_v"] for seed in seeds
                if trial_key(h, d, s, 0.0, seed) in cache]
        raw = np.concatenate([np.asarray(x, float)[:, :2] for x in raws if len(x)]) if raws else np.zeros((0, 2))
        a = math.radians(d)
        raw_by_dir[d] = ((s * math.cos(a), s * math.sin(a)), raw)
    rip = ripple_margin(raw_by_dir, el["v_mx"], el["v_my"], ripple_quantile)
    # the planner keeps plans inside (1 - constraint_margin - ellipse_margin) of the axes; the raw twist
    # then peaks at about that plus the ripple: <= 1 when ellipse_margin >= ripple - constraint_margin
    out["ripple"] = rip
    out["nto_ellipse_margin"] = float(min(0.45 - constraint_margin, max(0.0, rip["ripple"] - constraint_margin)))
    # yaw-rate envelope: per yaw direction, the safe speed at each yaw rate (0 from the translational sweep)
    envelope = {}
    for d in result["setup"]["grid"]["yaw_directions"]:
        pts = []
        for ln in lines:
            if abs(ln["direction_deg"] - d) < 1e-6:
                pts.append({"yaw_rate": ln["yaw_rate"], "safe_speed": ln["safe_speed"], "censored": ln["censored"]})
        envelope[str(float(d))] = sorted(pts, key=lambda p: p["yaw_rate"])
    out["yaw_envelope"] = envelope
    # the highest yaw rate tracked safely turning on the spot (speed 0)
    spin = [ln["yaw_rate"] for ln in lines if ln["yaw_rate"] > 0 and ln["safe_speed"] is not None]
    out["w_max_spin"] = float(max(spin)) if spin else float("nan")
    out["w_max_spin_censored"] = bool(spin) and max(spin) >= max(result["setup"]["grid"]["yaw_rates"])
    # h_s through the forward line's boundary: (safe speed, yaw rate) where a higher speed failed, and
    # (0, the last yaw rate that could still turn on the spot) when a higher one could not
    yaw_dirs = result["setup"]["grid"]["yaw_directions"]
    forward = min(yaw_dirs, key=lambda d: abs((d + 180.0) % 360.0 - 180.0)) if yaw_dirs else None
    fwd = envelope.get(str(float(forward)), []) if forward is not None else []
    v_pts = [p["safe_speed"] for p in fwd if p["safe_speed"] is not None and not p["censored"]]
    w_pts = [p["yaw_rate"] for p in fwd if p["safe_speed"] is not None and not p["censored"]]
    if any(p["safe_speed"] is None for p in fwd):
        last_spin = max((p["yaw_rate"] for p in fwd if p["safe_speed"] is not None), default=None)
        if last_spin is not None and last_spin not in w_pts:
            v_pts.append(0.0)
            w_pts.append(last_spin)
    try:
        spin = max((p["yaw_rate"] for p in fwd if p["safe_speed"] is not None), default=None)
        out["safety"] = {**fit_safety_constraint(v_pts, w_pts, safety_fit, spin), "points": list(zip(v_pts, w_pts))}
        if safety_fit != "ls":
            out["safety_ls"] = fit_safety_constraint(v_pts, w_pts, "ls")
    except ValueError as e:
        out["safety"] = {"error": str(e), "points": list(zip(v_pts, w_pts))}
    out["w_max"] = out["w_max_spin"]
    if "error" not in out["safety"] and math.isfinite(out["w_max"]):
        out["w_max"] = min(out["w_max"], float(_hs_yaw_limit(0.0, out["safety"])))
    return out


def overlay(fitted: dict) -> dict:
    """The parameter overlay: planner and controller ros__parameters."""
    el = fitted["ellipse"]
    planner = {"nto_v_mx": round(el["v_mx"], 3), "nto_v_my": round(el["v_my"], 3),
               "nto_ellipse_margin": round(fitted["nto_ellipse_margin"], 3)}
    controller = {"reference": {"v_max_x": round(el["v_mx"], 3), "v_max_y": round(el["v_my"], 3)}}
    w_max = fitted.get("w_max", fitted["w_max_spin"])
    if math.isfinite(w_max):
        planner["nto_w_max"] = round(w_max, 3)
        controller["reference"]["w_max"] = round(w_max, 3)
    if "error" not in fitted["safety"]:
        s = fitted["safety"]
        controller["safety"] = {"l1": round(s["l1"], 4), "ltheta": round(s["ltheta"], 4),
                                "threshold": round(s["threshold"], 4)}
    return {"planner": {"ros__parameters": planner}, "controller": {"ros__parameters": controller}}


def write_overlay(path: str, fitted: dict, setup: dict) -> None:
    import yaml

    head = ("# Identified by `identify` (agile_nav/eval/identify.py) from closed-loop trials of the controller\n"
            f"# (setup {setup['hash']}: robot {json.dumps(setup['robot'])}).\n"
            f"# ellipse: least squares on per-direction safe speeds (rms residual "
            f"{fitted['ellipse']['rms_residual']:.3f} m/s, "
            f"inscribed scale {fitted['ellipse']['inscribed_scale']:.3f}), "
            + ("shrunk inside every measured safe speed" if fitted["ellipse"]["fit"] == "inscribed" else "as fitted")
            + ";\n"
            f"# ellipse margin = measured p99 ripple {fitted['ripple']['ripple']:.3f} - constraint margin.\n"
            + (f"# h_s: {fitted['safety'].get('mode')} fit through {fitted['safety'].get('points')} "
               "(|v| m/s, w rad/s).\n"
               if "error" not in fitted["safety"] else f"# h_s not fitted: {fitted['safety']['error']}\n")
            + (f"# w_max: {fitted.get('w_max', fitted['w_max_spin']):.3f} rad/s = min(highest yaw rate safe on the spot "
               f"{fitted['w_max_spin']:g}" + (" (the grid's top: a lower bound)" if fitted.get("w_max_spin_censored") else "")
               + ", what h_s allows at rest).\n"))
    with open(path, "w") as f:
        f.write(head)
        yaml.safe_dump(overlay(fitted), f, sort_keys=False)


# ---- plot ---------------------------------------------------------------------------------------

def _hs_yaw_limit(v, s):
    """The yaw rate where h_s reaches 0 at planar speed v (NaN beyond the speed limit)."""
    rest = s["threshold"] - s["l1"] * np.asarray(v) ** 2
    return np.where(rest >= 0, np.sqrt(np.maximum(rest, 0.0) / s["ltheta"]), np.nan)


def measured_safe_speed(lines: list[dict], direction_rad) -> np.ndarray:
    """The measured safe speed (yaw rate 0) in each body-frame direction, linear between the measured
    directions (circular); NaN when no direction has one."""
    pts = sorted((ln["direction_deg"] % 360.0, ln["safe_speed"]) for ln in lines
                 if ln["yaw_rate"] == 0.0 and ln["safe_speed"] is not None)
    d = np.degrees(np.asarray(direction_rad, float)) % 360.0
    if not pts:
        return np.full(d.shape, np.nan)
    a, r = np.array(pts).T
    return np.interp(d, np.r_[a - 360.0, a, a + 360.0], np.r_[r, r, r])


def driven_against_envelope(lines: list[dict], twist: np.ndarray) -> dict:
    """How a mission's driven body twists (N, 3: v_Bx, v_By, w_Bz) sit in the measured envelope:
    planar speed over the measured safe speed in its direction (translation only, so turning samples
    are judged generously)."""
    twist = np.asarray(twist, float).reshape(-1, 3)
    speed = np.hypot(twist[:, 0], twist[:, 1])
    moving = speed > 0.05
    if not moving.any():
        return {"samples": 0, "beyond_fraction": 0.0, "max_ratio": 0.0}
    ratio = speed[moving] / measured_safe_speed(lines, np.arctan2(twist[moving, 1], twist[moving, 0]))
    return {"samples": int(moving.sum()), "beyond_fraction": float(np.mean(ratio > 1.0)),
            "max_ratio": float(np.nanmax(ratio)), "p99_ratio": float(np.nanpercentile(ratio, 99))}


def plot(result: dict, fitted: dict, path: str, current_safety: dict | None = None,
         driven: np.ndarray | None = None) -> None:
    """The polar envelope and the yaw envelope; with `driven` (N, 3 body twists of a mission), those
    too, as the report draws them."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(12, 5.5))
    ax = fig.add_subplot(1, 2, 1, projection="polar")
    th = np.linspace(0, 2 * np.pi, 361)
    trans = [ln for ln in result["lines"] if ln["yaw_rate"] == 0.0]
    for censored, marker, label in ((False, "o", "measured safe speed"),
                                    (True, "^", "safe at the grid's top (censored)")):
        pts = [ln for ln in trans if ln["safe_speed"] is not None and ln["censored"] == censored]
        if pts:
            ax.plot(np.radians([p["direction_deg"] for p in pts]), [p["safe_speed"] for p in pts], marker,
                    color="k", label=label, ms=6, mfc="none" if censored else "k")
    unsafe = [ln for ln in trans if ln["first_unsafe"] is not None]
    if unsafe:
        ax.plot(np.radians([p["direction_deg"] for p in unsafe]), [p["first_unsafe"] for p in unsafe], "x",
                color="tab:red", label="first unsafe speed")
    el = fitted["ellipse"]
    ax.plot(th, ellipse_radius(th, el["v_mx"], el["v_my"]), color="tab:blue",
            label=f"fitted ellipse {el['v_mx']:.2f} / {el['v_my']:.2f} m/s")
    s = 1.0 - 0.03 - fitted["nto_ellipse_margin"]
    ax.plot(th, s * ellipse_radius(th, el["v_mx"], el["v_my"]), "--", color="tab:blue", lw=1,
            label=f"planned bound ({s:.2f} of the axes)")
    ax.plot(th, ellipse_radius(th, PAPER_V_MX, PAPER_V_MY), color="tab:gray", ls=":",
            label=f"paper {PAPER_V_MX} / {PAPER_V_MY} m/s")
    if driven is not None and len(driven):
        dv = np.asarray(driven, float)
        ax.plot(np.arctan2(dv[:, 1], dv[:, 0]), np.hypot(dv[:, 0], dv[:, 1]), ".", ms=1.5, alpha=0.3,
                color="tab:green", label="driven (mission)")
    ax.set_title("safe body-frame speed per direction (0 deg = forward)")
    ax.legend(loc="lower left", bbox_to_anchor=(-0.15, -0.22), fontsize=8)

    ax2 = fig.add_subplot(1, 2, 2)
    for d, pts in fitted["yaw_envelope"].items():
        ok = [p for p in pts if p["safe_speed"] is not None]
        ax2.plot([p["safe_speed"] for p in ok], [p["yaw_rate"] for p in ok], "o-",
                 label=f"measured, direction {float(d):g} deg")
    v = np.linspace(0, max(3.0, el["v_mx"]), 200)
    sf = fitted["safety"]
    if "error" not in sf:
        w = _hs_yaw_limit(v, sf)
        ax2.plot(v, w, color="tab:blue", label=f"fitted h_s ({sf['mode']}): l1 {sf['l1']:.2f}, "
                                                f"l_th {sf['ltheta']:.3f}, "
                                                f"h_th {sf['threshold']:.2f}")
    if "safety_ls" in fitted:
        sl = fitted["safety_ls"]
        w = _hs_yaw_limit(v, sl)
        ax2.plot(v, w, color="tab:blue", ls="--", lw=1, label=f"least-squares h_s: l_th {sl['ltheta']:.3f}, "
                                                             f"h_th {sl['threshold']:.2f}")
    if current_safety:
        c = current_safety
        w = _hs_yaw_limit(v, c)
        ax2.plot(v, w, color="tab:gray", ls=":", label=f"configured h_s ({c['l1']}, {c['ltheta']}, {c['threshold']})")
    if driven is not None and len(driven):
        ax2.plot(np.hypot(dv[:, 0], dv[:, 1]), np.abs(dv[:, 2]), ".", ms=1.5, alpha=0.3, color="tab:green",
                 label="driven (mission)")
    ax2.set_xlabel("planar speed [m/s]")
    ax2.set_ylabel("yaw rate [rad/s]")
    ax2.set_title("yaw-rate envelope: highest safe speed at each yaw rate")
    ax2.grid(True, alpha=0.3)
    ax2.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ---- CLI ----------------------------------------------------------------------------------------

def _summary(result: dict, fitted: dict) -> dict:
    """What --summary writes: also what `report --envelope` reads (setup, lines, fit)."""
    return {"setup": result["setup"], "lines": result["lines"], "fit": fitted, "overlay": overlay(fitted),
            "trials": result["trials"]}


def main(argv=None) -> int:
    g, t = Grid(), SafeThresholds()
    ap = argparse.ArgumentParser(prog="identify", description=" ".join(__doc__.split("\n\n")[0].split()))
    ap.add_argument("--out", help="parameter overlay YAML to write (planner and controller ros__parameters)")
    ap.add_argument("--cache", default="identify_trials.json", help="trial cache (resumable), JSON")
    ap.add_argument("--summary", help="lines, fit and every trial's metrics, JSON")
    ap.add_argument("--plot", help="polar envelope + yaw envelope PNG")
    ap.add_argument("--directions", type=int, default=g.directions)
    ap.add_argument("--speeds", type=float, nargs="+", default=g.speeds)
    ap.add_argument("--yaw-rates", type=float, nargs="*", default=g.yaw_rates)
    ap.add_argument("--yaw-directions", type=float, nargs="*", default=g.yaw_directions)
    ap.add_argument("--seeds", type=int, nargs="+", default=g.seeds)
    ap.add_argument("--duration", type=float, default=g.duration)
    ap.add_argument("--settle", type=float, default=g.settle)
    ap.add_argument("--stop-after-unsafe", type=int, default=g.stop_after_unsafe)
    ap.add_argument("--refine", type=int, default=g.refine, help="bisection steps per line")
    ap.add_argument("--torque-limit", type=float, default=None, help="motor torque limit of sim and controller [N m]")
    ap.add_argument("--state-source", choices=["estimator", "ground_truth"], default=None)
    ap.add_argument("--set", nargs="*", help="controller overrides name=value (as the harness's --set)")
    for name, val in asdict(t).items():
        ap.add_argument("--" + name.replace("_", "-"), type=float, default=val, help="safety threshold")
    ap.add_argument("--ellipse-fit", choices=["inscribed", "ls"], default="inscribed",
                    help="inscribed: the least-squares ellipse shrunk inside every measured safe speed; ls: as fitted")
    ap.add_argument("--safety-fit", choices=["inscribed", "ls"], default="inscribed",
                    help="h_s: inscribed (allows nothing measured unsafe) or ls (least squares)")
    ap.add_argument("--fit-only", action="store_true", help="no new trials: fit what the cache holds")
    ap.add_argument("--quiet", action="store_true")
    a = ap.parse_args(argv)
    from agile_nav.eval.harness import _parse_set

    robot = Robot(a.torque_limit, _parse_set(a.set), a.state_source)
    grid = Grid(a.directions, a.speeds, a.yaw_rates, a.yaw_directions, a.seeds, a.duration, a.settle,
                a.stop_after_unsafe, a.refine)
    thresholds = SafeThresholds(**{k: getattr(a, k) for k in asdict(t)})

    def progress(text):
        if not a.quiet:
            print("\r" + text[:160].ljust(160), end="", file=sys.stderr, flush=True)

    def missing(*args):
        raise LookupError("trial not in the cache (--fit-only)")

    try:
        result = identify(robot, grid, thresholds, a.cache, progress, trial_fn=missing if a.fit_only else None)
    except LookupError as e:
        print(f"\nidentify: {e}", file=sys.stderr)
        return 2
    if not a.quiet:
        print(file=sys.stderr)
    fitted = fit(result, ellipse_fit=a.ellipse_fit, safety_fit=a.safety_fit)
    cfg = controller_config(Robot())
    current = {"l1": cfg.safety.l1, "ltheta": cfg.safety.ltheta, "threshold": cfg.safety.threshold}
    if a.out:
        write_overlay(a.out, fitted, result["setup"])
    if a.summary:
        with open(a.summary, "w") as f:
            json.dump(_summary(result, fitted), f, indent=1)
    if a.plot:
        plot(result, fitted, a.plot, current)
    for ln in result["lines"]:
        s = "none" if ln["safe_speed"] is None else f"{ln['safe_speed']:.2f}" + ("+" if ln["censored"] else "")
        print(f"dir {ln['direction_deg']:6.1f} deg  yaw {ln['yaw_rate']:4.2f} rad/s: safe speed {s} m/s  "
              f"{ln['reason']}")
    print(json.dumps(overlay(fitted), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
