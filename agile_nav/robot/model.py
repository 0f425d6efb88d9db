"""What every room needs to know about the A1-class robot described by `a1.xml`.

The MJCF is the single source of truth for kinematics, inertia and sensor mounts; this module names its
parts in the project-wide order (joints FL, FR, RL, RR x hip, thigh, calf; feet FL, FR, RL, RR), reads the
lidar and IMU mounts from the file's sites, and holds the motor figures that the file cannot express
(torque and velocity limits are those of the A1's motors). Every other default for a mount or a limit
(the sim's motors, the controller, the odometry and mapping extrinsics) is taken from here.
"""
from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

MJCF_PATH: Path = Path(__file__).resolve().parent / "a1.xml"

LEGS = ("FL", "FR", "RL", "RR")
FOOT_NAMES = LEGS  # foot order; foot bodies are f"{leg}_foot", foot sites f"{leg}_foot_site"
JOINT_NAMES = tuple(f"{leg}_{part}_joint" for leg in LEGS for part in ("hip", "thigh", "calf"))
FOOT_BODIES = tuple(f"{leg}_foot" for leg in LEGS)
FOOT_SITES = tuple(f"{leg}_foot_site" for leg in LEGS)

BASE_BODY = "trunk"          # the body carrying the free joint; REP-105 `base_link`
FREE_JOINT = "floating_base"
LIDAR_SITE = "lidar_link"
IMU_SITE = "imu_link"


def site_pose(name: str, mjcf: Path = MJCF_PATH) -> tuple[float, float, float, float, float, float]:
    """Pose of a site fixed to the trunk in base_link, [x, y, z, roll, pitch, yaw] (m, rad), read from
    the MJCF. Sites with a rotation or on another body are refused rather than guessed at."""
    trunk = next((b for b in ET.parse(mjcf).getroot().iter("body") if b.get("name") == BASE_BODY), None)
    site = None if trunk is None else next((s for s in trunk.findall("site") if s.get("name") == name), None)
    if site is None:
        raise ValueError(f"{mjcf}: no site {name!r} on the {BASE_BODY!r} body")
    if any(site.get(k) is not None for k in ("quat", "euler", "axisangle", "xyaxes", "zaxis")):
        raise ValueError(f"{mjcf}: site {name!r} is rotated; only a translated mount is read here")
    x, y, z = (float(v) for v in (site.get("pos") or "0 0 0").split())
    return x, y, z, 0.0, 0.0, 0.0


LIDAR_EXTRINSIC = site_pose(LIDAR_SITE)  # lidar_link in base_link [x, y, z, roll, pitch, yaw]
IMU_EXTRINSIC = site_pose(IMU_SITE)      # imu_link in base_link [x, y, z, roll, pitch, yaw]
LIDAR_OFFSET = LIDAR_EXTRINSIC[:3]       # translation only (the mounts are not rotated)
IMU_OFFSET = IMU_EXTRINSIC[:3]
IMU_ROTATION = IMU_EXTRINSIC[3:]         # [roll, pitch, yaw] of imu_link in base_link
ROBOT_GEOM_GROUP = 1         # every robot geom; the world is group 0 (the lidar sees only group 0)

NUM_JOINTS = 12
TORQUE_LIMIT = 33.5          # N m, every joint
VELOCITY_LIMIT = 21.0        # rad/s, every joint
TOTAL_MASS = 12.776          # kg, sum of the MJCF inertials
FOOT_RADIUS = 0.02           # m

# Joint ranges in radians, per joint in JOINT_NAMES order: hip +-46 deg, thigh -60..240, calf -154.5..-52.5.
_HIP = (-np.deg2rad(46.0), np.deg2rad(46.0))
_THIGH = (-np.deg2rad(60.0), np.deg2rad(240.0))
_CALF = (-np.deg2rad(154.5), np.deg2rad(-52.5))
JOINT_LOWER = np.array([_HIP[0], _THIGH[0], _CALF[0]] * 4)
JOINT_UPPER = np.array([_HIP[1], _THIGH[1], _CALF[1]] * 4)

# Standing: feet under the thigh joints (calf = -2 thigh), trunk at 0.4 cos(0.8) + foot radius ~= 0.299 m.
STAND_THIGH = 0.8
STAND_CALF = -1.6
STANDING_Q = np.array([0.0, STAND_THIGH, STAND_CALF] * 4)
STANDING_HEIGHT = 0.4 * float(np.cos(STAND_THIGH)) + FOOT_RADIUS

# Nominal foot positions in the trunk frame when standing (hip x, hip y + thigh offset, -height).
HIP_OFFSETS = np.array([[0.1805, 0.047, 0.0], [0.1805, -0.047, 0.0],
                        [-0.1805, 0.047, 0.0], [-0.1805, -0.047, 0.0]])
THIGH_OFFSET = 0.0838
THIGH_LENGTH = 0.2
CALF_LENGTH = 0.2
NOMINAL_FOOT_POSITIONS = HIP_OFFSETS + np.array(
    [[0.0, s * THIGH_OFFSET, -(STANDING_HEIGHT - FOOT_RADIUS)] for s in (1, -1, 1, -1)])


def load_mujoco():
    """The robot alone as a `mujoco.MjModel` (the simulator builds its scene from a spec instead)."""
    import mujoco

    return mujoco.MjModel.from_xml_path(str(MJCF_PATH))


def load_pinocchio():
    """The robot as a Pinocchio model with a free-flyer root (q: x y z qx qy qz qw + 12 joints)."""
    import pinocchio as pin

    return pin.buildModelFromMJCF(str(MJCF_PATH))
