"""Simulator core: PD stand, collapse and fall, damping timeout, lidar geometry and noise, IMU, collisions."""
import numpy as np
import pytest

from agile_nav.geometry import yaw_from_quat
from agile_nav.robot import model as rm
from agile_nav.sim.simulator import SimConfig, Simulator
from agile_nav.sim.world import Box, World

ZERO = np.zeros(12)


def _world(obstacles=(), start=(0.0, 0.0, 0.0)):
    return World("test", (-10.0, -10.0, 10.0, 10.0), start, (5.0, 0.0, 0.0), list(obstacles))


@pytest.fixture(scope="module")
def open_sim():
    return Simulator(SimConfig(lidar_stream=False), World.load("open"))


def test_pd_stand_holds_standing_height_for_10s(open_sim):
    sim = open_sim
    sim.reset((1.0, -2.0, 0.5))
    pos, quat, _, _ = sim.base_state()
    np.testing.assert_allclose(pos, [1.0, -2.0, rm.STANDING_HEIGHT])
    assert yaw_from_quat(*quat) == pytest.approx(0.5)
    heights = []
    for _ in range(50):
        for _ in range(100):
            sim.set_command(rm.STANDING_Q, ZERO, ZERO)
            sim.step()
        heights.append(sim.base_state().pos[2])
    assert sim.time == pytest.approx(10.0)
    assert not sim.fallen and sim.fall_reason == ""
    assert min(heights) > rm.STANDING_HEIGHT - 0.03 and max(heights) < rm.STANDING_HEIGHT + 0.01
    assert sim.foot_contacts().all()
    pos, quat, vel, omega = sim.base_state()
    np.testing.assert_allclose(pos[:2], [1.0, -2.0], atol=0.05)
    assert np.linalg.norm(vel) < 1e-3 and np.linalg.norm(omega) < 1e-3
    q, dq, tau = sim.joint_state()
    np.testing.assert_allclose(q, rm.STANDING_Q, atol=0.1)
    assert np.all(np.abs(tau) <= rm.TORQUE_LIMIT) and np.abs(tau).max() > 1.0  # legs carry the trunk
    assert sim.collisions == []


def test_zero_torque_collapses_and_the_fall_is_reported(open_sim):
    sim = open_sim
    sim.reset((0.0, 0.0, 0.0))
    for _ in range(500):  # 1 s
        sim.set_command(None, None, ZERO)
        sim.step()
        assert np.all(sim.joint_state().tau == 0.0)
    assert sim.fallen and "height" in sim.fall_reason
    assert 0.0 < sim.fall_time < 1.0
    assert sim.base_state().pos[2] < 0.12
    sim.reset()
    assert not sim.fallen and sim.fall_time is None


def test_no_command_times_out_into_damping_mode(open_sim):
    sim = open_sim
    sim.reset()
    sim.step(25)  # 0.05 s < the 0.1 s timeout: still holding the stand command
    assert not sim.damping_mode
    sim.step(50)
    assert sim.damping_mode
    q, dq, tau = sim.joint_state()
    np.testing.assert_allclose(tau, -sim.cfg.damping_kd * dq, atol=0.1)  # dq one physics step later
    sim.step(400)
    assert sim.fallen
    sim.set_command(rm.STANDING_Q, ZERO, ZERO)  # a command leaves damping mode
    assert not sim.damping_mode


def test_torque_is_clamped_and_bad_commands_raise(open_sim):
    sim = open_sim
    sim.reset()
    sim.set_command(None, None, np.full(12, 100.0))
    sim.step()
    np.testing.assert_allclose(sim.joint_state().tau, rm.TORQUE_LIMIT)
    for bad in (np.zeros(11), np.r_[np.zeros(11), np.nan], np.r_[np.zeros(11), np.inf]):
        with pytest.raises(ValueError):
            sim.set_command(bad, ZERO, ZERO)


def test_lidar_ranges_to_a_box_at_known_distance():
    cfg = SimConfig(lidar_rays=20000, lidar_range_noise=0.02, lidar_stream=False)
    sim = Simulator(cfg, _world([Box((3.0, 0.0), (1.0, 4.0), 0.0, 2.0)]))
    points, geoms = sim.lidar_hits()
    site = sim.data.site(rm.LIDAR_SITE)
    assert np.allclose(site.xmat.reshape(3, 3), np.eye(3), atol=1e-9)
    box = np.flatnonzero([sim.model.geom(int(g)).name == "obstacle_0" for g in geoms])
    face = points[box]
    expected_x = 2.5 - site.xpos[0]
    # hits on the box's near face (not its top edge): x in lidar_link is the face distance + noise
    front = face[face[:, 2] < 2.0 - site.xpos[2] - 0.05]
    assert len(front) > 300
    err = front[:, 0] - expected_x
    assert abs(err.mean()) < 0.005
    assert 0.012 < err.std() < 0.025  # range noise 0.02 m, seen through cos(angle) of the ray
    # the box spans |y| <= 2 m: every face point lies inside it
    assert np.all(np.abs(front[:, 1]) <= 2.0 + 0.05)
    # no point on the robot itself, none closer than min range, floor hits beyond max range dropped
    ranges = np.linalg.norm(points, axis=1)
    assert ranges.min() > 0.5 and ranges.max() <= cfg.lidar_max_range + 0.1
    assert np.all(points[:, 2] >= -site.xpos[2] - 0.1)  # nothing below the floor


def test_lidar_field_of_view_noise_free_floor_and_non_repetition():
    cfg = SimConfig(lidar_rays=5000, lidar_range_noise=0.0, lidar_max_range=40.0, lidar_stream=False)
    sim = Simulator(cfg, World.load("open"))
    p1, t1 = sim.lidar_scan()
    p2, _ = sim.lidar_scan()
    pos, quat = sim.lidar_pose()  # world = lidar pose * points
    np.testing.assert_allclose(pos, sim.base_state().pos + rm.LIDAR_OFFSET, atol=1e-9)
    np.testing.assert_allclose(quat, [1, 0, 0, 0], atol=1e-9)
    h = sim.data.site(rm.LIDAR_SITE).xpos[2]
    # open floor: only rays pointing down hit, at z = -h, out to max range
    np.testing.assert_allclose(p1[:, 2], -h, atol=1e-4)
    elev = np.degrees(np.arctan2(p1[:, 2], np.hypot(p1[:, 0], p1[:, 1])))
    assert elev.min() >= -7.01 and elev.max() < 0
    assert np.linalg.norm(p1, axis=1).max() <= 40.0
    assert 0.0 <= t1.min() and t1.max() < 0.1 and t1.dtype == np.float32
    az = np.arctan2(p1[:, 1], p1[:, 0])
    assert np.histogram(az, bins=8)[0].min() > 0.8 * len(az) / 8  # 360 deg horizontal, evenly
    # successive scans do not repeat the same directions
    d1 = p1 / np.linalg.norm(p1, axis=1, keepdims=True)
    d2 = p2 / np.linalg.norm(p2, axis=1, keepdims=True)
    n = min(len(d1), len(d2))
    assert np.abs(d1[:n] - d2[:n]).max() > 0.01


def test_streamed_scans_follow_sim_time():
    cfg = SimConfig(lidar_rays=2000, lidar_stream=True)
    sim = Simulator(cfg, _world([Box((3.0, 0.0), (1.0, 4.0), 0.0, 2.0)]))
    scans = []
    for _ in range(125):  # 0.25 s
        sim.set_command(rm.STANDING_Q, ZERO, ZERO)
        sim.step()
        scan = sim.pop_scan()
        if scan is not None:
            scans.append((sim.time, scan))
    assert [s.stamp for _, s in scans] == pytest.approx([0.0, 0.1])
    for done_at, scan in scans:
        assert done_at == pytest.approx(scan.stamp + 0.1)
        assert len(scan.points) == len(scan.times) > 500 and scan.points.dtype == np.float32
        assert scan.times.min() >= 0.0 and scan.times.max() <= 0.1 + 1e-6
        # fired in bursts over the period (10 by default), not at once
        np.testing.assert_allclose(np.unique(scan.times), np.arange(1, 11) * 0.01, atol=1e-6)
    assert scans[0][1].index == 0 and scans[1][1].index == 1


def test_imu_at_rest_reads_gravity_and_no_rotation(open_sim):
    sim = open_sim
    sim.reset()
    for _ in range(1000):  # settle the sag after reset
        sim.set_command(rm.STANDING_Q, ZERO, ZERO)
        sim.step()
    samples = []
    for _ in range(50):
        sim.set_command(rm.STANDING_Q, ZERO, ZERO)
        sim.step()
        samples.append(sim.imu())
    acc = np.mean([s.linear_acceleration for s in samples], axis=0)
    gyro = np.mean([s.angular_velocity for s in samples], axis=0)
    rot = sim.data.site(rm.IMU_SITE).xmat.reshape(3, 3)
    np.testing.assert_allclose(acc, rot.T @ [0, 0, 9.81], atol=0.15)  # specific force: gravity up
    np.testing.assert_allclose(gyro, 0.0, atol=0.02)
    assert np.std([s.linear_acceleration[2] for s in samples]) > 0.01  # noise is on
    q = samples[-1].orientation
    assert abs(np.linalg.norm(q) - 1) < 1e-9 and abs(q[0]) > 0.999


def test_collision_with_an_obstacle_is_reported_once_per_contact():
    sim = Simulator(SimConfig(lidar_stream=False), _world([Box((0.45, 0.0), (0.5, 2.0), 0.0, 1.0)]))
    for _ in range(50):
        sim.set_command(rm.STANDING_Q, ZERO, ZERO)
        sim.step()
    assert sim.collisions, "front legs overlap the box"
    events = {(e.robot_geom, e.obstacle_geom) for e in sim.collisions}
    assert all(o == "obstacle_0" for _, o in events)
    assert any(r.startswith("FL_") or r.startswith("FR_") or r == "trunk" for r, _ in events)
    assert len(sim.collisions) <= 10  # a lasting contact is one event, not one per step
    assert all(0.0 < e.time <= sim.time for e in sim.collisions)
    # the floor is never a collision
    assert all("floor" not in (e.robot_geom, e.obstacle_geom) for e in sim.collisions)


def test_bad_config_is_rejected():
    with pytest.raises(ValueError, match="multiple"):
        Simulator(SimConfig(physics_dt=0.0015, control_dt=0.002, lidar_stream=False), World.load("open"))
    with pytest.raises(ValueError, match="kp"):
        Simulator(SimConfig(kp=[1.0, 2.0], lidar_stream=False), World.load("open"))


def test_same_seed_same_run():
    """Given the same commands, two simulators agree bit for bit (what lockstep relies on)."""
    runs = []
    for _ in range(2):
        sim = Simulator(SimConfig(seed=3, lidar_rays=500, lidar_stream=True), World.load("doorway"))
        rng = np.random.default_rng(1)
        for _ in range(100):
            sim.set_command(rm.STANDING_Q + rng.normal(0, 0.05, 12), ZERO, rng.normal(0, 1.0, 12))
            sim.step()
        runs.append((sim.data.qpos.copy(), sim.imu().linear_acceleration, sim.pop_scan().points))
    for a, b in zip(*runs):
        np.testing.assert_array_equal(a, b)
