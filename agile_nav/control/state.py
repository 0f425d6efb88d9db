"""The robot state the controller consumes, and where it comes from.

`RobotState` uses the simulator's conventions: base position (world), quaternion (w, x, y, z), linear
velocity (world), angular velocity (body), joint q / dq in the project joint order, foot contacts.
A state source turns raw inputs into a `RobotState`; `ground_truth` copies the simulator's (or the
`/ground_truth/odom` topic's) values. A leg-kinematics + IMU estimator will be another source with
the same `state()` method.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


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

    def from_simulator(self, sim) -> RobotState:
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


STATE_SOURCES = {"ground_truth": GroundTruthSource}


def make_state_source(name: str):
    try:
        return STATE_SOURCES[name]()
    except KeyError:
        raise ValueError(f"unknown state_source {name!r}; available: {sorted(STATE_SOURCES)}") from None
