"""numpy <-> ROS messages: the one module that knows message layouts.

ROS-free apart from the message classes (no rclpy import: nodes and offline tools both use it).
Every function validates what it reads and raises ValueError with a sentence saying what was wrong,
so a node can log it and drop the message instead of dying.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from builtin_interfaces.msg import Duration, Time
from geometry_msgs.msg import Pose, PoseStamped, Quaternion, Transform, Twist
from nav_msgs.msg import OccupancyGrid, Odometry, Path
from sensor_msgs.msg import Image, JointState, PointCloud2, PointField
from std_msgs.msg import Header
from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint

from agile_nav.geometry import quat_from_yaw, yaw_from_quat

# ---------------------------------------------------------------- time


def stamp_to_sec(stamp) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def sec_to_stamp(t: float) -> Time:
    if not math.isfinite(t) or t < 0:
        raise ValueError(f"time {t!r} is not a finite non-negative number of seconds")
    ns = int(round(t * 1e9))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def sec_to_duration(t: float) -> Duration:
    ns = int(round(t * 1e9))
    return Duration(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def make_header(frame_id: str, t: float) -> Header:
    return Header(frame_id=frame_id, stamp=sec_to_stamp(t))


# ---------------------------------------------------------------- PointCloud2

_PF_DTYPES = {
    PointField.INT8: "i1", PointField.UINT8: "u1", PointField.INT16: "i2", PointField.UINT16: "u2",
    PointField.INT32: "i4", PointField.UINT32: "u4", PointField.FLOAT32: "f4", PointField.FLOAT64: "f8",
}
# Per-point time field names used by common drivers (Ouster "t" in ns, Velodyne "time" in s,
# Livox "offset_time" in ns, Hesai/Livox "timestamp"). Integer fields are nanoseconds.
TIME_FIELD_NAMES = ("t", "time", "offset_time", "timestamp")


@dataclass
class Cloud:
    """A point cloud as arrays: xyz (N,3) float32; intensity and per-point time (s) optional."""

    xyz: np.ndarray
    intensity: np.ndarray | None = None
    time: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.xyz)


def _cloud_dtype(msg: PointCloud2) -> np.dtype:
    endian = ">" if msg.is_bigendian else "<"
    names, formats, offsets = [], [], []
    for f in msg.fields:
        if f.datatype not in _PF_DTYPES:
            raise ValueError(f"PointCloud2 field {f.name!r} has unknown datatype {f.datatype}")
        base = endian + _PF_DTYPES[f.datatype]
        names.append(f.name)
        formats.append(base if f.count <= 1 else (base, (f.count,)))
        offsets.append(f.offset)
    try:
        return np.dtype({"names": names, "formats": formats, "offsets": offsets,
                         "itemsize": msg.point_step})
    except ValueError as e:
        raise ValueError(f"PointCloud2 fields do not fit point_step {msg.point_step}: {e}") from None


def cloud_from_msg(msg: PointCloud2) -> Cloud:
    """Any float32/float64 x, y, z layout, padding, either endianness, organised or not.

    Points with a non-finite coordinate are dropped (drivers mark missing returns with NaN).
    """
    n = msg.width * msg.height
    if n == 0:
        return Cloud(np.zeros((0, 3), np.float32))
    names = [f.name for f in msg.fields]
    for axis in ("x", "y", "z"):
        if axis not in names:
            raise ValueError(f"PointCloud2 has no {axis!r} field (fields: {names})")
    dtype = _cloud_dtype(msg)
    data = memoryview(msg.data) if not isinstance(msg.data, (bytes, bytearray)) else msg.data
    buf = np.frombuffer(data, np.uint8)
    if msg.row_step < msg.width * msg.point_step or len(buf) < msg.row_step * msg.height:
        raise ValueError(
            f"PointCloud2 data is {len(buf)} bytes, less than height {msg.height} x row_step "
            f"{msg.row_step} (width {msg.width} x point_step {msg.point_step})")
    if msg.row_step == msg.width * msg.point_step:
        pts = buf[: n * msg.point_step].view(dtype)
    else:  # rows padded at their end: drop the padding row by row
        rows = buf[: msg.row_step * msg.height].reshape(msg.height, msg.row_step)
        pts = np.ascontiguousarray(rows[:, : msg.width * msg.point_step]).reshape(-1).view(dtype)
    xyz = np.stack([pts["x"], pts["y"], pts["z"]], axis=1).astype(np.float32)
    keep = np.isfinite(xyz).all(axis=1)
    intensity = pts["intensity"].astype(np.float32)[keep] if "intensity" in names else None
    time = None
    for tname in TIME_FIELD_NAMES:
        if tname in names:
            raw = pts[tname]
            time = (raw.astype(np.float64) * 1e-9 if raw.dtype.kind in "iu"
                    else raw.astype(np.float64))[keep]
            break
    return Cloud(xyz[keep], intensity, time)


def cloud_in_frame(msg: PointCloud2, frame: str) -> Cloud:
    """`cloud_from_msg` of a message that must be in `frame`; ValueError with the reason otherwise."""
    if msg.header.frame_id != frame:
        raise ValueError(f"cloud in frame '{msg.header.frame_id}', expected '{frame}'")
    try:
        return cloud_from_msg(msg)
    except ValueError as e:
        raise ValueError(f"malformed cloud: {e}") from None


def cloud_to_msg(xyz: np.ndarray, frame_id: str, t: float, intensity: np.ndarray | None = None,
                 time: np.ndarray | None = None) -> PointCloud2:
    """Unorganised little-endian cloud: float32 x, y, z [, intensity] [, t (s from header stamp)]."""
    xyz = np.asarray(xyz, np.float32).reshape(-1, 3)
    n = len(xyz)
    cols = [("x", xyz[:, 0]), ("y", xyz[:, 1]), ("z", xyz[:, 2])]
    if intensity is not None:
        cols.append(("intensity", np.asarray(intensity, np.float32).reshape(n)))
    if time is not None:
        cols.append(("t", np.asarray(time, np.float32).reshape(n)))
    arr = np.empty(n, dtype=[(name, "<f4") for name, _ in cols])
    for name, col in cols:
        arr[name] = col
    msg = PointCloud2()
    msg.header = make_header(frame_id, t)
    msg.height, msg.width = 1, n
    msg.fields = [PointField(name=name, offset=4 * i, datatype=PointField.FLOAT32, count=1)
                  for i, (name, _) in enumerate(cols)]
    msg.is_bigendian = False
    msg.point_step = 4 * len(cols)
    msg.row_step = msg.point_step * n
    msg.is_dense = True
    msg.data = arr.tobytes()
    return msg


# ---------------------------------------------------------------- OccupancyGrid


@dataclass
class Grid:
    """Occupancy values int8 (rows = y, row 0 at origin), -1 unknown, 0..100 occupied probability."""

    data: np.ndarray
    resolution: float
    origin: tuple[float, float, float]  # x, y, yaw of cell (0, 0)'s outer corner


def grid_to_msg(grid: Grid, frame_id: str, t: float) -> OccupancyGrid:
    data = np.asarray(grid.data)
    if data.ndim != 2:
        raise ValueError(f"grid must be 2-D, got shape {data.shape}")
    msg = OccupancyGrid()
    msg.header = make_header(frame_id, t)
    msg.info.map_load_time = msg.header.stamp
    msg.info.resolution = float(grid.resolution)
    msg.info.height, msg.info.width = data.shape
    msg.info.origin = xyyaw_to_pose(*grid.origin)
    msg.data = data.astype(np.int8).ravel().tobytes()  # rclpy accepts bytes for int8[] fast
    return msg


def grid_from_msg(msg: OccupancyGrid) -> Grid:
    h, w = msg.info.height, msg.info.width
    data = np.frombuffer(_as_bytes(msg.data), np.int8) if len(msg.data) else np.zeros(0, np.int8)
    if data.size != h * w:
        raise ValueError(f"OccupancyGrid has {data.size} cells, but info says {h} x {w}")
    if not (msg.info.resolution > 0 and math.isfinite(msg.info.resolution)):
        raise ValueError(f"OccupancyGrid resolution {msg.info.resolution} is not positive")
    return Grid(data.reshape(h, w).copy(), float(msg.info.resolution),
                pose_to_xyyaw(msg.info.origin))


def _as_bytes(seq) -> bytes:
    if isinstance(seq, (bytes, bytearray)):
        return bytes(seq)
    if isinstance(seq, np.ndarray):
        return seq.astype(np.int8).tobytes()
    try:  # array.array('b') as rclpy hands it over
        return memoryview(seq).tobytes()
    except TypeError:
        return np.asarray(list(seq), np.int8).tobytes()


# ---------------------------------------------------------------- EDF (sensor_msgs/Image 32FC1)
# The mapping node's /edf: signed distance in metres per cell of the /map grid with the same header,
# row 0 = lowest y (the /map order, not image top-down order), little-endian float32.


def edf_to_msg(values: np.ndarray, frame_id: str, t: float) -> Image:
    """Signed distances (H, W) metres, row 0 = lowest y -> sensor_msgs/Image 32FC1."""
    v = np.ascontiguousarray(values, dtype="<f4")
    msg = Image(header=make_header(frame_id, t), height=v.shape[0], width=v.shape[1], encoding="32FC1",
                is_bigendian=0, step=4 * v.shape[1])
    msg.data = v.tobytes()
    return msg


def edf_from_msg(msg: Image) -> np.ndarray:
    """sensor_msgs/Image 32FC1 from the mapping node -> (H, W) float32 metres, row 0 = lowest y."""
    if msg.encoding != "32FC1":
        raise ValueError(f"EDF image encoding is {msg.encoding!r}, expected '32FC1'")
    if msg.step != 4 * msg.width or len(msg.data) != msg.step * msg.height:
        raise ValueError(f"EDF image is {len(msg.data)} bytes, expected {msg.height} x {4 * msg.width}")
    data = np.frombuffer(_as_bytes(msg.data) if not isinstance(msg.data, bytes) else msg.data,
                         dtype=">f4" if msg.is_bigendian else "<f4")
    return data.reshape(msg.height, msg.width).astype(np.float32)


# ---------------------------------------------------------------- poses and paths


def yaw_to_quat_msg(yaw: float) -> Quaternion:
    w, x, y, z = quat_from_yaw(yaw)
    return Quaternion(w=float(w), x=float(x), y=float(y), z=float(z))


def quat_msg_to_yaw(q: Quaternion) -> float:
    return yaw_from_quat(q.w, q.x, q.y, q.z)


def quat_msg_to_wxyz(q: Quaternion) -> np.ndarray:
    return np.array([q.w, q.x, q.y, q.z])


def wxyz_to_quat_msg(q: Sequence[float]) -> Quaternion:
    return Quaternion(w=float(q[0]), x=float(q[1]), y=float(q[2]), z=float(q[3]))


def xyyaw_to_pose(x: float, y: float, yaw: float, z: float = 0.0) -> Pose:
    p = Pose()
    p.position.x, p.position.y, p.position.z = float(x), float(y), float(z)
    p.orientation = yaw_to_quat_msg(yaw)
    return p


def pose_to_xyyaw(pose: Pose) -> tuple[float, float, float]:
    """(x, y, yaw); raises ValueError on NaN/inf or a quaternion far from unit length."""
    q = pose.orientation
    vals = (pose.position.x, pose.position.y, pose.position.z, q.w, q.x, q.y, q.z)
    if not all(math.isfinite(v) for v in vals):
        raise ValueError(f"pose has a non-finite value: {vals}")
    norm = math.sqrt(q.w * q.w + q.x * q.x + q.y * q.y + q.z * q.z)
    if abs(norm - 1.0) > 0.05:
        raise ValueError(f"pose orientation is not a unit quaternion (norm {norm:.3f})")
    return pose.position.x, pose.position.y, yaw_from_quat(q.w / norm, q.x / norm, q.y / norm, q.z / norm)


def pose_stamped(x: float, y: float, yaw: float, frame_id: str, t: float) -> PoseStamped:
    return PoseStamped(header=make_header(frame_id, t), pose=xyyaw_to_pose(x, y, yaw))


def path_to_msg(xyyaw: np.ndarray, frame_id: str, t: float, z: float = 0.0) -> Path:
    msg = Path(header=make_header(frame_id, t))
    msg.poses = [PoseStamped(header=msg.header, pose=xyyaw_to_pose(x, y, yaw, z))
                 for x, y, yaw in np.asarray(xyyaw, float).reshape(-1, 3)]
    return msg


def path_from_msg(msg: Path) -> np.ndarray:
    return np.array([pose_to_xyyaw(ps.pose) for ps in msg.poses], float).reshape(-1, 3)


# ---------------------------------------------------------------- odometry


@dataclass
class OdomState:
    """Pose in the parent frame; twist in the child (body) frame, as nav_msgs/Odometry has it."""

    t: float
    pos: np.ndarray  # (3,)
    quat: np.ndarray  # (4,) w, x, y, z
    lin_vel_body: np.ndarray  # (3,)
    ang_vel_body: np.ndarray  # (3,)
    frame_id: str = "odom"
    child_frame_id: str = "base_link"

    @property
    def yaw(self) -> float:
        return yaw_from_quat(*self.quat)


def odometry_to_msg(s: OdomState, pose_cov: np.ndarray | None = None,
                    twist_cov: np.ndarray | None = None) -> Odometry:
    msg = Odometry()
    msg.header = make_header(s.frame_id, s.t)
    msg.child_frame_id = s.child_frame_id
    p = msg.pose.pose
    p.position.x, p.position.y, p.position.z = (float(v) for v in s.pos)
    p.orientation = wxyz_to_quat_msg(s.quat)
    tw = msg.twist.twist
    tw.linear.x, tw.linear.y, tw.linear.z = (float(v) for v in s.lin_vel_body)
    tw.angular.x, tw.angular.y, tw.angular.z = (float(v) for v in s.ang_vel_body)
    if pose_cov is not None:
        msg.pose.covariance = np.asarray(pose_cov, float).reshape(36).tolist()
    if twist_cov is not None:
        msg.twist.covariance = np.asarray(twist_cov, float).reshape(36).tolist()
    return msg


def unit_quaternion(q) -> np.ndarray:
    """q normalised; ValueError when it is far from unit length (a zero quaternion is no orientation)."""
    q = np.asarray(q, float)
    norm = float(np.linalg.norm(q))
    if not abs(norm - 1.0) < 0.1:
        raise ValueError(f"Odometry orientation is not a unit quaternion (norm {norm:.3g})")
    return q / norm


def odometry_from_msg(msg: Odometry) -> OdomState:
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    tw = msg.twist.twist
    vals = np.array([p.x, p.y, p.z, q.w, q.x, q.y, q.z, tw.linear.x, tw.linear.y, tw.linear.z,
                     tw.angular.x, tw.angular.y, tw.angular.z])
    if not np.isfinite(vals).all():
        raise ValueError("Odometry has a non-finite value")
    quat = unit_quaternion(vals[3:7])
    return OdomState(stamp_to_sec(msg.header.stamp), vals[0:3], quat, vals[7:10], vals[10:13],
                     msg.header.frame_id, msg.child_frame_id)


def twist_to_array(msg: Twist) -> np.ndarray:
    """(vx, vy, wz) of a body-frame twist; raises on non-finite values."""
    v = np.array([msg.linear.x, msg.linear.y, msg.angular.z])
    if not np.isfinite(v).all():
        raise ValueError(f"twist has a non-finite value: {v}")
    return v


# ---------------------------------------------------------------- joint states / commands


def joint_state_to_msg(names: Sequence[str], t: float, position=None, velocity=None,
                       effort=None) -> JointState:
    msg = JointState(header=make_header("", t), name=list(names))
    for attr, arr in (("position", position), ("velocity", velocity), ("effort", effort)):
        if arr is not None:
            setattr(msg, attr, np.asarray(arr, float).tolist())
    return msg


def joint_state_from_msg(msg: JointState, names: Sequence[str]):
    """(position, velocity, effort) in the order of `names`, matched by name; an empty array field
    comes back as None. Raises ValueError on unknown or missing names, wrong lengths or NaN/inf."""
    index = {n: i for i, n in enumerate(msg.name)}
    if len(index) != len(msg.name):
        raise ValueError("JointState has duplicate joint names")
    unknown = sorted(set(msg.name) - set(names))
    if unknown:
        raise ValueError(f"JointState names unknown joints {unknown}")
    missing = [n for n in names if n not in index]
    if missing:
        raise ValueError(f"JointState lacks joints {missing}")
    order = np.array([index[n] for n in names])
    out = []
    for field in ("position", "velocity", "effort"):
        arr = np.asarray(getattr(msg, field), float)
        if arr.size == 0:
            out.append(None)
            continue
        if arr.size != len(msg.name):
            raise ValueError(f"JointState {field} has {arr.size} values for {len(msg.name)} names")
        if not np.isfinite(arr).all():
            raise ValueError(f"JointState {field} has a non-finite value")
        out.append(arr[order])
    return tuple(out)


# ---------------------------------------------------------------- COM reference trajectories


@dataclass
class Reference:
    """A sampled planar COM reference [x, y, yaw] in the world frame at absolute times t (s)."""

    t: np.ndarray  # (N,)
    p: np.ndarray  # (N, 3) x, y, yaw (yaw unwrapped along the samples)
    v: np.ndarray  # (N, 3) vx, vy, wz
    a: np.ndarray  # (N, 3) ax, ay, alpha
    frame_id: str = "map"


def reference_to_msg(ref: Reference, joint_name: str = "base_link") -> MultiDOFJointTrajectory:
    """MultiDOFJointTrajectory with one joint: header.stamp = time of the first point."""
    t0 = float(ref.t[0])
    msg = MultiDOFJointTrajectory(header=make_header(ref.frame_id, t0), joint_names=[joint_name])
    for t, p, v, a in zip(ref.t, ref.p, ref.v, ref.a):
        pt = MultiDOFJointTrajectoryPoint()
        tf = Transform()
        tf.translation.x, tf.translation.y = float(p[0]), float(p[1])
        tf.rotation = yaw_to_quat_msg(float(p[2]))
        vel, acc = Twist(), Twist()
        vel.linear.x, vel.linear.y, vel.angular.z = float(v[0]), float(v[1]), float(v[2])
        acc.linear.x, acc.linear.y, acc.angular.z = float(a[0]), float(a[1]), float(a[2])
        pt.transforms, pt.velocities, pt.accelerations = [tf], [vel], [acc]
        pt.time_from_start = sec_to_duration(float(t) - t0)
        msg.points.append(pt)
    return msg


def reference_from_msg(msg: MultiDOFJointTrajectory) -> Reference:
    """Inverse of reference_to_msg; yaw is unwrapped along the points. Raises ValueError on an empty,
    non-finite or non-increasing trajectory."""
    if not msg.points:
        raise ValueError("trajectory has no points")
    t0 = stamp_to_sec(msg.header.stamp)
    n = len(msg.points)
    t, p, v, a = np.zeros(n), np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
    for i, pt in enumerate(msg.points):
        if not pt.transforms:
            raise ValueError(f"trajectory point {i} has no transform")
        tr = pt.transforms[0]
        t[i] = t0 + pt.time_from_start.sec + pt.time_from_start.nanosec * 1e-9
        p[i] = (tr.translation.x, tr.translation.y, quat_msg_to_yaw(tr.rotation))
        if pt.velocities:
            tw = pt.velocities[0]
            v[i] = (tw.linear.x, tw.linear.y, tw.angular.z)
        if pt.accelerations:
            tw = pt.accelerations[0]
            a[i] = (tw.linear.x, tw.linear.y, tw.angular.z)
    if not (np.isfinite(t).all() and np.isfinite(p).all() and np.isfinite(v).all()
            and np.isfinite(a).all()):
        raise ValueError("trajectory has a non-finite value")
    if n > 1 and np.any(np.diff(t) <= 0):
        raise ValueError("trajectory times are not strictly increasing")
    p[:, 2] = np.unwrap(p[:, 2])
    return Reference(t, p, v, a, msg.header.frame_id)
