"""Round trips of agile_nav.conversions, odd PointCloud2 layouts included."""
import math

import numpy as np
import pytest
from geometry_msgs.msg import Twist
from nav_msgs.msg import OccupancyGrid
from sensor_msgs.msg import JointState, PointCloud2, PointField

from agile_nav import conversions as cv
from agile_nav.geometry import wrap_angle

rng = np.random.default_rng(0)


def test_cloud_round_trip_with_intensity_and_time():
    xyz = rng.normal(size=(2000, 3)).astype(np.float32)
    inten = rng.uniform(0, 255, 2000).astype(np.float32)
    t = np.linspace(0, 0.1, 2000).astype(np.float32)
    msg = cv.cloud_to_msg(xyz, "lidar_link", 12.5, inten, t)
    assert msg.header.frame_id == "lidar_link" and msg.header.stamp.sec == 12
    back = cv.cloud_from_msg(msg)
    np.testing.assert_array_equal(back.xyz, xyz)
    np.testing.assert_array_equal(back.intensity, inten)
    np.testing.assert_allclose(back.time, t, atol=1e-7)


def test_empty_cloud():
    msg = cv.cloud_to_msg(np.zeros((0, 3)), "lidar_link", 0.0)
    assert msg.width == 0 and len(msg.data) == 0
    back = cv.cloud_from_msg(msg)
    assert back.xyz.shape == (0, 3)


def _custom_cloud(pts, big_endian: bool, height: int = 1, row_pad: int = 0):
    """x, y, z as float64 at odd offsets, padding between fields, uint32 ns time ("t")."""
    endian = ">" if big_endian else "<"
    dtype = np.dtype({"names": ["t", "x", "y", "z", "ring"],
                      "formats": [endian + "u4", endian + "f8", endian + "f8", endian + "f8",
                                  endian + "u2"],
                      "offsets": [0, 8, 16, 24, 36], "itemsize": 48})
    arr = np.zeros(len(pts), dtype)
    arr["x"], arr["y"], arr["z"] = pts[:, 0], pts[:, 1], pts[:, 2]
    arr["t"] = np.arange(len(pts)) * 1000
    msg = PointCloud2()
    msg.height, msg.width = height, len(pts) // height
    msg.is_bigendian = big_endian
    msg.point_step = 48
    msg.row_step = 48 * msg.width + row_pad
    rows = arr.tobytes()
    data = b"".join(rows[r * 48 * msg.width:(r + 1) * 48 * msg.width] + b"\0" * row_pad
                    for r in range(height))
    msg.data = data
    msg.fields = [PointField(name="t", offset=0, datatype=PointField.UINT32, count=1),
                  PointField(name="x", offset=8, datatype=PointField.FLOAT64, count=1),
                  PointField(name="y", offset=16, datatype=PointField.FLOAT64, count=1),
                  PointField(name="z", offset=24, datatype=PointField.FLOAT64, count=1),
                  PointField(name="ring", offset=36, datatype=PointField.UINT16, count=1)]
    return msg


@pytest.mark.parametrize("big_endian", [False, True])
def test_cloud_odd_layout_both_endiannesses_organised_with_row_padding(big_endian):
    pts = rng.normal(size=(60, 3))
    pts[7] = np.nan  # a missing return
    msg = _custom_cloud(pts, big_endian, height=3, row_pad=16)
    back = cv.cloud_from_msg(msg)
    keep = np.isfinite(pts).all(axis=1)
    assert len(back) == 59
    np.testing.assert_allclose(back.xyz, pts[keep].astype(np.float32))
    np.testing.assert_allclose(back.time, (np.arange(60) * 1e-6)[keep])
    assert back.intensity is None


def test_cloud_rejects_truncated_data_and_missing_fields():
    msg = cv.cloud_to_msg(rng.normal(size=(10, 3)), "l", 0.0)
    msg.data = bytes(msg.data)[:-4]
    with pytest.raises(ValueError, match="less than"):
        cv.cloud_from_msg(msg)
    msg = cv.cloud_to_msg(rng.normal(size=(10, 3)), "l", 0.0)
    msg.fields = msg.fields[:2]
    with pytest.raises(ValueError, match="'z'"):
        cv.cloud_from_msg(msg)


def test_grid_round_trip():
    data = rng.integers(-1, 101, size=(7, 11)).astype(np.int8)
    g = cv.Grid(data, 0.05, (-1.0, 2.0, 0.0))
    msg = cv.grid_to_msg(g, "map", 3.0)
    assert isinstance(msg, OccupancyGrid) and msg.info.width == 11 and msg.info.height == 7
    back = cv.grid_from_msg(msg)
    np.testing.assert_array_equal(back.data, data)
    assert back.resolution == pytest.approx(0.05) and back.origin[:2] == pytest.approx((-1.0, 2.0))


def test_grid_rejects_wrong_size():
    msg = cv.grid_to_msg(cv.Grid(np.zeros((4, 4), np.int8), 0.1, (0, 0, 0)), "map", 0.0)
    msg.info.width = 5
    with pytest.raises(ValueError, match="cells"):
        cv.grid_from_msg(msg)


def test_pose_path_quaternion_round_trip():
    for yaw in np.linspace(-3.1, 3.1, 13):
        x, y, th = cv.pose_to_xyyaw(cv.xyyaw_to_pose(1.5, -2.0, yaw))
        assert (x, y) == (1.5, -2.0) and abs(wrap_angle(th - yaw)) < 1e-9
    arr = np.c_[rng.normal(size=(20, 2)), rng.uniform(-3, 3, 20)]
    back = cv.path_from_msg(cv.path_to_msg(arr, "map", 1.0))
    np.testing.assert_allclose(back[:, :2], arr[:, :2])
    np.testing.assert_allclose(wrap_angle(back[:, 2] - arr[:, 2]), 0, atol=1e-9)


def test_pose_rejects_nan_and_non_unit_quaternion():
    p = cv.xyyaw_to_pose(0, 0, 0)
    p.position.x = math.nan
    with pytest.raises(ValueError, match="non-finite"):
        cv.pose_to_xyyaw(p)
    p = cv.xyyaw_to_pose(0, 0, 0)
    p.orientation.w = 0.0
    with pytest.raises(ValueError, match="unit quaternion"):
        cv.pose_to_xyyaw(p)


def test_odometry_round_trip():
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    s = cv.OdomState(4.25, rng.normal(size=3), q, rng.normal(size=3), rng.normal(size=3), "odom",
                     "base_link")
    back = cv.odometry_from_msg(cv.odometry_to_msg(s, np.eye(6) * 0.01, np.eye(6) * 0.1))
    assert back.t == pytest.approx(4.25)
    for a in ("pos", "quat", "lin_vel_body", "ang_vel_body"):
        np.testing.assert_allclose(getattr(back, a), getattr(s, a))
    assert back.frame_id == "odom" and back.child_frame_id == "base_link"


def test_joint_state_matched_by_name_and_validated():
    names = ["a", "b", "c"]
    msg = JointState(name=["c", "a", "b"], position=[3.0, 1.0, 2.0], velocity=[], effort=[30., 10., 20.])
    q, dq, tau = cv.joint_state_from_msg(msg, names)
    np.testing.assert_array_equal(q, [1, 2, 3])
    assert dq is None
    np.testing.assert_array_equal(tau, [10, 20, 30])
    with pytest.raises(ValueError, match="unknown"):
        cv.joint_state_from_msg(JointState(name=["a", "b", "x"], position=[0., 0., 0.]), names)
    with pytest.raises(ValueError, match="lacks"):
        cv.joint_state_from_msg(JointState(name=["a", "b"], position=[0., 0.]), names)
    with pytest.raises(ValueError, match="2 values for 3"):
        cv.joint_state_from_msg(JointState(name=["a", "b", "c"], position=[0., 0.]), names)
    with pytest.raises(ValueError, match="non-finite"):
        cv.joint_state_from_msg(JointState(name=["a", "b", "c"], position=[0., math.nan, 0.]), names)


def test_reference_round_trip_unwraps_yaw():
    t = 10.0 + np.arange(41) * 0.05
    yaw = wrap_angle(3.0 + 0.5 * (t - 10))  # crosses +-pi
    p = np.c_[np.cos(t), np.sin(t), np.unwrap(yaw)]
    v, a = rng.normal(size=(41, 3)), rng.normal(size=(41, 3))
    back = cv.reference_from_msg(cv.reference_to_msg(cv.Reference(t, p, v, a, "map")))
    np.testing.assert_allclose(back.t, t, atol=1e-9)
    np.testing.assert_allclose(back.p, p, atol=1e-9)
    np.testing.assert_allclose(back.v, v)
    np.testing.assert_allclose(back.a, a)


def test_reference_rejects_bad_times():
    t = np.array([0.0, 0.1, 0.1])
    z = np.zeros((3, 3))
    with pytest.raises(ValueError, match="increasing"):
        cv.reference_from_msg(cv.reference_to_msg(cv.Reference(t, z, z, z)))


def test_twist_rejects_nan():
    tw = Twist()
    tw.linear.x = math.inf
    with pytest.raises(ValueError):
        cv.twist_to_array(tw)
