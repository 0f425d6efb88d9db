"""The locomotion controller core: reference -> gait -> SRB MPC (50-100 Hz) -> WBC (every step) -> joints.

`Controller(cfg).update(t, state)` is called once per control period (0.002 s) with the measured
state and returns a `JointCommand` for the joint driver law tau = tau_ff + kp (q_des - q) + kd (dq_des - dq).
References arrive through `controller.reference` (`set_cmd_vel`, `set_trajectory`). ROS-free.

Where the MPC runs (`mpc_mode`): inline, inside the step it is due in (that step takes the solve's time);
threaded, off the WBC's critical path in a worker (`mpc_worker`: a thread, or a process of its own): the
problem is set up from the state at t in the step (gait, reference, lever arms: cheap), solved by the
worker, and its plan used from the first step at or after t + `mpc_delay`, whatever the machine's speed,
so a lockstep run is reproducible; a step that needs a plan still being solved waits for it (counted:
`mpc_late`); latest, in the worker too, every step using the newest finished plan and never waiting
(free-running, as on a robot).
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from multiprocessing.connection import Connection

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
MPC_MODES = ("inline", "threaded", "latest")
MPC_WORKERS = ("thread", "process")
MAX_GAIT_CATCH_UP = 0.1  # s: a longer gap is a stall, not skipped periods; the gait then resumes where it was
STATE_PERIOD_WINDOW = 50  # steps over which the states' period is measured (its median: skips do not move it)
PERIOD_MISMATCH = 0.25    # relative difference of the states' period from control_dt that is reported


@dataclass
class ControllerConfig:
    """The controller's parameters. The MPC, WBC, reference and safety settings are nested (ROS
    parameters `mpc.horizon`, `wbc.w_force`, `reference.v_max_x`, `safety.threshold`, ...); values that
    several parts use (friction, torque limit) are stated once here and passed to each."""
    state_source: str = param("estimator", "where the state comes from: estimator (leg kinematics + IMU, "
                              "`estimator.*`: what a robot knows) or ground_truth (the sim's, for ablations)",
                              choices=tuple(STATE_SOURCES))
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
    mpc_mode: str = param("inline", "where the MPC runs: inline (in the control step it is due in; the default: on 2 "
                          "shared cores the thread cost more than it freed, scripts/bench_control.py --modes: in-process "
                          "RTF 0.89 inline vs 0.81 threaded, lockstep node 0.52 vs 0.47), threaded (in "
                          "mpc_worker; a plan from the state at t is used from t + mpc_delay on, the step waiting "
                          "for it only when late, counted as mpc_late: reproducible in lockstep) or latest (in "
                          "mpc_worker; each step takes the newest finished plan, never waits: free-running, "
                          "--realtime)", choices=MPC_MODES)
    mpc_delay: float = param(0.004, "mpc_mode threaded: sim time from the state an MPC plan is computed from to the "
                             "first step that uses it [s] (0: the same step, as inline; one MPC period, 0.01, let a "
                             "standing robot's feet slip 14 mm in 10 s against 9 mm inline, 0.004 9.5 mm)", ge=0, le=0.1)
    mpc_worker: str = param("thread", "mpc_mode threaded/latest: where the MPC is solved: thread (in this process, "
                            "sharing Python's GIL with the control step) or process (one of its own, started with the "
                            "controller; problems and plans are pickled over a pipe)", choices=MPC_WORKERS)
    gil_switch_interval: float = param(0.0005, "mpc_worker thread: Python's thread switch interval [s] "
                                       "(sys.setswitchinterval, process-wide); the MPC thread holds the GIL in "
                                       "proxsuite and numpy, and at Python's 5 ms a control step waited for it",
                                       gt=0, le=0.005)
    mpc: MpcSettings = param(MpcSettings(), "SRB MPC")
    nmpc: NmpcSettings = param(NmpcSettings(), "the nonlinear MPC's own settings (mpc_kind nonlinear; it shares mpc.*)")
    wbc: WbcSettings = param(WbcSettings(), "whole-body QP")
    reference: ReferenceSettings = param(ReferenceSettings(), "cmd_vel / trajectory reference")
    safety: SafetySettings = param(SafetySettings(), "velocity safety constraint h_s (MPC constraint and cmd_vel "
                                   "clamp, each with its own switch)")
    estimator: EstimatorSettings = param(EstimatorSettings(), "leg-kinematics + IMU state estimator "
                                         "(state_source estimator)")
    alignment: AlignmentSettings = param(AlignmentSettings(), "the planner's frame (its navigation pose) in the "
                                         "controller's own (agile_nav/control/frames.py)")


def make_mpcs(cfg: ControllerConfig, mass: float, inertia: np.ndarray):
    """(walking MPC, standing MPC) of cfg.mpc_kind; standing: 4 feet double the QP, and a short horizon
    is plenty with all feet down."""
    def make(horizon: int):
        args = (mass, inertia, replace(cfg.mpc, horizon=horizon))
        if cfg.mpc_kind == "convex":
            return SrbMpc(*args, cfg.mu, cfg.torque_limit, cfg.safety)
        if cfg.mpc_kind == "nonlinear":
            return Nmpc(*args, cfg.nmpc, cfg.mu, cfg.torque_limit, cfg.safety)
        raise ValueError(f"mpc_kind must be one of {', '.join(MPC_KINDS)}, not {cfg.mpc_kind!r}")

    return make(cfg.nmpc.horizon if cfg.mpc_kind == "nonlinear" else cfg.mpc.horizon), make(cfg.mpc.horizon_stand)


class MpcThread:
    """Solves MPC problems in one thread of this process, in submission order (each MPC keeps the previous
    plan it warm-starts or falls back on, so the order is the inline one)."""

    def __init__(self, mpc, mpc_stand):
        self._mpcs = (mpc, mpc_stand)
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="mpc")

    def submit(self, standing: bool, args):
        """A concurrent.futures.Future of the MpcResult."""
        return self._pool.submit(self._mpcs[standing].solve, *args)

    def close(self) -> None:
        self._pool.shutdown(wait=True)


def _below_the_control_step() -> None:
    """Under a real-time policy (a controller started with chrt, `--rt-priority`), every thread of this MPC
    process moves one priority below the control step's, as a robot's WBC loop outranks its MPC: at one
    SCHED_FIFO priority a 4 ms solve held a core the 250 Hz step was waiting for."""
    try:
        policy = os.sched_getscheduler(0)
        prio = os.sched_getparam(0).sched_priority
        if policy not in (os.SCHED_FIFO, os.SCHED_RR) or prio <= 1:
            return
        for tid in os.listdir("/proc/self/task"):
            os.sched_setscheduler(int(tid), policy, os.sched_param(prio - 1))
    except (OSError, AttributeError):  # not Linux, or not allowed: stay as started
        pass


def _mpc_process_main(fd_in: int, fd_out: int) -> None:
    """MpcProcess's loop: (cfg, mass, inertia) first, then (standing, solve arguments) in and MpcResult
    out, in order; None or a closed pipe ends it."""
    _below_the_control_step()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a Ctrl-C to the group stops the controller, which closes this
    jobs, plans = Connection(fd_in, writable=False), Connection(fd_out, readable=False)
    cfg, mass, inertia = jobs.recv()
    if cfg.blas_single_thread:
        limit_blas_threads(1)
    mpcs = make_mpcs(cfg, mass, inertia)
    plans.send("ready")
    try:
        while (job := jobs.recv()) is not None:
            standing, args = job
            plans.send(mpcs[standing].solve(*args))
    except EOFError:  # the controller's process ended
        pass


class MpcProcess:
    """Solves MPC problems in a process of its own (no GIL shared with the control step), in submission
    order, over two pipes. A fresh interpreter, not a fork (the controller's process may run DDS threads)
    nor multiprocessing's spawn (it re-runs an unguarded __main__). Its MPCs are its own copies: the
    controller's `mpc` and `mpc_stand` are not used."""

    def __init__(self, cfg: ControllerConfig, mass: float, inertia: np.ndarray):
        job_r, job_w = os.pipe()
        plan_r, plan_w = os.pipe()
        boot = ("import json, sys; sys.path[:0] = json.loads(sys.argv[3]); "
                "from agile_nav.control.controller import _mpc_process_main; "
                "_mpc_process_main(int(sys.argv[1]), int(sys.argv[2]))")
        self._proc = subprocess.Popen([sys.executable, "-c", boot, str(job_r), str(plan_w), json.dumps(sys.path)],
                                      pass_fds=(job_r, plan_w))
        os.close(job_r)
        os.close(plan_w)
        self._jobs, self._plans = Connection(job_w, readable=False), Connection(plan_r, writable=False)
        self._sent = self._received = 0
        self._results: dict[int, object] = {}
        self._jobs.send((cfg, mass, np.asarray(inertia)))
        if self._next() != "ready":
            raise RuntimeError("the MPC process did not start")

    def submit(self, standing: bool, args) -> "_Ticket":
        self._jobs.send((bool(standing), args))
        self._sent += 1
        return _Ticket(self, self._sent - 1)

    def _next(self):
        try:
            return self._plans.recv()
        except (EOFError, OSError):
            raise RuntimeError(f"the MPC process ended (exit code {self._proc.poll()})") from None

    def _take(self) -> None:
        self._results[self._received] = self._next()
        self._received += 1

    def done(self, n: int) -> bool:
        while self._received <= n and self._plans.poll():
            self._take()
        return self._received > n

    def result(self, n: int):
        while self._received <= n:
            self._take()
        return self._results.pop(n)

    def close(self) -> None:
        try:
            self._jobs.send(None)
        except OSError:
            pass
        try:
            self._proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()
        self._jobs.close()
        self._plans.close()


class _Ticket:
    """MpcProcess's future of one plan: done(), result()."""

    def __init__(self, worker: MpcProcess, n: int):
        self.worker, self.n = worker, n

    def done(self) -> bool:
        return self.worker.done(self.n)

    def result(self):
        return self.worker.result(self.n)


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
        for name, value, allowed in (("mpc_mode", cfg.mpc_mode, MPC_MODES), ("mpc_worker", cfg.mpc_worker, MPC_WORKERS)):
            if value not in allowed:
                raise ValueError(f"{name} must be one of {', '.join(allowed)}, not {value!r}")
        self.mpc, self.mpc_stand = make_mpcs(cfg, self.model.mass, self.model.nominal_inertia)
        self.wbc = WholeBodyController(cfg.wbc, self.model.joint_damping, cfg.mu, cfg.torque_limit)
        self.reference = ReferenceManager(cfg.reference, cfg.safety)
        self.gait = GaitScheduler(trot(cfg.gait_period, cfg.gait_duty),
                                  trot(cfg.fast_gait_period, cfg.fast_gait_duty, "fast_trot"))
        self.swing = SwingPlanner(cfg.swing_apex, cfg.swing_feedback, cfg.foothold_reach, robot.FOOT_RADIUS)
        self.com_height = cfg.body_height + self._com_offset_z()
        self.mpc_ms: deque = deque(maxlen=20000)
        self.wbc_ms: deque = deque(maxlen=20000)
        self.mpc_wait_ms: deque = deque(maxlen=20000)  # per plan taken in threaded mode: the step's wait
        self._pending: deque = deque()  # (time set up, MPC future, h_s then), in submission order
        self._worker = None
        if cfg.mpc_mode != "inline":
            if cfg.mpc_worker == "process":
                self._worker = MpcProcess(cfg, self.model.mass, self.model.nominal_inertia)
            else:
                sys.setswitchinterval(cfg.gil_switch_interval)
                self._worker = MpcThread(self.mpc, self.mpc_stand)
        self.reset()

    def close(self) -> None:
        """Stops the MPC thread or process (mpc_mode threaded / latest); the controller is not used after this."""
        self._drain()
        if self._worker is not None:
            self._worker.close()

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
        self._drain()
        self.gait_mode = self.cfg.gait_mode
        self.fallen = False
        self.fall_reason = ""
        self.plan = None
        self.plan_time = -np.inf
        self.next_mpc = -np.inf
        self._last_update_t = np.inf  # no catch-up at the first step
        # the period the states come at, measured: the gait and the joint commands step by it, so a sim or a
        # robot whose control period is not control_dt is followed in time (and reported: period_mismatch)
        self.state_period = self.cfg.control_dt
        self._gaps: list[float] = []
        self.skipped_periods = 0  # control periods with no step (their state skipped), caught up by the gait
        self.still_since = None
        self.safety_active = False   # the plan in use: h_s bound (or its slack was used) in its solve
        self.safety_active_steps = 0  # control steps run on such a plan
        self.safety_active_solves = 0  # MPC plans taken with h_s active
        self.control_steps = 0        # control steps run (not fallen)
        self.h_s_max = -np.inf        # largest h_s of the measured state at a solve
        self.mpc_failures = 0
        self.wbc_failures = 0
        self.mpc_late = 0      # threaded: steps that waited for their plan; latest: solves due while one ran
        self.mpc_plans = 0     # plans taken
        self.last_h_s = 0.0
        self.gait.reset()

    def _drain(self) -> None:
        """Waits for the solves in flight and drops them (their problems are of a state now gone)."""
        while self._pending:
            self._pending.popleft()[1].result()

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

        # the gait keeps to time: after skipped periods (a controller running free behind the world) its
        # phase catches up, else the feet run slow against the MPC and the reference, which go by t
        gap = t - self._last_update_t
        if 0.0 < gap < MAX_GAIT_CATCH_UP:
            self._measure_state_period(gap)
            if gap > 1.5 * self.state_period:
                self.gait.advance(gap - self.state_period)
                self.skipped_periods += int(round(gap / self.state_period)) - 1
        self._last_update_t = t
        kin = self.model.update(state.pos, state.quat, state.lin_vel, state.ang_vel, state.q, state.dq)
        mode = self.cfg.mpc_mode
        if t >= self.next_mpc - 1e-9:
            if mode == "latest" and self._pending:
                self.mpc_late += 1  # the last solve outlasted its period: this one is skipped, the next step retries
            else:
                args = self._set_up_mpc(t, state, kin, rpy)
                h_s = self.cfg.safety.value(kin.com_vel[:2], state.ang_vel[2])
                standing = self.gait.standing
                if mode == "inline":
                    self._take_plan(t, (self.mpc_stand if standing else self.mpc).solve(*args), h_s)
                else:
                    self._pending.append((t, self._worker.submit(standing, args), h_s))
                period = self.cfg.mpc.period_stand if self.gait.standing else self.cfg.mpc.period
                self.next_mpc = t + period
        if mode != "inline":
            self._collect(t)
        self.control_steps += 1
        self.safety_active_steps += self.safety_active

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
        self.gait.advance(self.state_period)  # to the next state's time
        return self._joint_command(kin, state, contacts, res, sw_pos, sw_vel)

    # ---- pieces -------------------------------------------------------------------------------------
    def _collect(self, t: float) -> None:
        """Threaded: takes, in order, every plan due by t (t_set_up + mpc_delay <= t), waiting for a late
        one; latest: takes the newest finished plan."""
        if self.cfg.mpc_mode == "threaded":
            while self._pending and t >= self._pending[0][0] + self.cfg.mpc_delay - 1e-9:
                t_set, fut, h_s = self._pending.popleft()
                t0 = time.perf_counter()
                late = not fut.done()
                plan = fut.result()
                self.mpc_wait_ms.append((time.perf_counter() - t0) * 1e3 if late else 0.0)
                self.mpc_late += late
                self._take_plan(t_set, plan, h_s)
            return
        while self._pending and self._pending[0][1].done():
            t_set, fut, h_s = self._pending.popleft()
            self._take_plan(t_set, fut.result(), h_s)

    def _take_plan(self, t_set: float, plan, h_s: float) -> None:
        """From now on the WBC tracks `plan`, solved from the state at t_set (h_s: its safety value)."""
        self.plan = plan  # used when cfg.mpc.torque_limits
        self.plan_time = t_set
        self.mpc_plans += 1
        if not plan.ok:
            self.mpc_failures += 1
        self.safety_active = plan.safety_active
        self.safety_active_solves += plan.safety_active
        self.last_h_s = h_s
        self.h_s_max = max(self.h_s_max, h_s)
        self.mpc_ms.append(plan.solve_ms)

    def _set_up_mpc(self, t, state, kin, rpy):
        """The MPC problem of the state at t (reference, gait request, horizon, lever arms): the arguments of
        the MPC's solve (of `mpc_stand` when the gait stands after the request), arrays of their own, so a
        worker may solve it while steps go on."""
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
        return t, x0, x_ref, np.array(contacts, dtype=bool), feet, legs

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

    def _measure_state_period(self, gap: float) -> None:
        self._gaps.append(gap)
        if len(self._gaps) >= STATE_PERIOD_WINDOW:
            measured = float(np.median(self._gaps))
            # control_dt itself while the states keep to it (stamps carry rounding; the gait stays exact)
            close = abs(measured - self.cfg.control_dt) < 0.01 * self.cfg.control_dt
            self.state_period = self.cfg.control_dt if close else measured
            self._gaps.clear()

    @property
    def period_mismatch(self) -> bool:
        """The states come at a period other than control_dt (a sim or robot set up with another one)."""
        return abs(self.state_period - self.cfg.control_dt) > PERIOD_MISMATCH * self.cfg.control_dt

    def _joint_command(self, kin, state, contacts, res, sw_pos, sw_vel) -> JointCommand:
        dt = self.state_period  # the command holds until the next state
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
            "safety_mpc_constraint": self.cfg.safety.constrains_mpc,
            "safety_clamp_cmd_vel": self.cfg.safety.clamps_cmd_vel,
            "safety_active": self.safety_active,
            "safety_active_steps": self.safety_active_steps,
            "safety_active_solves": self.safety_active_solves,
            "control_steps": self.control_steps,
            "h_s": self.last_h_s,
            "h_s_max": self.h_s_max,
            # h_s's weights, so a report can compute h_s of the recorded motion too
            "h_s_l1": self.cfg.safety.l1, "h_s_ltheta": self.cfg.safety.ltheta,
            "h_s_threshold": self.cfg.safety.threshold,
            "mpc_ms_p50": pct(self.mpc_ms, 50), "mpc_ms_p95": pct(self.mpc_ms, 95),
            "wbc_ms_p50": pct(self.wbc_ms, 50), "wbc_ms_p95": pct(self.wbc_ms, 95),
            "mpc_failures": self.mpc_failures, "wbc_failures": self.wbc_failures,
            "mpc_mode": self.cfg.mpc_mode, "mpc_plans": self.mpc_plans, "mpc_late": self.mpc_late,
            "skipped_periods": self.skipped_periods,
            "state_period_ms": self.state_period * 1e3,
            "period_mismatch": self.period_mismatch,
        }
