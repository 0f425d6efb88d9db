"""Leg-kinematics + IMU state estimator: a linear Kalman filter (Bledt et al. 2018, MIT Cheetah 3).

State (18): base position and velocity (world) and the four foot-centre positions (world).
Process: the IMU's specific force, rotated to the world by the IMU orientation and with gravity removed,
integrates the base velocity and position; stance feet stay put (up to the rolling of the foot sphere),
swing feet get a huge process noise, so they follow the kinematics.
Measurements, each step: per foot, foot - base from the forward kinematics of the measured joints
(rotated to the world by the IMU orientation); for stance feet, the base velocity implied by a foot at
rest (from the joint velocities and the gyro) and the foot height on the ground. How far a stance foot
is trusted comes from the gait's contact phase: its slip noise and its velocity and height noise grow
smoothly near touchdown and lift-off (`trust_window`). A scheduled stance foot is dropped for an update
(no velocity or height row, swing process noise) when its kinematic height is far above the ground
(`height_gate`) or its base-velocity measurement fails a chi-square gate (`velocity_gate`, a slip; on the
full-trust noise, `gate_max_inflation`, so a foot near touchdown is not waved through); with
no stance foot left the filter coasts on the IMU (`gate_resync`). The foot contact sensor is not used.

IMU timing: given the sample's stamp (`imu_time`, older than the joint state's t: the node's /imu
comes at half the joint rate, after the joint state of its period), the gyro is extrapolated to t along
its last slope and the orientation turned on to t (`imu_extrapolation`, `gyro_extrapolation`).

Orientation is the IMU's (an AHRS output) and is not filtered here. The gyro bias is estimated while
the gait stands (all feet down, mean angular velocity zero): the mean of the gyro then, an
exponential average after `gyro_bias_time_constant`; an
optional first-order low-pass (`gyro_lowpass_hz`) can smooth the gyro noise (off by default).

Kinematics come from the controller's `RobotModel` (its Pinocchio model and foot frames). ROS-free.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from agile_nav.control.gait import GaitScheduler
from agile_nav.control.robot_model import RobotModel
from agile_nav.geometry import rot_from_quat
from agile_nav.params import param
from agile_nav.robot import model as robot

GRAVITY = np.array([0.0, 0.0, -9.81])
N_STATE = 18


@dataclass
class EstimatorSettings:
    acceleration_process_noise: float = param(0.5, "base velocity process noise: IMU acceleration error "
                                              "[m/s^2 per sqrt(Hz)]", ge=0)
    base_position_noise: float = param(0.005, "base position process noise [m per sqrt(s)]", ge=0)
    stance_foot_noise: float = param(0.002, "stance foot process noise: slip [m per sqrt(s)]", ge=0)
    swing_foot_noise: float = param(100.0, "swing foot process noise: free to follow the kinematics [m per sqrt(s)]", ge=0)
    foot_position_noise: float = param(0.002, "kinematic foot-minus-base measurement noise [m]", gt=0)
    foot_velocity_noise: float = param(0.1, "base velocity from a stance foot: measurement noise [m/s]", gt=0)
    foot_height_noise: float = param(0.005, "stance foot height on the ground: measurement noise [m]", gt=0)
    trust_window: float = param(0.05, "stance trust ramps up over this time after touchdown, down before lift-off [s]", ge=0)
    trust_inflation: float = param(100.0, "noise std multiplier of an untrusted stance foot (1 + this at zero trust)", ge=0)
    ground_height: float = param(0.0, "ground height under stance feet, world z [m]")
    foot_radius: float = param(robot.FOOT_RADIUS, "foot sphere radius [m]: foot centre height on the ground, rolling", ge=0)
    gyro_bias_time_constant: float = param(2.0, "time constant of the gyro bias average while standing [s]; "
                                           "<= 0: no bias estimate")
    gyro_bias_max: float = param(0.05, "the gyro bias estimate is clamped to this per axis [rad/s]", ge=0)
    gyro_lowpass_hz: float = param(0.0, "first-order low-pass cutoff of the de-biased gyro [Hz]; 0: off", ge=0)
    initial_position_std: float = param(0.01, "initial base position uncertainty [m]", gt=0)
    initial_velocity_std: float = param(0.1, "initial base velocity uncertainty [m/s]", gt=0)
    max_dt: float = param(0.05, "a longer gap between samples is integrated as this long [s]", gt=0)
    velocity_gate: float = param(16.3, "chi-square gate (3 dof; 16.3 = 99.9 %) of a stance foot's base-velocity "
                                 "measurement: beyond it the foot is taken as slipping or off the ground for that "
                                 "update; 0: no gate", ge=0)
    gate_resync: int = param(250, "updates in a row in which every stance foot fails a gate before the filter "
                             "takes them anyway (the prediction drifted, not the feet); until then it coasts on the IMU, "
                             "which holds over a stumble (0.1-0.2 s) where taking the feet back after 25 updates "
                             "pulled the estimate 1.3 m/s off", ge=0)
    imu_extrapolation: bool = param(True, "turn the IMU orientation on from the sample's stamp to the update's "
                                    "time at the mean of the sample's and the extrapolated de-biased rate (the "
                                    "controller node steps on a joint state before that period's /imu arrives, so "
                                    "the sample is 2-4 ms old; needs `imu_time` in `update`)")
    gyro_extrapolation: float = param(1.0, "with `imu_time`: the gyro is extrapolated to the update's time along "
                                      "the slope of its last two samples, times this gain (0: held; 1: linear). The "
                                      "stance-foot velocity is -(omega x r + J dq), and a gyro held over a "
                                      "touchdown's pitch-rate jump biased it forward: scripts/bench_estimator.py "
                                      "--no-closed-loop --imu-timing node, 1.5 m/s forward: velocity RMSE 0.067 "
                                      "held, 0.044 linear (0.041 on the sim's IMU read at each step)", ge=0, le=1)
    accel_extrapolation: float = param(0.0, "with `imu_time`: the same for the specific force (0: held; 1: linear; "
                                       "no gain in velocity in a 1.2 m/s harness run: 0.030 with or without it, "
                                       "so off)", ge=0, le=1)
    gate_max_inflation: float = param(1.0, "the velocity gate's measurement noise takes the trust inflation up to "
                                      "this multiplier (1: the full-trust noise, whatever the trust; 1 + "
                                      "trust_inflation: all of it). Trust weighs a foot's rows; the gate asks whether "
                                      "the foot is at rest at all, and an untrusted foot is not more likely to be: a "
                                      "gate widened by the touchdown inflation passed feet scheduled down while still "
                                      "swinging or touching down sliding at 1 m/s (clutter mission, flying trot, "
                                      "64.76-64.81 s: chi-square 23-113 against the prediction, 0.0-0.6 inflated), and "
                                      "their rows pulled the estimate from 1.5 to 0.5 m/s in 50 ms", ge=1)
    height_gate: float = param(10.8, "chi-square gate (1 dof; 10.8 = 99.9 %) of a stance foot's kinematic height "
                               "above the ground (base height + foot - base): a foot that far above it is in the air "
                               "(a late touchdown, a bounce) and is taken as swinging for that update; a foot below "
                               "the ground (a hard touchdown sinking in) is not gated; 0: no gate", ge=0)


@dataclass
class ContactPhase:
    """The gait's contact schedule for the estimator: which feet are in stance and how long since their
    touchdown / until their lift-off (inf when the gait stands)."""

    stance: np.ndarray          # (4,) bool
    since_touchdown: np.ndarray  # (4,) s
    until_liftoff: np.ndarray    # (4,) s

    @classmethod
    def from_gait(cls, gait: GaitScheduler) -> "ContactPhase":
        stance = gait.contact()
        if gait.standing:
            return cls(stance, np.full(4, np.inf), np.full(4, np.inf))
        progress = gait.stance_progress()
        T = gait.gait.stance_time
        return cls(stance, np.where(stance, progress * T, 0.0), np.where(stance, (1.0 - progress) * T, 0.0))

    @classmethod
    def standing(cls) -> "ContactPhase":
        return cls(np.ones(4, dtype=bool), np.full(4, np.inf), np.full(4, np.inf))


@dataclass
class Estimate:
    pos: np.ndarray       # base position, world
    quat: np.ndarray      # (w, x, y, z), from the IMU
    lin_vel: np.ndarray   # world
    ang_vel: np.ndarray   # body, gyro minus bias
    feet: np.ndarray      # (4, 3) foot centres, world
    contacts: np.ndarray  # (4,) scheduled stance
    gyro_bias: np.ndarray


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def stance_trust(phase: ContactPhase, window: float) -> np.ndarray:
    """0..1 per foot: 0 in swing, rising smoothly over `window` after touchdown, falling before lift-off."""
    if window <= 0:
        return phase.stance.astype(float)
    return np.where(phase.stance, _smoothstep(phase.since_touchdown / window)
                    * _smoothstep(phase.until_liftoff / window), 0.0)


def _rotate_body(quat, rotation_vector):
    """quat (w, x, y, z) turned by a body-frame rotation vector: q * exp(v / 2)."""
    angle = float(np.linalg.norm(rotation_vector))
    if angle < 1e-12:
        return quat
    half = 0.5 * angle
    dw, dv = np.cos(half), np.sin(half) * np.asarray(rotation_vector) / angle
    w, v = quat[0], quat[1:]
    out = np.concatenate([[w * dw - v @ dv], w * dv + dw * v + np.cross(v, dv)])
    return out / np.linalg.norm(out)


def _finite(name, value, size):
    a = np.asarray(value, dtype=float).reshape(-1)
    if a.size != size:
        raise ValueError(f"estimator input {name} needs {size} values, got {a.size}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"estimator input {name} is not finite: {a}")
    return a


class LegImuEstimator:
    """`update(t, quat, gyro, accel, q, dq, phase)` once per sample; returns the `Estimate`."""

    def __init__(self, settings: EstimatorSettings | None = None, model: RobotModel | None = None,
                 start_xy=(0.0, 0.0)):
        self.s = settings or EstimatorSettings()
        self.model = model or RobotModel()
        self._pin_data = self.model.model.createData()  # own workspace: the controller's stays untouched
        self.start_xy = np.asarray(start_xy, dtype=float)[:2]
        self.rejected = 0
        self.gated = 0  # stance-foot velocity measurements dropped by the gate
        self._all_gated = 0  # updates in a row in which every stance foot failed the gate
        self.lifted = 0  # stance-foot updates taken as swing by the height gate
        self.reset()

    def reset(self, start_xy=None) -> None:
        if start_xy is not None:
            self.start_xy = np.asarray(start_xy, dtype=float)[:2]
        self.x = np.zeros(N_STATE)
        self.P = np.eye(N_STATE)
        self.t = None
        self.gyro_bias = np.zeros(3)
        self._bias_samples = 0
        self._gyro_filtered = None
        self._imu_last = None  # (stamp, gyro, accel) of the newest IMU sample seen, and the one before it
        self._imu_before = None
        self._stance_since = np.zeros(4)
        self._was_stance = np.ones(4, dtype=bool)
        self.estimate: Estimate | None = None

    # ---- kinematics (the controller's Pinocchio model) ----------------------------------------------
    def foot_kinematics(self, quat, ang_vel_body, q, dq):
        """Foot centres relative to the base, their velocity relative to the base (both world-aligned)
        and the feet's angular velocity (world), for the base at rest at the origin."""
        m, d = self.model.model, self._pin_data
        q_pin = self.model.to_pin_q(np.zeros(3), quat, q)
        pin.forwardKinematics(m, d, q_pin, np.concatenate([np.zeros(3), ang_vel_body, dq]))
        pin.updateFramePlacements(m, d)
        rel = np.empty((4, 3))
        vel = np.empty((4, 3))
        omega = np.empty((4, 3))
        for i, fid in enumerate(self.model.foot_frames):
            rel[i] = d.oMf[fid].translation
            v = pin.getFrameVelocity(m, d, fid, pin.LOCAL_WORLD_ALIGNED)
            vel[i], omega[i] = v.linear, v.angular
        return rel, vel, omega

    # ---- the filter ---------------------------------------------------------------------------------
    def update(self, t, quat, gyro, accel, q, dq, phase: ContactPhase, imu_time=None) -> Estimate:
        """One sample: IMU orientation (w, x, y, z), gyro (body, rad/s), specific force (body, m/s^2),
        joint q, dq, and the gait's contact phase; `imu_time`: the IMU sample's stamp when it is older than t
        (None: taken at t). Raises ValueError on a malformed or non-finite input or a time going backwards;
        the filter is then left as it was."""
        try:
            t = float(_finite("t", t, 1)[0])
            quat = _finite("orientation", quat, 4)
            gyro = _finite("angular_velocity", gyro, 3)
            accel = _finite("linear_acceleration", accel, 3)
            q = _finite("q", q, 12)
            dq = _finite("dq", dq, 12)
            stance = np.asarray(phase.stance, dtype=bool).reshape(4)
            _finite("since_touchdown", np.nan_to_num(phase.since_touchdown, posinf=0.0), 4)
            _finite("until_liftoff", np.nan_to_num(phase.until_liftoff, posinf=0.0), 4)
            norm = float(np.linalg.norm(quat))
            if not 0.5 < norm < 1.5:
                raise ValueError(f"estimator input orientation is not a unit quaternion (norm {norm:.3g})")
            if self.t is not None and t < self.t:
                raise ValueError(f"estimator input time {t} is before the last sample's {self.t}")
            imu_age = 0.0 if imu_time is None else t - float(_finite("imu_time", imu_time, 1)[0])
        except ValueError:
            self.rejected += 1
            raise
        quat = quat / norm
        gyro_at_sample = gyro
        if imu_time is not None:
            gyro, accel = self._extrapolate_imu(float(imu_time), imu_age, gyro, accel)
        dt = 0.0 if self.t is None else min(t - self.t, self.s.max_dt)
        phase = self._own_touchdowns(t, stance, phase)
        ang_vel = self._angular_velocity(gyro, dt, stance, phase)
        if self.s.imu_extrapolation and imu_age > 0:  # the mean rate over the gap: exact for a linear one
            mean_rate = 0.5 * (gyro_at_sample - self.gyro_bias + ang_vel)
            quat = _rotate_body(quat, mean_rate * min(imu_age, self.s.max_dt))
        R = rot_from_quat(*quat)
        rel, rel_vel, foot_omega = self.foot_kinematics(quat, ang_vel, q, dq)
        # a stance sphere rolls: its centre moves at omega x (r up) while the contact point rests
        rolling = np.cross(foot_omega, np.array([0.0, 0.0, self.s.foot_radius]))
        trust = stance_trust(phase, self.s.trust_window)
        if self.t is None:
            self._initialise(rel, stance)
        else:
            acc_world = R @ accel + GRAVITY
            self._predict(dt, acc_world, rolling, stance, trust)
        contact = self._contacts(rel, -rel_vel + rolling, stance, trust, dt)
        self._correct(rel, -rel_vel + rolling, contact, trust)
        self.t = t
        self.estimate = Estimate(self.x[0:3].copy(), quat, self.x[3:6].copy(), ang_vel,
                                 self.x[6:].reshape(4, 3).copy(), stance.copy(), self.gyro_bias.copy())
        return self.estimate

    def _extrapolate_imu(self, stamp, age, gyro, accel):
        """Gyro and specific force carried from the sample's stamp to the update's time along the slope of the
        last two distinct samples (scaled by the extrapolation gains)."""
        if self._imu_last is None or stamp != self._imu_last[0]:
            self._imu_before, self._imu_last = self._imu_last, (stamp, gyro.copy(), accel.copy())
        s = self.s
        if self._imu_before is None or age <= 0 or (s.gyro_extrapolation <= 0 and s.accel_extrapolation <= 0):
            return gyro, accel
        h = stamp - self._imu_before[0]
        if not 0 < h <= s.max_dt:
            return gyro, accel
        k = min(age, h) / h  # never more than one sample period ahead
        return (gyro + s.gyro_extrapolation * k * (gyro - self._imu_before[1]),
                accel + s.accel_extrapolation * k * (accel - self._imu_before[2]))

    def _own_touchdowns(self, t, stance, phase: ContactPhase) -> ContactPhase:
        # the gait reports a stand as "long in stance"; a foot that just came down is not trusted yet
        new = stance & ~self._was_stance
        self._stance_since[new] = t
        self._was_stance = stance.copy()
        own = np.where(stance, t - self._stance_since, 0.0) if self.t is not None else np.full(4, np.inf)
        return ContactPhase(stance, np.minimum(phase.since_touchdown, own), np.asarray(phase.until_liftoff, float))

    def _angular_velocity(self, gyro, dt, stance, phase) -> np.ndarray:
        s = self.s
        standing = bool(np.all(stance) and np.all(np.isinf(phase.until_liftoff)))
        if standing and s.gyro_bias_time_constant > 0 and dt > 0:
            self._bias_samples += 1  # a plain mean at first, then an exponential average
            a = max(dt / s.gyro_bias_time_constant, 1.0 / self._bias_samples)
            self.gyro_bias = np.clip(self.gyro_bias + a * (gyro - self.gyro_bias), -s.gyro_bias_max, s.gyro_bias_max)
        w = gyro - self.gyro_bias
        if s.gyro_lowpass_hz > 0 and self._gyro_filtered is not None and dt > 0:
            a = 1.0 - np.exp(-2.0 * np.pi * s.gyro_lowpass_hz * dt)
            w = self._gyro_filtered + a * (w - self._gyro_filtered)
        self._gyro_filtered = w
        return w

    def _initialise(self, rel, stance) -> None:
        s = self.s
        down = stance if np.any(stance) else np.ones(4, dtype=bool)
        z = s.ground_height + s.foot_radius - float(np.mean(rel[down, 2]))
        p = np.array([self.start_xy[0], self.start_xy[1], z])
        self.x[0:3] = p
        self.x[3:6] = 0.0
        self.x[6:] = (p + rel).reshape(-1)
        self.P = np.diag(np.concatenate([np.full(3, s.initial_position_std ** 2),
                                         np.full(3, s.initial_velocity_std ** 2),
                                         np.full(12, (s.initial_position_std + s.foot_position_noise) ** 2)]))

    def _predict(self, dt, acc_world, rolling, stance, trust) -> None:
        if dt <= 0:
            return
        s = self.s
        x = self.x
        x[0:3] += x[3:6] * dt + 0.5 * acc_world * dt * dt
        x[3:6] += acc_world * dt
        feet = x[6:].reshape(4, 3)
        feet[stance] += rolling[stance] * dt
        P = self.P
        # F = [[I, I dt, 0], [0, I, 0], [0, 0, I]]: only the position rows/columns change
        P[0:3, :] += dt * P[3:6, :]
        P[:, 0:3] += dt * P[:, 3:6]
        q = np.empty(N_STATE)
        q[0:3] = s.base_position_noise ** 2 * dt
        q[3:6] = s.acceleration_process_noise ** 2 * dt
        foot_std = np.where(stance, s.stance_foot_noise * (1.0 + (1.0 - trust) * s.trust_inflation),
                            s.swing_foot_noise)
        q[6:] = np.repeat(foot_std ** 2 * dt, 3)
        P[np.diag_indices(N_STATE)] += q

    def _contacts(self, rel, base_vel, stance, trust, dt) -> np.ndarray:
        """The scheduled stance feet the filter treats as resting on the ground this update. Out: a foot the
        kinematics put well above the ground (a late touchdown, a bounce, a leg still swinging after a
        stumble: trusted, it would pull the base height down by its height) and one whose base-velocity
        measurement fails the chi-square gate (slipping). A foot out gets the
        swing process noise, so that its kinematics no longer drag the base along. When no stance foot is
        left for `gate_resync` updates in a row the prediction is what drifted: all are taken again."""
        s = self.s
        contact = stance.copy()
        inflation = 1.0 + (1.0 - trust) * s.trust_inflation
        if s.height_gate > 0 and contact.any():
            above = self.x[2] + rel[:, 2] - (s.ground_height + s.foot_radius)
            S = self.P[2, 2] + s.foot_position_noise ** 2 + (s.foot_height_noise * inflation) ** 2
            in_air = contact & (above > 0) & (above ** 2 > s.height_gate * S)  # sunk in is still down
            if (contact & ~in_air).any():  # all "in the air" says the base height drifted: keep them
                self.lifted += int(np.count_nonzero(in_air))
                contact &= ~in_air
        if s.velocity_gate > 0 and contact.any():
            P_vv = self.P[3:6, 3:6]
            gate_inflation = np.minimum(inflation, s.gate_max_inflation)
            ok = contact.copy()
            for i in np.flatnonzero(contact):
                nu = base_vel[i] - self.x[3:6]
                S = P_vv + np.eye(3) * (s.foot_velocity_noise * gate_inflation[i]) ** 2
                ok[i] = float(nu @ np.linalg.solve(S, nu)) <= s.velocity_gate
            self.gated += int(np.count_nonzero(contact & ~ok))
            # all failing at once is a gait switch or a flight phase (feet held down while still swinging,
            # agreeing with each other and all wrong), or a stumble: coast on the IMU
            contact = ok
        if stance.any() and not contact.any():
            self._all_gated += 1
            if self._all_gated > s.gate_resync:
                self._all_gated = 0
                contact = stance.copy()
        else:
            self._all_gated = 0
        out = stance & ~contact
        if out.any() and dt > 0:  # free the foot states: a slipping or lifted foot does not stay put
            idx = 6 + 3 * np.flatnonzero(out)[:, None] + np.arange(3)
            self.P[idx.ravel(), idx.ravel()] += s.swing_foot_noise ** 2 * dt
        return contact

    def _correct(self, rel, base_vel, stance, trust) -> None:
        s = self.s
        inflation = 1.0 + (1.0 - trust) * s.trust_inflation
        # rows: foot - base (12), base velocity per stance foot (12), stance foot heights (4)
        rows = np.concatenate([np.ones(12, dtype=bool), np.repeat(stance, 3), stance])
        z = np.concatenate([rel.reshape(-1), base_vel.reshape(-1), np.full(4, s.ground_height + s.foot_radius)])
        r = np.concatenate([np.full(12, s.foot_position_noise ** 2),
                            np.repeat((s.foot_velocity_noise * inflation) ** 2, 3),
                            (s.foot_height_noise * inflation) ** 2])
        H, z, r = _MEASUREMENT[rows], z[rows], r[rows]
        P = self.P
        PHt = P @ H.T
        S = H @ PHt
        S[np.diag_indices(len(r))] += r
        K = np.linalg.solve(S, PHt.T).T
        self.x += K @ (z - H @ self.x)
        P -= K @ PHt.T
        self.P = 0.5 * (P + P.T)


def _measurement_matrix() -> np.ndarray:
    H = np.zeros((28, N_STATE))
    for i in range(4):
        H[3 * i:3 * i + 3, 0:3] = -np.eye(3)                  # foot - base
        H[3 * i:3 * i + 3, 6 + 3 * i:9 + 3 * i] = np.eye(3)
        H[12 + 3 * i:15 + 3 * i, 3:6] = np.eye(3)             # base velocity from a foot at rest
        H[24 + i, 8 + 3 * i] = 1.0                            # foot height
    return H


_MEASUREMENT = _measurement_matrix()
