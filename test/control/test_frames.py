"""The planner's frame in the controller's: matched poses give the transform, small changes blend in,
jumps are taken at once and counted, trajectories map over."""
import math

import numpy as np
import pytest

from agile_nav.control.frames import AlignmentSettings, FrameAlignment, compose, inverse


def test_compose_and_inverse():
    a, b = np.array([1.0, -2.0, 0.7]), np.array([0.3, 0.4, -1.1])
    np.testing.assert_allclose(compose(a, inverse(a)), 0.0, atol=1e-12)
    np.testing.assert_allclose(compose(inverse(a), compose(a, b)), b, atol=1e-12)


def test_alignment_maps_trajectories_blends_drift_and_reports_jumps():
    al = FrameAlignment(AlignmentSettings(blend=0.5, jump_distance=0.3, jump_yaw=0.2))
    T_true = np.array([0.5, -0.2, 0.1])  # controller = T * nav
    nav = np.array([[2.0, 1.0, 0.3], [2.1, 1.0, 0.3]])
    for k, t in enumerate((0.0, 0.1)):
        al.record(t, compose(T_true, nav[k]))
    assert "matches no controller pose" in al.update(5.0, nav[0])
    assert al.update(0.0, nav[0]) is None and al.T is not None
    np.testing.assert_allclose(al.T, T_true, atol=1e-12)
    # a trajectory in the nav frame lands on the controller's poses; velocities rotate
    p, v = al.to_controller(nav, np.array([[1.0, 0.0, 0.2], [1.0, 0.0, 0.2]]))
    np.testing.assert_allclose(p[1], compose(T_true, nav[1]), atol=1e-12)
    np.testing.assert_allclose(v[0], [math.cos(0.1), math.sin(0.1), 0.2], atol=1e-12)
    # 4 cm of drift: half of it taken (blend), no jump
    al.record(0.2, compose(T_true + [0.04, 0.0, 0.0], nav[1]))
    assert al.update(0.2, nav[1]) is None and al.jumps == 0
    assert al.T[0] == pytest.approx(T_true[0] + 0.02, abs=1e-9)
    # a 1 m, 0.3 rad relocalisation: taken at once, reported
    T_jump = T_true + [1.0, 0.0, 0.3]
    al.record(0.3, compose(T_jump, nav[1]))
    msg = al.update(0.3, nav[1])
    assert msg and "jumped" in msg and al.jumps == 1
    np.testing.assert_allclose(al.T, T_jump, atol=1e-9)
    assert al.update(0.3, [np.nan, 0.0, 0.0]) is None and al.jumps == 1  # a NaN pose changes nothing


def test_a_small_turn_of_the_transform_far_from_the_origin_is_not_a_jump():
    """0.02 rad of odometry yaw noise 20 m from the navigation frame's origin moves T's translation by
    0.4 m but the robot's mapped position by nothing: no jump (the clutter mission reported 19 such)."""
    al = FrameAlignment(AlignmentSettings(blend=0.2, jump_distance=0.3, jump_yaw=0.2))
    nav = np.array([20.0, 3.0, 0.4])
    al.record(0.0, nav)  # the controller's frame is the navigation frame, to start with
    assert al.update(0.0, nav) is None
    turned = np.array([0.0, 0.0, 0.02])  # the controller's estimate, turned about the robot
    own = compose(compose(compose(nav, turned), inverse(nav)), nav)
    al.record(0.1, own)
    assert al.update(0.1, nav) is None and al.jumps == 0
    assert abs(al.T[0]) + abs(al.T[1]) > 0.05  # T's translation did move (lever arm), blended in
    # the robot really displaced by 0.5 m at the same place is one
    al.record(0.2, compose(al.T, nav) + [0.5, 0.0, 0.0])
    assert "jumped" in al.update(0.2, nav) and al.jumps == 1
