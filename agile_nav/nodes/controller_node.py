"""`controller` node: the locomotion controller (agile_nav/control) between references and the joints.

Subscribes /joint_states (sensor_msgs/JointState), /ground_truth/odom (nav_msgs/Odometry, for
`state_source: ground_truth`), /imu (kept for the estimator to come), /cmd_vel (geometry_msgs/Twist,
body frame) and /trajectory (trajectory_msgs/MultiDOFJointTrajectory, world frame). Publishes
/joint_commands (sensor_msgs/JointState: position = q_des, velocity = dq_des, effort = feed-forward
torque; empty position/velocity after a fall = pure damping torque) and /diagnostics. With
`serialized_io` (default) /joint_states, /imu and /ground_truth/odom are read as raw CDR bytes and
/joint_commands is built as bytes (agile_nav/cdr.py): the same wire format, without rclpy's message
classes; `self.imu` is then a cdr.ImuData (quaternion x, y, z, w) instead of a sensor_msgs/Imu.

Timing: one control step per state. A step runs when the joint state and the ground-truth odometry of
the same stamp have both arrived (`wait_for_odom`), and its command carries that stamp, which is what
the sim's lockstep waits for. Without lockstep it simply answers every state.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from rclpy.node import Node
from sensor_msgs.msg import Imu, JointState
from trajectory_msgs.msg import MultiDOFJointTrajectory

from agile_nav import cdr
from agile_nav import conversions as conv
from agile_nav.control.controller import Controller, ControllerConfig
from agile_nav.control.state import RobotState, make_state_source
from agile_nav.geometry import rot_from_quat
from agile_nav.nodes.common import ERROR, OK, WARN, DiagnosticsPublisher, RateStats, Stopwatch, declare_config, run_node
from agile_nav.robot import model as robot


@dataclass
class ControllerNodeConfig:
    wait_for_odom: bool = field(default=True, metadata={
        "help": "run a step only when odometry of the joint state's stamp is in (else use the latest odometry)"})
    odom_max_age: float = field(default=0.05, metadata={
        "help": "odometry older than this (sim s) than the joint state: no step, a warning"})
    diagnostics_every: int = field(default=250, metadata={"help": "control steps between diagnostics updates"})
    serialized_io: bool = field(default=True, metadata={
        "help": "read /joint_states, /imu, /ground_truth/odom as raw CDR bytes and publish /joint_commands as "
                "bytes built with numpy (agile_nav/cdr.py), skipping rclpy's message classes; false = rclpy messages"})


class ControllerNode(Node):
    def __init__(self, **node_kwargs):
        super().__init__("controller", **node_kwargs)
        self.node_cfg = declare_config(self, ControllerNodeConfig)
        self.cfg = declare_config(self, ControllerConfig)
        self.diag = DiagnosticsPublisher(self)
        try:
            self.source = make_state_source(self.cfg.state_source)
        except ValueError as e:
            self.get_logger().error(f"{e}; using ground_truth")
            self.source = make_state_source("ground_truth")
        self.controller = Controller(self.cfg)
        self.pub_cmd = self.create_publisher(JointState, "/joint_commands", 10)
        if self.node_cfg.serialized_io:  # the 500 Hz topics as CDR bytes (agile_nav.cdr)
            self._joint_decoder = cdr.JointStateDecoder()
            self.create_subscription(JointState, "/joint_states", self._on_joints_bytes, 10, raw=True)
            self.create_subscription(Odometry, "/ground_truth/odom", self._on_odom_bytes, 10, raw=True)
            self.create_subscription(Imu, "/imu", self._on_imu_bytes, 10, raw=True)
        else:
            self.create_subscription(JointState, "/joint_states", self._on_joints, 10)
            self.create_subscription(Odometry, "/ground_truth/odom", self._on_odom, 10)
            self.create_subscription(Imu, "/imu", self._on_imu, 10)
        self.create_subscription(Twist, "/cmd_vel", self._on_cmd_vel, 10)
        self.create_subscription(MultiDOFJointTrajectory, "/trajectory", self._on_trajectory, 10)
        self._joints = None   # (t, q, dq)
        self._odom = None     # OdomState
        self._answered = -np.inf
        self.imu = None
        self.steps = 0
        self.rejected = 0
        self.last_error = ""
        self.timing = RateStats(500)
        self._reported_fall = False
        self.diag.set(OK, "waiting for state", state_source=self.source.name)

    @property
    def time(self) -> float:
        return self._joints[0] if self._joints is not None else 0.0

    # ------------------------------------------------------------------ inputs
    def _reject(self, what: str, e: Exception) -> None:
        self.rejected += 1
        self.last_error = f"{what}: {e}"
        self.get_logger().warn(f"rejected {what}: {e}", throttle_duration_sec=1.0)
        self.diag.set(WARN, f"rejected {what}: {e}", rejected=self.rejected)

    def _on_joints(self, msg: JointState) -> None:
        self._take_joints(msg, conv.stamp_to_sec(msg.header.stamp))

    def _on_joints_bytes(self, data: bytes) -> None:
        try:
            msg = self._joint_decoder.decode(data)
        except ValueError as e:
            self._reject("/joint_states", ValueError(f"malformed message: {e}"))
            return
        self._take_joints(msg, msg.time)

    def _take_joints(self, msg, stamp: float) -> None:
        """A JointState message or its cdr.JointStateData, stamped `stamp` (s)."""
        try:
            q, dq, _ = conv.joint_state_from_msg(msg, robot.JOINT_NAMES)
            if q is None or dq is None:
                raise ValueError("joint state needs positions and velocities")
        except ValueError as e:
            self._reject("/joint_states", e)
            return
        self._joints = (stamp, q, dq)
        self._maybe_step()

    def _on_odom(self, msg: Odometry) -> None:
        try:
            self._odom = conv.odometry_from_msg(msg)
        except ValueError as e:
            self._reject("/ground_truth/odom", e)
            return
        self._maybe_step()

    def _on_odom_bytes(self, data: bytes) -> None:
        try:
            self._odom = _odom_state(cdr.decode_odometry(data))
        except ValueError as e:
            self._reject("/ground_truth/odom", e)
            return
        self._maybe_step()

    def _on_imu(self, msg: Imu) -> None:
        self.imu = msg  # for the leg-kinematics + IMU estimator (a later issue)

    def _on_imu_bytes(self, data: bytes) -> None:
        try:
            self.imu = cdr.decode_imu(data)  # a cdr.ImuData (quaternion x, y, z, w)
        except ValueError as e:
            self._reject("/imu", e)

    def _on_cmd_vel(self, msg: Twist) -> None:
        try:
            v = conv.twist_to_array(msg)
        except ValueError as e:
            self._reject("/cmd_vel", e)
            self.controller.reference.set_cmd_vel(self.time, np.nan, np.nan, np.nan)  # stop, with the reason
            return
        self.controller.reference.set_cmd_vel(self.time, *v)

    def _on_trajectory(self, msg: MultiDOFJointTrajectory) -> None:
        try:
            ref = conv.reference_from_msg(msg)
        except ValueError as e:
            self._reject("/trajectory", e)
            return
        err = self.controller.reference.set_trajectory(self.time, ref.t, ref.p, ref.v)
        if err:
            self._reject("/trajectory", ValueError(err))

    # ------------------------------------------------------------------ control step
    def _maybe_step(self) -> None:
        if self._joints is None or self._odom is None:
            return
        t, q, dq = self._joints
        if t <= self._answered:
            return
        age = t - self._odom.t
        if self.node_cfg.wait_for_odom and age > 1e-6:
            if age > self.node_cfg.odom_max_age:
                self.diag.set(WARN, f"ground-truth odometry {age:.3f} s older than the joint state")
            return  # the odometry of this stamp is on its way
        o = self._odom
        R = rot_from_quat(*o.quat)
        state = RobotState(o.pos, o.quat, R @ o.lin_vel_body, o.ang_vel_body, q, dq)
        self.source.set(state)
        with Stopwatch() as sw:
            cmd = self.controller.update(t, state)
        self.timing.add(sw.seconds)
        self._answered = t
        if self.node_cfg.serialized_io:
            sec, nanosec = cdr.stamp_from_sec(t)
            self.pub_cmd.publish(cdr.encode_joint_state(sec, nanosec, "", robot.JOINT_NAMES,
                                                        cmd.q_des, cmd.dq_des, cmd.tau_ff))
        else:
            self.pub_cmd.publish(conv.joint_state_to_msg(robot.JOINT_NAMES, t, cmd.q_des, cmd.dq_des, cmd.tau_ff))
        self.steps += 1
        self._report()

    def _report(self) -> None:
        c = self.controller
        if c.fallen and not self._reported_fall:
            self._reported_fall = True
            self.get_logger().error(f"fall detected: {c.fall_reason}; joints in damping")
            self.diag.event(ERROR, f"fallen: {c.fall_reason}; damping", fallen=True, sim_time=self.time)
            return
        if self.steps % self.node_cfg.diagnostics_every:
            return
        st = c.status()
        level = ERROR if c.fallen else (WARN if ("stale" in st["reason"] or "non-finite" in st["reason"] or "braking" in st["reason"]) else OK)
        values = {k: v for k, v in st.items() if k != "reason"}
        values.update(self.timing.summary("step"))
        values.update(steps=self.steps, rejected=self.rejected, sim_time=self.time, state_source=self.source.name)
        self.diag.set(level, f"{st['mode']}: {st['reason']}", **values)


def _odom_state(d: cdr.OdometryData) -> conv.OdomState:
    """conversions.odometry_from_msg for decoded bytes: the same checks and quaternion normalisation."""
    vals = np.concatenate((d.position, d.orientation_xyzw, d.linear, d.angular))
    if not np.isfinite(vals).all():
        raise ValueError("Odometry has a non-finite value")
    x, y, z, w = d.orientation_xyzw
    quat = np.array([w, x, y, z]) / max(float(np.linalg.norm(d.orientation_xyzw)), 1e-12)
    return conv.OdomState(d.time, d.position, quat, d.linear, d.angular, d.frame_id, d.child_frame_id)


def main(args=None) -> int:
    return run_node(ControllerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
