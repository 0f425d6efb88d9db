"""`controller` node: the locomotion controller (agile_nav/control) between references and the joints.

Subscribes /joint_states (sensor_msgs/JointState), /ground_truth/odom (nav_msgs/Odometry, for
`state_source: ground_truth`), /imu (kept for the estimator to come), /cmd_vel (geometry_msgs/Twist,
body frame) and /trajectory (trajectory_msgs/MultiDOFJointTrajectory, world frame). Publishes
/joint_commands (sensor_msgs/JointState: position = q_des, velocity = dq_des, effort = feed-forward
torque; empty position/velocity after a fall = pure damping torque) and /diagnostics (the controller's
`status()`, among it the velocity safety constraint: `h_s` now, `h_s_max`, `safety_active_steps` of
`control_steps` and `safety_active_solves` of `mpc_plans`, which `report` plots over time). With
`serialized_io` (default) /joint_states, /imu and /ground_truth/odom are read as raw CDR bytes and
/joint_commands is built as bytes (agile_nav/cdr.py): the same wire format, without rclpy's message
classes; `self.imu` is then a cdr.ImuData (quaternion x, y, z, w) instead of a sensor_msgs/Imu.

Malformed messages on any input are refused and counted per topic (`rejected /topic` on /diagnostics); a
/trajectory that starts before the current one (out of order) is refused, so it neither replaces nor
refreshes the reference (one re-sent with the same start is a refresh, counted); a joint state older than the last one answered is refused, a duplicate counted.

Timing: one control step per state. A step runs when the joint state and the ground-truth odometry of
the same stamp have both arrived (`wait_for_odom`), and its command carries that stamp, which is what
the sim's lockstep waits for. Without lockstep it simply answers every state.
"""
from __future__ import annotations

import time

from dataclasses import dataclass, field

import numpy as np
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import String
from trajectory_msgs.msg import MultiDOFJointTrajectory

from agile_nav import cdr
from agile_nav import conversions as conv
from agile_nav.control.controller import Controller, ControllerConfig
from agile_nav.control.frames import FrameAlignment
from agile_nav.control.state import RobotState, make_state_source
from agile_nav.geometry import rot_from_quat, yaw_from_quat
from agile_nav.nodes.common import ERROR, OK, WARN, DiagnosticsPublisher, RateStats, Stopwatch, declare_config, run_node
from agile_nav.nodes.common import TfPublisher, quat_wxyz_to_xyzw, subscribe, transform_msg
from agile_nav.robot import model as robot


@dataclass
class ControllerNodeConfig:
    wait_for_odom: bool = field(default=True, metadata={
        "help": "run a step only when odometry of the joint state's stamp is in (else use the latest odometry)"})
    odom_max_age: float = field(default=0.05, metadata={
        "help": "odometry older than this (sim s) than the joint state: no step, a warning", "gt": 0})
    state_queue_depth: int = field(default=10, metadata={
        "help": "queue depth of the state inputs (/joint_states, /ground_truth/odom, /imu). In lockstep every "
                "state must be answered (with the sim's command_lag 1 two can be waiting), so 10; running free, "
                "1: a step answers the newest state, and a controller that falls behind skips states instead of "
                "answering ones up to 10 periods old (the --realtime mission sets it)", "ge": 1})
    diagnostics_every: int = field(default=250, metadata={"help": "control steps between diagnostics updates", "ge": 1})
    initial_pose: list = field(default_factory=lambda: [0.0, 0.0, 0.0], metadata={
        "help": "state_source estimator: the base's start [x, y, yaw] in the odom frame (the estimator's origin; "
                "yaw comes from the IMU)", "len": 3})
    nav_odom_topic: str = field(default="", metadata={
        "help": "nav_msgs/Odometry the planner navigates on (e.g. /odom): trajectories are mapped from its frame "
                "into the controller's state frame, and its pose jumps reported; empty: trajectories are in the "
                "controller's frame"})
    legged_odom_rate: float = field(default=100.0, metadata={
        "help": "state_source estimator: /odometry/legged messages per sim second (nav_msgs/Odometry, odom -> base_link)", "gt": 0})
    serialized_io: bool = field(default=True, metadata={
        "help": "read /joint_states, /imu, /ground_truth/odom as raw CDR bytes and publish /joint_commands as "
                "bytes built with numpy (agile_nav/cdr.py), skipping rclpy's message classes; false = rclpy messages"})
    publish_tf: bool = field(default=True, metadata={
        "help": "publish /tf (odom_frame -> base_link from the state the controller balances on, and the leg links "
                "from Pinocchio forward kinematics of the joints) and /tf_static (feet, lidar_link, imu_link); "
                "needs tf2_msgs (without it: one log line, no TF)"})
    tf_rate: float = field(default=50.0, metadata={
        "help": "publish_tf: /tf messages per sim second (each: odom -> base_link and the 12 leg links)", "gt": 0})
    tf_odom_frame: str = field(default="odom", metadata={
        "help": "publish_tf: parent frame of base_link on /tf (the estimator's odom frame)", "min_len": 1})
    publish_robot_description: bool = field(default=True, metadata={
        "help": "publish the robot's URDF (generated from a1.xml) on /robot_description (std_msgs/String, "
                "transient local), for RViz's RobotModel and Foxglove"})


# /odometry/legged's orientation and rate covariances: the IMU's (an AHRS orientation, a de-biased gyro),
# which the filter passes through; its position and velocity blocks are the filter's own
ORIENTATION_STD = 0.01  # rad
GYRO_STD = 0.01  # rad/s


@dataclass
class ImuReading:
    """The latest /imu, as the estimator takes it: orientation (w, x, y, z), body rates, specific force."""
    t: float
    orientation: np.ndarray
    angular_velocity: np.ndarray
    linear_acceleration: np.ndarray


class ControllerNode(Node):
    def __init__(self, **node_kwargs):
        super().__init__("controller", **node_kwargs)
        self.node_cfg = declare_config(self, ControllerNodeConfig)
        self.cfg = declare_config(self, ControllerConfig)
        self.diag = DiagnosticsPublisher(self)
        self.controller = Controller(self.cfg)
        start = self.node_cfg.initial_pose
        if len(start) != 3 or not all(np.isfinite(start)):
            raise ValueError(f"initial_pose must be [x, y, yaw], got {start!r}")
        # ground truth (the sim's) or the leg + IMU estimate; an unknown name stops the node at start-up
        self.source = make_state_source(self.cfg.state_source, **(
            {"settings": self.cfg.estimator, "model": self.controller.model, "start": list(start)}
            if self.cfg.state_source == "estimator" else {}))
        self.estimating = self.source.name == "estimator"
        self.alignment = FrameAlignment(self.cfg.alignment)
        self._nav_trajectory = None  # the latest /trajectory as received (planner frame): t, p, v
        self._last_nav = -np.inf
        self.pub_legged = self.create_publisher(Odometry, "/odometry/legged", 10) if self.estimating else None
        self._legged_every = max(1, int(round(1.0 / (max(self.node_cfg.legged_odom_rate, 1e-3)
                                                      * self.cfg.control_dt))))
        self.pub_cmd = self.create_publisher(JointState, "/joint_commands", 10)
        depth = self.node_cfg.state_queue_depth  # see its help: 10 in lockstep, 1 running free
        if self.node_cfg.serialized_io:  # the 500 Hz topics as CDR bytes (agile_nav.cdr)
            self._joint_decoder = cdr.JointStateDecoder()
            self.create_subscription(JointState, "/joint_states", self._on_joints_bytes, depth, raw=True)
            if not self.estimating:
                self.create_subscription(Odometry, "/ground_truth/odom", self._on_odom_bytes, depth, raw=True)
            self.create_subscription(Imu, "/imu", self._on_imu_bytes, depth, raw=True)
        else:
            self.create_subscription(JointState, "/joint_states", self._on_joints, depth)
            if not self.estimating:
                self.create_subscription(Odometry, "/ground_truth/odom", self._on_odom, depth)
            self.create_subscription(Imu, "/imu", self._on_imu, depth)
        self.create_subscription(Twist, "/cmd_vel", self._on_cmd_vel, 10)
        subscribe(self, MultiDOFJointTrajectory, "/trajectory", self._on_trajectory, 10)
        # the navigation pose; when it is the ground truth this node already reads, from that same reader
        self._nav_from_odom = not self.estimating and self.node_cfg.nav_odom_topic == "/ground_truth/odom"
        if self.node_cfg.nav_odom_topic and not self._nav_from_odom:
            subscribe(self, Odometry, self.node_cfg.nav_odom_topic, self._on_nav_odom, 10, raw=True)
        self._joints = None   # (t, q, dq)
        self._odom = None     # OdomState
        self._answered = -np.inf
        self.imu = None
        self.steps = 0
        self.rejected = 0
        self.rejected_by: dict[str, int] = {}  # input topic -> messages refused
        self.duplicates = 0  # joint states of a stamp already answered (no second command)
        self.duplicate_trajectories = 0  # /trajectory re-sent with the same start: taken as a refresh
        self.last_error = ""
        self.timing = RateStats(500, deadline=self.controller.cfg.control_dt)  # a step must fit in its period
        self.mpc_timing = RateStats(500, deadline=self.controller.cfg.mpc.period)
        # mpc_mode threaded: how long each step that took a plan waited for it; any wait is a missed deadline
        self.mpc_wait_timing = RateStats(500, deadline=0.0)
        self._plans_seen = 0
        self.publish_timing = RateStats(500)
        self._mpc_seen = None  # time of the last MPC solve counted
        self._reported_fall = False
        self._setup_tf()
        self.diag.set(OK, "waiting for state", state_source=self.source.name)

    def _setup_tf(self) -> None:
        """/tf, /tf_static and /robot_description (see ControllerNodeConfig.publish_tf)."""
        cfg = self.node_cfg
        self.tf = TfPublisher(self, enabled=cfg.publish_tf, static=True)
        self._tf_every = max(1, int(round(1.0 / (max(cfg.tf_rate, 1e-3) * self.cfg.control_dt))))
        self._tf_static_sent = False
        self.links = None
        if self.tf.available:
            from agile_nav.robot.link_tf import LinkKinematics
            self.links = LinkKinematics()
        self.tf_timing = RateStats(200)
        if cfg.publish_robot_description:
            from agile_nav.robot.urdf import urdf_from_mjcf
            latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                 durability=DurabilityPolicy.TRANSIENT_LOCAL)
            self.pub_description = self.create_publisher(String, "/robot_description", latched)
            self.pub_description.publish(String(data=urdf_from_mjcf()))

    def destroy_node(self):
        self.controller.close()  # the MPC's thread or process (mpc_mode threaded / latest)
        return super().destroy_node()

    @property
    def time(self) -> float:
        return self._joints[0] if self._joints is not None else 0.0

    # ------------------------------------------------------------------ inputs
    def _reject(self, what: str, e: Exception) -> None:
        self.rejected += 1
        self.rejected_by[what] = self.rejected_by.get(what, 0) + 1
        self.last_error = f"{what}: {e}"
        self.get_logger().warn(f"rejected {what}: {e}", throttle_duration_sec=1.0)
        self.diag.set(WARN, f"rejected {what}: {e}", rejected=self.rejected,
                      **{f"rejected {k}": n for k, n in self.rejected_by.items()})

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
        if stamp <= self._answered:  # a command per stamp, and time never goes back
            if stamp < self._answered:
                self._reject("/joint_states", ValueError(
                    f"out of order: stamp {stamp:.3f} s before the last answered {self._answered:.3f} s"))
            else:
                self.duplicates += 1
                self.diag.values.update(duplicate_joint_states=self.duplicates)
            return
        self._joints = (stamp, q, dq)
        self._maybe_step()

    def _on_odom(self, msg: Odometry) -> None:
        try:
            self._odom = conv.odometry_from_msg(msg)
        except ValueError as e:
            self._reject("/ground_truth/odom", e)
            return
        if self._nav_from_odom:
            self._take_nav_pose(self._odom)
        self._maybe_step()

    def _on_odom_bytes(self, data: bytes) -> None:
        try:
            self._odom = _odom_state(cdr.decode_odometry(data))
        except ValueError as e:
            self._reject("/ground_truth/odom", e)
            return
        if self._nav_from_odom:
            self._take_nav_pose(self._odom)
        self._maybe_step()

    def _on_imu(self, msg: Imu) -> None:
        q, w, a = msg.orientation, msg.angular_velocity, msg.linear_acceleration
        self._take_imu(ImuReading(conv.stamp_to_sec(msg.header.stamp), np.array([q.w, q.x, q.y, q.z]),
                                  np.array([w.x, w.y, w.z]), np.array([a.x, a.y, a.z])))

    def _take_imu(self, r: ImuReading) -> None:
        if not (np.isfinite(r.t) and np.all(np.isfinite(r.orientation)) and np.all(np.isfinite(r.angular_velocity))
                and np.all(np.isfinite(r.linear_acceleration))):
            self._reject("/imu", ValueError("non-finite value"))
            return
        waiting = self.imu is None or (self._joints is not None and self._joints[0] - self.imu.t > self.node_cfg.odom_max_age)
        self.imu = r
        if self.estimating and waiting:  # a joint state left unanswered for want of the IMU: answer it now
            self._maybe_step()

    def _on_imu_bytes(self, data: bytes) -> None:
        try:
            d = cdr.decode_imu(data)
        except ValueError as e:
            self._reject("/imu", e)
            return
        x, y, z, w = d.orientation_xyzw
        self._take_imu(ImuReading(d.time, np.array([w, x, y, z]), d.angular_velocity, d.linear_acceleration))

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
        if self._nav_trajectory is not None:
            current = self._nav_trajectory[0][0]
            if ref.t[0] < current:  # an older plan (out of order) must not replace the newer one
                self._reject("/trajectory", ValueError(f"starts at {ref.t[0]:.3f} s, before the current one "
                                                       f"({current:.3f} s): out of order"))
                return
            if ref.t[0] == current:
                # the planner re-sent the plan of this instant (two cycles at one sim time): a refresh,
                # not a fault; refusing it let the reference go stale and stopped the robot mid-mission
                self.duplicate_trajectories += 1
                self.diag.values.update(duplicate_trajectories=self.duplicate_trajectories)
        self._nav_trajectory = (ref.t, ref.p, ref.v)
        self._set_trajectory(self.time)

    def _set_trajectory(self, t_received: float) -> None:
        """The latest /trajectory, mapped into the controller's frame with the current alignment."""
        times, p, v = self._nav_trajectory
        p, v = self.alignment.to_controller(p, v)
        err = self.controller.reference.set_trajectory(t_received, times, p, v)
        if err:
            self._reject("/trajectory", ValueError(err))

    def _on_nav_odom(self, data: bytes) -> None:
        """The planner's navigation pose (raw bytes; a 500 Hz ground truth is read at 20 Hz)."""
        try:
            d = _odom_state(cdr.decode_odometry(data))
        except ValueError as e:
            self._reject(self.node_cfg.nav_odom_topic, e)
            return
        self._take_nav_pose(d)

    def _take_nav_pose(self, d: conv.OdomState) -> None:
        if d.t - self._last_nav < 0.05:
            return
        self._last_nav = d.t
        before = None if self.alignment.T is None else self.alignment.T.copy()
        note = self.alignment.update(d.t, (d.pos[0], d.pos[1], yaw_from_quat(*d.quat)))
        if note and "jumped" in note:
            self.get_logger().warn(note + "; the reference follows it (tracking error saturated, braking if far)")
            self.diag.event(WARN, note, pose_jumps=self.alignment.jumps)
        if self._nav_trajectory is not None and (before is None or not np.array_equal(before, self.alignment.T)):
            # re-map the reference, keeping its receive time (its staleness is the planner's, not ours)
            self._set_trajectory(self.controller.reference.trajectory_time)

    # ------------------------------------------------------------------ control step
    def _maybe_step(self) -> None:
        if self._joints is None or (self._odom is None and not self.estimating):
            return
        t, q, dq = self._joints
        if t <= self._answered:
            return
        if self.estimating:
            self._step_on_estimate(t, q, dq)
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
        self._step(t, state)

    def _step_on_estimate(self, t: float, q, dq) -> None:
        """A step on the leg + IMU estimate: the latest IMU sample (the sim sends it at half the joint
        rate; the filter integrates it over each period), the joints and the gait's contact phase."""
        imu = self.imu
        if imu is None or t - imu.t > self.node_cfg.odom_max_age:
            self.diag.set(WARN, "waiting for /imu" if imu is None else f"/imu {t - imu.t:.3f} s older than the joint state")
            return
        try:
            state = self.source.update(t, imu, q, dq, self.controller.contact_phase())
        except ValueError as e:
            self._reject("state estimate input", e)
            return
        self._step(t, state)
        if self.steps % self._legged_every == 0:
            self._publish_legged(t, state)

    def _publish_legged(self, t: float, state: RobotState) -> None:
        """/odometry/legged: the estimate in REP-105 form (odom -> base_link, twist in base_link)."""
        R = rot_from_quat(*state.quat)
        P = self.source.estimator.P
        pose_cov = np.zeros((6, 6))
        pose_cov[:3, :3] = P[:3, :3]
        pose_cov[3:, 3:] = np.eye(3) * ORIENTATION_STD ** 2
        twist_cov = np.zeros((6, 6))
        twist_cov[:3, :3] = R.T @ P[3:6, 3:6] @ R
        twist_cov[3:, 3:] = np.eye(3) * GYRO_STD ** 2
        self.pub_legged.publish(conv.odometry_to_msg(conv.OdomState(
            t, state.pos, state.quat, R.T @ state.lin_vel, state.ang_vel, "odom", "base_link"), pose_cov, twist_cov))

    def _step(self, t: float, state: RobotState) -> None:
        if self.node_cfg.nav_odom_topic:
            self.alignment.record(t, (state.pos[0], state.pos[1], yaw_from_quat(*state.quat)))
        with Stopwatch() as sw:
            cmd = self.controller.update(t, state)
        self.timing.add(sw.seconds)
        c = self.controller
        if c.plan is not None and c.plan_time != self._mpc_seen:  # an MPC solve ran in this step
            self._mpc_seen = c.plan_time
            self.mpc_timing.add(c.plan.solve_ms * 1e-3)
        if c.cfg.mpc_mode == "threaded":  # the waits of the plans taken in this step
            for i in range(min(c.mpc_plans - self._plans_seen, len(c.mpc_wait_ms)), 0, -1):
                self.mpc_wait_timing.add(c.mpc_wait_ms[-i] * 1e-3)
        self._plans_seen = c.mpc_plans
        self._answered = t
        t_pub = time.perf_counter()
        if self.node_cfg.serialized_io:
            sec, nanosec = cdr.stamp_from_sec(t)
            self.pub_cmd.publish(cdr.encode_joint_state(sec, nanosec, "", robot.JOINT_NAMES,
                                                        cmd.q_des, cmd.dq_des, cmd.tau_ff))
        else:
            self.pub_cmd.publish(conv.joint_state_to_msg(robot.JOINT_NAMES, t, cmd.q_des, cmd.dq_des, cmd.tau_ff))
        self.publish_timing.add(time.perf_counter() - t_pub)
        if self.links is not None and self.steps % self._tf_every == 0:
            self._publish_tf(t, state)
        self.steps += 1
        self._report()

    def _publish_tf(self, t: float, state: RobotState) -> None:
        """odom -> base_link (the state this step ran on) and the leg links, stamped with the state's time
        (sim time: the /joint_states stamp); the static links once, at the first step."""
        t0 = time.perf_counter()
        if not self._tf_static_sent:
            self._tf_static_sent = True
            self.tf.send_static(transform_msg(t, *tr) for tr in self.links.static_transforms())
        msgs = [transform_msg(t, self.node_cfg.tf_odom_frame, "base_link", state.pos, quat_wxyz_to_xyzw(state.quat))]
        msgs += [transform_msg(t, *tr) for tr in self.links.link_transforms(state.q)]
        self.tf.send(msgs)
        self.tf_timing.add(time.perf_counter() - t0)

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
        message = f"{st['mode']}: {st['reason']}"
        if c.period_mismatch and not c.fallen:
            level = max(level, WARN)
            message += (f"; steps come every {st['state_period_ms']:.1f} ms, control_dt is "
                        f"{self.cfg.control_dt * 1e3:.1f} ms: the gait and commands follow the states (set the "
                        f"sim's or robot's control period and the controller's together: mission --control-dt)")
        values = {k: v for k, v in st.items() if k != "reason"}
        values.update(self.timing.summary("step"))
        values.update(self.mpc_timing.summary("mpc"))
        values.update(self.mpc_wait_timing.summary("mpc_wait"))
        values.update(self.publish_timing.summary("publish"))
        values.update(self.tf_timing.summary("tf"))
        values.update(steps=self.steps, rejected=self.rejected, sim_time=self.time, state_source=self.source.name)
        self.diag.set(level, message, **values)


def _odom_state(d: cdr.OdometryData) -> conv.OdomState:
    """conversions.odometry_from_msg for decoded bytes: the same checks and quaternion normalisation."""
    vals = np.concatenate((d.position, d.orientation_xyzw, d.linear, d.angular))
    if not np.isfinite(vals).all():
        raise ValueError("Odometry has a non-finite value")
    x, y, z, w = d.orientation_xyzw
    quat = conv.unit_quaternion([w, x, y, z])
    return conv.OdomState(d.time, d.position, quat, d.linear, d.angular, d.frame_id, d.child_frame_id)


def main(args=None) -> int:
    return run_node(ControllerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
