"""The simulator core: an A1-class quadruped in a World, driven like a motor driver, with lidar and IMU.

API (the brief's, used by the control harness and the sim node; no ROS here):
    sim = Simulator(SimConfig(), World.load("open"))
    sim.reset(pose=(x, y, yaw))                 # standing, joints at STANDING_Q, command = hold that pose
    sim.set_command(q_des, dq_des, tau_ff)      # 12 each, JOINT_NAMES order; q_des/dq_des may be None
    sim.step()                                  # one control period (cfg.control_dt)
    sim.time; sim.base_state(); sim.joint_state(); sim.foot_contacts(); sim.imu()
    sim.fallen / sim.fall_reason / sim.fall_time; sim.collisions (CollisionEvent list)
    sim.lidar_scan() -> (points (N, 3) float32 in lidar_link, times (N,) float32); sim.lidar_pose()
    sim.model, sim.data                         # MuJoCo, for advanced use

Joint law, every physics step: tau = tau_ff + kp (q_des - q) + kd (dq_des - dq), clamped to
+-cfg.torque_limit; it is evaluated by MuJoCo itself (one affine motor per joint, see scene.py), so the
physics substeps run in C. The kp term is applied only when q_des is given and the kd term only when dq_des
is given (both None = pure torque). No set_command for longer than cfg.command_timeout of sim time puts
the joints in damping mode (tau = -damping_kd dq) until the next command, as a real driver does.

Deviations from / additions to the brief (kept backward compatible):
- `set_command(..., kp=None, kd=None)` accepts per-joint gain overrides (12) for that command.
- `step(n=1)` may advance several control periods at once.
- `lidar_scan()` casts every ray from the pose at the call (an instantaneous scan); its `times` are the
  rays' nominal offsets in [0, scan_period) from the scan start. With `cfg.lidar_stream` (the default,
  motion-true scans) step() also fires the rays during the scan period, in
  cfg.lidar_stream_slices bursts (default 10, i.e. every 10 ms), each from the pose at that moment with
  its points in lidar_link at that moment; `pop_scan()` returns each finished `Scan` (stamp = scan start,
  times = the actual firing offsets from it, so deskewing with them is exact). The node uses this;
  in-process tools that only call lidar_scan() set lidar_stream=False.
- `base_state()` returns a `BaseState` named tuple (pos, quat wxyz, lin_vel world, ang_vel body) and
  `joint_state()` a `JointStateSample` (q, dq, tau); both unpack like plain tuples.
- `reset(pose, q=None, keep_time=False)`: optional joint pose; keep_time keeps sim time running forward.
- `lidar_pose()` (lidar_link in world now) and `lidar_hits()` (points + ids of the geoms hit) for tools.
- Falls are latched until reset; collisions (robot geom touching an obstacle geom, never the floor) are
  checked once per control period and reported once per new contact pair.
- The model has one motor per joint (`<joint>_motor`); the Simulator owns `data.ctrl` and the motor
  gains, so write commands through set_command only.
- The IMU's accelerometer comes from MuJoCo's sensor stage, so it lags the state by one physics step.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import mujoco
import numpy as np

from agile_nav.geometry import quat_from_yaw, rpy_from_quat
from agile_nav.params import check_config
from agile_nav.robot import model as robot
from agile_nav.sim import scene
from agile_nav.sim.imu import Imu, ImuSample, ImuSpec
from agile_nav.sim.lidar import Lidar, LidarSpec
from agile_nav.sim.world import World


@dataclass
class SimConfig:
    physics_dt: float = field(default=0.001, metadata={"help": "MuJoCo time step, s", "gt": 0})
    control_dt: float = field(default=0.002, metadata={"help": "control period: one step() and one command, s", "gt": 0})
    kp: list = field(default_factory=lambda: [60.0, 60.0, 60.0],
                     metadata={"help": "joint stiffness, N m/rad: 3 values (hip, thigh, calf) or 12", "len": (3, 12), "ge": 0})
    kd: list = field(default_factory=lambda: [2.0, 2.0, 2.0],
                     metadata={"help": "joint damping gain, N m s/rad: 3 values (hip, thigh, calf) or 12", "len": (3, 12), "ge": 0})
    torque_limit: float = field(default=robot.TORQUE_LIMIT, metadata={"help": "|tau| clamp per joint, N m", "gt": 0})
    command_timeout: float = field(default=0.1,
                                   metadata={"help": "sim seconds without a command before damping mode; <= 0 never"})
    damping_kd: float = field(default=2.0, metadata={"help": "damping mode: tau = -damping_kd dq", "ge": 0})
    floor_friction: float = field(default=0.8, metadata={"help": "floor sliding friction (feet also 0.8)", "ge": 0})
    fall_height: float = field(default=0.15, metadata={"help": "fall when the trunk is below this height, m", "ge": 0})
    fall_tilt: float = field(default=1.0, metadata={"help": "fall when |roll| or |pitch| exceeds this, rad", "gt": 0})
    seed: int = field(default=0, metadata={"help": "seed of the sensor noise", "ge": 0})
    lidar_rays: int = field(default=10000, metadata={"help": "rays per lidar scan", "ge": 1})
    lidar_rate: float = field(default=10.0, metadata={"help": "lidar scans per second", "gt": 0})
    lidar_min_elevation_deg: float = field(default=-7.0, metadata={"help": "lowest ray elevation, deg", "ge": -90, "le": 90})
    lidar_max_elevation_deg: float = field(default=52.0, metadata={"help": "highest ray elevation, deg", "ge": -90, "le": 90})
    lidar_min_range: float = field(default=0.1, metadata={"help": "closer hits are dropped, m", "ge": 0})
    lidar_max_range: float = field(default=40.0, metadata={"help": "farther hits are dropped, m", "gt": 0})
    lidar_range_noise: float = field(default=0.02, metadata={"help": "Gaussian range noise std, m", "ge": 0})
    lidar_stream: bool = field(default=True, metadata={
        "help": "fire lidar rays during step() at their own times (motion-true scans, pop_scan); false: "
                "lidar_scan() casts an instantaneous scan when called"})
    lidar_stream_slices: int = field(default=10,
                                     metadata={"help": "streamed scans are fired in this many bursts per scan", "ge": 1})
    imu_gyro_noise: float = field(default=0.005, metadata={"help": "gyro white noise std, rad/s", "ge": 0})
    imu_gyro_bias: float = field(default=0.002, metadata={"help": "gyro constant bias std (drawn at reset), rad/s", "ge": 0})
    imu_accel_noise: float = field(default=0.05, metadata={"help": "accelerometer white noise std, m/s^2", "ge": 0})
    imu_accel_bias: float = field(default=0.02, metadata={"help": "accelerometer bias std (drawn at reset), m/s^2", "ge": 0})
    imu_orientation_noise: float = field(default=0.001, metadata={"help": "orientation noise std, rad", "ge": 0})

    def validate(self) -> None:
        """Rules between fields (each field's range is in its metadata; `agile_nav.params.check`)."""
        ratio = self.control_dt / self.physics_dt
        if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
            raise ValueError(f"control_dt {self.control_dt} must be a whole multiple of physics_dt {self.physics_dt}")
        if not self.lidar_min_elevation_deg < self.lidar_max_elevation_deg:
            raise ValueError("lidar_min_elevation_deg must be below lidar_max_elevation_deg")
        if not self.lidar_min_range < self.lidar_max_range:
            raise ValueError("lidar_min_range must be below lidar_max_range")


class BaseState(NamedTuple):
    pos: np.ndarray      # trunk origin in world, m
    quat: np.ndarray     # (w, x, y, z), trunk in world
    lin_vel: np.ndarray  # world frame, m/s
    ang_vel: np.ndarray  # trunk frame, rad/s


class JointStateSample(NamedTuple):
    q: np.ndarray
    dq: np.ndarray
    tau: np.ndarray      # torque applied in the last physics step (after clamping)


@dataclass(frozen=True)
class CollisionEvent:
    time: float
    robot_geom: str
    obstacle_geom: str
    position: tuple[float, float, float]


@dataclass
class Scan:
    stamp: float          # sim time of the scan start
    points: np.ndarray    # (N, 3) float32, lidar_link at each point's time
    times: np.ndarray     # (N,) float32, offset from stamp, s
    index: int


def _index(ids) -> slice | np.ndarray:
    """Ids as a slice when they run consecutively (the model's joints and motors do): slicing MuJoCo's
    arrays every control period is cheaper than fancy indexing."""
    ids = np.asarray(ids, int)
    if len(ids) and np.array_equal(ids, np.arange(ids[0], ids[0] + len(ids))):
        return slice(int(ids[0]), int(ids[0]) + len(ids))
    return ids


def _per_joint(values) -> np.ndarray:
    v = np.asarray(values, float)
    return np.tile(v, 4) if v.size == 3 else v.reshape(12)


class Simulator:
    def __init__(self, cfg: SimConfig | None = None, world: World | None = None):
        self.cfg = cfg = cfg or SimConfig()
        check_config(cfg)
        self.world = world or World.load("open")
        self.model = scene.build_model(self.world, cfg.physics_dt, cfg.floor_friction, cfg.torque_limit)
        self.data = mujoco.MjData(self.model)
        self.substeps = int(round(cfg.control_dt / cfg.physics_dt))
        m = self.model
        self._qadr = _index([m.jnt_qposadr[m.joint(n).id] for n in robot.JOINT_NAMES])
        self._vadr = _index([m.jnt_dofadr[m.joint(n).id] for n in robot.JOINT_NAMES])
        self._act = _index([m.actuator(n + scene.MOTOR_SUFFIX).id for n in robot.JOINT_NAMES])
        self._base_q = m.jnt_qposadr[m.joint(robot.FREE_JOINT).id]
        self._base_v = m.jnt_dofadr[m.joint(robot.FREE_JOINT).id]
        self.kp, self.kd = _per_joint(cfg.kp), _per_joint(cfg.kd)
        trunk = m.body(robot.BASE_BODY).id
        robot_bodies = {b for b in range(m.nbody) if _is_descendant(m, b, trunk)}
        self._robot_geom = np.array([m.geom_bodyid[g] in robot_bodies for g in range(m.ngeom)])
        self._obstacle_geom = np.array([(m.geom(g).name or "").startswith(scene.OBSTACLE_PREFIX)
                                        for g in range(m.ngeom)])
        self._foot_geoms = np.array([m.geom(b).id for b in robot.FOOT_BODIES])
        self._tilt_cos = math.cos(cfg.fall_tilt) * (1.0 - 1e-9) if cfg.fall_tilt < math.pi / 2 else 0.0
        self._rng = np.random.default_rng(cfg.seed)
        self._lidar = Lidar(m, robot.LIDAR_SITE, LidarSpec(
            cfg.lidar_rays, cfg.lidar_min_elevation_deg, cfg.lidar_max_elevation_deg, cfg.lidar_min_range,
            cfg.lidar_max_range, cfg.lidar_range_noise, 1.0 / cfg.lidar_rate), scene.WORLD_GROUP, self._rng)
        self._imu = Imu(m, robot.IMU_SITE, scene.GYRO_SENSOR, scene.ACCEL_SENSOR, ImuSpec(
            cfg.imu_gyro_noise, cfg.imu_gyro_bias, cfg.imu_accel_noise, cfg.imu_accel_bias,
            cfg.imu_orientation_noise), self._rng)
        self.reset(self.world.start)

    # ------------------------------------------------------------------ state
    @property
    def time(self) -> float:
        return float(self.data.time)

    def reset(self, pose=None, q=None, keep_time: bool = False) -> None:
        """Robot standing at pose (x, y, yaw) (default: the world's start), joints at `q` (default
        STANDING_Q), at rest; falls, collisions and scans cleared; command = hold the pose. Sim time
        restarts at 0 unless keep_time (the node keeps it running forward for the other nodes)."""
        x, y, yaw = pose if pose is not None else self.world.start
        d = self.data
        t = self.time if keep_time else 0.0
        mujoco.mj_resetData(self.model, d)
        d.time = t
        q_joints = robot.STANDING_Q if q is None else np.asarray(q, float).reshape(12)
        d.qpos[self._base_q:self._base_q + 3] = (x, y, robot.STANDING_HEIGHT)
        d.qpos[self._base_q + 3:self._base_q + 7] = quat_from_yaw(float(yaw))
        d.qpos[self._qadr] = q_joints
        mujoco.mj_forward(self.model, d)
        self.fallen, self.fall_reason, self.fall_time = False, "", None
        self.collisions: list[CollisionEvent] = []
        self._active_pairs: set[tuple[int, int]] = set()
        self.damping_mode = False
        self.set_command(q_joints, np.zeros(12), np.zeros(12))
        self._imu.reset()
        self._scan_start, self._scan_fired, self._scan_parts, self._scans = t, 0, [], []
        self._stream_index = 0
        self._lidar.scan_index = 0

    @staticmethod
    def check_command(q_des=None, dq_des=None, tau_ff=None, kp=None, kd=None) -> list:
        """The command's arrays (None where not given), checked: ValueError on a wrong size or NaN/inf."""
        arrays = [None if v is None else np.asarray(v, float).reshape(-1) for v in (q_des, dq_des, tau_ff, kp, kd)]
        for name, v in zip(("q_des", "dq_des", "tau_ff", "kp", "kd"), arrays):
            if v is not None and (v.size != 12 or not np.all(np.isfinite(v))):
                raise ValueError(f"{name} must be 12 finite values, got {v.size} values"
                                 + ("" if v.size != 12 else " with NaN/inf"))
        return arrays

    def set_command(self, q_des=None, dq_des=None, tau_ff=None, kp=None, kd=None) -> None:
        """Joint targets in JOINT_NAMES order (12 each); raises ValueError on a wrong size or NaN/inf."""
        arrays = self.check_command(q_des, dq_des, tau_ff, kp, kd)
        self._q_des, self._dq_des = arrays[0], arrays[1]
        self._tau_ff = arrays[2] if arrays[2] is not None else np.zeros(12)
        self._kp = arrays[3] if arrays[3] is not None else self.kp
        self._kd = arrays[4] if arrays[4] is not None else self.kd
        self._last_command_time = self.time
        self.damping_mode = False
        self._apply_command()

    def _apply_command(self) -> None:
        """Command -> motor ctrl and gains (force = ctrl - kp q - kd dq, see scene.py)."""
        ctrl, bias = self.data.ctrl, self.model.actuator_biasprm
        if self.damping_mode:
            ctrl[self._act] = 0.0
            bias[self._act, 1] = 0.0
            bias[self._act, 2] = -self.cfg.damping_kd
            return
        u = self._tau_ff.copy()
        bias[self._act, 1] = 0.0 if self._q_des is None else -self._kp
        bias[self._act, 2] = 0.0 if self._dq_des is None else -self._kd
        if self._q_des is not None:
            u += self._kp * self._q_des
        if self._dq_des is not None:
            u += self._kd * self._dq_des
        ctrl[self._act] = u

    def base_state(self) -> BaseState:
        d, iq, iv = self.data, self._base_q, self._base_v
        return BaseState(d.qpos[iq:iq + 3].copy(), d.qpos[iq + 3:iq + 7].copy(),
                         d.qvel[iv:iv + 3].copy(), d.qvel[iv + 3:iv + 6].copy())

    def joint_state(self) -> JointStateSample:
        return JointStateSample(self.data.qpos[self._qadr].copy(), self.data.qvel[self._vadr].copy(),
                                self.data.actuator_force[self._act].copy())

    def foot_contacts(self) -> np.ndarray:
        pairs = self.data.contact.geom[:self.data.ncon]
        return np.array([bool(np.any(pairs == g)) for g in self._foot_geoms])

    def imu(self) -> ImuSample:
        return self._imu.read(self.data)

    # ------------------------------------------------------------------ stepping
    def step(self, n: int = 1, lidar: bool = True) -> None:
        """Advance n control periods; MuJoCo applies the joint law (the motors) at every physics step.
        `lidar=False` (n = 1): the caller fires the period's due rays with advance_lidar() before the
        next step (the sim node does, after sending the joint states, so the cast is off the lockstep
        round trip); the scans are the same, since nothing moves in between."""
        m, d = self.model, self.data
        if not lidar and n != 1:
            raise ValueError("step(lidar=False) advances one period: the lidar fires between periods")
        for _ in range(n):
            timeout = self.cfg.command_timeout
            if (not self.damping_mode and timeout > 0
                    and self.time - self._last_command_time > timeout + 1e-9):
                self.damping_mode = True
                self._apply_command()
            mujoco.mj_step2(m, d)  # kinematics and contacts are current: mj_step1 ran last
            if self.substeps > 1:
                mujoco.mj_step(m, d, nstep=self.substeps - 1)
            mujoco.mj_step1(m, d)  # leave positions, contacts and sensors current for the caller
            self._check_fall()
            self._check_collisions()
            if lidar:
                self.advance_lidar()

    def _check_fall(self) -> None:
        if self.fallen:
            return
        pos, quat = self.data.qpos[self._base_q + 2], self.data.qpos[self._base_q + 3:self._base_q + 7]
        _, x, y, _ = quat.tolist()
        # the trunk's z axis, world z component: cos(roll) cos(pitch) for a unit quaternion; both tilts
        # within fall_tilt (< pi/2) keep it above cos(fall_tilt), so the Euler angles are needed only below
        if pos >= self.cfg.fall_height and self._tilt_cos > 0 and 1.0 - 2.0 * (x * x + y * y) > self._tilt_cos:
            return
        roll, pitch, _ = rpy_from_quat(*quat)
        if pos < self.cfg.fall_height:
            self.fallen, self.fall_reason = True, f"trunk height {pos:.3f} m < {self.cfg.fall_height} m"
        elif abs(roll) > self.cfg.fall_tilt or abs(pitch) > self.cfg.fall_tilt:
            self.fallen = True
            self.fall_reason = f"tilt roll {roll:.2f} pitch {pitch:.2f} rad beyond {self.cfg.fall_tilt} rad"
        if self.fallen:
            self.fall_time = self.time

    def _check_collisions(self) -> None:
        d = self.data
        pairs = d.contact.geom[:d.ncon]
        if len(pairs) == 0:
            self._active_pairs = set()
            return
        robot_a, robot_b = self._robot_geom[pairs[:, 0]], self._robot_geom[pairs[:, 1]]
        obs_a, obs_b = self._obstacle_geom[pairs[:, 0]], self._obstacle_geom[pairs[:, 1]]
        hits = np.flatnonzero((robot_a & obs_b) | (robot_b & obs_a))
        active = set()
        for i in hits:
            g1, g2 = int(pairs[i, 0]), int(pairs[i, 1])
            rg, og = (g1, g2) if self._robot_geom[g1] else (g2, g1)
            active.add((rg, og))
            if (rg, og) not in self._active_pairs:
                self.collisions.append(CollisionEvent(self.time, self.model.geom(rg).name,
                                                      self.model.geom(og).name,
                                                      tuple(float(v) for v in d.contact.pos[i])))
        self._active_pairs = active

    # ------------------------------------------------------------------ lidar
    def lidar_scan(self) -> tuple[np.ndarray, np.ndarray]:
        """A whole scan cast from the current pose: points (N, 3) float32 in lidar_link, nominal times."""
        points, times, _ = self._lidar.cast(self.data)
        return points, times

    def lidar_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """lidar_link in the world now: position (3) and quaternion (w, x, y, z)."""
        site = self.data.site(robot.LIDAR_SITE)
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, site.xmat)
        return site.xpos.copy(), quat

    def lidar_hits(self) -> tuple[np.ndarray, np.ndarray]:
        """Like lidar_scan, with the id of the geom each point hit instead of times (for tests/tools)."""
        points, _, geoms = self._lidar.cast(self.data)
        return points, geoms

    def pop_scan(self) -> Scan | None:
        """The oldest finished streamed scan (cfg.lidar_stream), or None."""
        return self._scans.pop(0) if self._scans else None

    def advance_lidar(self) -> None:
        """Fire the streamed rays due by now (cfg.lidar_stream; step() calls it unless lidar=False)."""
        if not self.cfg.lidar_stream:
            return
        spec, n = self._lidar.spec, self._lidar.spec.rays
        phase = self.time - self._scan_start
        slices = max(1, self.cfg.lidar_stream_slices)
        done = int(math.floor(phase / spec.scan_period * slices + 1e-6))  # whole slices elapsed
        due = n if done >= slices else (n * done) // slices
        if due > self._scan_fired:
            points, _, _ = self._lidar.cast(self.data, self._stream_index, slice(self._scan_fired, due))
            self._scan_parts.append((points, np.full(len(points), phase, np.float32)))
            self._scan_fired = due
        if due >= n:
            pts = [p for p, _ in self._scan_parts]
            tms = [t for _, t in self._scan_parts]
            self._scans.append(Scan(self._scan_start,
                                    np.concatenate(pts) if pts else np.zeros((0, 3), np.float32),
                                    np.concatenate(tms) if tms else np.zeros(0, np.float32),
                                    self._stream_index))
            del self._scans[:-10]  # nobody reading: keep the newest few
            self._stream_index += 1
            self._scan_start += spec.scan_period
            self._scan_fired, self._scan_parts = 0, []


def _is_descendant(m: mujoco.MjModel, body: int, ancestor: int) -> bool:
    while body > 0:
        if body == ancestor:
            return True
        body = m.body_parentid[body]
    return ancestor == 0
