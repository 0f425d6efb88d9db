"""ROS-free closed loop: `Simulator` + `Controller`, driven by a command profile, writing metrics.

    python -m agile_nav.eval.harness --profile forward --out metrics.json [--duration 15] [--seed 0]
        [--set safety.mpc_constraint=false safety.clamp_cmd_vel=false reference.v_max_x=2.0 ...]

Metrics: velocity tracking RMSE after settling (of the gait-cycle mean of the body twist, which is what a
velocity command asks for, and of the raw twist), falls, foot slip of feet in contact, MPC/WBC solve
times (p50/p95), real-time factor. Tests, benchmarks and the safety demo all use `run()`.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import cumulative_trapezoid

from agile_nav.control.controller import Controller, ControllerConfig
from agile_nav.control.state import make_state_source
from agile_nav.geometry import angle_diff, rpy_from_quat, world_to_body_xy
from agile_nav.robot import model as robot


@dataclass
class Profile:
    """Body twist command as a function of time (None = no command), plus optional events."""

    name: str
    duration: float
    command: callable
    gait_mode: str = "auto"
    push: tuple | None = None          # (t_start, duration, force xyz world)
    settle: float = 3.0                # s after each command change excluded from the RMSE
    changes: list = field(default_factory=list)
    world: str = "open"
    start: tuple = (0.0, 0.0, 0.0)
    trajectory: dict | None = None     # plan JSON 'trajectory' (t, x, y, yaw, vx, vy, wz), sent from t_traj
    t_traj: float = 0.5
    goal: tuple | None = None


def plan_profile(world_name: str = "doorway", settle: float = 3.0) -> Profile:
    """Follow the planner's trajectory (search + optimizer, `plan_on_map`) from the world's start to its goal."""
    from agile_nav.planning.cli import load_params, plan_on_map
    from agile_nav.gridmap import GridMap
    from agile_nav.sim.world import World

    w = World.load(world_name)
    occ, origin = w.rasterize(0.05)
    out = plan_on_map(GridMap(occ.astype(bool), 0.05, origin), w.start, w.goal, load_params())
    if not out["ok"]:
        raise RuntimeError(f"no plan on {world_name}: {out['reason']}")
    tr = out["trajectory"]
    return Profile(f"plan_{world_name}", 0.5 + tr["t"][-1] + settle, _const(None), settle=1e9, world=world_name,
                   start=tuple(w.start), trajectory=tr, goal=tuple(w.goal))


def arc_profile(name: str, body_twist=(0.0, 1.04, 1.75), hold: float = 3.0, ramp: float = 1.0,
                dt: float = 0.01) -> Profile:
    """A trajectory at a constant body twist (smoothstep ramps in and out): an arc. The default is a
    little harder than any corner the planner allows: 1.04 m/s sideways (its ellipse bound is 0.84 of
    Eq. 7's axes with the optimizer's margins: 1.01 m/s) while turning at 1.75 rad/s, as in the doorway."""
    vbx, vby, w = body_twist
    T = 2 * ramp + hold
    t = np.arange(0.0, T + dt / 2, dt)
    sc = np.clip(np.minimum(t / ramp, (T - t) / ramp), 0.0, 1.0)
    sc = sc * sc * (3 - 2 * sc)
    wz = w * sc
    yaw = cumulative_trapezoid(wz, dx=dt, initial=0.0)
    c, s = np.cos(yaw), np.sin(yaw)
    vx, vy = sc * (c * vbx - s * vby), sc * (s * vbx + c * vby)
    x, y = cumulative_trapezoid(vx, dx=dt, initial=0.0), cumulative_trapezoid(vy, dx=dt, initial=0.0)
    tr = {k: v.tolist() for k, v in dict(t=t, x=x, y=y, yaw=yaw, vx=vx, vy=vy, wz=wz).items()}
    return Profile(name, 0.5 + T + 1.0, _const(None), settle=1e9, trajectory=tr)


def _const(v):
    return lambda t: v


def random_commands(duration, seed, v_max_x, v_max_y, w_max, hold=(2.0, 5.0)):
    """Piecewise-constant commands sampled uniformly inside the velocity ellipse (seeded)."""
    rng = np.random.default_rng(seed)
    times, cmds = [0.0], []
    t = 0.0
    while t < duration:
        r = np.sqrt(rng.uniform()) * 0.95
        a = rng.uniform(0, 2 * np.pi)
        cmds.append((r * v_max_x * np.cos(a), r * v_max_y * np.sin(a), rng.uniform(-0.8, 0.8) * w_max))
        t += rng.uniform(*hold)
        times.append(t)
    times = np.array(times)

    def command(tt):
        return cmds[min(int(np.searchsorted(times, tt, side="right") - 1), len(cmds) - 1)]

    return command, list(times[1:-1])


def make_profile(name: str, duration: float | None = None, seed: int = 0,
                 cfg: ControllerConfig | None = None) -> Profile:
    cfg = cfg or ControllerConfig()
    d = duration
    if name == "stand":
        return Profile(name, d or 10.0, _const(None), settle=1.0)
    if name == "trot_in_place":
        return Profile(name, d or 30.0, _const((0.0, 0.0, 0.0)), gait_mode="walk", settle=1.0)
    fixed = {"forward": (1.0, 0.0, 0.0), "lateral": (0.0, 0.5, 0.0), "yaw": (0.0, 0.0, 1.0),
             "forward_yaw": (1.0, 0.0, 1.0), "fast": (1.5, 0.0, 0.0), "high_speed_yaw": (1.5, 0.0, 2.0)}
    if name in fixed:
        return Profile(name, d or 15.0, _const(fixed[name]))
    if name == "push":
        return Profile(name, d or 8.0, _const((0.5, 0.0, 0.0)), push=(4.0, 0.1, (0.0, 60.0, 0.0)))
    if name == "random":
        dur = d or 120.0
        ref = cfg.reference
        cmd, changes = random_commands(dur, seed, ref.v_max_x, ref.v_max_y, ref.w_max)
        return Profile(name, dur, cmd, settle=2.0, changes=changes)
    if name.startswith("plan_"):
        return plan_profile(name[len("plan_"):])
    if name == "sideways_turn":
        return arc_profile(name)
    if name == "ramp":
        dur = d or 16.0
        return Profile(name, dur, lambda t: (min(2.5, 0.25 * t), 0.0, 0.0), settle=1e9)
    raise ValueError(f"unknown profile {name!r}; known: stand, trot_in_place, forward, lateral, yaw, "
                     "forward_yaw, fast, high_speed_yaw, push, random, ramp, sideways_turn, plan_<world> (e.g. plan_doorway)")


def safety_value_array(v, cfg):
    """h_s of each row (vx, vy, wz) of v with the controller's weights (negative = safe)."""
    h = cfg.safety
    return h.l1 * (v[:, 0] ** 2 + v[:, 1] ** 2) + h.ltheta * v[:, 2] ** 2 - h.threshold


def _max_window_mean(x, n):
    return float(np.max(np.convolve(x, np.ones(n) / n, mode="valid"))) if len(x) > n else float("nan")


def _rmse(err, mask):
    e = err[mask]
    return float(np.sqrt(np.mean(e ** 2))) if len(e) else float("nan")


def run(profile: Profile, cfg: ControllerConfig | None = None, seed: int = 0,
        sim_overrides: dict | None = None, on_step=None) -> dict:
    """Closed loop for profile.duration (stops at a fall); returns the metrics dict (always of the sim's
    true motion). With `cfg.state_source` "estimator" the controller balances on the leg + IMU estimate.
    `on_step(sim, controller, source)`, when given, is called after every step (for benchmarks)."""
    from agile_nav.sim.simulator import SimConfig, Simulator
    from agile_nav.sim.world import World

    cfg = cfg or ControllerConfig()
    # instantaneous lidar scans (none are taken here), 10 rays: the sim costs only its physics
    sim_cfg = SimConfig(seed=seed, lidar_rays=10, lidar_stream=False, **(sim_overrides or {}))
    sim = Simulator(sim_cfg, World.load(profile.world))
    sim.reset(profile.start)
    ctl = Controller(cfg)
    ctl.set_gait_mode(profile.gait_mode)
    options = ({"settings": cfg.estimator, "model": ctl.model, "start": profile.start}
               if cfg.state_source == "estimator" else {})
    source = make_state_source(cfg.state_source, **options)
    command_ellipse = cfg.reference.ellipse  # the controller's cmd_vel limit: the command it is asked to track
    trunk = sim.model.body(robot.BASE_BODY).id
    feet_ids = [sim.model.body(b).id for b in robot.FOOT_BODIES]
    n_steps = int(round(profile.duration / cfg.control_dt))
    log_t, log_h = np.zeros(n_steps), np.zeros(n_steps)
    log_cmd, log_v = np.zeros((n_steps, 3)), np.zeros((n_steps, 3))
    log_xy = np.zeros((n_steps, 2))
    slip_dist = 0.0
    slip_max = 0.0
    prev_feet = sim.data.xpos[feet_ids].copy()
    prev_contact = np.zeros(4, dtype=bool)
    fell_at = None
    wall0 = time.perf_counter()
    k = 0
    for k in range(n_steps):
        t = sim.time
        cmd = profile.command(t)
        if cmd is not None:
            ctl.reference.set_cmd_vel(t, *cmd)
        tr = profile.trajectory
        if tr is not None and t >= profile.t_traj and k % 50 == 0:  # re-sent at 10 Hz, as the planner does
            t0 = profile.t_traj
            ctl.reference.set_trajectory(t, np.asarray(tr["t"]) - tr["t"][0] + t0,
                                         np.column_stack([tr["x"], tr["y"], tr["yaw"]]),
                                         np.column_stack([tr["vx"], tr["vy"], tr["wz"]]))
        if profile.push is not None:
            t0, dur, force = profile.push
            sim.data.xfrc_applied[trunk, :3] = force if t0 <= t < t0 + dur else 0.0
        state = source.from_simulator(sim, ctl.contact_phase())
        out = ctl.update(t, state)
        sim.set_command(out.q_des, out.dq_des, out.tau_ff)
        sim.step()
        if on_step is not None:
            on_step(sim, ctl, source)
        # log
        pos, quat, v_world, w_body = sim.base_state()
        yaw = rpy_from_quat(*quat)[2]
        log_t[k] = t
        c = cmd if cmd is not None else (0.0, 0.0, 0.0)
        vx, vy = command_ellipse.limit(c[0], c[1])
        log_cmd[k] = (vx, vy, np.clip(c[2], -cfg.reference.w_max, cfg.reference.w_max))
        log_v[k] = (*world_to_body_xy(v_world[0], v_world[1], yaw), w_body[2])
        log_h[k] = pos[2]
        log_xy[k] = pos[:2]
        feet = sim.data.xpos[feet_ids]
        contact = sim.foot_contacts()
        both = contact & prev_contact
        if np.any(both):
            d = np.linalg.norm((feet - prev_feet)[both, :2], axis=1)
            slip_dist += float(d.sum())
            slip_max = max(slip_max, float(d.max()) / cfg.control_dt)
        prev_feet, prev_contact = feet.copy(), contact
        if sim.fallen or ctl.fallen:
            fell_at = t
            break
    wall = time.perf_counter() - wall0
    n = k + 1
    log_t, log_cmd, log_v, log_h = log_t[:n], log_cmd[:n], log_v[:n], log_h[:n]
    # settle mask: after the start and after every command change
    mask = log_t >= profile.settle
    for tc in profile.changes:
        mask &= ~((log_t >= tc) & (log_t < tc + profile.settle))
    window = max(1, int(round(ctl.gait.walk.period / cfg.control_dt)))
    kernel = np.ones(window) / window
    v_mean = np.column_stack([np.convolve(log_v[:, i], kernel, mode="same") for i in range(3)])
    edge = np.zeros(n, dtype=bool)
    edge[window // 2: n - window // 2] = True
    m2 = mask & edge
    err = v_mean - log_cmd
    err_raw = log_v - log_cmd
    status = ctl.status()
    h_s = safety_value_array(v_mean, cfg)[edge] if np.any(edge) else np.array([np.nan])
    lin = np.hypot(err[:, 0], err[:, 1])
    metrics = {
        "profile": profile.name, "duration_s": float(log_t[-1] + cfg.control_dt), "seed": seed,
        "fell": fell_at is not None, "fall_time": fell_at, "fall_reason": sim.fall_reason or ctl.fall_reason,
        "rmse_lin": _rmse(lin, m2), "rmse_vx": _rmse(err[:, 0], m2), "rmse_vy": _rmse(err[:, 1], m2),
        "rmse_wz": _rmse(err[:, 2], m2),
        "rmse_lin_raw": _rmse(np.hypot(err_raw[:, 0], err_raw[:, 1]), mask), "rmse_wz_raw": _rmse(err_raw[:, 2], mask),
        "mean_v": [float(x) for x in (v_mean[m2].mean(axis=0) if np.any(m2) else [np.nan] * 3)],
        "max_forward_speed_1s": _max_window_mean(log_v[:, 0], 500),
        "max_forward_speed_2s": _max_window_mean(log_v[:, 0], 1000),
        "max_yaw_rate_1s": max(_max_window_mean(log_v[:, 2], 500), _max_window_mean(-log_v[:, 2], 500)),
        "max_h_s": float(np.max(h_s)),
        "min_height": float(log_h.min()), "mean_height": float(log_h[mask].mean()) if np.any(mask) else float("nan"),
        "foot_slip_m": slip_dist, "foot_slip_max_speed": slip_max,
        "mpc_ms_p50": status["mpc_ms_p50"], "mpc_ms_p95": status["mpc_ms_p95"],
        "wbc_ms_p50": status["wbc_ms_p50"], "wbc_ms_p95": status["wbc_ms_p95"],
        "mpc_failures": status["mpc_failures"], "wbc_failures": status["wbc_failures"],
        "real_time_factor": float((log_t[-1] + cfg.control_dt) / wall),
        "safety_mpc_constraint": cfg.safety.constrains_mpc, "safety_clamp_cmd_vel": cfg.safety.clamps_cmd_vel,
        # control steps run on a plan whose h_s bound (or slack was used), of all steps run
        "safety_active_steps": status["safety_active_steps"],
        "safety_active_fraction": status["safety_active_steps"] / max(status["control_steps"], 1),
        "safety_active_solves": status["safety_active_solves"], "mpc_plans": status["mpc_plans"],
        "collisions": len(sim.collisions),
    }
    if profile.trajectory is not None and ctl.reference.trajectory is not None:
        ref_p, _ = ctl.reference.trajectory.sample(log_t[:n])
        during = log_t[:n] >= profile.t_traj
        dev = np.hypot(*(log_xy[:n] - ref_p[:, :2]).T)
        metrics["max_tracking_error_m"] = float(dev[during].max()) if np.any(during) else float("nan")
        metrics["rms_tracking_error_m"] = float(np.sqrt(np.mean(dev[during] ** 2))) if np.any(during) else float("nan")
        # the planner's ellipse (Eq. 7), of the raw trunk velocity and of its gait-cycle mean
        ellipse = planner_ellipse()
        metrics["ellipse_v_mx"], metrics["ellipse_v_my"] = ellipse.v_mx, ellipse.v_my
        for key, v, sel in (("max_ellipse_raw", log_v, during), ("max_ellipse_mean", v_mean, during & edge)):
            metrics[key] = float(np.max(ellipse.value(v[sel, 0], v[sel, 1]))) if np.any(sel) else float("nan")
    if profile.goal is not None:
        pos, quat = sim.base_state()[:2]
        metrics["goal_error_m"] = float(np.hypot(pos[0] - profile.goal[0], pos[1] - profile.goal[1]))
        metrics["goal_error_yaw"] = float(abs(angle_diff(rpy_from_quat(*quat)[2], profile.goal[2])))
    return metrics


def _parse_set(items):
    out = {}
    for item in items or []:
        key, _, val = item.partition("=")
        try:
            out[key] = json.loads(val)
        except json.JSONDecodeError:
            out[key] = val
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--profile", required=True)
    ap.add_argument("--duration", type=float, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--params", default=None, help="controller YAML (default config/controller.yaml)")
    ap.add_argument("--set", nargs="*", help="controller overrides name=value (JSON values), names as the node's "
                                              "parameters: safety.enabled=false mpc.horizon=12 body_height=0.3")
    ap.add_argument("--out", default=None, help="write metrics JSON here")
    a = ap.parse_args(argv)
    cfg = load_controller_config(a.params, _parse_set(a.set))
    metrics = run(make_profile(a.profile, a.duration, a.seed, cfg), cfg, seed=a.seed)
    text = json.dumps(metrics, indent=2)
    if a.out:
        with open(a.out, "w") as f:
            f.write(text + "\n")
    print(text)
    return 1 if metrics["fell"] else 0


def load_controller_config(path=None, overrides: dict | None = None) -> ControllerConfig:
    """ControllerConfig as the controller node gets it: the dataclass defaults, then the `controller`
    section of `path` (default config/controller.yaml, when there is one), then `overrides` (dotted or
    nested keys, e.g. {"safety.enabled": False})."""
    from agile_nav.params import config_path, from_dict, load_config

    p = path or config_path("controller")
    try:
        return load_config(ControllerConfig, p, "controller", overrides)
    except FileNotFoundError:
        if path:
            raise
        return from_dict(ControllerConfig, overrides or {}, strict=False)


def planner_ellipse(params: dict | None = None):
    """The velocity ellipse the planner's trajectories keep to (its optimizer's `nto_v_mx`, `nto_v_my`):
    from the planner parameters the plans here are made with (config/planner.yaml), else its defaults."""
    from agile_nav.ellipse import VelocityEllipse
    from agile_nav.params import from_dict
    from agile_nav.planning.cli import load_params
    from agile_nav.planning.optimizer import OptimizerConfig

    cfg = from_dict(OptimizerConfig, load_params() if params is None else params, strict=False)
    return VelocityEllipse(cfg.nto_v_mx, cfg.nto_v_my)


if __name__ == "__main__":
    sys.exit(main())
