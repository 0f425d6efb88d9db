"""Pinocchio view of the robot for the controller: mass matrix, bias forces, foot kinematics.

The controller's state convention is the simulator's: base position (world), quaternion (w, x, y, z),
linear velocity in the world frame, angular velocity in the body frame, 12 joint positions/velocities.
Pinocchio's free flyer wants the quaternion as (x, y, z, w) and the linear velocity in the body frame;
`RobotModel.update` does that change of variables once, so every caller sees world-frame quantities.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from agile_nav.geometry import rot_from_quat
from agile_nav.robot import model as robot

WORLD_ALIGNED = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


@dataclass
class Kinematics:
    """Everything one control step needs, evaluated at the measured state (world-aligned frames)."""

    M: np.ndarray            # (18, 18) mass matrix incl. rotor armature, generalized velocity [v_body, w_body, dq]
    h: np.ndarray            # (18,) Coriolis + gravity
    J_feet: np.ndarray       # (12, 18) foot-point Jacobians, world-aligned rows, 3 per foot
    dJdq_feet: np.ndarray    # (12,) foot drift accelerations J_dot v
    feet: np.ndarray         # (4, 3) foot-centre positions, world
    feet_vel: np.ndarray     # (4, 3) foot velocities, world
    com: np.ndarray          # (3,) centre of mass, world
    com_vel: np.ndarray      # (3,) CoM velocity, world
    hips: np.ndarray         # (4, 3) hip-joint positions (thigh-offset included), world
    R: np.ndarray            # (3, 3) base rotation
    v: np.ndarray            # (18,) Pinocchio generalized velocity


class RobotModel:
    """Thin wrapper around a Pinocchio model built from the same MJCF the simulator loads."""

    def __init__(self, mjcf_path: str | None = None):
        self.model = pin.buildModelFromMJCF(str(mjcf_path or robot.MJCF_PATH))
        self.data = self.model.createData()
        self._add_rotor_armature(mjcf_path)
        self.foot_frames = [self.model.getFrameId(name) for name in robot.FOOT_BODIES]
        self.thigh_frames = [self.model.getFrameId(f"{leg}_thigh") for leg in robot.LEGS]
        self.joint_damping = self._joint_damping(mjcf_path)
        self.mass = float(pin.computeTotalMass(self.model))
        self.nominal_inertia = self._standing_inertia()
        self.torque_limit = np.full(12, robot.TORQUE_LIMIT)
        self._lower = np.tril_indices(self.model.nv, -1)  # strictly lower triangle of M

    def _mujoco(self, mjcf_path):
        import mujoco

        return mujoco.MjModel.from_xml_path(str(mjcf_path or robot.MJCF_PATH))

    def _add_rotor_armature(self, mjcf_path) -> None:
        # Pinocchio's M has no rotor inertia; MuJoCo adds `armature` on the diagonal. Use the same.
        mj = self._mujoco(mjcf_path)
        arm = np.zeros(self.model.nv)
        arm[6:] = mj.dof_armature[6:]
        self.model.armature = arm

    def _joint_damping(self, mjcf_path) -> np.ndarray:
        return np.array(self._mujoco(mjcf_path).dof_damping[6:], dtype=float)

    def _standing_inertia(self) -> np.ndarray:
        """Composite rotational inertia about the CoM (body frame) in the standing pose."""
        q = self.to_pin_q(np.array([0, 0, robot.STANDING_HEIGHT]), np.array([1.0, 0, 0, 0]), robot.STANDING_Q)
        pin.ccrba(self.model, self.data, q, np.zeros(self.model.nv))
        return np.array(self.data.Ig.inertia)

    @staticmethod
    def to_pin_q(pos, quat_wxyz, q_joints) -> np.ndarray:
        w, x, y, z = quat_wxyz
        return np.concatenate([pos, [x, y, z, w], q_joints])

    def update(self, pos, quat_wxyz, lin_vel_world, ang_vel_body, q, dq) -> Kinematics:
        """Run the kinematics/dynamics for one state; all returned vectors are world-aligned."""
        model, data = self.model, self.data
        R = rot_from_quat(*quat_wxyz)
        q_pin = self.to_pin_q(pos, quat_wxyz, q)
        v = np.concatenate([R.T @ lin_vel_world, ang_vel_body, dq])
        pin.computeAllTerms(model, data, q_pin, v)  # M (upper), nle, Jacobians, CoM, kinematics
        pin.updateFramePlacements(model, data)
        M = np.array(data.M)  # Pinocchio fills the upper triangle: mirror it (by index: 4x cheaper than triu)
        M[self._lower] = M.T[self._lower]
        n = len(self.foot_frames)
        J = np.zeros((3 * n, model.nv))
        dJdq = np.zeros(3 * n)
        feet = np.zeros((n, 3))
        feet_vel = np.zeros((n, 3))
        for i, fid in enumerate(self.foot_frames):
            Ji = pin.getFrameJacobian(model, data, fid, WORLD_ALIGNED)[:3]
            J[3 * i:3 * i + 3] = Ji
            dJdq[3 * i:3 * i + 3] = pin.getFrameClassicalAcceleration(model, data, fid, WORLD_ALIGNED).linear
            feet[i] = data.oMf[fid].translation
            feet_vel[i] = Ji @ v
        # computeAllTerms leaves data.a at zero, so the classical acceleration above is J_dot v
        # (checked against finite differences in test_control.py).
        hips = np.array([data.oMf[f].translation for f in self.thigh_frames])
        return Kinematics(M=M, h=np.array(data.nle), J_feet=J, dJdq_feet=dJdq, feet=feet, feet_vel=feet_vel,
                          com=np.array(data.com[0]), com_vel=np.array(data.vcom[0]), hips=hips, R=R, v=v)
