"""IMU model: orientation, angular velocity and specific force at the `imu_link` site, with noise and bias.

Gyro and accelerometer each get a constant bias, drawn at reset (std `*_bias`), plus white noise per
sample (std `*_noise`); the orientation gets a small white noise rotation (an AHRS output, std
`orientation_noise` rad per axis). Ground truth comes from MuJoCo's gyro and accelerometer sensors.
"""
from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np


@dataclass
class ImuSpec:
    gyro_noise: float = 0.005          # rad/s, white, per sample
    gyro_bias: float = 0.002           # rad/s, std of the constant bias
    accel_noise: float = 0.05          # m/s^2
    accel_bias: float = 0.02           # m/s^2
    orientation_noise: float = 0.001   # rad


@dataclass
class ImuSample:
    orientation: np.ndarray          # (w, x, y, z), imu_link in world
    angular_velocity: np.ndarray     # rad/s, imu_link frame
    linear_acceleration: np.ndarray  # specific force (gravity included, +9.81 z at rest), imu_link frame


class Imu:
    def __init__(self, model: mujoco.MjModel, site: str, gyro_sensor: str, accel_sensor: str, spec: ImuSpec,
                 rng: np.random.Generator):
        self.spec = spec
        self.rng = rng
        self.site_id = model.site(site).id
        self._gyro = slice(model.sensor(gyro_sensor).adr[0], model.sensor(gyro_sensor).adr[0] + 3)
        self._accel = slice(model.sensor(accel_sensor).adr[0], model.sensor(accel_sensor).adr[0] + 3)
        self.reset()

    def reset(self) -> None:
        self.gyro_bias = self.rng.normal(0.0, self.spec.gyro_bias, 3) if self.spec.gyro_bias > 0 else np.zeros(3)
        self.accel_bias = (self.rng.normal(0.0, self.spec.accel_bias, 3) if self.spec.accel_bias > 0
                           else np.zeros(3))

    def read(self, data: mujoco.MjData) -> ImuSample:
        s = self.spec
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, data.site_xmat[self.site_id])
        if s.orientation_noise > 0:
            dq = np.zeros(4)
            mujoco.mju_axisAngle2Quat(dq, *_random_axis_angle(self.rng, s.orientation_noise))
            out = np.zeros(4)
            mujoco.mju_mulQuat(out, quat, dq)
            quat = out
        gyro = data.sensordata[self._gyro] + self.gyro_bias + self.rng.normal(0.0, s.gyro_noise, 3)
        accel = data.sensordata[self._accel] + self.accel_bias + self.rng.normal(0.0, s.accel_noise, 3)
        return ImuSample(quat, gyro, accel)


def _random_axis_angle(rng, std):
    v = rng.normal(0.0, std, 3)
    angle = float(np.linalg.norm(v))
    axis = v / angle if angle > 0 else np.array([1.0, 0.0, 0.0])
    return axis, angle
