"""The A1-class MJCF reads the same in MuJoCo and in Pinocchio (mass, joints, inertia, kinematics)."""
import mujoco
import numpy as np
import pinocchio as pin
import pytest

from agile_nav.robot import model as rm


@pytest.fixture(scope="module")
def models():
    m = rm.load_mujoco()
    pm = rm.load_pinocchio()
    return m, mujoco.MjData(m), pm, pm.createData()


def _random_configs(n, seed=0):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        quat = rng.normal(size=4)
        quat /= np.linalg.norm(quat)
        q = np.concatenate([rng.uniform(-1, 1, 3), quat, rng.uniform(rm.JOINT_LOWER, rm.JOINT_UPPER)])
        yield q


def _to_pinocchio(q_mj):
    """MuJoCo qpos (x y z, qw qx qy qz, joints) -> Pinocchio q (x y z, qx qy qz qw, joints)."""
    q = q_mj.copy()
    q[3:7] = q_mj[[4, 5, 6, 3]]
    return q


def _velocity_map(d):
    """T with qvel_mujoco = T v_pinocchio: MuJoCo's free-joint linear velocity is in the world frame."""
    T = np.eye(18)
    T[:3, :3] = d.xmat[1].reshape(3, 3)
    return T


def test_total_mass_and_joint_order(models):
    m, _, pm, _ = models
    assert sum(m.body_mass) == pytest.approx(rm.TOTAL_MASS, abs=1e-9)
    assert sum(i.mass for i in pm.inertias) == pytest.approx(rm.TOTAL_MASS, abs=1e-9)
    assert 12.5 < rm.TOTAL_MASS < 13.1
    mj_joints = [m.joint(i).name for i in range(m.njnt)]
    assert mj_joints == [rm.FREE_JOINT, *rm.JOINT_NAMES]
    assert list(pm.names)[1:] == [rm.FREE_JOINT, *rm.JOINT_NAMES]
    assert m.nq == pm.nq == 19 and m.nv == pm.nv == 18
    # the joint limits of the file are those model.py advertises
    np.testing.assert_allclose(m.jnt_range[1:, 0], rm.JOINT_LOWER, atol=1e-5)
    np.testing.assert_allclose(m.jnt_range[1:, 1], rm.JOINT_UPPER, atol=1e-5)
    np.testing.assert_allclose(pm.lowerPositionLimit[7:], rm.JOINT_LOWER, atol=1e-5)
    np.testing.assert_allclose(pm.upperPositionLimit[7:], rm.JOINT_UPPER, atol=1e-5)


def test_mass_matrix_gravity_and_feet_agree(models):
    m, d, pm, pd = models
    for q in _random_configs(20):
        d.qpos[:] = q
        d.qvel[:] = 0.0
        mujoco.mj_forward(m, d)
        M_mj = np.zeros((18, 18))
        mujoco.mj_fullM(m, d, M_mj)
        qp = _to_pinocchio(q)
        M_pin = pin.crba(pm, pd, qp)
        M_pin = np.triu(M_pin) + np.triu(M_pin, 1).T
        T = _velocity_map(d)
        # kinetic energy 1/2 qvel' M_mj qvel = 1/2 v' M_pin v  =>  M_pin = T' M_mj T
        np.testing.assert_allclose(T.T @ M_mj @ T, M_pin, atol=1e-10)
        # generalized gravity: same change of variables on forces
        g_pin = pin.computeGeneralizedGravity(pm, pd, qp)
        np.testing.assert_allclose(T.T @ d.qfrc_bias, g_pin, atol=1e-9)
        pin.framesForwardKinematics(pm, pd, qp)
        for body in rm.FOOT_BODIES:
            np.testing.assert_allclose(d.body(body).xpos, pd.oMf[pm.getFrameId(body)].translation,
                                       atol=1e-12)
        for site in (rm.LIDAR_SITE, rm.IMU_SITE):
            np.testing.assert_allclose(d.site(site).xpos, pd.oMf[pm.getFrameId(site)].translation,
                                       atol=1e-12)


def test_sensor_mounts_match_the_file(models):
    m, d, _, _ = models
    np.testing.assert_allclose(m.site(rm.LIDAR_SITE).pos, rm.LIDAR_OFFSET)
    np.testing.assert_allclose(m.site(rm.IMU_SITE).pos, rm.IMU_OFFSET)
    assert m.site(rm.LIDAR_SITE).bodyid[0] == m.body(rm.BASE_BODY).id
    np.testing.assert_allclose(m.site(rm.LIDAR_SITE).quat, [1, 0, 0, 0])
    assert set(m.geom_group) == {rm.ROBOT_GEOM_GROUP}


def test_standing_pose_puts_feet_under_hips_at_standing_height(models):
    m, d, _, _ = models
    d.qpos[:] = 0.0
    d.qpos[2] = rm.STANDING_HEIGHT
    d.qpos[3] = 1.0
    d.qpos[7:] = rm.STANDING_Q
    mujoco.mj_forward(m, d)
    feet = np.array([d.body(b).xpos for b in rm.FOOT_BODIES])
    np.testing.assert_allclose(feet[:, 2], rm.FOOT_RADIUS, atol=1e-9)
    np.testing.assert_allclose(feet - [0, 0, rm.STANDING_HEIGHT], rm.NOMINAL_FOOT_POSITIONS, atol=1e-9)
    assert 0.28 < rm.STANDING_HEIGHT < 0.32
    assert np.all(rm.STANDING_Q >= rm.JOINT_LOWER) and np.all(rm.STANDING_Q <= rm.JOINT_UPPER)
