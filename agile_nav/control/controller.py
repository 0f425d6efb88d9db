"""The locomotion controller core: reference -> gait -> SRB MPC (50-100 Hz) -> WBC (every step) -> joints.

`Controller(cfg).update(t, state)` is called once per control period (0.002 s) with the measured
state and returns a `JointCommand` for the joint driver law tau = tau_ff + kp (q_des - q) + kd (dq_des - dq).
References arrive through `controller.reference` (`set_cmd_vel`, `set_trajectory`). ROS-free.
"""
from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, replace

import numpy as np

from agile_nav.control.blas import limit_blas_threads
from agile_nav.control.estimator import ContactPhase, EstimatorSettings
from agile_nav.control.frames import AlignmentSettings
from agile_nav.control.gait import GaitScheduler, trot
from agile_nav.control.nmpc import Nmpc, NmpcSettings, future_footholds
from agile_nav.control.reference import ReferenceManager, ReferenceSettings
from agile_nav.control.robot_model import RobotModel
from agile_nav.control.safety import SafetySettings
from agile_nav.control.srb_mpc import MpcSettings, SrbMpc
from agile_nav.control.state import STATE_SOURCES, RobotState
from agile_nav.control.swing import SwingPlanner, foothold
from agile_nav.control.wbc import WbcSettings, WholeBodyController
from agile_nav.geometry import angle_diff, rpy_from_quat, world_to_body_xy
from agile_nav.params import param
from agile_nav.robot import model as robot

GRAVITY = np.array([0.0, 0.0, -9.81])
GAIT_MODES = ("auto", "walk", "stand")
MPC_KINDS = ("convex", "nonlinear")


@dataclass
class ControllerConfig:
    """The controller's parameters. The MPC, WBC, reference and safety settings are nested (ROS
    parameters `mpc.horizon`, `wbc.w_force`, `reference.v_max_x`, `safety.threshold`, ...); values that
    several parts use (friction, torque limit) are stated once here and passed to each."""
    state_source: str = param("ground_truth", "where the state comes from: ground_truth (the sim's), or "
                              "estimator (leg kinematics + IMU, `estimator.*`: what a robot knows; not yet the "
                              "default: at 1.4-1.8 m/s it fell in 1 of 2 corridor and 2 of 5 clutter missions)", choices=tuple(STATE_SOURCES))
    control_dt: float = param(0.002, "control period [s] (the WBC runs every period)", gt=0)
    mu: float = param(0.6, "friction coefficient used by MPC and WBC (the sim's feet have 0.8)", gt=0)
    torque_limit: float = param(robot.TORQUE_LIMIT, "joint torque limit [N m] of the MPC, WBC and damping "
                                "(default: the motors', agile_nav/robot/model.py)", gt=0)
    body_height: float = param(0.29, "trunk height reference while walking/standing [m]", gt=0)
    gait_period: float = param(0.4, "trot cycle [s]; legged_control's 0.6 s also works with mpc.dt 0.05, mpc.horizon 12", gt=0)
    gait_duty: float = param(0.5, "trot stance fraction", gt=0, lt=1)
    fast_gait_period: float = param(0.4, "fast (flying) trot cycle [s]", gt=0)
    fast_gait_duty: float = param(0.4, "fast trot stance fraction (< 0.5 gives a flight phase: flying trot)", gt=0, lt=1)
    fast_gait_speed: float = param(1.0, "planar speed above which the fast trot is used [m/s]", ge=0)
    fast_gait_max_lateral: float = param(0.5, "body lateral speed above which the fast trot is not used [m/s]", ge=0)
    gait_mode: str = param("auto", "auto: walk when commanded, stand when still; walk: always trot; stand", choices=GAIT_MODES)
    stand_still_time: float = param(0.3, "time with a zero command before walking stops [s]", ge=0)
    swing_apex: float = param(0.08, "swing-foot apex height [m]", gt=0)
    swing_feedback: float = param(0.1, "capture-point gain on (v - v_des) in the foothold [s]", ge=0)
    foothold_reach: list = param([0.2, 0.12], "max foothold offset from the hip, x and y [m]", len=2, ge=0)
    fall_height: float = param(0.14, "trunk below this height = fallen [m]", ge=0)
    fall_tilt: float = param(0.9, "roll or pitch beyond this = fallen [rad]", gt=0)
    damping_kd: float = param(1.0, "joint damping [N m s/rad] after a fall", ge=0)
    mjcf_path: str = param("", "robot MJCF (empty: agile_nav/robot/a1.xml)")
    blas_single_thread: bool = param(True, "run numpy's OpenBLAS on one thread (small matrices; 3-6x faster here)")
    mpc_kind: str = param("convex", "which SRB MPC: convex (linearised about the reference heading, "
                          "agile_nav/control/srb_mpc.py) or nonlinear (full rotation dynamics, real-time iteration, "
                          "casadi, nmpc.*: agile_nav/control/nmpc.py)", choices=MPC_KINDS)
    mpc: MpcSettings = param(MpcSettings(), "SRB MPC")
    nmpc: NmpcSettings = param(NmpcSettings(), "the nonlinear MPC's own settings (mpc_kind nonlinear; it shares mpc.*)")
    wbc: WbcSettings = param(WbcSettings(), "whole-body QP")
    reference: ReferenceSettings = param(ReferenceSettings(), "cmd_vel / trajectory reference")
    safety: SafetySettings = param(SafetySettings(), "velocity safety constraint h_s (MPC and cmd_vel clamp)")
    estimator: EstimatorSettings = param(EstimatorSettings(), "leg-kinematics + IMU state estimator "
                                         "(state_source estimator)")
    alignment: AlignmentSettings = param(AlignmentSettings(), "the planner's frame (its navigation pose) in the "
                                         "controller's own (agile_nav/control/frames.py)")


@dataclass
class JointCommand:
    q_des: np.ndarray | None
    dq_des: np.ndarray | None
    tau_ff: np.ndarray


class Controller:
    def __init__(self, cfg: ControllerConfig | None = None):
        self.cfg = cfg = cfg or ControllerConfig()
        if cfg.blas_single_thread:
            limit_blas_threads(1)
        self.model = RobotModel(cfg.mjcf_path or None)
        # standing: 4 feet double the QP, and a short horizon is plenty with all feet down
        self.mpc = self._make_mpc(cfg.nmpc.horizon if cfg.mpc_kind == "nonlinear" else cfg.mpc.horizon)
        self.mpc_stand = self._make_mpc(cfg.mpc.horizon_stand)
        self.wbc = WholeBodyController(cfg.wbc, self.model.joint_damping, cfg.mu, cfg.torque_limit)
        self.reference = ReferenceManager(cfg.reference, cfg.safety)
        self.gait = GaitScheduler(trot(cfg.gait_period, cfg.gait_duty),
                                  trot(cfg.fast_gait_period, cfg.fast_gait_duty, "fast_trot"))
        self.swing = SwingPlanner(cfg.swing_apex, cfg.swing_feedback, cfg.foothold_reach, robot.FOOT_RADIUS)
        self.com_height = cfg.body_height + self._com_offset_z()
        self.mpc_ms: deque = deque(maxlen=20000)
        self.wbc_ms: deque = deque(maxlen=20000)
        self.reset()

    def _make_mpc(self, horizon: int):
        cfg = self.cfg
        args = (self.model.mass, self.model.nominal_inertia, replace(cfg.mpc, horizon=horizon))
        if cfg.mpc_kind == "convex":
            return SrbMpc(*args, cfg.mu, cfg.torque_limit, cfg.safety)
        if cfg.mpc_kind == "nonlinear":
            return Nmpc(*args, cfg.nmpc, cfg.mu, cfg.torque_limit, cfg.safety)
        raise ValueError(f"mpc_kind must be one of {', '.join(MPC_KINDS)}, not {cfg.mpc_kind!r}")

    def _com_offset_z(self) -> float:
        kin = self.model.update(np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3), np.zeros(3),
                                robot.STANDING_Q, np.zeros(12))
        return float(kin.com[2])

    def set_gait_mode(self, mode: str) -> None:
        """'auto' (walk when commanded, stand when still), 'walk' (trot even in place) or 'stand'."""
        if mode not in GAIT_MODES:
            raise ValueError(f"gait mode must be one of {', '.join(GAIT_MODES)}, not {mode!r}")
        self.gait_mode = mode

    def reset(self) -> None:
        self.gait_mode = self.cfg.gait_mode
        self.fallen = False
        self.fall_reason = ""
        self.plan = None
        self.plan_time = -np.inf
        self.next_mpc = -np.inf
        self.still_since = None
        self.safety_active = False
        self.mpc_failures = 0
        self.wbc_failures = 0
        self.last_h_s = 0.0
        self.gait.reset()

    def contact_phase(self) -> ContactPhase:
        """The gait's contact schedule for the next `update` (what the state estimator trusts)."""
        return ContactPhase.from_gait(self.gait)

    # ---- the control step ---------------------------------------------------------------------------
    def update(self, t: float, state: RobotState, reference: ReferenceManager | None = None) -> JointCommand:
        """One control period at time t: (MPC when due), swing targets, WBC, joint command.
        `reference` replaces the controller's ReferenceManager when given."""
        if reference is not None:
            self.reference = reference
        if self.fallen or not state.is_finite():
            if not self.fallen:
                self._fall("non-finite state")
            return self._damping(state)
        rpy = rpy_from_quat(*state.quat)
        if state.pos[2] < self.cfg.fall_height or abs(rpy[0]) > self.cfg.fall_tilt or abs(rpy[1]) > self.cfg.fall_tilt:
            self._fall(f"height {state.pos[2]:.3f} m, roll {rpy[0]:.2f}, pitch {rpy[1]:.2f} rad")
            return self._damping(state)

        kin = self.model.update(state.pos, state.quat, state.lin_vel, state.ang_vel, state.q, state.dq)
        if t >= self.next_mpc - 1e-9:
            self._run_mpc(t, state, kin, rpy)
            period = self.cfg.mpc.period_stand if self.gait.standing else self.cfg.mpc.period
            self.next_mpc = t + period

        t0 = time.perf_counter()
        contacts = self.gait.contact()
        swing = ~contacts
        v_des = self.reference.twist
        v_des_world = np.array(world_to_body_xy(v_des[0], v_des[1], -rpy[2]))  # body -> world
        g = self.gait.gait
        sw_pos, sw_vel, sw_acc = self.swing.update(
            swing, self.gait.swing_progress(), kin.feet, kin.hips, kin.com[:2], state.lin_vel[:2], v_des_world,
            v_des[2], max(g.swing_time, 1e-3), g.stance_time, self.cfg.body_height)

        f_des = self._planned_forces(t) * contacts[:, None]
        base_acc = self._base_acceleration(kin, f_des, state) if self.cfg.wbc.w_base > 0 else None
        res = self.wbc.solve(kin, contacts, f_des, base_acc, sw_pos, sw_vel, sw_acc)
        if not res.ok:
            self.wbc_failures += 1
        self.wbc_ms.append((time.perf_counter() - t0) * 1e3)
        self.gait.advance(self.cfg.control_dt)
        return self._joint_command(kin, state, contacts, res, sw_pos, sw_vel)

    # ---- pieces -------------------------------------------------------------------------------------
    def _run_mpc(self, t, state, kin, rpy) -> None:
        cfg = self.cfg
        ref = self.reference
        ref.update(t, kin.com[0], kin.com[1], rpy[2])
        twist = ref.twist
        speed = float(np.hypot(twist[0], twist[1]))
        moving = ref.moving_command or self._far_from_reference(t, kin, rpy)
        if moving:
            self.still_since = None
        elif self.still_since is None:
            self.still_since = t
        keep_walking = moving or (not self.gait.standing and t - self.still_since < cfg.stand_still_time)
        keep_walking = {"walk": True, "stand": False}.get(self.gait_mode, keep_walking)
        # the flying trot's flight phase leaves no foot to push sideways: fast lateral walking had twice
        # the body-velocity ripple of the walking trot (max ellipse 0.96 vs 0.78 at 1.05 m/s sideways
        # turning 1.75 rad/s), so it is for running forward only; hysteresis keeps it from chattering
        in_fast = self.gait.gait.name == "fast_trot"
        lateral = abs(float(twist[1]))
        fast = ((speed > cfg.fast_gait_speed or (in_fast and speed > 0.8 * cfg.fast_gait_speed))
                and (lateral < cfg.fast_gait_max_lateral or (in_fast and lateral < 1.2 * cfg.fast_gait_max_lateral)))
        self.gait.request(keep_walking, fast)

        mpc = self.mpc_stand if self.gait.standing else self.mpc
        N, dt = mpc.s.horizon, cfg.mpc.dt
        times = t + dt * np.arange(N + 1)
        pos, vel = ref.sample(times, rpy[2])
        contacts = self.gait.horizon(dt, N)
        x0 = np.concatenate([rpy, kin.com, kin.R @ state.ang_vel, kin.com_vel])
        x_ref = np.zeros((N, 12))
        x_ref[:, 2] = pos[1:, 2]
        x_ref[:, 3:5] = pos[1:, :2]
        x_ref[:, 5] = self.com_height
        x_ref[:, 8] = vel[1:, 2]
        x_ref[:, 9:11] = vel[1:, :2]
        # lever arms: stance feet where they are, swing feet at their footholds; CoM moving with the ref
        feet_now = kin.feet.copy()
        swing_now = ~self.gait.contact()
        for i in np.flatnonzero(swing_now):
            if np.any(self.swing.target[i]):
                feet_now[i] = self.swing.target[i]
        com_path = kin.com + np.column_stack([pos[:N, :2] - pos[0, :2], np.zeros(N)])
        legs = np.array([kin.J_feet[3 * i:3 * i + 3, 6 + 3 * i:9 + 3 * i] for i in range(4)])
        if isinstance(mpc, Nmpc):
            # its horizon outlasts a gait cycle: a foot's next stance is on its next foothold (the swing
            # planner's rule at the reference's velocity, turned with its heading), not where it stands now
            # (with those stale lever arms it trotted at 0.81 m/s for 1.0)
            hips = kin.hips[:, :2] - kin.com[:2]
            st = self.gait.gait.stance_time

            def place(i, k):
                c, s = np.cos(pos[k, 2] - rpy[2]), np.sin(pos[k, 2] - rpy[2])
                hip = com_path[k, :2] + [c * hips[i, 0] - s * hips[i, 1], s * hips[i, 0] + c * hips[i, 1]]
                return foothold(hip, com_path[k, :2], vel[k, :2], vel[k, :2], vel[k, 2], 0.0, st, cfg.body_height,
                                self.swing.k_feedback, self.swing.reach, robot.FOOT_RADIUS)

            feet = future_footholds(contacts, feet_now, com_path, place)
        else:
            feet = feet_now[None, :, :] - com_path[:, None, :]
        self.plan = mpc.solve(t, x0, x_ref, contacts, feet, legs)  # used when cfg.mpc.torque_limits
        self.plan_time = t
        if not self.plan.ok:
            self.mpc_failures += 1
        self.safety_active = self.plan.safety_active
        self.last_h_s = cfg.safety.value(kin.com_vel[:2], state.ang_vel[2])
        self.mpc_ms.append(self.plan.solve_ms)

    def _far_from_reference(self, t, kin, rpy) -> bool:
        if self.reference.mode != "trajectory":
            return False
        p, _ = self.reference.trajectory.sample(t)
        return bool(np.hypot(*(p[0, :2] - kin.com[:2])) > 0.05 or abs(angle_diff(p[0, 2], rpy[2])) > 0.05)

    def _planned_forces(self, t) -> np.ndarray:
        if self.plan is None:
            f = np.zeros((4, 3))
            f[:, 2] = self.model.mass * 9.81 / 4
            return f
        k = min(int((t - self.plan_time) / self.cfg.mpc.dt), len(self.plan.forces) - 1)
        return self.plan.forces[k]

    def _base_acceleration(self, kin, f, state) -> np.ndarray:
        """World [linear; angular] base acceleration the planned forces produce on the rigid body."""
        acc = np.zeros(6)
        acc[:3] = f.sum(axis=0) / self.model.mass + GRAVITY
        R = kin.R
        I_w = R @ self.model.nominal_inertia @ R.T
        w = R @ state.ang_vel
        torque = sum(np.cross(kin.feet[i] - kin.com, f[i]) for i in range(4))
        acc[3:] = np.linalg.solve(I_w, torque - np.cross(w, I_w @ w))
        return acc

    def _joint_command(self, kin, state, contacts, res, sw_pos, sw_vel) -> JointCommand:
        dt = self.cfg.control_dt
        q, dq = state.q, state.dq
        qdd = res.qdd[6:]
        q_des = q + dq * dt + 0.5 * qdd * dt * dt
        dq_des = dq + qdd * dt
        for i in np.flatnonzero(~contacts):
            j = slice(3 * i, 3 * i + 3)
            J_leg = kin.J_feet[3 * i:3 * i + 3, 6 + 3 * i:9 + 3 * i]
            J_base = kin.J_feet[3 * i:3 * i + 3, :6]
            try:
                q_des[j] = q[j] + np.linalg.solve(J_leg, sw_pos[i] - kin.feet[i])
                dq_des[j] = np.linalg.solve(J_leg, sw_vel[i] - J_base @ kin.v[:6])
            except np.linalg.LinAlgError:
                pass
        q_des = np.clip(q_des, robot.JOINT_LOWER, robot.JOINT_UPPER)
        return JointCommand(q_des, np.clip(dq_des, -robot.VELOCITY_LIMIT, robot.VELOCITY_LIMIT), res.tau)

    def _fall(self, reason: str) -> None:
        self.fallen = True
        self.fall_reason = reason

    def _damping(self, state: RobotState) -> JointCommand:
        dq = np.nan_to_num(np.asarray(state.dq, dtype=float))
        return JointCommand(None, None, np.clip(-self.cfg.damping_kd * dq, -self.cfg.torque_limit,
                                                self.cfg.torque_limit))

    # ---- status -------------------------------------------------------------------------------------
    def status(self) -> dict:
        def pct(values, p):
            return float(np.percentile(values, p)) if len(values) else float("nan")

        return {
            "mode": "fallen" if self.fallen else self.reference.mode,
            "reason": self.fall_reason if self.fallen else self.reference.reason,
            "gait": self.gait.gait.name,
            "fallen": self.fallen,
            "safety_enabled": self.cfg.safety.enabled,
            "safety_active": self.safety_active,
            "h_s": self.last_h_s,
            "mpc_ms_p50": pct(self.mpc_ms, 50), "mpc_ms_p95": pct(self.mpc_ms, 95),
            "wbc_ms_p50": pct(self.wbc_ms, 50), "wbc_ms_p95": pct(self.wbc_ms, 95),
            "mpc_failures": self.mpc_failures, "wbc_failures": self.wbc_failures,
        }
