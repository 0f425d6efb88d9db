"""Messages for hand-written test bags (rosbags' Jazzy types): a mission's odometry and diagnostics."""
from __future__ import annotations

import math

import numpy as np
from rosbags.typesys.stores.ros2_jazzy import (builtin_interfaces__msg__Time as Time,
                                               diagnostic_msgs__msg__DiagnosticArray as DiagArray,
                                               diagnostic_msgs__msg__DiagnosticStatus as DiagStatus,
                                               diagnostic_msgs__msg__KeyValue as KeyValue,
                                               geometry_msgs__msg__Point as Point,
                                               geometry_msgs__msg__Pose as Pose,
                                               geometry_msgs__msg__PoseStamped as PoseStamped,
                                               geometry_msgs__msg__PoseWithCovariance as PoseCov,
                                               geometry_msgs__msg__Quaternion as Quat,
                                               geometry_msgs__msg__Twist as Twist,
                                               geometry_msgs__msg__TwistWithCovariance as TwistCov,
                                               geometry_msgs__msg__Vector3 as Vec3,
                                               nav_msgs__msg__Odometry as Odometry,
                                               std_msgs__msg__Header as Header)

__all__ = ["header", "planar_pose", "odometry", "diagnostics", "PoseStamped", "Odometry", "DiagArray"]


def header(t: float, frame: str) -> Header:
    return Header(stamp=Time(sec=int(t), nanosec=int(round((t % 1) * 1e9))), frame_id=frame)


def planar_pose(x: float, y: float, yaw: float, z: float = 0.3) -> Pose:
    return Pose(position=Point(x=x, y=y, z=z), orientation=Quat(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)))


def odometry(t, x, y, yaw, vx, vy, wz, frame="world", child="base_link") -> Odometry:
    """A planar body pose and its body-frame twist."""
    return Odometry(header=header(t, frame), child_frame_id=child,
                    pose=PoseCov(pose=planar_pose(x, y, yaw), covariance=np.zeros(36)),
                    twist=TwistCov(twist=Twist(linear=Vec3(x=vx, y=vy, z=0.0), angular=Vec3(x=0.0, y=0.0, z=wz)),
                                   covariance=np.zeros(36)))


def diagnostics(t: float, name: str, level: int = 0, message: str = "", **values) -> DiagArray:
    """One node's status, its values as strings (as DiagnosticsPublisher sends them)."""
    return DiagArray(header=header(t, ""), status=[DiagStatus(
        level=level, name=name, message=message, hardware_id="agile_nav",
        values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])])
