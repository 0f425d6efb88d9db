"""The MuJoCo scene: the A1-class robot of `agile_nav/robot/a1.xml` on a floor among a World's obstacles.

Built with `mujoco.MjSpec`, so the robot file stays the one Pinocchio reads. World geoms (floor and
obstacles) are in geom group 0 and collide with everything; robot geoms are group 1 and collide only
with the world. Obstacle geoms are named `obstacle_<i>` in the order of `world.obstacles`.
"""
from __future__ import annotations

import math

import mujoco

from agile_nav.robot import model as robot
from agile_nav.sim.world import Box, Cylinder, World

WORLD_GROUP = 0
FLOOR_GEOM = "floor"
OBSTACLE_PREFIX = "obstacle_"
MOTOR_SUFFIX = "_motor"
GYRO_SENSOR = "imu_gyro"
ACCEL_SENSOR = "imu_accel"


def build_spec(world: World, physics_dt: float = 0.001, floor_friction: float = 0.8,
               torque_limit: float = robot.TORQUE_LIMIT) -> mujoco.MjSpec:
    spec = mujoco.MjSpec.from_file(str(robot.MJCF_PATH))
    spec.option.timestep = physics_dt
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    wb = spec.worldbody
    wb.add_light(pos=[0, 0, 5], dir=[0, 0, -1])
    wb.add_geom(name=FLOOR_GEOM, type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 0.05],
                friction=[floor_friction, 0.005, 0.0001], group=WORLD_GROUP, contype=1, conaffinity=1,
                rgba=[0.55, 0.6, 0.55, 1])
    for i, ob in enumerate(world.obstacles):
        name = f"{OBSTACLE_PREFIX}{i}"
        if isinstance(ob, Box):
            wb.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_BOX,
                        size=[ob.size[0] / 2, ob.size[1] / 2, ob.height / 2],
                        pos=[ob.center[0], ob.center[1], ob.height / 2],
                        quat=[math.cos(ob.yaw / 2), 0, 0, math.sin(ob.yaw / 2)],
                        group=WORLD_GROUP, contype=1, conaffinity=1, rgba=[0.7, 0.45, 0.3, 1])
        elif isinstance(ob, Cylinder):
            wb.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[ob.radius, ob.height / 2, 0],
                        pos=[ob.center[0], ob.center[1], ob.height / 2],
                        group=WORLD_GROUP, contype=1, conaffinity=1, rgba=[0.4, 0.5, 0.3, 1])
        else:
            raise TypeError(f"cannot build a MuJoCo geom for {ob!r}")
    # One motor per joint, a PD + feed-forward driver evaluated by MuJoCo at every physics step:
    # force = ctrl + biasprm[1] q + biasprm[2] dq, with ctrl = tau_ff + kp q_des + kd dq_des,
    # biasprm = (0, -kp, -kd), clamped to +-torque_limit (the Simulator sets ctrl and the gains).
    for joint in robot.JOINT_NAMES:
        act = spec.add_actuator(name=joint + MOTOR_SUFFIX, target=joint)
        act.trntype = mujoco.mjtTrn.mjTRN_JOINT
        act.gaintype = mujoco.mjtGain.mjGAIN_FIXED
        act.biastype = mujoco.mjtBias.mjBIAS_AFFINE
        act.gainprm[0] = 1.0
        act.ctrllimited = 0
        act.forcelimited = 1
        act.forcerange = [-torque_limit, torque_limit]
    spec.add_sensor(name=GYRO_SENSOR, type=mujoco.mjtSensor.mjSENS_GYRO, objtype=mujoco.mjtObj.mjOBJ_SITE,
                    objname=robot.IMU_SITE)
    spec.add_sensor(name=ACCEL_SENSOR, type=mujoco.mjtSensor.mjSENS_ACCELEROMETER,
                    objtype=mujoco.mjtObj.mjOBJ_SITE, objname=robot.IMU_SITE)
    return spec


def build_model(world: World, physics_dt: float = 0.001, floor_friction: float = 0.8,
                torque_limit: float = robot.TORQUE_LIMIT) -> mujoco.MjModel:
    return build_spec(world, physics_dt, floor_friction, torque_limit).compile()
