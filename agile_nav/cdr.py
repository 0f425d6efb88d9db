"""Serialized CDR for the 500 Hz messages, built and read with struct and numpy instead of rclpy's
message classes: sensor_msgs/JointState, sensor_msgs/Imu, nav_msgs/Odometry, rosgraph_msgs/Clock.

The bytes are what rmw_fastrtps puts on the wire for these types (and what rclpy's
`serialize_message` gives, apart from padding): a 4-byte encapsulation header (CDR little-endian,
options 0), then XCDR1 plain CDR, every primitive aligned to its own size (float64 to 8) counted
from the end of the header; strings as uint32 length (NUL included) + bytes + NUL; sequences as
uint32 count + elements (an empty float64 sequence adds no alignment); padding written as zeros.
`Publisher.publish(bytes)` sends them; a subscription created with `raw=True` hands them over.

Decoders accept bytes, bytearray or memoryview and raise CdrError (a ValueError) with a sentence
saying what is wrong: truncation, an encapsulation other than little-endian CDR, a string without
its NUL or not UTF-8, a count larger than the bytes left, too many bytes after the message. Padding
bytes are not checked (rclpy leaves them uninitialised) and a few trailing bytes are accepted:
`serialize_message` pads its output to Fast CDR's size estimate, 8 bytes more per empty float64
sequence. Values are not judged (NaN passes): that is for the node.

numpy only: no rclpy, no message classes.
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Sequence

import numpy as np

ENCAPSULATION_LE = b"\x00\x01\x00\x00"  # CDR little-endian, options 0
TRAILING_SLACK = 32  # bytes after the message that a decoder still accepts

_U32 = struct.Struct("<I")
_TIME = struct.Struct("<iI")  # builtin_interfaces/Time: int32 sec, uint32 nanosec
_ZEROS = b"\x00" * 8
_F8 = np.dtype("<f8")
_IMU_DOUBLES = 4 + 9 + 3 + 9 + 3 + 9
_ODOM_DOUBLES = 3 + 4 + 36 + 3 + 3 + 36


class CdrError(ValueError):
    """Bytes that are not a valid serialized message of the expected type."""


# ---------------------------------------------------------------- time


def stamp_from_sec(t: float) -> tuple[int, int]:
    """(sec, nanosec) of a time in seconds, rounded to the nanosecond (as conversions.sec_to_stamp)."""
    if not math.isfinite(t) or t < 0:
        raise CdrError(f"time {t!r} is not a finite non-negative number of seconds")
    ns = int(round(t * 1e9))
    return ns // 1_000_000_000, ns % 1_000_000_000


def _pack_time(sec: int, nanosec: int) -> bytes:
    try:
        return _TIME.pack(sec, nanosec)
    except struct.error as e:
        raise CdrError(f"stamp ({sec!r}, {nanosec!r}) does not fit int32 sec, uint32 nanosec: {e}") from None


# ---------------------------------------------------------------- encoding


def _string_bytes(text: str, offset: int) -> tuple[bytes, int]:
    """A CDR string (aligned to 4 first) that starts at payload `offset`; returns (bytes, new offset)."""
    if not isinstance(text, str):
        raise CdrError(f"expected a string, got {type(text).__name__} {text!r}")
    raw = text.encode("utf-8") + b"\x00"
    pad = -offset & 3
    out = _ZEROS[:pad] + _U32.pack(len(raw)) + raw
    return out, offset + len(out)


def _strings_prefix(strings: Sequence[str], offset: int) -> tuple[bytes, int]:
    """Consecutive CDR strings from payload `offset`."""
    parts = []
    for s in strings:
        b, offset = _string_bytes(s, offset)
        parts.append(b)
    return b"".join(parts), offset


def _double_array(values, count: int | None = None, what: str = "array") -> np.ndarray:
    arr = np.ascontiguousarray(values, dtype=_F8).reshape(-1)
    if count is not None and arr.size != count:
        raise CdrError(f"{what} needs {count} values, got {arr.size}")
    return arr


_EMPTY = np.zeros(0, _F8)
_JOINT_PREFIXES: dict[tuple[str, tuple[str, ...]], tuple[bytes, int]] = {}


def _joint_prefix(frame_id: str, names: tuple[str, ...]) -> tuple[bytes, int]:
    """Everything after the stamp up to the end of the names (the same for every message of a
    robot), and the payload offset where it ends."""
    key = (frame_id, names)
    hit = _JOINT_PREFIXES.get(key)
    if hit is None:
        frame, offset = _string_bytes(frame_id, 8)
        pad = -offset & 3
        body, end = _strings_prefix(names, offset + pad + 4)
        hit = (frame + _ZEROS[:pad] + _U32.pack(len(names)) + body, end)
        if len(_JOINT_PREFIXES) > 64:  # names vary without bound: do not grow forever
            _JOINT_PREFIXES.clear()
        _JOINT_PREFIXES[key] = hit
    return hit


def encode_joint_state(sec: int, nanosec: int, frame_id: str, names: Sequence[str],
                       position=None, velocity=None, effort=None) -> bytes:
    """sensor_msgs/JointState; None (or an empty array) gives an empty sequence."""
    prefix, offset = _joint_prefix(frame_id, tuple(names))
    parts = [ENCAPSULATION_LE, _pack_time(sec, nanosec), prefix]
    arrays = [_EMPTY if values is None else _double_array(values) for values in (position, velocity, effort)]
    for arr, (pad4, pad8) in zip(arrays, _sequence_pads(offset, [a.size for a in arrays])):
        parts.append(_ZEROS[:pad4] + _U32.pack(arr.size) + _ZEROS[:pad8])
        parts.append(arr.tobytes())
    return b"".join(parts)


def _sequence_pads(offset: int, sizes: Sequence[int]) -> list[tuple[int, int]]:
    """Consecutive float64 sequences of `sizes` values from payload `offset`: per sequence the padding
    before its uint32 count and between the count and the values (none for an empty sequence)."""
    out = []
    for n in sizes:
        pad4 = -offset & 3
        offset += pad4 + 4
        pad8 = (-offset & 7) if n else 0
        offset += pad8 + 8 * n
        out.append((pad4, pad8))
    return out


_HEADER_PREFIXES: dict[tuple[str, ...], tuple[bytes, int]] = {}


def _header_prefix(*frames: str) -> tuple[bytes, int]:
    """The frame string(s) after the stamp, padded to 8 for the float64 block that follows."""
    hit = _HEADER_PREFIXES.get(frames)
    if hit is None:
        body, offset = _strings_prefix(frames, 8)
        pad = -offset & 7
        hit = (body + _ZEROS[:pad], offset + pad)
        if len(_HEADER_PREFIXES) > 64:
            _HEADER_PREFIXES.clear()
        _HEADER_PREFIXES[frames] = hit
    return hit


_NO_COVARIANCE9 = np.zeros(9)
_NO_COVARIANCE36 = np.zeros(36)


def encode_imu(sec: int, nanosec: int, frame_id: str, orientation_xyzw, angular_velocity,
               linear_acceleration, orientation_covariance=None, angular_velocity_covariance=None,
               linear_acceleration_covariance=None) -> bytes:
    """sensor_msgs/Imu; quaternion in the message's order x, y, z, w; covariances 9 values, row-major
    (None: zeros)."""
    block = np.empty(_IMU_DOUBLES, _F8)
    block[0:4] = _double_array(orientation_xyzw, 4, "Imu orientation")
    block[4:13] = _NO_COVARIANCE9 if orientation_covariance is None else \
        _double_array(orientation_covariance, 9, "Imu orientation_covariance")
    block[13:16] = _double_array(angular_velocity, 3, "Imu angular_velocity")
    block[16:25] = _NO_COVARIANCE9 if angular_velocity_covariance is None else \
        _double_array(angular_velocity_covariance, 9, "Imu angular_velocity_covariance")
    block[25:28] = _double_array(linear_acceleration, 3, "Imu linear_acceleration")
    block[28:37] = _NO_COVARIANCE9 if linear_acceleration_covariance is None else \
        _double_array(linear_acceleration_covariance, 9, "Imu linear_acceleration_covariance")
    prefix, _ = _header_prefix(frame_id)
    return b"".join((ENCAPSULATION_LE, _pack_time(sec, nanosec), prefix, block.tobytes()))


def encode_odometry(sec: int, nanosec: int, frame_id: str, child_frame_id: str, position,
                    orientation_xyzw, linear, angular, pose_covariance=None,
                    twist_covariance=None) -> bytes:
    """nav_msgs/Odometry: pose in frame_id, twist (linear, angular) in child_frame_id; quaternion
    x, y, z, w; covariances 36 values, row-major (None: zeros)."""
    block = np.empty(_ODOM_DOUBLES, _F8)
    block[0:3] = _double_array(position, 3, "Odometry position")
    block[3:7] = _double_array(orientation_xyzw, 4, "Odometry orientation")
    block[7:43] = _NO_COVARIANCE36 if pose_covariance is None else \
        _double_array(pose_covariance, 36, "Odometry pose covariance")
    block[43:46] = _double_array(linear, 3, "Odometry linear velocity")
    block[46:49] = _double_array(angular, 3, "Odometry angular velocity")
    block[49:85] = _NO_COVARIANCE36 if twist_covariance is None else \
        _double_array(twist_covariance, 36, "Odometry twist covariance")
    prefix, _ = _header_prefix(frame_id, child_frame_id)
    return b"".join((ENCAPSULATION_LE, _pack_time(sec, nanosec), prefix, block.tobytes()))


def encode_clock(sec: int, nanosec: int) -> bytes:
    """rosgraph_msgs/Clock."""
    return ENCAPSULATION_LE + _pack_time(sec, nanosec)


# ---------------------------------------------------------------- encoding in place (one publisher's stream)


class _Template:
    """A message's bytes with every field but the stamp and one float64 block fixed: each encode writes
    those two in place and copies the buffer out (a node at 500 Hz builds no parts list, no join)."""

    __slots__ = ("buf", "block")

    def __init__(self, data: bytes, doubles: int):
        self.buf = bytearray(data)
        self.block = np.frombuffer(self.buf, _F8, doubles, len(data) - 8 * doubles)  # the message's tail

    def out(self, sec: int, nanosec: int) -> bytes:
        try:
            _TIME.pack_into(self.buf, 4, sec, nanosec)
        except struct.error as e:
            raise CdrError(f"stamp ({sec!r}, {nanosec!r}) does not fit int32 sec, uint32 nanosec: {e}") from None
        return bytes(self.buf)


class ImuEncoder:
    """encode_imu's bytes for one frame and fixed covariances, written in place. Not thread-safe: one
    per publishing thread."""

    def __init__(self, frame_id: str, orientation_covariance=None, angular_velocity_covariance=None,
                 linear_acceleration_covariance=None):
        self._t = _Template(encode_imu(0, 0, frame_id, (0.0, 0.0, 0.0, 1.0), np.zeros(3), np.zeros(3),
                                       orientation_covariance, angular_velocity_covariance,
                                       linear_acceleration_covariance), _IMU_DOUBLES)
        b = self._t.block
        self._orientation, self._angular, self._linear = b[0:4], b[13:16], b[25:28]

    def encode(self, sec: int, nanosec: int, orientation_xyzw, angular_velocity, linear_acceleration) -> bytes:
        self._orientation[:] = orientation_xyzw
        self._angular[:] = angular_velocity
        self._linear[:] = linear_acceleration
        return self._t.out(sec, nanosec)


class OdometryEncoder:
    """encode_odometry's bytes for one frame pair and fixed covariances, written in place. Not
    thread-safe: one per publishing thread."""

    def __init__(self, frame_id: str, child_frame_id: str, pose_covariance=None, twist_covariance=None):
        self._t = _Template(encode_odometry(0, 0, frame_id, child_frame_id, np.zeros(3), (0.0, 0.0, 0.0, 1.0),
                                            np.zeros(3), np.zeros(3), pose_covariance, twist_covariance),
                            _ODOM_DOUBLES)
        b = self._t.block
        self._position, self._orientation, self._linear, self._angular = b[0:3], b[3:7], b[43:46], b[46:49]

    def encode(self, sec: int, nanosec: int, position, orientation_xyzw, linear, angular) -> bytes:
        self._position[:] = position
        self._orientation[:] = orientation_xyzw
        self._linear[:] = linear
        self._angular[:] = angular
        return self._t.out(sec, nanosec)


class JointStateEncoder:
    """encode_joint_state's bytes for one frame and name list with position, velocity and effort of
    len(names) values each (the layout a robot's stream keeps), written in place; other sizes go through
    encode_joint_state. Not thread-safe: one per publishing thread."""

    def __init__(self, frame_id: str, names: Sequence[str]):
        self._frame_id, self._names = frame_id, tuple(names)
        n = self._n = len(self._names)
        self._t = _Template(encode_joint_state(0, 0, frame_id, self._names, np.zeros(n), np.zeros(n), np.zeros(n)), 0)
        _, offset = _joint_prefix(frame_id, self._names)
        self._fields = []
        for pad4, pad8 in _sequence_pads(offset, (n, n, n)):
            offset += pad4 + 4 + pad8
            self._fields.append(np.frombuffer(self._t.buf, _F8, n, 4 + offset))
            offset += 8 * n

    def encode(self, sec: int, nanosec: int, position, velocity, effort) -> bytes:
        p, v, e = self._fields
        try:
            if len(position) == len(velocity) == len(effort) == self._n:
                p[:], v[:], e[:] = position, velocity, effort
                return self._t.out(sec, nanosec)
        except (TypeError, ValueError):  # None, a scalar, another shape: the general path says what is wrong
            pass
        return encode_joint_state(sec, nanosec, self._frame_id, self._names, position, velocity, effort)


# ---------------------------------------------------------------- decoding


def _payload(data, type_name: str) -> memoryview:
    """The bytes after a little-endian CDR encapsulation header, as a memoryview."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise CdrError(f"{type_name}: expected serialized bytes, got {type(data).__name__}")
    view = memoryview(data).cast("B") if isinstance(data, memoryview) else memoryview(data)
    if len(view) < 4:
        raise CdrError(f"{type_name}: {len(view)} bytes, shorter than the 4-byte encapsulation header")
    kind = bytes(view[0:2])
    if kind != b"\x00\x01":
        what = "big-endian CDR" if kind == b"\x00\x00" else f"encapsulation 0x{kind.hex()}"
        raise CdrError(f"{type_name}: {what} is not supported (only little-endian plain CDR, 0x0001)")
    return view[4:]


class _Reader:
    """Reads one payload front to back; every read checks that the bytes are there."""

    __slots__ = ("buf", "pos", "type_name")

    def __init__(self, payload: memoryview, type_name: str):
        self.buf, self.pos, self.type_name = payload, 0, type_name

    def fail(self, text: str) -> CdrError:
        return CdrError(f"{self.type_name}: {text} (payload offset {self.pos}, {len(self.buf)} bytes)")

    def align(self, size: int) -> None:
        self.pos += -self.pos & (size - 1)

    def need(self, size: int, what: str) -> None:
        if self.pos + size > len(self.buf):
            raise self.fail(f"truncated in {what}: needs {size} bytes, {max(0, len(self.buf) - self.pos)} left")

    def u32(self, what: str) -> int:
        self.align(4)
        self.need(4, what)
        (value,) = _U32.unpack_from(self.buf, self.pos)
        self.pos += 4
        return value

    def time(self) -> tuple[int, int]:
        self.need(8, "header.stamp")
        sec, nanosec = _TIME.unpack_from(self.buf, self.pos)
        self.pos += 8
        return sec, nanosec

    def string(self, what: str) -> str:
        size = self.u32(what)
        if size == 0:  # not what ROS writes, but a plain empty string to a CDR reader
            return ""
        self.need(size, what)
        raw = self.buf[self.pos:self.pos + size]
        if raw[-1] != 0:
            raise self.fail(f"{what} is not NUL-terminated (length {size})")
        try:
            text = bytes(raw[:-1]).decode("utf-8")
        except UnicodeDecodeError as e:
            raise self.fail(f"{what} is not UTF-8 ({e.reason} at byte {e.start})") from None
        self.pos += size
        return text

    def doubles(self, count: int, what: str) -> np.ndarray:
        if count:
            self.align(8)
        self.need(8 * count, what)
        out = np.frombuffer(self.buf, _F8, count, self.pos).copy()
        self.pos += 8 * count
        return out

    def double_sequence(self, what: str) -> np.ndarray:
        count = self.u32(f"{what} count")
        if 8 * count > len(self.buf) - self.pos:
            raise self.fail(f"{what} claims {count} values, more than the bytes left")
        return self.doubles(count, what)

    def finish(self) -> None:
        extra = len(self.buf) - self.pos
        if extra > TRAILING_SLACK:
            raise self.fail(f"{extra} bytes after the end of the message: not a {self.type_name}?")


@dataclass(slots=True)
class JointStateData:
    """A decoded sensor_msgs/JointState; `name`, `position`, `velocity`, `effort` as the message has
    them (so conversions.joint_state_from_msg reads it too)."""

    sec: int
    nanosec: int
    frame_id: str
    name: tuple[str, ...]
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray

    @property
    def time(self) -> float:
        return self.sec + self.nanosec * 1e-9


@dataclass(slots=True)
class ImuData:
    """A decoded sensor_msgs/Imu; quaternion x, y, z, w; covariances (9,) row-major."""

    sec: int
    nanosec: int
    frame_id: str
    orientation_xyzw: np.ndarray
    orientation_covariance: np.ndarray
    angular_velocity: np.ndarray
    angular_velocity_covariance: np.ndarray
    linear_acceleration: np.ndarray
    linear_acceleration_covariance: np.ndarray

    @property
    def time(self) -> float:
        return self.sec + self.nanosec * 1e-9


@dataclass(slots=True)
class OdometryData:
    """A decoded nav_msgs/Odometry; quaternion x, y, z, w; twist in child_frame_id; covariances (36,)."""

    sec: int
    nanosec: int
    frame_id: str
    child_frame_id: str
    position: np.ndarray
    orientation_xyzw: np.ndarray
    pose_covariance: np.ndarray
    linear: np.ndarray
    angular: np.ndarray
    twist_covariance: np.ndarray

    @property
    def time(self) -> float:
        return self.sec + self.nanosec * 1e-9


class JointStateDecoder:
    """decode_joint_state with a memory of the last message's layout: a robot sends the same frame,
    names and array sizes in every message, so when every byte but the stamp and the values matches
    the last message's, only those are read; otherwise (and always the first time) the whole message
    is parsed and checked as decode_joint_state does."""

    def __init__(self):
        self._layout = None  # (size, [(lo, hi, bytes)] fixed, [(offset, count)] values, frame_id, names)

    def decode(self, data) -> JointStateData:
        fast = self._layout
        if fast is not None and isinstance(data, bytes) and len(data) == fast[0] and \
                all(data[lo:hi] == fixed for lo, hi, fixed in fast[1]):
            sec, nanosec = _TIME.unpack_from(data, 4)
            p, v, e = (np.frombuffer(data, _F8, n, at).copy() for at, n in fast[2])
            return JointStateData(sec, nanosec, fast[3], fast[4], p, v, e)
        r = _Reader(_payload(data, "JointState"), "JointState")
        sec, nanosec = r.time()
        frame_id = r.string("header.frame_id")
        count = r.u32("name count")
        if 4 * count > len(r.buf) - r.pos:
            raise r.fail(f"name claims {count} strings, more than the bytes left")
        names = tuple(r.string(f"name[{i}]") for i in range(count))
        if fast is not None and names == fast[4]:
            names = fast[4]  # the same tuple object while the names repeat (callers may cache on it)
        spans, values, arrays = [(0, 4)], [], []  # data offsets: the header; after the stamp, up to the values
        lo = 12
        for what in ("position", "velocity", "effort"):
            arrays.append(r.double_sequence(what))
            start = 4 + r.pos - 8 * arrays[-1].size
            spans.append((lo, start))
            values.append((start, arrays[-1].size))
            lo = 4 + r.pos
        r.finish()
        if isinstance(data, bytes):
            self._layout = (len(data), [(a, b, data[a:b]) for a, b in spans], values, frame_id, names)
        return JointStateData(sec, nanosec, frame_id, names, *arrays)


def decode_joint_state(data) -> JointStateData:
    return JointStateDecoder().decode(data)


def decode_imu(data) -> ImuData:
    r = _Reader(_payload(data, "Imu"), "Imu")
    sec, nanosec = r.time()
    frame_id = r.string("header.frame_id")
    v = r.doubles(_IMU_DOUBLES, "orientation, velocities and covariances")
    r.finish()
    return ImuData(sec, nanosec, frame_id, v[0:4], v[4:13], v[13:16], v[16:25], v[25:28], v[28:37])


def decode_odometry(data) -> OdometryData:
    r = _Reader(_payload(data, "Odometry"), "Odometry")
    sec, nanosec = r.time()
    frame_id = r.string("header.frame_id")
    child = r.string("child_frame_id")
    v = r.doubles(_ODOM_DOUBLES, "pose, twist and covariances")
    r.finish()
    return OdometryData(sec, nanosec, frame_id, child, v[0:3], v[3:7], v[7:43], v[43:46], v[46:49], v[49:85])


def decode_clock(data) -> tuple[int, int]:
    """rosgraph_msgs/Clock -> (sec, nanosec)."""
    r = _Reader(_payload(data, "Clock"), "Clock")
    stamp = r.time()
    r.finish()
    return stamp
