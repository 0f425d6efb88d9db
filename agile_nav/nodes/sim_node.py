"""`sim` node: the MuJoCo simulator in place of the robot (see agile_nav/sim/simulator.py).

Publishes /clock (every control period), /joint_states (control rate), /imu, /points (10 Hz,
lidar_link, fields x y z t), /ground_truth/odom (world -> base_link, twist in base_link), /diagnostics
and `~/status` (std_msgs/String JSON, transient local: fallen, fall_reason, collisions, misses, ...).
Subscribes /joint_commands (sensor_msgs/JointState, matched by name: position = q_des, velocity =
dq_des, effort = feed-forward torque; an empty array drops that term). Service `~/reset`
(std_srvs/Trigger): robot standing at the start pose again; sim time keeps running forward.
With `serialized_io` (default) the 500 Hz topics go out as CDR bytes built by agile_nav/cdr.py and
/joint_commands is read raw: the same wire format, without rclpy's message classes.

Time. `lockstep: false`: the sim paces itself to `real_time_factor` (<= 0: as fast as it can).
`lockstep: true`, while some node publishes /joint_commands: after publishing the state of time t
(/clock, /joint_states stamped t) the sim waits for a command with header.stamp >= t - command_lag
periods, and steps one control period with the command answering the state of t - command_lag periods
(default 1: the controller computes its answer to t while the sim steps from t to t + dt, as on a robot
whose loop applies a command a period late); with no such command within `lockstep_timeout` (wall s)
it steps with the last command and counts a miss. Until a first controller appears, sim time is held at its start
(for at most `lockstep_start_timeout` wall seconds); with nobody publishing commands after that it runs
as if not in lockstep. Besides the controller, the nodes in `lockstep_followers` ('node:lag') bound
how far sim time runs ahead of them: once a follower has reported on /lockstep/done (std_msgs/Header,
frame_id = node name, stamp = the sim time it has finished: a scan's end, a timer's next tick), sim time
never passes that stamp + lag, so perception and planning lag the same in sim time on any machine; a
follower silent for `lockstep_follower_timeout` wall seconds is not waited for. While held, /clock is
republished at the held time (see docs/INTERFACES.md, Lockstep).
"""
from __future__ import annotations

import json
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState, PointCloud2
from std_msgs.msg import Header, String
from std_srvs.srv import Trigger

from agile_nav import cdr
from agile_nav import conversions as conv
from agile_nav.geometry import rot_from_quat
from agile_nav.nodes.common import (ERROR, LOCKSTEP_DONE_TOPIC, OK, WARN, DiagnosticsPublisher, RateStats,
                                    declare_config, run_node)
from agile_nav.nodes.common import TfPublisher, quat_wxyz_to_xyzw, transform_msg
from agile_nav.robot import model as robot
from agile_nav.sim.simulator import SimConfig, Simulator
from agile_nav.sim.world import World


RATE_WINDOW = 2.0  # wall seconds over which the achieved real-time factor is measured
PACE_PERIOD = 0.002  # wall s between ticks while the sim paces itself (or runs flat out)
# lockstep with a controller: commands drive the steps, the tick only declares misses and releases
# follower holds, so it runs at this fraction of lockstep_timeout (a miss is declared up to that much
# late); ticking every 2 ms woke the node 2-5 times per period, ~70 us of CPU each on 2 loaded cores
LOCKSTEP_TICK_FRACTION = 0.25
LOCKSTEP_TICK_MAX = 0.1  # wall s: the held start re-sends its state this often, and a miss is declared this late at most


def follower_entry_ok(entry: str) -> bool:
    """A lockstep_followers entry: 'node:lag' with a lag > 0 s."""
    name, _, lag = str(entry).partition(":")
    try:
        return bool(name) and 0 < float(lag) < float("inf")
    except ValueError:
        return False


@dataclass
class SimNodeConfig:
    world: str = field(default="corridor", metadata={"help": "world name (config/worlds) or YAML / nav2 map path", "min_len": 1})
    world_seed: int = field(default=-1, metadata={"help": "seed of the world's random obstacles; -1 = the file's", "ge": -1})
    use_world_start: bool = field(default=True, metadata={"help": "start at the world's start pose (else `start`)"})
    start: list = field(default_factory=lambda: [0.0, 0.0, 0.0], metadata={"help": "[x, y, yaw] start pose", "len": 3})
    lockstep: bool = field(default=False, metadata={"help": "step only once the controller's command for the period arrived"})
    command_lag: int = field(default=1, metadata={
        "help": "control periods between a state and the step its command drives (0 or 1). 1: the answer to "
                "the previous period's state, as a robot's loop applies a command a period late, so in lockstep "
                "the sim steps while the controller computes (RTF 0.53-0.54 against 0.39-0.44 with 0 on the "
                "doorway); 0: each period steps with the answer to its own state, the sim and the controller "
                "taking turns. Also the deadline of the missed-period count when running free", "ge": 0, "le": 1})
    lockstep_timeout: float = field(default=2.0, metadata={
        "help": "wall seconds to wait for a command in lockstep before stepping without it (a miss): long "
                "enough that only a stopped controller misses, not a busy machine (at 0.1 s a corridor mission "
                "missed 266 of 1939 periods at a load of 19-48 on 2 cores, and fell)", "gt": 0})
    lockstep_start_timeout: float = field(default=60.0, metadata={
        "help": "lockstep: wall seconds to hold sim time at its start until a controller publishes "
                "/joint_commands (then it runs free); the robot must not collapse before control starts", "ge": 0})
    wait_for_controller: bool = field(default=False, metadata={
        "help": "free-running (lockstep false): hold sim time at its start, re-sending the state every 0.1 s, until "
                "the first joint command arrives (at most lockstep_start_timeout wall s), as a robot is switched on "
                "standing; without it a --realtime robot collapsed before the controller had started (0.48 s)"})
    real_time_factor: float = field(default=1.0, metadata={"help": "target sim/wall speed when not in lockstep; <= 0 = flat out"})
    imu_rate: float = field(default=250.0, metadata={"help": "IMU messages per sim second", "ge": 0})
    odom_rate: float = field(default=500.0, metadata={"help": "ground-truth odometry messages per sim second", "ge": 0})
    clock_rate: float = field(default=500.0, metadata={
        "help": "/clock messages per sim second (500 = every control period); every node with "
                "use_sim_time decodes each one, so a lower rate saves CPU in a large graph", "ge": 0})
    joint_state_rate: float = field(default=500.0, metadata={"help": "joint states per sim second (lockstep: every period)", "ge": 0})
    world_frame: str = field(default="world", metadata={"help": "frame of the ground-truth pose", "min_len": 1})
    max_steps_per_tick: int = field(default=50, metadata={"help": "control periods per timer tick, at most", "ge": 1})
    lockstep_followers: list = field(default_factory=lambda: ["planner:0.15", "mapping:0.15", "odometry:0.15"], metadata={
        "help": "lockstep: 'node:lag' entries; sim time never runs more than lag s past the last time that "
                "node reported done on /lockstep/done (a scan's end, a timer's next tick), once it has reported; a "
                "timer-driven node's lag >= its period, so one tick without a report cannot stall sim time", "check": (follower_entry_ok, "'node:lag' with lag > 0 s")})
    lockstep_follower_timeout: float = field(default=5.0, metadata={
        "help": "lockstep: a follower silent for this many wall seconds is no longer waited for (until it reports again)", "gt": 0})
    ground_truth_tf_rate: float = field(default=20.0, metadata={
        "help": "/tf messages per sim second with world_frame -> base_link_gt, the ground-truth pose as its own "
                "tree (not joined to map/odom); <= 0 = none; needs tf2_msgs"})
    serialized_io: bool = field(default=True, metadata={
        "help": "publish /joint_states, /imu, /clock, /ground_truth/odom as CDR bytes built with numpy and read "
                "/joint_commands raw (agile_nav/cdr.py), skipping rclpy's message classes; false = rclpy messages"})


class SimNode(Node):
    def __init__(self, **node_kwargs):
        super().__init__("sim", **node_kwargs)
        self.cfg = declare_config(self, SimNodeConfig)
        sim_cfg = declare_config(self, SimConfig)
        seed = None if self.cfg.world_seed < 0 else self.cfg.world_seed
        self.startup_errors: list[str] = []
        try:
            world = World.load(self.cfg.world, seed=seed)
        except (OSError, ValueError, TypeError) as e:  # a bad world must not kill the node
            self._startup_error(f"world {self.cfg.world!r} not loaded ({e}); running the 'open' world")
            world = World.load("open")
        self.start = self._start_pose(world)
        try:
            self.sim = Simulator(sim_cfg, world)
        except ValueError as e:
            self._startup_error(f"simulator parameters rejected ({e}); using the defaults")
            self.sim = Simulator(SimConfig(), world)
        self.sim.reset(self.start)
        dt = sim_cfg.control_dt
        self._every = {name: max(1, int(round(1.0 / (rate * dt)))) if rate > 0 else 0
                       for name, rate in (("imu", self.cfg.imu_rate), ("odom", self.cfg.odom_rate),
                                          ("joints", self.cfg.joint_state_rate),
                                          ("clock", self.cfg.clock_rate), ("tf", self.cfg.ground_truth_tf_rate))}
        if self.cfg.lockstep:
            self._every["joints"] = 1  # the controller answers every state
        self._instant_lidar_every = int(round(1.0 / (sim_cfg.lidar_rate * dt)))

        self.pub_clock = self.create_publisher(Clock, "/clock", 10)
        self.pub_joints = self.create_publisher(JointState, "/joint_states", 10)
        self.pub_imu = self.create_publisher(Imu, "/imu", 10)
        self.pub_points = self.create_publisher(PointCloud2, "/points", 5)
        self.pub_odom = self.create_publisher(conv.Odometry, "/ground_truth/odom", 10)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.pub_status = self.create_publisher(String, "~/status", latched)
        self.tf = TfPublisher(self, enabled=self._every["tf"] > 0)
        if self.cfg.serialized_io:
            self._command_decoder = cdr.JointStateDecoder()
            self.create_subscription(JointState, "/joint_commands", self._on_command_bytes, 10, raw=True)
        else:
            self.create_subscription(JointState, "/joint_commands", self._on_command, 10)
        self._followers = self._parse_followers(self.cfg.lockstep_followers)
        self._done: dict[str, tuple[float, float]] = {}  # follower -> (sim time done, wall time heard)
        self._command_ready = False  # lockstep: the command is in, a follower holds the step
        self.holds = 0
        self.create_subscription(Header, LOCKSTEP_DONE_TOPIC, self._on_done, 50)
        self.create_service(Trigger, "~/reset", self._on_reset)
        self.diag = DiagnosticsPublisher(self, "sim")

        self.steps = 0
        self.ticks = 0  # wall timer callbacks (each one a wake-up of the node)
        self.misses = 0
        self.rejected = 0
        self.commands = 0
        # the lockstep chain per control period (wall): physics + sensors, publishing the state, waiting
        # for its command (two transports and the controller's step), and the whole period
        dt = self.sim.cfg.control_dt
        self.step_ms, self.publish_ms = RateStats(1000), RateStats(1000)
        self.wait_ms, self.period_ms = RateStats(1000), RateStats(1000, deadline=dt)
        self.state_out_ms = RateStats(1000)  # from the period's start to its joint states sent
        self._last_advance: float | None = None
        self._command_stamp = -np.inf  # stamp of the latest command taken
        self._lagged: list = []  # command_lag: (stamp, q_des, dq_des, tau_ff) taken, not yet due
        self.control_periods = 0  # periods stepped while a controller commands
        self.control_missed = 0  # of those, periods whose state got no command before the step
        self._last_reject = ""
        self._waiting_since: float | None = None  # wall time the lockstep wait began
        self._controller_present = False
        self._next_presence_check = 0.0
        self._reported_collisions = 0
        self._reported_fall = False
        self._rate_window: deque = deque()  # (wall, sim) samples of the last RATE_WINDOW wall seconds
        self._anchor = (time.monotonic(), self.sim.time)
        self._holding = False  # holding sim time at its start for a controller (lockstep, wait_for_controller)
        self._created = time.monotonic()
        self._next_hold_publish = 0.0
        # serialized_io: the 500 Hz messages written in place into one buffer each
        self._joints_cdr = cdr.JointStateEncoder("", robot.JOINT_NAMES)
        self._joint_names = tuple(robot.JOINT_NAMES)
        self._imu_cdr = cdr.ImuEncoder("imu_link", *(np.diag([var] * 3).ravel() for var in self._imu_variances()))
        self._odom_cdr = cdr.OdometryEncoder(self.cfg.world_frame, "base_link")
        self._publish_state()
        self._publish_status()
        self._tick_period = PACE_PERIOD
        self._tick_timer = self.create_timer(PACE_PERIOD, self._tick)
        self.create_timer(1.0, self._publish_status)
        self.get_logger().info(
            f"world '{world.name}' ({len(world.obstacles)} obstacles), start {self.start}, "
            f"lockstep {self.cfg.lockstep}, rtf target {self.cfg.real_time_factor}, "
            f"lidar {sim_cfg.lidar_rays} rays at {sim_cfg.lidar_rate:g} Hz")

    def _parse_followers(self, entries) -> dict[str, float]:
        out = {}
        for e in entries:
            name, _, lag = str(e).partition(":")
            try:
                value = float(lag)
                if not (name and value > 0 and np.isfinite(value)):
                    raise ValueError
            except ValueError:
                self._startup_error(f"lockstep_followers entry {e!r} is not 'node:lag' with lag > 0 s; ignored")
                continue
            out[name] = value
        return out

    def _on_done(self, msg: Header) -> None:
        if msg.frame_id not in self._followers:
            return
        t = conv.stamp_to_sec(msg.stamp)
        if not np.isfinite(t):
            return
        self._done[msg.frame_id] = (t, time.monotonic())
        if self._command_ready and self._held_by() is None:
            self._advance()

    def _held_by(self) -> str | None:
        """The follower that sim time may not yet pass (its last report + lag is before the next step)."""
        if not self._done:
            return None
        t_next, now = self.sim.time + self.sim.cfg.control_dt, time.monotonic()
        for name, (t_done, heard) in self._done.items():
            if now - heard > self.cfg.lockstep_follower_timeout:
                continue
            if t_next > t_done + self._followers[name] + 1e-9:
                return name
        return None

    def _publish_held_clock(self) -> None:
        """Held by a follower: its sim-time timers must see the time it is held at, also when clock_rate
        skipped this step's /clock (else a tick due before it would never come)."""
        if self._every["clock"] and self.steps % self._every["clock"]:
            self.pub_clock.publish(Clock(clock=conv.sec_to_stamp(self.sim.time)))

    def _startup_error(self, text: str) -> None:
        self.startup_errors.append(text)
        self.get_logger().error(text)

    def _start_pose(self, world: World) -> tuple[float, float, float]:
        s = self.cfg.start
        if self.cfg.use_world_start:
            return world.start
        if len(s) != 3 or not all(np.isfinite(float(v)) for v in s):
            self.get_logger().error(f"parameter start must be [x, y, yaw], got {s!r}; using the world's start")
            return world.start
        return float(s[0]), float(s[1]), float(s[2])

    # ------------------------------------------------------------------ stepping
    def _set_tick_period(self, period: float) -> None:
        if period != self._tick_period:
            self._tick_period = period
            self._tick_timer.timer_period_ns = int(period * 1e9)

    def _tick(self) -> None:
        """Wall timer: advance the sim as pacing / lockstep allow."""
        self.ticks += 1
        now = time.monotonic()
        if self.cfg.lockstep and now >= self._next_presence_check:
            self._controller_present = self.count_publishers("/joint_commands") > 0
            self._next_presence_check = now + 0.5
        waiting = (not self._controller_present) if self.cfg.lockstep else (self.cfg.wait_for_controller
                                                                           and self.commands == 0)
        starting = waiting and self.steps == 0 and now - self._created < self.cfg.lockstep_start_timeout
        if self._holding and not starting:  # the hold is over: pace from now, not from start-up
            self._holding, self._anchor = False, (now, self.sim.time)
        self._holding = self._holding or starting
        self._set_tick_period(max(PACE_PERIOD, min(LOCKSTEP_TICK_MAX, LOCKSTEP_TICK_FRACTION * self.cfg.lockstep_timeout))
                              if self.cfg.lockstep and (self._controller_present or starting) else PACE_PERIOD)
        if starting:
            if now >= self._next_hold_publish:  # hold time still; repeat the state for late joiners
                self._publish_state()
                self._next_hold_publish = now + 0.1
            return
        if self.cfg.lockstep and self._controller_present:
            if self._command_ready:  # the command is in; a follower held the step
                if self._held_by() is None:
                    self._advance()
                return
            if self._waiting_since is None:  # the state of this time is out: wait for its command
                self._waiting_since = now
            elif self._command_stamp >= self._stamp_needed():  # command_lag 1: the answer came before the state
                self._advance()
            elif now - self._waiting_since > self.cfg.lockstep_timeout:
                self.misses += 1
                self._advance()
            return
        rtf = self.cfg.real_time_factor
        for _ in range(self.cfg.max_steps_per_tick):
            if rtf > 0:
                t_wall, t_sim = self._anchor
                behind = t_sim + rtf * (time.monotonic() - t_wall) - self.sim.time
                if behind < self.sim.cfg.control_dt:
                    break
                if behind > 0.25 * rtf:  # fell far behind: do not try to catch up in a burst
                    self._anchor = (time.monotonic(), self.sim.time)
            self._advance(wait=False)

    def _advance(self, wait: bool = True) -> None:
        """One control period, then publish; in lockstep, start waiting for the next command."""
        self._command_ready = False
        t0 = time.perf_counter()
        if self.commands:
            self.control_periods += 1
            if self._command_stamp < self._stamp_needed():
                self.control_missed += 1
        if self.cfg.command_lag:
            self._apply_due_command()
        self.sim.step(lidar=False)
        t1 = time.perf_counter()
        self.steps += 1
        # the joint states first: in lockstep the controller computes the next command while the lidar
        # fires this period's rays and the other topics go out
        stamp = cdr.stamp_from_sec(self.sim.time)
        self._publish_joints(stamp)
        t2 = time.perf_counter()
        self.sim.advance_lidar()
        t3 = time.perf_counter()
        self._publish_others(stamp)
        t4 = time.perf_counter()
        self.step_ms.add(t1 - t0 + t3 - t2)
        self.publish_ms.add(t2 - t1 + t4 - t3)
        self.state_out_ms.add(t2 - t0)
        if self._last_advance is not None:
            self.period_ms.add(t0 - self._last_advance)
        self._last_advance = t0
        self._waiting_since = time.monotonic() if (wait and self.cfg.lockstep) else None
        now = time.monotonic()
        self._rate_window.append((now, self.sim.time))
        while now - self._rate_window[0][0] > RATE_WINDOW:
            self._rate_window.popleft()
        self._check_events()

    def _apply_due_command(self) -> None:
        """command_lag: the newest command answering a state at least command_lag periods old drives this
        period, whenever it arrived (a faster controller's newer answers wait their turn): the same
        commands in the same periods on any machine."""
        bound = self._stamp_needed() + 2e-6
        due = [c for c in self._lagged if c[0] <= bound]
        if due:
            self._lagged = [c for c in self._lagged if c[0] > bound]
            self.sim.set_command(*max(due, key=lambda c: c[0])[1:])

    def _stamp_needed(self) -> float:
        """The oldest command stamp that may drive the coming period (command_lag periods back)."""
        return self.sim.time - self.cfg.command_lag * self.sim.cfg.control_dt - 1e-6

    def _publish_state(self) -> None:
        stamp = cdr.stamp_from_sec(self.sim.time)
        self._publish_joints(stamp)
        self._publish_others(stamp)

    def _publish_joints(self, stamp: tuple[int, int]) -> None:
        sim, k = self.sim, self.steps
        if self._every["joints"] and k % self._every["joints"] == 0:
            q, dq, tau = sim.joint_state()
            if self.cfg.serialized_io:
                self.pub_joints.publish(self._joints_cdr.encode(*stamp, q, dq, tau))
            else:
                self.pub_joints.publish(conv.joint_state_to_msg(robot.JOINT_NAMES, sim.time, q, dq, tau))

    def _publish_others(self, stamp: tuple[int, int]) -> None:
        """Everything of the state but the joint states (see _advance); `stamp` (sec, nanosec) of sim.time."""
        sim, t, k = self.sim, self.sim.time, self.steps
        raw = self.cfg.serialized_io
        sec, nanosec = stamp
        if self._every["clock"] and k % self._every["clock"] == 0:
            self.pub_clock.publish(cdr.encode_clock(sec, nanosec) if raw else Clock(clock=conv.sec_to_stamp(t)))
        if self._every["odom"] and k % self._every["odom"] == 0:
            pos, quat, v_world, w_body = sim.base_state()
            v_body = rot_from_quat(*quat).T @ v_world
            if raw:
                self.pub_odom.publish(self._odom_cdr.encode(sec, nanosec, pos, (quat[1], quat[2], quat[3], quat[0]),
                                                            v_body, w_body))
            else:
                self.pub_odom.publish(conv.odometry_to_msg(conv.OdomState(
                    t, pos, quat, v_body, w_body, self.cfg.world_frame, "base_link")))
        if self.tf.available and k % self._every["tf"] == 0:
            pos, quat, _, _ = sim.base_state()
            self.tf.send([transform_msg(t, self.cfg.world_frame, "base_link_gt", pos, quat_wxyz_to_xyzw(quat))])
        if self._every["imu"] and k % self._every["imu"] == 0:
            self.pub_imu.publish(self._imu_bytes(sec, nanosec) if raw else self._imu_msg(t))
        if sim.cfg.lidar_stream:
            scan = sim.pop_scan()
            while scan is not None:
                self.pub_points.publish(conv.cloud_to_msg(scan.points, "lidar_link", scan.stamp, time=scan.times))
                scan = sim.pop_scan()
        elif k % self._instant_lidar_every == 0:
            points, times = sim.lidar_scan()
            self.pub_points.publish(conv.cloud_to_msg(points, "lidar_link", t, time=times))

    def _imu_variances(self) -> tuple[float, float, float]:
        """Diagonal covariance entries of orientation, angular velocity, linear acceleration."""
        c = self.sim.cfg
        return (float(c.imu_orientation_noise) ** 2, float(np.hypot(c.imu_gyro_noise, c.imu_gyro_bias)) ** 2,
                float(np.hypot(c.imu_accel_noise, c.imu_accel_bias)) ** 2)

    def _imu_bytes(self, sec: int, nanosec: int) -> bytes:
        s = self.sim.imu()
        w, x, y, z = s.orientation
        return self._imu_cdr.encode(sec, nanosec, (x, y, z, w), s.angular_velocity, s.linear_acceleration)

    def _imu_msg(self, t: float) -> Imu:
        s = self.sim.imu()
        msg = Imu(header=conv.make_header("imu_link", t))
        msg.orientation = conv.wxyz_to_quat_msg(s.orientation)
        av, la = msg.angular_velocity, msg.linear_acceleration
        av.x, av.y, av.z = (float(v) for v in s.angular_velocity)
        la.x, la.y, la.z = (float(v) for v in s.linear_acceleration)
        for cov, var in zip((msg.orientation_covariance, msg.angular_velocity_covariance,
                             msg.linear_acceleration_covariance), self._imu_variances()):
            cov[0] = cov[4] = cov[8] = var
        return msg

    # ------------------------------------------------------------------ commands
    def _on_command(self, msg: JointState) -> None:
        self._take_command(msg, conv.stamp_to_sec(msg.header.stamp))

    def _on_command_bytes(self, data: bytes) -> None:
        """/joint_commands as CDR bytes (serialized_io): decoded with agile_nav.cdr."""
        try:
            msg = self._command_decoder.decode(data)
        except ValueError as e:
            self._reject_command(f"malformed message: {e}")
            return
        self._take_command(msg, msg.time)

    def _reject_command(self, reason: str) -> None:
        self.rejected += 1
        self._last_reject = reason
        self.get_logger().warn(f"rejected /joint_commands (previous command kept): {reason}",
                               throttle_duration_sec=1.0)

    def _take_command(self, msg, stamp: float) -> None:
        """A JointState message or its cdr.JointStateData, stamped `stamp` (s)."""
        try:
            arrays = (msg.position, msg.velocity, msg.effort)
            if (isinstance(msg, cdr.JointStateData) and msg.name == self._joint_names
                    and all(a.size in (0, 12) for a in arrays)):
                # the controller's usual command: names in our order, so no matching; set_command checks values
                q_des, dq_des, tau_ff = (a if a.size else None for a in arrays)
            else:
                q_des, dq_des, tau_ff = conv.joint_state_from_msg(msg, robot.JOINT_NAMES)
            if self.cfg.command_lag:  # checked now, applied at the step it is due in (_apply_due_command)
                self._lagged.append((stamp, *self.sim.check_command(q_des, dq_des, tau_ff)))
            else:
                self.sim.set_command(q_des, dq_des, tau_ff)
        except ValueError as e:
            self._reject_command(str(e))
            return
        self.commands += 1
        self._command_stamp = max(self._command_stamp, stamp)
        if self.cfg.lockstep and self._waiting_since is not None:
            if stamp >= self._stamp_needed():
                self.wait_ms.add(time.monotonic() - self._waiting_since)
                self._controller_present = True
                if self._held_by() is None:
                    self._advance()
                else:
                    self._command_ready = True
                    self.holds += 1
                    self._publish_held_clock()
            elif stamp < self.sim.time - 2 * self.sim.cfg.control_dt - self.cfg.lockstep_timeout:
                self.get_logger().warn(
                    f"lockstep: /joint_commands stamped {stamp:.3f} s answers no recent state (sim time "
                    f"{self.sim.time:.3f} s); stamp commands with the /joint_states stamp they answer",
                    throttle_duration_sec=5.0)

    def _on_reset(self, request, response):
        self.sim.reset(self.start, keep_time=True)
        self._lagged = []  # commands for the robot before the reset
        self._waiting_since = None
        self._command_ready = False
        self._reported_collisions = 0
        self._reported_fall = False
        self._publish_state()
        self._publish_status()
        self.diag.event(OK, "reset", fallen=False, sim_time=self.sim.time)
        response.success = True
        response.message = f"robot standing at {self.start} at sim time {self.sim.time:.3f} s"
        return response

    # ------------------------------------------------------------------ status
    def real_time_factor(self) -> float:
        if len(self._rate_window) < 2:
            return 0.0
        (w0, s0), (w1, s1) = self._rate_window[0], self._rate_window[-1]
        return (s1 - s0) / (w1 - w0) if w1 > w0 else 0.0

    def _check_events(self) -> None:
        sim = self.sim
        if sim.fallen and not self._reported_fall:
            self._reported_fall = True
            self.get_logger().warn(f"robot fell at sim time {sim.fall_time:.3f} s: {sim.fall_reason}")
            self.diag.event(ERROR, f"fallen: {sim.fall_reason}", fallen=True, fall_reason=sim.fall_reason,
                            fall_time=sim.fall_time, sim_time=sim.time)
            self._publish_status()
        while self._reported_collisions < len(sim.collisions):
            e = sim.collisions[self._reported_collisions]
            self._reported_collisions += 1
            text = f"collision at sim time {e.time:.3f} s: {e.robot_geom} hit {e.obstacle_geom}"
            self.get_logger().warn(text)
            self.diag.event(WARN if not sim.fallen else ERROR, text, collisions=len(sim.collisions),
                            last_collision=text, sim_time=sim.time)
            self._publish_status()

    def status(self) -> dict:
        sim = self.sim
        return {
            "sim_time": round(sim.time, 6), "steps": self.steps, "real_time_factor": round(self.real_time_factor(), 4),
            "lockstep": self.cfg.lockstep, "controller_present": self._controller_present,
            "commands": self.commands, "command_misses": self.misses, "commands_rejected": self.rejected,
            "lockstep_holds": self.holds, "lockstep_followers_done": {k: round(v[0], 4) for k, v in self._done.items()},
            "last_reject": self._last_reject, "damping_mode": sim.damping_mode,
            "fallen": sim.fallen, "fall_reason": sim.fall_reason, "fall_time": sim.fall_time,
            "collisions": [{"time": round(e.time, 4), "robot_geom": e.robot_geom, "obstacle_geom": e.obstacle_geom}
                           for e in sim.collisions[-20:]],
            "collision_count": len(sim.collisions),
            "startup_errors": self.startup_errors,
            "control_periods": self.control_periods, "control_missed": self.control_missed,
            **self.step_ms.summary("step"), **self.publish_ms.summary("publish"), **self.wait_ms.summary("wait"),
            **self.period_ms.summary("period"), **self.state_out_ms.summary("state_out"), "timer_ticks": self.ticks,
        }

    def _publish_status(self) -> None:
        st = self.status()
        self.pub_status.publish(String(data=json.dumps(st)))
        level = ERROR if st["fallen"] or self.startup_errors else (
            WARN if st["collision_count"] or st["damping_mode"] else OK)
        message = ("fallen: " + st["fall_reason"]) if st["fallen"] else ("damping mode (no command)"
                                                                        if st["damping_mode"] else "running")
        if self.startup_errors:
            message = "; ".join(self.startup_errors) + "; " + message
        values = {k: v for k, v in st.items() if k != "collisions"}
        values["collisions"] = st["collision_count"]  # a count on /diagnostics; the list is on ~/status
        self.diag.set(level, message, **values)


def main(args=None) -> int:
    return run_node(SimNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
