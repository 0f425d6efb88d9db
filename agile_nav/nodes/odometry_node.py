"""`odometry` node: KISS-ICP lidar odometry (`agile_nav.perception.odometry.LidarOdometry`).

Subscribes  `points_topic` (sensor_msgs/PointCloud2 in `lidar_frame`, sensor-data QoS) and
            `imu_topic` (sensor_msgs/Imu, optional: "" disables): its roll and pitch at each scan level
            the registered pose against gravity, and while its rates say the robot stands still the pose
            is held instead of registered (see LidarOdometry.register).
Publishes   `odom_topic` (nav_msgs/Odometry): `odom_frame` -> `base_frame`, pose with a drift-model
            covariance that also grows with the time without a good registration (`lost_*_sigma_rate`),
            twist in `base_frame`, stamped with the scan time; `/diagnostics` (processing ms per scan,
            scans registered/skipped and the last reason; track, overlap, position_sigma_m, sigma_lost_m,
            interruptions).
Tracking    no scan registered for `gap_timeout` (node clock): WARN "no scans registered for X s"; for
            `lost_timeout`: ERROR "lost track". A scan that overlaps the previous one too little
            (`min_overlap`): ERROR "lost track", and the covariance grows with the time since the last
            good registration; once lost, that uncertainty stays in the covariance and the diagnostics
            stay WARN until `~/reset` at a known pose (there is no map to re-register against here). The
            first scan that fits after a gap or after losing track says "interrupted" (WARN for the
            next 10 scans).
Service     `~/reset` (std_srvs/Trigger): restart the pipeline with base_link at `initial_pose`
            (set that parameter first to reset elsewhere: `ros2 param set /odometry initial_pose
            "[x, y, yaw]"`).
Empty, tiny, NaN-laden, out-of-order or wrong-frame scans are skipped with a throttled warning; a scan
more than `time_jump_reset` older than the last one restarts the pipeline when the node clock went back
with it (the sim was reset), else it is skipped as out of order; a scan stamped more than `max_stamp_ahead`
after the node clock is skipped (so is every scan while the /clock stands still). With `imu_topic`, a scan
without an IMU sample near it is registered on the lidar alone and the diagnostics say so (WARN).
Works in sim time and real time alike: everything is stamped from the scans.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Imu, PointCloud2
from std_srvs.srv import Trigger

from agile_nav.conversions import (OdomState, cloud_in_frame, odometry_to_msg, quat_msg_to_wxyz,
                                  stamp_to_sec)
from agile_nav.geometry import rot_from_quat
from agile_nav.nodes.common import (ERROR, OK, WARN, DiagnosticsPublisher, LockstepReporter, RateStats, declare_config,
                                    run_node)
from agile_nav.nodes.common import TfPublisher, scan_end_time, stamp_ahead, subscribe, time_restarted, transform_msg
from agile_nav.geometry import pose_matrix
from agile_nav.perception.odometry import ImuWindow, LidarOdometry, OdometryConfig, level_from_imu
from agile_nav.perception.pose_buffer import PoseBuffer
from agile_nav.robot import model as robot


@dataclass
class OdometryNodeConfig:
    points_topic: str = field(default="/points", metadata={"help": "input point cloud topic", "min_len": 1})
    odom_topic: str = field(default="/odom", metadata={"help": "output odometry topic", "min_len": 1})
    imu_topic: str = field(default="/imu", metadata={"help": "IMU whose roll/pitch level the pose; empty: lidar only"})
    imu_rotation: list = field(default_factory=lambda: list(robot.IMU_ROTATION), metadata={
        "help": "rotation of imu_link in base_link [roll, pitch, yaw] (rad); default: the a1.xml site "
                "(agile_nav/robot/model.py)", "len": 3})
    imu_max_age: float = field(default=0.05, metadata={"help": "an IMU sample farther than this from the scan time is not used (s)", "gt": 0})
    lidar_frame: str = field(default="lidar_link", metadata={"help": "frame the clouds must be in (the extrinsic's child)", "min_len": 1})
    odom_frame: str = field(default="odom", metadata={"help": "header.frame_id of the odometry", "min_len": 1})
    base_frame: str = field(default="base_link", metadata={"help": "child_frame_id of the odometry", "min_len": 1})
    warn_period: float = field(default=2.0, metadata={"help": "at most one warning of each kind per this many seconds", "ge": 0})
    scan_period: float = field(default=0.1, metadata={
        "help": "the lidar's scan period (s): a scan processed slower than this counts as a missed deadline on /diagnostics", "gt": 0})
    time_jump_reset: float = field(default=1.0, metadata={
        "help": "a scan this much older than the last one means time restarted (sim reset): restart at initial_pose (s)", "gt": 0})
    max_stamp_ahead: float = field(default=1.0, metadata={
        "help": "a scan stamped more than this after the node clock is refused (an absurd stamp would otherwise "
                "become the last scan time, and the next good scan look like a sim reset) (s)", "gt": 0})
    publish_tf: bool = field(default=True, metadata={
        "help": "publish map_frame -> odom_frame on /tf with every scan's stamp: the identity, since initial_pose "
                "puts odom on map at the start (no localiser corrects drift); needs tf2_msgs"})
    map_frame: str = field(default="map", metadata={"help": "publish_tf: parent of odom_frame", "min_len": 1})


class OdometryNode(Node):
    def __init__(self, **kwargs):
        super().__init__("odometry", **kwargs)
        self.ncfg = declare_config(self, OdometryNodeConfig)
        self.cfg = self._declared = declare_config(self, OdometryConfig, on_change=self._on_param_change)
        try:
            self.odometry = LidarOdometry(self.cfg)
        except ValueError as e:  # e.g. a 2-element initial_pose, a zero voxel size
            self.get_logger().error(f"invalid odometry parameters: {e}; using the defaults")
            self.cfg = OdometryConfig()
            self.odometry = LidarOdometry(self.cfg)
        self.pub = self.create_publisher(Odometry, self.ncfg.odom_topic, 10)
        self.sub = subscribe(self, PointCloud2, self.ncfg.points_topic, self._on_points, qos_profile_sensor_data)
        self.imu = PoseBuffer(horizon=1.0, max_gap=0.1)
        self.imu_rates = ImuWindow(horizon=1.0)  # rates since the last scan: standing still holds the pose
        if self.ncfg.imu_topic:
            subscribe(self, Imu, self.ncfg.imu_topic, self._on_imu, qos_profile_sensor_data)
        self.unlevelled = 0
        self.imu_missing = False  # the last scan found no IMU sample to level it (an IMU dropout)
        self.srv = self.create_service(Trigger, "~/reset", self._on_reset)
        self.diag = DiagnosticsPublisher(self)
        self.lockstep = LockstepReporter(self)
        self.timing = RateStats(deadline=self.ncfg.scan_period)
        self.registered = 0
        self.skipped = 0
        self.last_reason = ""
        self.skipped_at = -100
        self.registered_at: float | None = None  # node-clock time of the last registered scan
        self.scan_done_at: float | None = None  # sim time the last scan in ends: what lockstep is told
        self.interrupted_at, self.last_interruption = -100, ""  # scan count and reason of the last interruption
        self.last_tracking = None  # Tracking of the last registered scan
        self.diag.set(OK, "waiting for scans", registered=0, skipped=0)
        # watchdog on the node clock (sim time under use_sim_time: a paused sim is no gap)
        self.watchdog = self.create_timer(0.5 * min(self.cfg.gap_timeout, self.cfg.lost_timeout), self._on_watchdog)
        self.tf = TfPublisher(self, enabled=self.ncfg.publish_tf)

    def _on_param_change(self, new: OdometryConfig) -> None:
        """Only initial_pose may change at run time (it is used at the next reset)."""
        changed = {f.name for f in dataclasses.fields(new) if getattr(new, f.name) != getattr(self._declared, f.name)}
        if changed - {"initial_pose"}:
            raise ValueError(f"{sorted(changed - {'initial_pose'})}: read at start-up only")
        pose_matrix(new.initial_pose)  # raises with a reason when malformed
        self._declared = new
        self.cfg = dataclasses.replace(self.cfg, initial_pose=list(new.initial_pose))

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_watchdog(self) -> None:
        """No scan registered for a while: say so (the last /odom is growing old for its consumers)."""
        if self.registered_at is None:
            return
        age = self._now() - self.registered_at
        if age <= self.cfg.gap_timeout:
            return
        lost = age > self.cfg.lost_timeout
        why = f"; last skip: {self.last_reason}" if self.skipped_at == self.registered and self.last_reason else ""
        msg = f"{'lost track: ' if lost else ''}no scans registered for {age:.1f} s{why}"
        level = ERROR if lost else WARN
        (self.diag.event if level != self.diag.level else self.diag.set)(level, msg, track="lost" if lost else "no scans",
                                                                        unseen_s=age)

    def _on_reset(self, request, response):
        self.odometry.reset(self.cfg.initial_pose)
        self.registered_at = self.last_tracking = None
        response.success = True
        response.message = f"odometry restarted at {list(self.cfg.initial_pose)}"
        self.get_logger().info(response.message)
        self.diag.event(OK, "reset", registered=self.registered, skipped=self.skipped)
        return response

    def _on_imu(self, msg: Imu) -> None:
        w, f = msg.angular_velocity, msg.linear_acceleration
        self.imu_rates.add(stamp_to_sec(msg.header.stamp), (w.x, w.y, w.z), (f.x, f.y, f.z))
        q = quat_msg_to_wxyz(msg.orientation)
        if not (np.all(np.isfinite(q)) and abs(np.linalg.norm(q) - 1.0) < 0.1):
            return  # covariance[0] = -1 or garbage: no orientation to use
        T = np.eye(4)
        T[:3, :3] = rot_from_quat(*(q / np.linalg.norm(q)))
        self.imu.add(stamp_to_sec(msg.header.stamp), T)

    def _level_at(self, t: float):
        if not self.ncfg.imu_topic:
            return None
        R = self.imu.nearest(t, self.ncfg.imu_max_age)
        self.imu_missing = R is None
        if R is None:
            self.unlevelled += 1
            return None
        return level_from_imu(R[:3, :3], self.ncfg.imu_rotation)

    def _skip(self, reason: str) -> None:
        self.skipped += 1
        self.last_reason = reason
        self.skipped_at = self.registered
        self.get_logger().warning(f"scan skipped: {reason}", throttle_duration_sec=self.ncfg.warn_period)
        self.diag.set(WARN, f"scan skipped: {reason}", skipped=self.skipped, last_skip_reason=reason)

    def _on_points(self, msg: PointCloud2) -> None:
        if self.tf.available:
            try:
                self.tf.send([transform_msg(stamp_to_sec(msg.header.stamp), self.ncfg.map_frame, self.ncfg.odom_frame,
                                            (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))])
            except ValueError:
                pass  # a bad stamp: the scan is refused with its reason below
        try:
            self._register(msg)
        finally:  # processed or skipped: a lockstep sim may run on past the scan
            self.lockstep.done(self.scan_done_at if self.scan_done_at is not None else self._now())

    def _register(self, msg: PointCloud2) -> None:
        self.scan_done_at = None  # a scan that does not decode: done by the node clock now
        try:
            cloud = cloud_in_frame(msg, self.ncfg.lidar_frame)
        except ValueError as e:
            self._skip(str(e))
            return
        stamp, now = stamp_to_sec(msg.header.stamp), self._now()
        ahead = stamp_ahead(stamp, now, self.ncfg.max_stamp_ahead)
        if ahead:
            self._skip(f"scan {ahead}")
            return
        self.scan_done_at = scan_end_time(stamp, cloud.time, now)
        last = self.odometry.last_stamp
        # time going back is a sim reset only when the clock went back with it (else an out-of-order scan)
        if last is not None and stamp < last - self.ncfg.time_jump_reset and time_restarted(self, last):
            self.get_logger().warning(f"time jumped back from {last:.3f} s to {stamp:.3f} s (sim reset?): "
                                      f"odometry restarted at initial_pose {list(self.cfg.initial_pose)}")
            self.odometry.reset(self.cfg.initial_pose)
            self.registered_at = self.last_tracking = None
            self.diag.event(WARN, "time jumped back: restarted", registered=self.registered)
        try:
            end = 0.0
            if self.cfg.deskew and cloud.time is not None and len(cloud.time):
                end = float(np.nanmax(cloud.time)) if np.isfinite(cloud.time).any() else 0.0
            result = self.odometry.register(cloud.xyz, stamp, cloud.time, self._level_at(stamp + end),
                                            self.imu_rates.arrays() if self.ncfg.imu_topic else None)
        except Exception as e:  # a library failure must not take the node down
            self.get_logger().error(f"registration failed: {type(e).__name__}: {e}")
            self.diag.event(ERROR, f"registration failed: {e}")
            return
        if not result.ok:
            self._skip(result.reason)
            return
        est = result.estimate
        state = OdomState(est.stamp, est.position, est.quat_wxyz, est.linear_velocity, est.angular_velocity,
                          self.ncfg.odom_frame, self.ncfg.base_frame)
        self.pub.publish(odometry_to_msg(state, est.pose_covariance, est.twist_covariance))
        self.registered += 1
        self.registered_at = self._now()
        self.timing.add(est.process_ms * 1e-3)
        if est.tracking.state == "interrupted":
            self.interrupted_at, self.last_interruption = self.registered, est.tracking.reason
        level, msg = self._tracking_status(est.tracking)
        was = self.last_tracking
        self.last_tracking = est.tracking
        publish = self.diag.event if (was is None or was.state != est.tracking.state) and level != OK else self.diag.set
        tr = est.tracking
        publish(level, msg, registered=self.registered, skipped=self.skipped, points=est.num_points,
                scans_without_imu=self.unlevelled, distance_m=self.odometry.distance, track=tr.state,
                overlap=-1.0 if tr.overlap is None else tr.overlap, unseen_s=tr.unseen,
                position_sigma_m=float(np.sqrt(est.pose_covariance[0, 0])), sigma_lost_m=tr.sigma_lost,
                interruptions=tr.interruptions, **self.timing.summary("process"))

    def _tracking_status(self, tr) -> tuple[int, str]:
        """Level and message of a registered scan: lost, interrupted, uncertain since an interruption,
        a recent skip, or tracking."""
        if tr.state == "lost":
            return ERROR, tr.reason
        if tr.state == "interrupted":
            return WARN, f"interrupted: {tr.reason}" + (
                f"; the pose is uncertain by {tr.sigma_lost:.2f} m more until a reset" if tr.sigma_lost > 0 else "")
        if self.imu_missing:
            return WARN, (f"tracking on the lidar alone: no {self.ncfg.imu_topic} within {self.ncfg.imu_max_age} s "
                          f"of the scan ({self.unlevelled} scans unlevelled so far)")
        if tr.sigma_lost > 0:
            return WARN, (f"tracking, but uncertain by {tr.sigma_lost:.2f} m more since losing track "
                          "(~/reset at a known pose clears it)")
        if self.registered - self.interrupted_at <= 10:
            return WARN, f"tracking; interrupted {self.registered - self.interrupted_at} scans ago: {self.last_interruption}"
        if self.registered - self.skipped_at <= 10:  # a skip in the last 10 scans
            return WARN, f"tracking; last skip: {self.last_reason}"
        return OK, "tracking"


def main(args=None) -> int:
    return run_node(OdometryNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
