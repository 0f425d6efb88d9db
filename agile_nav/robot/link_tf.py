"""The robot's link transforms for TF, from Pinocchio forward kinematics of the joint positions.

What robot_state_publisher does with a URDF, done here with the one MJCF (a1.xml): every moving link
relative to its parent link (hip, thigh, calf of each leg) for /tf, and the links fixed to another
(feet, and the sensor sites on the trunk) for /tf_static. The trunk is REP-105 `base_link`. No ROS here:
transforms are (parent, child, translation xyz, quaternion xyzw) tuples.
"""
from __future__ import annotations

import numpy as np

from agile_nav.robot import model as robot

BASE_LINK = "base_link"

Transform = tuple[str, str, np.ndarray, np.ndarray]  # parent, child, xyz, quaternion xyzw


def _link_name(body: str) -> str:
    return BASE_LINK if body == robot.BASE_BODY else body


class LinkKinematics:
    """Link transforms of the robot; one Pinocchio model and data, reused."""

    def __init__(self, mjcf_path=None):
        import pinocchio as pin

        self._pin = pin
        self.model = pin.buildModelFromMJCF(str(mjcf_path or robot.MJCF_PATH))
        self.data = self.model.createData()
        m = self.model
        body_of_joint = {}
        fixed = []  # (parent link, child link, placement in the parent's joint frame)
        for f in m.frames:
            if f.type != pin.FrameType.BODY:
                continue
            name = _link_name(f.name)
            if f.parentJoint not in body_of_joint and f.placement.isIdentity():
                body_of_joint[f.parentJoint] = name
            else:
                fixed.append((f.parentJoint, name, f.placement))
        # the moving links: joint j's body relative to its parent joint's body (liMi), per joint name
        self._moving = []
        for j in range(2, m.njoints):  # 0 universe, 1 the free flyer
            self._moving.append((body_of_joint[m.parents[j]], body_of_joint[j], j))
        self._q_index = [m.joints[j].idx_q for _, _, j in self._moving]
        names = list(m.names)
        self.joint_names = [names[j] for _, _, j in self._moving]
        missing = set(robot.JOINT_NAMES) - set(self.joint_names)
        if missing:
            raise ValueError(f"joints {sorted(missing)} not in the Pinocchio model")
        # q in robot.JOINT_NAMES order -> Pinocchio configuration slots
        self._slot = np.array([m.joints[m.getJointId(n)].idx_q for n in robot.JOINT_NAMES])
        self._q = pin.neutral(m)
        self._static = [(body_of_joint[j], child, np.array(p.translation), _quat_xyzw(pin, p))
                        for j, child, p in fixed if child != body_of_joint.get(j)]
        for site, (x, y, z, roll, pitch, yaw) in ((robot.LIDAR_SITE, robot.LIDAR_EXTRINSIC),
                                                  (robot.IMU_SITE, robot.IMU_EXTRINSIC)):
            R = pin.rpy.rpyToMatrix(roll, pitch, yaw)
            self._static.append((BASE_LINK, site, np.array([x, y, z]),
                                 _quat_xyzw(pin, pin.SE3(R, np.zeros(3)))))

    @property
    def moving_links(self) -> list[str]:
        return [child for _, child, _ in self._moving]

    def static_transforms(self) -> list[Transform]:
        """The fixed links: feet on their calves, lidar_link and imu_link on base_link."""
        return list(self._static)

    def link_transforms(self, q: np.ndarray) -> list[Transform]:
        """Every moving link in its parent link for joint positions q (robot.JOINT_NAMES order)."""
        pin = self._pin
        self._q[self._slot] = q
        pin.forwardKinematics(self.model, self.data, self._q)
        out = []
        for parent, child, j in self._moving:
            p = self.data.liMi[j]
            out.append((parent, child, np.array(p.translation), _quat_xyzw(pin, p)))
        return out


def _quat_xyzw(pin, placement) -> np.ndarray:
    return np.array(pin.Quaternion(placement.rotation).coeffs())  # Eigen order: x, y, z, w
