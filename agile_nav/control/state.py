"""The robot state the controller consumes, and where it comes from.

`RobotState` uses the simulator's conventions: base position (world), quaternion (w, x, y, z), linear
velocity (world), angular velocity (body), joint q / dq in the project joint order, foot contacts.
A state source turns raw inputs into a `RobotState`; `ground_truth` copies the simulator's (or the
`/ground_truth/odom` topic's) values; `estimator` runs the leg-kinematics + IMU Kalman filter of
`agile_nav.control.estimator` on IMU samples, joint states and the gait's contact phase (never on the
simulator's ground truth or its contact sensor). Both have the same `state()` method.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from agile_nav.control.estimator import ContactPhase, EstimatorSettings, LegImuEstimator


@dataclass
class RobotState:
    pos: np.ndarray
    quat: np.ndarray          # (w, x, y, z)
    lin_vel: np.ndarray       # world frame
    ang_vel: np.ndarray       # body frame
    q: np.ndarray
    dq: np.ndarray
    contacts: np.ndarray = field(default_factory=lambda: np.zeros(4, dtype=bool))

    def is_finite(self) -> bool:
        return all(np.all(np.isfinite(a)) for a in (self.pos, self.quat, self.lin_vel, self.ang_vel, self.q,
                                                    self.dq))


class GroundTruthSource:
    """State straight from the simulator (in-process) or from ground-truth messages (node)."""

    name = "ground_truth"

    def __init__(self):
        self._state: RobotState | None = None

    def from_simulator(self, sim, contact_phase: ContactPhase | None = None) -> RobotState:
        """contact_phase is not used (the simulator's own contacts are copied)."""
        pos, quat, lin_vel, ang_vel = sim.base_state()
        q, dq, _ = sim.joint_state()
        self._state = RobotState(np.array(pos, dtype=float), np.array(quat, dtype=float),
                                 np.array(lin_vel, dtype=float), np.array(ang_vel, dtype=float),
                                 np.array(q, dtype=float), np.array(dq, dtype=float),
                                 np.array(sim.foot_contacts(), dtype=bool))
        return self._state

    def set(self, state: RobotState) -> None:
        self._state = state

    def state(self) -> RobotState | None:
        return self._state


class EstimatorSource:
    """State from the leg-kinematics + IMU estimator. `update` takes one IMU sample (anything with
    `orientation`, `angular_velocity`, `linear_acceleration`, as `agile_nav.sim.imu.ImuSample`, and
    optionally its stamp `t`), the
    joint state and the gait's contact phase; a malformed or non-finite input raises ValueError and
    leaves the last state in place."""

    name = "estimator"

    def __init__(self, settings: EstimatorSettings | None = None, model=None, start=(0.0, 0.0, 0.0)):
        self.estimator = LegImuEstimator(settings, model, start[:2])
        self._state: RobotState | None = None
        self._warned_set = False

    def reset(self, start=None) -> None:
        self.estimator.reset(None if start is None else start[:2])
        self._state = None

    def update(self, t: float, imu, q, dq, contact_phase: ContactPhase | None) -> RobotState:
        phase = contact_phase if contact_phase is not None else ContactPhase.standing()
        # an IMU sample with a stamp (the node's: it arrives after the joint state of its period, so it is
        # 2-4 ms old) is carried to t by the estimator; one without (the simulator's, read at t) is taken as of t
        e = self.estimator.update(t, imu.orientation, imu.angular_velocity, imu.linear_acceleration, q, dq, phase,
                                  imu_time=getattr(imu, "t", None))
        self._state = RobotState(e.pos, e.quat, e.lin_vel, e.ang_vel, np.array(q, dtype=float),
                                 np.array(dq, dtype=float), e.contacts)
        return self._state

    def from_simulator(self, sim, contact_phase: ContactPhase | None = None) -> RobotState:
        """The simulator's sensors only: its IMU (noise and biases as configured) and joint encoders."""
        q, dq, _ = sim.joint_state()
        return self.update(sim.time, sim.imu(), q, dq, contact_phase)

    def set(self, state: RobotState) -> None:
        """A state given from outside, bypassing the filter (the controller node's ground truth, until
        the node feeds the estimator); warns once, since the estimate is then not what is used."""
        if not self._warned_set:
            warnings.warn("EstimatorSource.set: a state was given from outside; the estimator is not fed",
                          stacklevel=2)
            self._warned_set = True
        self._state = state

    def state(self) -> RobotState | None:
        return self._state


STATE_SOURCES = {"ground_truth": GroundTruthSource, "estimator": EstimatorSource}


def make_state_source(name: str, **options):
    """A state source by name; `options` go to its constructor (the estimator's settings, model, start)."""
    try:
        cls = STATE_SOURCES[name]
    except KeyError:
        raise ValueError(f"unknown state_source {name!r}; available: {sorted(STATE_SOURCES)}") from None
    return cls(**options)
