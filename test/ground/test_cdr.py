"""agile_nav.cdr without ROS: known bytes (taken from rclpy/Fast DDS on this install), encode -> decode round
trips over randomized messages (names of any length, empty and full arrays, odd lengths that need alignment
padding, NaN/inf), and malformed bytes rejected with a CdrError that says what is wrong."""
from __future__ import annotations

import numpy as np
import pytest

from agile_nav import cdr
from cdr_samples import WORDS, random_doubles, random_text  # noqa: F401

N_RANDOM = 300




def random_stamp(rng) -> tuple[int, int]:
    return int(rng.integers(-2**31, 2**31)), int(rng.integers(0, 2**32))


def same(a, b) -> bool:
    """Bit-identical float arrays (NaN payloads and signed zeros included)."""
    a, b = np.asarray(a, "<f8"), np.asarray(b, "<f8")
    return a.shape == b.shape and a.tobytes() == b.tobytes()


# ---------------------------------------------------------------- known bytes

# rclpy publishing JointState(position=[1.0]) to a raw subscription on this install (Fast DDS 2.14)
JOINT_STATE_ONE_POSITION = bytes.fromhex(
    "00010000" "00000000" "00000000" "01000000" "00000000"  # header: stamp 0, frame_id "" + 3 pad
    "00000000"                                              # name: 0 strings
    "01000000" "000000000000f03f"                           # position [1.0], already 8-aligned
    "00000000" "00000000")                                  # velocity, effort: empty
# stamp (5, 7), frame "xy", names a, bcd, ef, position [1, 2, 3], no velocity, effort [4, 5, 6]: equal to
# rclpy's serialize_message at every byte that is not padding
JOINT_STATE_THREE = bytes.fromhex(
    "00010000" "05000000" "07000000" "03000000" "78790000"
    "03000000" "02000000" "61000000" "04000000" "62636400" "03000000" "65660000"
    "03000000" "000000000000f03f" "0000000000000040" "0000000000000840"  # count at 44: data at 48
    "00000000" "03000000" "0000000000001040" "0000000000001440" "0000000000001840")


def test_joint_state_bytes_are_the_known_ones():
    assert cdr.encode_joint_state(0, 0, "", [], [1.0]) == JOINT_STATE_ONE_POSITION
    assert cdr.encode_joint_state(5, 7, "xy", ["a", "bcd", "ef"], [1, 2, 3], None, [4, 5, 6]) == JOINT_STATE_THREE
    d = cdr.decode_joint_state(JOINT_STATE_THREE)
    assert (d.sec, d.nanosec, d.frame_id, d.name) == (5, 7, "xy", ("a", "bcd", "ef"))
    assert same(d.position, [1, 2, 3]) and d.velocity.size == 0 and same(d.effort, [4, 5, 6])
    assert d.time == pytest.approx(5 + 7e-9)


def test_clock_imu_odometry_layouts():
    assert cdr.encode_clock(3, 4) == bytes.fromhex("00010000" "03000000" "04000000")
    assert cdr.decode_clock(cdr.encode_clock(-1, 2**32 - 1)) == (-1, 2**32 - 1)
    # Imu: 4 + 4 + 4 + 9 ("imu_link\0") = 21 payload bytes, 3 padding to 24, then 37 doubles
    imu = cdr.encode_imu(1, 2, "imu_link", [0, 0, 0, 1], [0, 0, 0], [0, 0, 9.81])
    assert len(imu) == 4 + 24 + 8 * 37 and imu[4 + 21:4 + 24] == b"\0\0\0"
    assert np.frombuffer(imu, "<f8", 1, 4 + 24 + 8 * 3)[0] == 1.0  # w after x, y, z
    # Odometry "world" (4 + 6 -> 18 bytes), "base_link" (2 pad, 4 + 10 -> 34), pad to 40, 85 doubles
    odom = cdr.encode_odometry(0, 0, "world", "base_link", [1, 2, 3], [0, 0, 0, 1], [4, 5, 6], [7, 8, 9])
    assert len(odom) == 4 + 40 + 8 * 85
    assert same(np.frombuffer(odom, "<f8", 3, 4 + 40), [1, 2, 3])


def test_stamp_from_sec_rounds_like_the_message_conversions():
    assert cdr.stamp_from_sec(1.5) == (1, 500_000_000)
    assert cdr.stamp_from_sec(0.0019999999999) == (0, 2_000_000)
    assert cdr.stamp_from_sec(2.999999999999) == (3, 0)
    for bad in (-0.1, float("nan"), float("inf")):
        with pytest.raises(cdr.CdrError):
            cdr.stamp_from_sec(bad)


# ---------------------------------------------------------------- round trips


def random_joint_state(rng):
    names = [random_text(rng) for _ in range(int(rng.integers(0, 14)))]
    arrays = []
    for _ in range(3):
        kind = rng.integers(0, 4)
        n = 0 if kind == 0 else len(names) if kind == 1 else int(rng.integers(1, 20))
        arrays.append(None if (kind == 0 and rng.random() < 0.5) else random_doubles(rng, n))
    return (*random_stamp(rng), random_text(rng), names, *arrays)


def test_joint_state_round_trips():
    rng = np.random.default_rng(1)
    decoder = cdr.JointStateDecoder()  # one decoder throughout: its names memory must never go stale
    for _ in range(N_RANDOM):
        sec, nanosec, frame, names, *arrays = random_joint_state(rng)
        data = cdr.encode_joint_state(sec, nanosec, frame, names, *arrays)
        assert isinstance(data, bytes) and data[:4] == cdr.ENCAPSULATION_LE
        for d in (decoder.decode(data), cdr.decode_joint_state(bytearray(data)),
                  cdr.decode_joint_state(memoryview(data))):
            assert (d.sec, d.nanosec, d.frame_id, d.name) == (sec, nanosec, frame, tuple(names))
            for got, given in zip((d.position, d.velocity, d.effort), arrays):
                assert same(got, [] if given is None else given)


def test_imu_round_trips():
    rng = np.random.default_rng(2)
    for _ in range(N_RANDOM):
        sec, nanosec = random_stamp(rng)
        frame = random_text(rng)
        values = [random_doubles(rng, n) for n in (4, 9, 3, 9, 3, 9)]
        data = cdr.encode_imu(sec, nanosec, frame, values[0], values[2], values[4], values[1], values[3], values[5])
        d = cdr.decode_imu(data)
        assert (d.sec, d.nanosec, d.frame_id) == (sec, nanosec, frame)
        got = (d.orientation_xyzw, d.orientation_covariance, d.angular_velocity, d.angular_velocity_covariance,
               d.linear_acceleration, d.linear_acceleration_covariance)
        assert all(same(g, v) for g, v in zip(got, values))


def test_odometry_round_trips():
    rng = np.random.default_rng(3)
    for _ in range(N_RANDOM):
        sec, nanosec = random_stamp(rng)
        frame, child = random_text(rng), random_text(rng)
        values = [random_doubles(rng, n) for n in (3, 4, 3, 3, 36, 36)]
        data = cdr.encode_odometry(sec, nanosec, frame, child, *values)
        d = cdr.decode_odometry(data)
        assert (d.sec, d.nanosec, d.frame_id, d.child_frame_id) == (sec, nanosec, frame, child)
        got = (d.position, d.orientation_xyzw, d.linear, d.angular, d.pose_covariance, d.twist_covariance)
        assert all(same(g, v) for g, v in zip(got, values))


def test_decoded_arrays_are_writable_copies():
    d = cdr.decode_joint_state(JOINT_STATE_THREE)
    d.position[0] = 9.0
    assert cdr.decode_joint_state(JOINT_STATE_THREE).position[0] == 1.0


def test_decoded_joint_state_reads_like_a_message():
    from agile_nav import conversions as conv  # ROS message classes, no rclpy
    names = ["b", "a"]
    d = cdr.decode_joint_state(cdr.encode_joint_state(0, 0, "", names, [2.0, 1.0], [20.0, 10.0]))
    q, dq, tau = conv.joint_state_from_msg(d, ["a", "b"])
    assert same(q, [1, 2]) and same(dq, [10, 20]) and tau is None


def test_names_memory_sees_a_change_of_names():
    decoder = cdr.JointStateDecoder()
    first = cdr.encode_joint_state(0, 0, "", ["ab", "c"], [1.0, 2.0])
    second = cdr.encode_joint_state(0, 0, "", ["ab", "d"], [1.0, 2.0])
    longer = cdr.encode_joint_state(0, 0, "", ["ab", "c", "e"], [1.0, 2.0, 3.0])
    assert decoder.decode(first).name == ("ab", "c")
    assert decoder.decode(second).name == ("ab", "d")
    assert decoder.decode(longer).name == ("ab", "c", "e")
    assert decoder.decode(first).name == ("ab", "c")


# ---------------------------------------------------------------- malformed input

DECODERS = {"JointState": cdr.decode_joint_state, "Imu": cdr.decode_imu, "Odometry": cdr.decode_odometry,
            "Clock": cdr.decode_clock}
SAMPLES = {
    "JointState": JOINT_STATE_THREE,
    "Imu": cdr.encode_imu(1, 2, "imu_link", [0, 0, 0, 1], [0.1, 0.2, 0.3], [0, 0, 9.81]),
    "Odometry": cdr.encode_odometry(1, 2, "world", "base_link", [1, 2, 3], [0, 0, 0, 1], [4, 5, 6], [7, 8, 9]),
    "Clock": cdr.encode_clock(1, 2),
}


@pytest.mark.parametrize("kind", DECODERS)
def test_every_truncation_is_rejected(kind):
    data, decode = SAMPLES[kind], DECODERS[kind]
    for n in range(len(data)):
        with pytest.raises(cdr.CdrError, match=kind):
            decode(data[:n])


@pytest.mark.parametrize("kind", DECODERS)
def test_encapsulation_and_trailing_bytes(kind):
    data, decode = SAMPLES[kind], DECODERS[kind]
    with pytest.raises(cdr.CdrError, match="big-endian"):
        decode(b"\x00\x00" + data[2:])
    with pytest.raises(cdr.CdrError, match="0x0007"):  # XCDR2 little-endian
        decode(b"\x00\x07" + data[2:])
    decode(data + bytes(cdr.TRAILING_SLACK))  # rclpy's serialize_message pads to its size estimate
    with pytest.raises(cdr.CdrError, match="bytes after the end"):
        decode(data + bytes(cdr.TRAILING_SLACK + 1))
    for not_bytes in (None, "abc", [0, 1, 0, 0], np.zeros(8, np.uint8)):
        with pytest.raises(cdr.CdrError, match="expected serialized bytes"):
            decode(not_bytes)


def test_bad_strings_and_counts_are_rejected():
    data = bytearray(JOINT_STATE_THREE)
    bad = bytearray(data)
    bad[4 + 14] = ord("z")  # frame_id "xy\0" -> "xyz": no NUL
    with pytest.raises(cdr.CdrError, match="header.frame_id is not NUL-terminated"):
        cdr.decode_joint_state(bytes(bad))
    bad = bytearray(data)
    bad[4 + 32] = 0xFF  # name[1] "bcd" -> "\xffcd"
    with pytest.raises(cdr.CdrError, match=r"name\[1\] is not UTF-8"):
        cdr.decode_joint_state(bytes(bad))
    bad = bytearray(data)
    bad[4 + 16:4 + 20] = (2**32 - 1).to_bytes(4, "little")  # name count
    with pytest.raises(cdr.CdrError, match="name claims 4294967295 strings"):
        cdr.decode_joint_state(bytes(bad))
    bad = bytearray(data)
    bad[4 + 44:4 + 48] = (2**31).to_bytes(4, "little")  # position count
    with pytest.raises(cdr.CdrError, match="position claims 2147483648 values"):
        cdr.decode_joint_state(bytes(bad))
    bad = bytearray(data)
    bad[4 + 8:4 + 12] = (10**6).to_bytes(4, "little")  # frame_id length
    with pytest.raises(cdr.CdrError, match="truncated in header.frame_id"):
        cdr.decode_joint_state(bytes(bad))


def test_random_corruption_never_raises_anything_but_cdr_error():
    rng = np.random.default_rng(4)
    decoder = cdr.JointStateDecoder()
    for kind, decode in DECODERS.items():
        if kind == "JointState":
            decode = decoder.decode
        for _ in range(1500):
            data = bytearray(SAMPLES[kind])
            for _ in range(int(rng.integers(1, 4))):
                data[int(rng.integers(4, len(data)))] = int(rng.integers(0, 256))
            cut = int(rng.integers(len(data) - 8, len(data) + 1))
            try:
                decode(bytes(data[:cut]))
            except cdr.CdrError:
                pass


def test_encoders_reject_what_they_cannot_write():
    with pytest.raises(cdr.CdrError, match="Imu orientation needs 4 values"):
        cdr.encode_imu(0, 0, "imu_link", [0, 0, 1], [0, 0, 0], [0, 0, 0])
    with pytest.raises(cdr.CdrError, match="Odometry pose covariance needs 36"):
        cdr.encode_odometry(0, 0, "a", "b", [0] * 3, [0, 0, 0, 1], [0] * 3, [0] * 3, pose_covariance=np.eye(3))
    with pytest.raises(cdr.CdrError, match="does not fit int32 sec"):
        cdr.encode_clock(2**31, 0)
    with pytest.raises(cdr.CdrError, match="does not fit"):
        cdr.encode_joint_state(0, -1, "", ["a"])
    with pytest.raises(cdr.CdrError, match="expected a string"):
        cdr.encode_joint_state(0, 0, "", ["a", 3])


def test_layout_memory_reads_new_values_and_sees_any_other_change():
    """JointStateDecoder's fast path (the last message's layout): new stamps and values are read; a
    message differing anywhere else (a name's letter, the frame, an array's size) is parsed in full."""
    rng = np.random.default_rng(3)
    decoder = cdr.JointStateDecoder()
    names = ["FL_hip", "FL_thigh", "FL_calf"]
    for i in range(50):
        sec, nanosec = random_stamp(rng)
        frame, these = ("", names) if i % 5 else (random_text(rng), [n[:-1] + "X" for n in names])
        n = 3 if i % 7 else int(rng.integers(0, 6))
        arrays = [random_doubles(rng, n) for _ in range(3)]
        d = decoder.decode(cdr.encode_joint_state(sec, nanosec, frame, these, *arrays))
        assert (d.sec, d.nanosec, d.frame_id, d.name) == (sec, nanosec, frame, tuple(these))
        for got, given in zip((d.position, d.velocity, d.effort), arrays):
            assert same(got, given)
