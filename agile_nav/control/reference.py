"""COM references for the MPC: a time-stamped trajectory, else a cmd_vel twist, else standing still.

`ReferenceManager.sample(t, times)` gives world-frame [x, y, yaw] and [vx, vy, wz] at future times.
cmd_vel is a body-frame twist limited to the velocity ellipse v_x^2/v_mx^2 + v_y^2/v_my^2 <= 1
(`agile_nav.ellipse.VelocityEllipse`, radially), to |w| <= w_max and, with the velocity safety
constraint's clamp on (`safety.clamp_cmd_vel`), to its safe set (`agile_nav.control.safety`); then rate-limited and integrated
into a reference pose (a "carrot") kept within a short leash of the measured pose, so tracking has
position feedback but a push never winds it up.
A stale or NaN input makes the robot slow to a stand; `reason` says why.

A trajectory is tracked with its error saturated: the reference is pulled to within `track_error_max`
(and `track_yaw_error_max`) of the robot, so a reference that jumped away (a pose jump, a late plan)
is approached at the MPC's normal pace instead of chased. One farther than `brake_distance` (or
`brake_yaw`) is not followed at all: the robot slows to a stand until a new trajectory arrives.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agile_nav.control.safety import SafetySettings, clamp_to_safe_set  # noqa: F401 - clamp: re-exported
from agile_nav.ellipse import VelocityEllipse
from agile_nav.geometry import angle_diff, world_to_body_xy
from agile_nav.params import param


@dataclass
class ReferenceSettings:
    v_max_x: float = param(1.5, "cmd_vel velocity ellipse semi-axis, body x [m/s]", gt=0)
    v_max_y: float = param(0.6, "cmd_vel velocity ellipse semi-axis, body y [m/s]", gt=0)
    w_max: float = param(2.0, "max yaw rate command [rad/s]", gt=0)
    accel_lin: float = param(2.0, "reference linear acceleration limit [m/s^2]", gt=0)
    accel_ang: float = param(4.0, "reference angular acceleration limit [rad/s^2]", gt=0)
    cmd_timeout: float = param(0.5, "cmd_vel older than this stops the robot [s]", gt=0)
    trajectory_timeout: float = param(1.0, "a trajectory not refreshed for this long stops the robot [s]", gt=0)
    leash_xy: float = param(0.1, "cmd_vel: the reference pose stays within this distance of the robot [m]", ge=0)
    leash_yaw: float = param(0.2, "cmd_vel: the reference yaw stays within this of the robot's [rad]", ge=0)
    track_error_max: float = param(0.25, "trajectory: position error saturated at this distance [m]", gt=0)
    track_yaw_error_max: float = param(0.5, "trajectory: yaw error saturated at this [rad]", gt=0)
    brake_distance: float = param(0.5, "trajectory farther than this from the robot: brake to a stand until a new one comes [m]", gt=0)
    brake_yaw: float = param(1.0, "trajectory yaw farther than this from the robot's: brake until a new one comes [rad]", gt=0)

    @property
    def ellipse(self) -> VelocityEllipse:
        """The cmd_vel limit: body-frame velocities inside the ellipse v_max_x x v_max_y (Eq. 7's form)."""
        return VelocityEllipse(self.v_max_x, self.v_max_y)


@dataclass
class Trajectory:
    times: np.ndarray   # (M,) absolute (sim) time
    pos: np.ndarray     # (M, 3) x, y, yaw (yaw unwrapped)
    vel: np.ndarray     # (M, 3) world vx, vy, wz

    def sample(self, t):
        """Cubic Hermite interpolation; before the start / after the end: hold the end point."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        T = self.times
        if len(T) == 1:
            return np.repeat(self.pos, len(t), axis=0), np.zeros((len(t), 3))
        i = np.clip(np.searchsorted(T, t, side="right") - 1, 0, len(T) - 2)
        h = T[i + 1] - T[i]
        s = np.clip((t - T[i]) / h, 0.0, 1.0)[:, None]
        p0, p1, v0, v1 = self.pos[i], self.pos[i + 1], self.vel[i] * h[:, None], self.vel[i + 1] * h[:, None]
        h00, h10, h01, h11 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2
        pos = h00 * p0 + h10 * v0 + h01 * p1 + h11 * v1
        dh00, dh10, dh01, dh11 = 6 * s**2 - 6 * s, 3 * s**2 - 4 * s + 1, -6 * s**2 + 6 * s, 3 * s**2 - 2 * s
        vel = (dh00 * p0 + dh10 * v0 + dh01 * p1 + dh11 * v1) / h[:, None]
        outside = ((t < T[0]) | (t > T[-1]))[:, None]
        return pos, np.where(outside, 0.0, vel)


class ReferenceManager:
    """safety: cmd_vel is also clamped onto the safe set of this velocity safety constraint (the MPC's),
    when given and its `clamps_cmd_vel` (independent of whether the MPC imposes it)."""

    def __init__(self, settings: ReferenceSettings, safety: SafetySettings | None = None):
        self.s = settings
        self.safety = safety
        self._ellipse = settings.ellipse
        self.cmd = np.zeros(3)            # limited target twist (body)
        self.cmd_time = -np.inf
        self.twist = np.zeros(3)          # rate-limited twist now (body)
        self.carrot = None                # reference pose [x, y, yaw]
        self.trajectory: Trajectory | None = None
        self.trajectory_time = -np.inf
        self.reason = "no reference: standing"
        self.mode = "stand"
        self._last_t = None
        self._offset = np.zeros(3)  # trajectory: shift that saturates the tracking error
        self._braking_on = None  # trajectory_time of the trajectory that was too far away, while braking

    # ---- inputs -------------------------------------------------------------------------------
    def set_cmd_vel(self, t, vx, vy, wz) -> str | None:
        """Returns an error string (and stops) for NaN / inf input, else None."""
        v = np.array([vx, vy, wz], dtype=float)
        if not np.all(np.isfinite(v)):
            self.cmd[:] = 0.0
            self.cmd_time = -np.inf
            self.reason = "non-finite cmd_vel ignored: stopping"
            return self.reason
        vx, vy = self._ellipse.limit(v[0], v[1])
        wz = float(np.clip(v[2], -self.s.w_max, self.s.w_max))
        if self.safety is not None and self.safety.clamps_cmd_vel:
            h = self.safety
            vx, vy, wz = clamp_to_safe_set(vx, vy, wz, h.l1, h.ltheta, h.threshold)
        self.cmd = np.array([vx, vy, wz])
        self.cmd_time = t
        return None

    def set_trajectory(self, t, times, pos, vel) -> str | None:
        times, pos, vel = (np.asarray(a, dtype=float) for a in (times, pos, vel))
        if (times.ndim != 1 or len(times) == 0 or pos.shape != (len(times), 3) or vel.shape != pos.shape
                or not (np.all(np.isfinite(times)) and np.all(np.isfinite(pos)) and np.all(np.isfinite(vel)))
                or np.any(np.diff(times) <= 0)):
            self.reason = "malformed or non-finite trajectory ignored"
            return self.reason
        pos = pos.copy()
        pos[:, 2] = np.unwrap(pos[:, 2])
        self.trajectory = Trajectory(times, pos, vel)
        self.trajectory_time = t
        return None

    # ---- output -------------------------------------------------------------------------------
    def _trajectory_usable(self, t) -> bool:
        tr = self.trajectory
        if tr is None or self.trajectory_time < self.cmd_time:
            return False
        # a reference never outlives its source: not refreshed in time, it is stale for good (also once
        # its own end time has passed), until a new trajectory comes
        if t - self.trajectory_time > self.s.trajectory_timeout:
            self.reason = f"trajectory stale ({t - self.trajectory_time:.2f} s old): stopping"
            return False
        return True

    def update(self, t, x, y, yaw):
        """Advance the twist ramp and carrot to time t; call once per MPC solve."""
        dt = 0.0 if self._last_t is None else max(0.0, t - self._last_t)
        self._last_t = t
        too_far = None
        if self._trajectory_usable(t):
            p, v = self.trajectory.sample(t)
            err = p[0, :2] - (x, y)
            dist = float(np.hypot(*err))
            e_yaw = float(angle_diff(p[0, 2], yaw))
            if self._braking_on is not None and self._braking_on >= self.trajectory_time:
                too_far = self.reason  # still the same far-away trajectory
            elif dist > self.s.brake_distance or abs(e_yaw) > self.s.brake_yaw:
                self._braking_on = self.trajectory_time
                too_far = (f"trajectory {dist:.2f} m / {abs(e_yaw):.2f} rad from the robot (beyond "
                           f"{self.s.brake_distance} m / {self.s.brake_yaw} rad): braking until a new one comes")
            else:
                self._braking_on = None
                self.mode = "trajectory"
                self.reason = "following trajectory" if t <= self.trajectory.times[-1] else "trajectory finished: holding"
                self._offset[:2] = err * max(0.0, 1.0 - self.s.track_error_max / dist) if dist > 0 else 0.0
                self._offset[2] = np.sign(e_yaw) * max(0.0, abs(e_yaw) - self.s.track_yaw_error_max)
                bx, by = world_to_body_xy(v[0, 0], v[0, 1], yaw)
                self.twist = np.array([bx, by, v[0, 2]])
                self.carrot = None
                return
        target = self.cmd
        if too_far is not None:
            target = np.zeros(3)
            self.reason = too_far
        elif t - self.cmd_time > self.s.cmd_timeout:
            target = np.zeros(3)
            if np.isfinite(self.cmd_time):
                self.reason = f"cmd_vel stale ({t - self.cmd_time:.2f} s old): stopping"
            elif self.trajectory is None and not self.reason.startswith("non-finite"):
                self.reason = "no reference: standing"
        else:
            self.reason = "following cmd_vel"
        self.mode = "cmd_vel" if np.any(target) or np.any(self.twist) else "stand"
        step = np.array([self.s.accel_lin, self.s.accel_lin, self.s.accel_ang]) * dt
        self.twist = self.twist + np.clip(target - self.twist, -step, step)
        if self.carrot is None:
            self.carrot = np.array([x, y, yaw], dtype=float)
        c = self.carrot
        c[2] += self.twist[2] * dt
        cs, sn = np.cos(c[2]), np.sin(c[2])
        c[0] += (cs * self.twist[0] - sn * self.twist[1]) * dt
        c[1] += (sn * self.twist[0] + cs * self.twist[1]) * dt
        # leash: keep the carrot near the robot (no wind-up after pushes or slips)
        d = c[:2] - [x, y]
        dist = np.linalg.norm(d)
        if dist > self.s.leash_xy:
            c[:2] = np.array([x, y]) + d * self.s.leash_xy / dist
        c[2] = yaw + np.clip(angle_diff(c[2], yaw), -self.s.leash_yaw, self.s.leash_yaw)

    def sample(self, times, yaw_now):
        """pos (N, 3) [x, y, yaw (unwrapped near yaw_now)], vel (N, 3) world [vx, vy, wz] at `times`
        (absolute); call `update` first."""
        times = np.asarray(times, dtype=float)
        if self.mode == "trajectory":
            pos, vel = self.trajectory.sample(times)
            pos = pos.copy()
            pos[:, 2] += yaw_now + angle_diff(pos[0, 2], yaw_now) - pos[0, 2]
            return pos - self._offset, vel
        tau = times - self._last_t
        vx, vy, wz = self.twist
        yaw = yaw_now + angle_diff(self.carrot[2], yaw_now) + wz * tau
        # exact arc integration of a constant body twist
        if abs(wz) > 1e-6:
            y0 = yaw - wz * tau
            sx = (np.sin(yaw) - np.sin(y0)) / wz
            cx = (np.cos(y0) - np.cos(yaw)) / wz
            px = self.carrot[0] + vx * sx - vy * cx
            py = self.carrot[1] + vx * cx + vy * sx
        else:
            c, s = np.cos(yaw), np.sin(yaw)
            px = self.carrot[0] + (c * vx - s * vy) * tau
            py = self.carrot[1] + (s * vx + c * vy) * tau
        c, s = np.cos(yaw), np.sin(yaw)
        vel = np.stack([c * vx - s * vy, s * vx + c * vy, np.full_like(tau, wz)], axis=1)
        return np.stack([px, py, yaw], axis=1), vel

    @property
    def moving_command(self) -> bool:
        return bool(np.any(np.abs(self.cmd) > 1e-3) and self.mode != "stand") or bool(
            np.any(np.abs(self.twist) > 1e-3))
