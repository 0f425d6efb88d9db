"""`mapping` node: log-odds occupancy grid + signed EDF (`agile_nav.perception.occupancy.LocalMapper`).

Subscribes  `points_topic` (sensor_msgs/PointCloud2 in `lidar_frame`, sensor-data QoS) and
            `odom_topic` (nav_msgs/Odometry: `/odom` from the odometry node or `/ground_truth/odom`);
            each scan is integrated with the base pose interpolated at its stamp, or, when the cloud
            has per-point times, each point with the pose at its own time (scans wait briefly for the
            odometry covering them, which lidar odometry publishes after the scan).
Publishes   at `update_rate` (2 Hz, node clock: sim time under `use_sim_time`), when scans came in:
  `map_topic`     nav_msgs/OccupancyGrid, RELIABLE + TRANSIENT_LOCAL depth 1, frame `map_frame`,
                  -1 unknown, else the cell's occupancy probability in percent; stamp = newest scan.
  `edf_topic`     sensor_msgs/Image, same QoS, same header (stamp and frame) as the /map it goes with:
                  encoding "32FC1", little-endian, height x width = the /map grid, row 0 = the /map's
                  row 0 (lowest y, i.e. NOT image top-down order), step = 4 * width; each pixel is the
                  signed distance in metres from that cell's centre to the nearest obstacle boundary
                  (negative inside obstacles, positive in free cells; beyond the grid edge is obstacle).
                  Obstacles follow this node's occupancy policy, the one the planner plans with: a cell
                  whose /map value is at least `occupied_percent`, or never observed (with
                  `unknown_is_occupied`, the default). Resolution and origin are those of the /map with
                  the same stamp. `agile_nav.conversions.edf_to_msg` / `edf_from_msg`.
  `markers_topic` visualization_msgs/MarkerArray: the local window (LINE_STRIP) and its occupied cells
                  (CUBE_LIST: observed obstacles under the policy; unknown cells are not drawn).
  `/diagnostics`  integration and EDF ms, scans integrated / skipped, points outside the grid; WARN when
                  no scan was integrated for `stale_timeout` (no scans, or no odometry for them): the
                  map is stale.
Points outside the grid are ignored and counted (throttled warning); the grid never grows. Scans not
newer than the last one (duplicates, out of order) or stamped more than `max_stamp_ahead` after the node
clock are skipped with the reason; malformed or out-of-order odometry is refused and counted
(`odom_rejected`, `last_odom_rejected` on /diagnostics). Time going back with the node clock is a sim reset.
"""
from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from geometry_msgs.msg import Point
from nav_msgs.msg import OccupancyGrid, Odometry
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import Image, PointCloud2
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from agile_nav.conversions import (Grid, cloud_in_frame, edf_to_msg, grid_to_msg, make_header,
                                  odometry_from_msg, stamp_to_sec)
from agile_nav.geometry import rot_from_quat
from agile_nav.nodes.common import (OK, WARN, DiagnosticsPublisher, LockstepReporter, RateStats, declare_config,
                                    run_node, scan_end_time, stamp_ahead, subscribe, time_restarted)
from agile_nav.perception.occupancy import LocalMapper, MappingConfig, edf_on_grid
from agile_nav.perception.pose_buffer import WAIT, PoseBuffer

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


@dataclass
class MappingNodeConfig:
    points_topic: str = field(default="/points", metadata={"help": "input point cloud topic", "min_len": 1})
    odom_topic: str = field(default="/odom", metadata={"help": "odometry giving the base pose: /odom or /ground_truth/odom", "min_len": 1})
    map_topic: str = field(default="/map", metadata={"help": "occupancy grid output", "min_len": 1})
    edf_topic: str = field(default="/edf", metadata={"help": "signed distance field output (32FC1 Image on the /map grid)", "min_len": 1})
    markers_topic: str = field(default="/mapping/markers", metadata={"help": "local window markers", "min_len": 1})
    lidar_frame: str = field(default="lidar_link", metadata={"help": "frame the clouds must be in", "min_len": 1})
    map_frame: str = field(default="map", metadata={
        "help": "frame_id of /map and /edf (the odometry frame, aligned with the map by its initial pose)", "min_len": 1})
    update_rate: float = field(default=2.0, metadata={"help": "map + EDF publication rate (Hz)", "gt": 0})
    scan_period: float = field(default=0.1, metadata={
        "help": "the lidar's scan period (s): a scan integrated slower than this counts as a missed deadline on /diagnostics", "gt": 0})
    max_pending_scans: int = field(default=10, metadata={"help": "scans kept while waiting for their odometry (1 s at 10 Hz)", "ge": 1})
    warn_period: float = field(default=2.0, metadata={"help": "at most one warning of each kind per this many seconds", "ge": 0})
    max_stamp_ahead: float = field(default=1.0, metadata={
        "help": "a scan stamped more than this after the node clock is refused (it would wait for odometry that "
                "never comes, holding up the scans behind it) (s)", "gt": 0})
    stale_timeout: float = field(default=1.0, metadata={
        "help": "no scan integrated for this long (s, node clock): /diagnostics warns that the map is stale, "
                "naming the input that is missing (/points, or the odometry for them)", "gt": 0})


def pose_from_odometry(msg: Odometry) -> tuple[float, np.ndarray]:
    s = odometry_from_msg(msg)
    T = np.eye(4)
    T[:3, :3] = rot_from_quat(*s.quat)
    T[:3, 3] = s.pos
    return s.t, T


class MappingNode(Node):
    def __init__(self, **kwargs):
        super().__init__("mapping", **kwargs)
        self.ncfg = declare_config(self, MappingNodeConfig)
        self.cfg = declare_config(self, MappingConfig)
        try:
            self.mapper = LocalMapper(self.cfg)
        except ValueError as e:  # each value was well-typed, together they make no grid
            self.get_logger().error(f"invalid mapping parameters: {e}; using the defaults")
            self.cfg = MappingConfig()
            self.mapper = LocalMapper(self.cfg)
        self.poses = PoseBuffer()
        self.pending: deque[tuple[float, np.ndarray, np.ndarray | None]] = deque()
        self.map_pub = self.create_publisher(OccupancyGrid, self.ncfg.map_topic, LATCHED)
        self.edf_pub = self.create_publisher(Image, self.ncfg.edf_topic, LATCHED)
        self.marker_pub = self.create_publisher(MarkerArray, self.ncfg.markers_topic, 1)
        subscribe(self, PointCloud2, self.ncfg.points_topic, self._on_points, qos_profile_sensor_data)
        subscribe(self, Odometry, self.ncfg.odom_topic, self._on_odom, 50)
        self.timer = self.create_timer(1.0 / max(self.ncfg.update_rate, 1e-3), self._publish)
        self.diag = DiagnosticsPublisher(self)
        self.lockstep = LockstepReporter(self)
        self.integrate_ms = RateStats(deadline=self.ncfg.scan_period)
        self.edf_ms = RateStats(deadline=1.0 / max(self.ncfg.update_rate, 1e-3))
        self.integrated = 0
        self.skipped = 0
        self.odom_rejected = 0
        self.last_skip = ""
        self.last_scan_time: float | None = None
        self.last_taken: float | None = None  # stamp of the newest scan taken in
        self.last_base: np.ndarray | None = None
        self.dirty = False
        self.published = 0
        # node-clock times of the last scan in, odometry in and scan integrated: what a stale map lacks
        self.points_at = self.odom_at = self.integrated_at = None
        self.scan_done_at: float | None = None  # sim time the newest scan in ends: what lockstep is told
        self.diag.set(OK, "waiting for scans and odometry", integrated=0, skipped=0)

    # ---- inputs ---------------------------------------------------------------------------------
    def _warn(self, reason: str) -> None:
        self.skipped += 1
        self.last_skip = reason
        self.get_logger().warning(reason, throttle_duration_sec=self.ncfg.warn_period)
        self.diag.set(WARN, reason, skipped=self.skipped)

    def _reject_odom(self, reason: str) -> None:
        self.odom_rejected += 1
        self.get_logger().warning(reason, throttle_duration_sec=self.ncfg.warn_period)
        self.diag.values.update(odom_rejected=self.odom_rejected, last_odom_rejected=reason)

    def _on_odom(self, msg: Odometry) -> None:
        try:
            t, T = pose_from_odometry(msg)
        except ValueError as e:
            self._reject_odom(f"odometry ignored: {e}")
            return
        last = self.poses.latest_time
        # older than the last: out of order, unless the clock went back with it (a sim reset restarts the history)
        if last is not None and t < last and not time_restarted(self, last):
            self._reject_odom(f"odometry ignored: out of order, stamp {t:.3f} s before the last {last:.3f} s")
            return
        self.poses.add(t, T)
        self.odom_at = self._now()
        if self.pending:
            self._drain()
            self._report_done()

    def _on_points(self, msg: PointCloud2) -> None:
        self.points_at = self.scan_done_at = self._now()  # a scan that does not decode: done by now
        try:
            self._take_points(msg)
        finally:
            self._report_done()

    def _report_done(self) -> None:
        """Every scan in is integrated or skipped: a lockstep sim may run on past the newest one."""
        if not self.pending and self.scan_done_at is not None:
            self.lockstep.done(self.scan_done_at)

    def _take_points(self, msg: PointCloud2) -> None:
        try:
            cloud = cloud_in_frame(msg, self.ncfg.lidar_frame)
        except ValueError as e:
            self._warn(f"scan skipped: {e}")
            return
        if len(cloud.xyz) == 0:
            self._warn("scan skipped: no finite points")
            return
        stamp, now = stamp_to_sec(msg.header.stamp), self._now()
        ahead = stamp_ahead(stamp, now, self.ncfg.max_stamp_ahead)
        if ahead:
            self._warn(f"scan skipped: {ahead}")
            return
        last = self.last_taken
        # a duplicate would count its evidence twice, an older scan step the map's stamp back; unless the
        # clock went back with it (a sim reset)
        if last is not None and stamp <= last and not (stamp < last and time_restarted(self, last)):
            self._warn(f"scan skipped: out of order, stamp {stamp:.3f} s not after the last {last:.3f} s")
            return
        self.last_taken = stamp
        self.scan_done_at = scan_end_time(stamp, cloud.time, self.points_at)
        self.pending.append((stamp, cloud.xyz, cloud.time))
        while len(self.pending) > self.ncfg.max_pending_scans:
            t, _, _ = self.pending.popleft()
            self._warn(f"scan at {t:.3f} s skipped: no odometry for it on {self.ncfg.odom_topic}")
        self._drain()

    def _drain(self) -> None:
        while self.pending:
            t, xyz, times = self.pending[0]
            timed = times is not None and len(times) == len(xyz) and bool(np.all(np.isfinite(times)))
            end = t + (float(times.max()) if timed else 0.0)
            found = self.poses.lookup(end)  # wait until the odometry covers the whole scan
            if found.status == WAIT:
                return
            self.pending.popleft()
            if found.pose is None:
                self._warn(f"scan skipped: {found.status}")
                continue
            self._integrate(t, xyz, times if timed else None, found.pose)

    def _integrate(self, t: float, xyz: np.ndarray, times: np.ndarray | None, T_end: np.ndarray) -> None:
        t0 = time.perf_counter()
        st = None
        if times is not None:  # each point with the pose at its own time
            st = self.mapper.integrate_timed(xyz, times, lambda dt: self.poses.lookup(t + dt).pose)
        if st is None:
            st = self.mapper.integrate(xyz, T_end)
        self.integrate_ms.add(time.perf_counter() - t0)
        self.integrated += 1
        self.integrated_at = self._now()
        self.last_scan_time = t + (float(times.max()) if times is not None else 0.0)  # the map holds data up to here
        self.last_base, self.dirty = T_end, True
        self.diag.values.update(integrated=self.integrated, pending=len(self.pending),
                                outside_grid_points=self.mapper.outside_grid_total,
                                **self.integrate_ms.summary("integrate"))
        if st.outside_grid:
            self.get_logger().warning(
                f"{st.outside_grid} points outside the grid {list(self.cfg.bounds)} ignored "
                f"({self.mapper.outside_grid_total} so far)", throttle_duration_sec=self.ncfg.warn_period)

    # ---- outputs --------------------------------------------------------------------------------
    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _check_inputs(self) -> None:
        """No scan integrated for stale_timeout: say the map is stale, and which input is missing."""
        if self.integrated_at is None:
            return
        now, limit = self._now(), self.ncfg.stale_timeout
        age = now - self.integrated_at
        if age <= limit:
            return
        scan_age, odom_age = (now - t if t is not None else math.inf for t in (self.points_at, self.odom_at))
        if scan_age > limit:
            why = f"no scans on {self.ncfg.points_topic} for {scan_age:.1f} s"
        elif odom_age > limit:
            why = f"no odometry on {self.ncfg.odom_topic} for {odom_age:.1f} s: the scans wait or are skipped"
        else:
            why = f"the scans were skipped (last: {self.last_skip})"
        msg = f"map stale: nothing integrated for {age:.1f} s, {why}"
        (self.diag.set if self.diag.message.startswith("map stale") else self.diag.event)(WARN, msg)

    def _publish(self) -> None:
        self._check_inputs()
        if not self.dirty:
            return
        self.dirty = False
        g = self.mapper.grid
        t = self.last_scan_time
        origin = (g.origin_xy[0], g.origin_xy[1], 0.0)
        values = g.ros_values()
        t0 = time.perf_counter()
        edf = edf_on_grid(g.distance_field(values), g)  # from the /map values it goes with
        self.edf_ms.add(time.perf_counter() - t0)
        # back to back: the planner uses a /map only with its /edf
        self.map_pub.publish(grid_to_msg(Grid(values, g.resolution, origin), self.ncfg.map_frame, t))
        self.edf_pub.publish(edf_to_msg(edf, self.ncfg.map_frame, t))
        self.marker_pub.publish(self._markers(t, g.occupied(values)))
        self.published += 1
        level = OK if self.mapper.outside_grid_total == 0 else WARN
        self.diag.set(level, "mapping" if level == OK else "mapping; points outside the grid ignored",
                      integrated=self.integrated, skipped=self.skipped, published=self.published,
                      outside_grid_points=self.mapper.outside_grid_total, pending=len(self.pending),
                      **self.integrate_ms.summary("integrate"), **self.edf_ms.summary("edf"))

    def _markers(self, t: float, occupied: np.ndarray) -> MarkerArray:
        header = make_header(self.ncfg.map_frame, t)
        x0, y0, x1, y1 = self.mapper.window(self.last_base[:2, 3])
        box = Marker(header=header, ns="local_window", id=0, type=Marker.LINE_STRIP, action=Marker.ADD)
        box.pose.orientation.w = 1.0
        box.scale.x = 0.05
        box.color = ColorRGBA(r=0.1, g=0.6, b=1.0, a=1.0)
        box.points = [Point(x=float(x), y=float(y), z=0.05) for x, y in
                      ((x0, y0), (x1, y0), (x1, y1), (x0, y1), (x0, y0))]
        g = self.mapper.grid
        cells = Marker(header=header, ns="local_occupied", id=1, type=Marker.CUBE_LIST, action=Marker.ADD)
        cells.pose.orientation.w = 1.0
        cells.scale.x = cells.scale.y = g.resolution
        cells.scale.z = 0.1
        cells.color = ColorRGBA(r=1.0, g=0.3, b=0.1, a=0.8)
        c0, r0 = int((x0 - g.origin_xy[0]) / g.resolution), int((y0 - g.origin_xy[1]) / g.resolution)
        c1, r1 = int((x1 - g.origin_xy[0]) / g.resolution), int((y1 - g.origin_xy[1]) / g.resolution)
        r0, c0 = max(r0, 0), max(c0, 0)
        rows, cols = np.nonzero(occupied[r0:max(r1, r0), c0:max(c1, c0)])
        xs = g.origin_xy[0] + (cols + c0 + 0.5) * g.resolution
        ys = g.origin_xy[1] + (rows + r0 + 0.5) * g.resolution
        cells.points = [Point(x=float(x), y=float(y), z=0.05) for x, y in zip(xs[:20000], ys[:20000])]
        return MarkerArray(markers=[box, cells])


def main(args=None) -> int:
    return run_node(MappingNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
