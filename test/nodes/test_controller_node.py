"""The controller node driving the sim node in lockstep, balancing on its leg + IMU estimate
(state_source estimator): it stands, then walks 2 m forward on /cmd_vel, publishing the estimate on /odometry/legged;
bad input is rejected with a reason on /diagnostics and the robot keeps standing; /trajectory is taken."""
import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from rclpy.parameter import Parameter
from trajectory_msgs.msg import MultiDOFJointTrajectory

from agile_nav import conversions as conv

from agile_nav.nodes.common import diagnostic_values
from agile_nav.nodes.controller_node import ControllerNode
from agile_nav.nodes.sim_node import SimNode
from conftest import collect, make_node, spin_until


def _start(ctx, executor, **controller_params):
    # instantaneous scans and h_th 1.9, as this test has always run (the deployment streams its scans and
    # runs h_th 3.0; at these speeds the safety constraint does not bind either way)
    sim_params = {"world": "open", "lockstep": True, "lockstep_timeout": 0.5, "lidar_rays": 200,
                  "imu_rate": 250.0, "use_world_start": False, "start": [0.0, 0.0, 0.0], "lidar_stream": False}
    sim = SimNode(context=ctx, parameter_overrides=[Parameter(k, value=v) for k, v in sim_params.items()])
    params = {"diagnostics_every": 100, "safety.threshold": 1.9, "state_source": "estimator", **controller_params}
    ctl = ControllerNode(context=ctx, parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
    executor.add_node(sim)
    executor.add_node(ctl)
    return sim, ctl


def _controller_diags(diags):
    return [s for d in diags for s in d.status if s.name == "controller"]


def test_lockstep_stand_then_walk_2m_forward(ros_context, executor):
    sim, ctl = _start(ros_context, executor)
    probe = make_node(ros_context, executor, "probe")
    pub = probe.create_publisher(Twist, "/cmd_vel", 10)
    diags = collect(probe, DiagnosticArray, "/diagnostics")
    legged = collect(probe, Odometry, "/odometry/legged")

    assert spin_until(executor, lambda: sim.sim.time >= 1.5, 90.0), f"sim time {sim.sim.time}"
    pos = sim.sim.base_state()[0]
    assert not sim.sim.fallen and not ctl.controller.fallen
    assert abs(pos[2] - ctl.cfg.body_height) < 0.03 and np.hypot(pos[0], pos[1]) < 0.05
    assert ctl.steps >= 600  # the controller answered (nearly) every state of the lockstep
    assert sim.misses <= 3
    assert ctl.controller.gait.standing

    cmd = Twist()
    cmd.linear.x = 0.8
    probe.create_timer(0.05, lambda: pub.publish(cmd))
    assert spin_until(executor, lambda: sim.sim.base_state()[0][0] >= 2.0 or sim.sim.fallen, 240.0), \
        f"x {sim.sim.base_state()[0][0]:.2f} m at sim time {sim.sim.time:.2f} s"
    pos = sim.sim.base_state()[0]
    assert not sim.sim.fallen and not ctl.controller.fallen
    assert pos[0] >= 2.0 and abs(pos[1]) < 0.3
    assert ctl.controller.gait.gait.name != "stand"
    ds = _controller_diags(diags)
    assert ds and any(s.message.startswith("cmd_vel") for s in ds)
    values = diagnostic_values(ds[-1])
    assert float(values["mpc_ms_p50"]) > 0 and values["state_source"] == "estimator"
    # the estimate, REP-105 style, at about 100 Hz of sim time, within a few cm of the truth after 2 m
    assert spin_until(executor, lambda: len(legged) > 100, 10.0)
    last = legged[-1]
    assert last.header.frame_id == "odom" and last.child_frame_id == "base_link"
    est = np.array([last.pose.pose.position.x, last.pose.pose.position.y])
    truth = sim.sim.base_state()[0][:2]
    assert np.hypot(*(est - truth)) < 0.1, (est, truth)
    assert last.pose.covariance[0] > 0 and last.twist.covariance[0] > 0


def test_bad_input_is_rejected_and_a_trajectory_is_followed(ros_context, executor):
    sim, ctl = _start(ros_context, executor)
    probe = make_node(ros_context, executor, "probe")
    pub = probe.create_publisher(Twist, "/cmd_vel", 10)
    diags = collect(probe, DiagnosticArray, "/diagnostics")
    assert spin_until(executor, lambda: sim.sim.time >= 0.5, 60.0)
    bad = Twist()
    bad.linear.x = float("nan")
    pub.publish(bad)
    assert spin_until(executor, lambda: ctl.rejected >= 1, 10.0)
    assert spin_until(executor, lambda: any("non-finite" in s.message or "rejected" in s.message
                                            for s in _controller_diags(diags)), 20.0)
    assert spin_until(executor, lambda: sim.sim.time >= 1.0, 60.0)
    assert not sim.sim.fallen and np.all(ctl.controller.reference.cmd == 0.0)

    # /trajectory: an empty one is rejected, a valid one (hold the start pose) is followed
    traj_pub = probe.create_publisher(MultiDOFJointTrajectory, "/trajectory", 10)
    traj_pub.publish(MultiDOFJointTrajectory())
    assert spin_until(executor, lambda: ctl.rejected >= 2, 10.0)
    t0 = sim.sim.time
    ref = conv.Reference(t=np.array([t0, t0 + 1.0]), p=np.zeros((2, 3)), v=np.zeros((2, 3)), a=np.zeros((2, 3)))
    traj_pub.publish(conv.reference_to_msg(ref))
    assert spin_until(executor, lambda: ctl.controller.reference.mode == "trajectory", 20.0)
    assert spin_until(executor, lambda: sim.sim.time >= t0 + 0.5, 60.0)
    assert not sim.sim.fallen and np.hypot(*sim.sim.base_state()[0][:2]) < 0.05


def test_a_navigation_pose_jump_is_reported_and_not_chased(ros_context, executor):
    """The planner's navigation pose jumps by 1 m and 0.3 rad (a relocalisation): the controller maps
    the reference along with it, sees the reference far away, warns on /diagnostics and brakes to a
    stand instead of chasing it; nothing falls."""
    sim, ctl = _start(ros_context, executor, nav_odom_topic="/nav_odom")
    probe = make_node(ros_context, executor, "probe")
    nav_pub = probe.create_publisher(Odometry, "/nav_odom", 10)
    traj_pub = probe.create_publisher(MultiDOFJointTrajectory, "/trajectory", 10)
    diags = collect(probe, DiagnosticArray, "/diagnostics")
    offset = [np.zeros(3)]

    def publish_nav():  # the "localiser": the sim's pose, plus the offset once it jumped
        pos, quat, _, _ = sim.sim.base_state()
        yaw = 2.0 * np.arctan2(quat[3], quat[0]) + offset[0][2]
        c, s = np.cos(offset[0][2]), np.sin(offset[0][2])
        x, y = c * pos[0] - s * pos[1] + offset[0][0], s * pos[0] + c * pos[1] + offset[0][1]
        nav_pub.publish(conv.odometry_to_msg(conv.OdomState(sim.sim.time, np.array([x, y, pos[2]]),
                                                            np.array([np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]),
                                                            np.zeros(3), np.zeros(3), "odom", "base_link")))
    probe.create_timer(0.05, publish_nav)
    assert spin_until(executor, lambda: sim.sim.time >= 1.0 and ctl.alignment.T is not None, 90.0)
    t0 = sim.sim.time
    hold = conv.Reference(t=np.array([t0, t0 + 30.0]), p=np.zeros((2, 3)), v=np.zeros((2, 3)), a=np.zeros((2, 3)))
    traj_pub.publish(conv.reference_to_msg(hold))  # hold the start pose, in the navigation frame
    assert spin_until(executor, lambda: ctl.controller.reference.mode == "trajectory", 20.0)
    offset[0] = np.array([1.0, 0.0, 0.3])
    assert spin_until(executor, lambda: ctl.alignment.jumps >= 1, 20.0)
    assert spin_until(executor, lambda: "braking" in ctl.controller.reference.reason, 10.0), \
        ctl.controller.reference.reason
    assert spin_until(executor, lambda: any("jumped" in s.message for s in _controller_diags(diags)), 10.0)
    t1 = sim.sim.time
    assert spin_until(executor, lambda: sim.sim.time >= t1 + 1.0, 60.0)
    assert not sim.sim.fallen and not ctl.controller.fallen
    assert np.hypot(*sim.sim.base_state()[0][:2]) < 0.1  # it did not walk off after the jumped reference
