"""`planner` node: goal -> kinodynamic search -> optimizer -> COM reference, replanned at 10 Hz.

A thin adapter around `agile_nav.planning.replanner.Replanner` (the loop's logic lives there).

Subscribes  `goal_topic` (geometry_msgs/PoseStamped): frame `planner_frame`, or the frame of the odometry
              (`odom`, or `world` for ground truth). The odometry frame is taken to coincide with the map
              frame: the odometry node's `initial_pose` aligns odom with the map at start, and in
              simulation `world` is the map. Any other frame, NaN/inf or a non-unit quaternion is rejected
              with a reason on /diagnostics; the current goal is kept.
            `map_topic` (nav_msgs/OccupancyGrid) and `edf_topic` (sensor_msgs/Image 32FC1 on the /map grid),
              both transient local, from the mapping node: each map update is used as the pair of the /map
              and the /edf with the same stamp. The planner plans on that EDF as published (the mapping
              node's occupancy policy: see `perception.occupancy`) and takes the obstacles from its sign,
              the never-observed cells (frontier targets, `frontier.GoalGuidance`) from /map's -1 cells; a
              pair that does not match (grid size, frame, non-finite distances) is refused with a
              diagnostic. A /map of another resolution than `map_edf_resolution` is resampled and its
              EDF computed here. Or a nav2 map file `static_map` (then /map and /edf are not used): its
              EDF is computed here, unknown cells follow `map_unknown_is_occupied`; the mapping node's
              `map_topic` is then read only to check the navigation pose against the known map
              (`planning.map_match`): when the obstacles the lidar saw do not lie on the known map's
              (a wrong initial pose, a bad relocalisation), the goal waits and an ERROR says so.
            `odom_topic` (nav_msgs/Odometry: /odom or /ground_truth/odom; twist in the child frame). A
              malformed one, or one older than the pose held (unless the node clock went back with it: a
              sim reset), is refused and counted (`odom_rejected`, `last_odom_rejected`).
Publishes   `/trajectory` (trajectory_msgs/MultiDOFJointTrajectory, every cycle while a reference
              exists: `replanner_reference_horizon` s at `replanner_reference_dt`, header.stamp = first
              point), `/trajectory_path` (nav_msgs/Path of the rest of the reference), `/plan`
              (nav_msgs/Path of the search waypoints, on every new plan), `/planner/markers`
              (footprint at the reference pose and velocity ellipses along the path), `/diagnostics`
              (values: state idle|planning|following|reached|failed, reason, ready, map, goal, cycle times,
              event counts, pose_age_s, pose_sigma_m and map_age_s, and the velocity ellipse's semi-axes
              ellipse_v_mx, ellipse_v_my in m/s). A navigation pose older than `replanner_pose_timeout` or
              less certain than `replanner_pose_sigma_max` (its covariance), or a /map older than
              `replanner_map_timeout` (by their stamps, on the node clock) brakes the reference to a stop
              and says so, naming the input and its age (see `Replanner.step`).
Service     `~/cancel` (std_srvs/Trigger): drop the goal, brake to a stand along the reference.
Timer       `rate` Hz on the node clock (sim time with use_sim_time).
"""
from __future__ import annotations

import math
import re
import traceback
from dataclasses import dataclass, field

import numpy as np
from geometry_msgs.msg import Point, PoseStamped
from nav_msgs.msg import OccupancyGrid, Odometry, Path
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image
from std_msgs.msg import ColorRGBA
from std_srvs.srv import Trigger
from trajectory_msgs.msg import MultiDOFJointTrajectory
from visualization_msgs.msg import Marker, MarkerArray

from agile_nav.conversions import (Grid, Reference, edf_from_msg, grid_from_msg, make_header, odometry_from_msg,
                                   path_to_msg, pose_to_xyyaw, reference_to_msg, stamp_to_sec)
from agile_nav.gridmap import GridMap, MapConfig
from agile_nav.nodes.common import (ERROR, OK, STALE, WARN, DiagnosticsPublisher, LockstepReporter, RateStats, declare_config,
                                    run_node, subscribe, time_restarted)
from agile_nav.planning import kernels
from agile_nav.planning.footprint import Footprint, FootprintConfig
from agile_nav.planning.map_match import MapFit, MapFitConfig, map_fit, observed_obstacles
from agile_nav.planning.optimizer import OptimizerConfig
from agile_nav.planning.pipeline import published_field
from agile_nav.planning.reference import sample_path, sample_velocities
from agile_nav.planning.replanner import IDLE, REACHED, Replanner, ReplannerConfig, RobotState
from agile_nav.planning.search import SearchConfig

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
LEVELS = {"ok": OK, "warn": WARN, "error": ERROR}


@dataclass
class PlannerNodeConfig:
    goal_topic: str = field(default="/goal_pose", metadata={"help": "goal input (geometry_msgs/PoseStamped)", "min_len": 1})
    map_topic: str = field(default="/map", metadata={"help": "occupancy grid input of the mapping node (ignored with static_map)", "min_len": 1})
    edf_topic: str = field(default="/edf", metadata={
        "help": "EDF input of the mapping node, used with the /map of the same stamp (ignored with static_map)", "min_len": 1})
    odom_topic: str = field(default="/odom", metadata={"help": "odometry: /odom or /ground_truth/odom", "min_len": 1})
    static_map: str = field(default="", metadata={"help": "nav2 map YAML of a known environment (empty: use /map)"})
    planner_frame: str = field(default="map", metadata={"help": "planning frame: frame of /trajectory, /plan and accepted goals", "min_len": 1})
    planner_rate: float = field(default=10.0, metadata={"help": "planning cycle rate (Hz, node clock)", "gt": 0})
    planner_markers_period: float = field(default=1.0, metadata={"help": "markers at most this often (s), and on every new plan", "ge": 0})


class PlannerNode(Node):
    def __init__(self, **kwargs):
        super().__init__("planner", **kwargs)
        self.ncfg = declare_config(self, PlannerNodeConfig)
        self.map_cfg = declare_config(self, MapConfig)
        rcfg, scfg = declare_config(self, ReplannerConfig), declare_config(self, SearchConfig)
        ocfg, fcfg = declare_config(self, OptimizerConfig), declare_config(self, FootprintConfig)
        self.diag = DiagnosticsPublisher(self)
        self.lockstep = LockstepReporter(self)
        try:
            footprint = Footprint.from_config(fcfg)
        except ValueError as e:
            self.get_logger().error(f"footprint parameters rejected ({e}); using the default footprint")
            footprint = Footprint.from_config(FootprintConfig())
        self.replanner = Replanner(rcfg, scfg, ocfg, footprint, map_resolution=self.map_cfg.map_edf_resolution)
        kernels.warm_up()  # compile or load the search kernels now, not inside the first 10 Hz cycle
        self.robot: RobotState | None = None
        self.odom_t = -math.inf
        self.odom_rejected, self.last_odom_rejected = 0, ""
        self.odom_frame: str | None = None
        self.cycles = 0
        self.cycle_ms = RateStats(deadline=1.0 / max(self.ncfg.planner_rate, 1e-3))  # a cycle must fit in its period
        self.replan_ms, self.window_ms = RateStats(), RateStats()
        self._pending_map: tuple[float, str, Grid] | None = None  # the newest /map still without its /edf
        self._pending_edf: tuple[float, Image] | None = None  # the newest /edf still without its /map
        self._last_markers = -math.inf
        self._last_key = None
        self.map_note = ""

        self.traj_pub = self.create_publisher(MultiDOFJointTrajectory, "/trajectory", 10)
        self.path_pub = self.create_publisher(Path, "/trajectory_path", 10)
        self.plan_pub = self.create_publisher(Path, "/plan", LATCHED)
        self.marker_pub = self.create_publisher(MarkerArray, "/planner/markers", 1)
        subscribe(self, PoseStamped, self.ncfg.goal_topic, self._on_goal, 10)
        subscribe(self, Odometry, self.ncfg.odom_topic, self._on_odom, 20)
        self.fit_cfg = declare_config(self, MapFitConfig)
        self.map_fit: MapFit | None = None  # the last check of the navigation pose against the known map
        if self.ncfg.static_map:
            self._load_static_map(self.ncfg.static_map)
            if self.fit_cfg.map_fit_min > 0:  # the mapping node's map, built at the navigation pose, to check it
                subscribe(self, OccupancyGrid, self.ncfg.map_topic, self._on_map_to_fit, LATCHED)
        else:
            subscribe(self, OccupancyGrid, self.ncfg.map_topic, self._on_map, LATCHED)
            subscribe(self, Image, self.ncfg.edf_topic, self._on_edf, LATCHED)
        self.create_service(Trigger, "~/cancel", self._on_cancel)
        self.timer = self.create_timer(1.0 / max(self.ncfg.planner_rate, 1e-3), self._on_timer)
        self.diag.set(STALE, "waiting for a map and odometry", state=IDLE, reason="no map and no odometry yet",
                      ready=False)

    # ---- inputs -------------------------------------------------------------------------------
    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _load_static_map(self, path: str) -> None:
        try:
            gm = GridMap.load_nav2(path, unknown_is_occupied=self.map_cfg.map_unknown_is_occupied)
            self.replanner.set_map(gm)  # its EDF is computed from the file's map
            self.map_note = f"static map {path}"
        except (ValueError, OSError) as e:
            self.map_note = f"static map unusable: {e}"
            self.get_logger().error(self.map_note)
            self.diag.event(ERROR, self.map_note, ready=False)

    def _on_map_to_fit(self, msg: OccupancyGrid) -> None:
        """With a known map: do the obstacles the lidar saw at the navigation pose lie on the known map's?
        If not, the pose is wrong (a wrong initial pose, a bad relocalisation) and the goal waits."""
        known = self.replanner.edf
        try:
            grid = grid_from_msg(msg)
        except ValueError as e:
            self.get_logger().warning(f"map for the fit check ignored: {e}", throttle_duration_sec=2.0)
            return
        if known is None or abs(grid.origin[2]) > 1e-6:
            return
        fit = self.map_fit = map_fit(known, observed_obstacles(grid.data, grid.resolution, grid.origin[:2],
                                                             self.fit_cfg.map_fit_occupied_percent),
                                     self.fit_cfg.map_fit_tolerance)
        fits = fit.fits(self.fit_cfg)
        doubt = None if fits in (None, True) else (
            f"a pose that fits the known map (only {100 * fit.fit:.0f}% of {fit.cells} obstacle cells the lidar saw "
            f"lie on it, need {100 * self.fit_cfg.map_fit_min:.0f}%: check the initial pose)")
        if doubt and self.replanner.pose_doubt is None:
            self.get_logger().error(f"the navigation pose does not fit the known map: waiting for {doubt}")
        elif doubt is None and self.replanner.pose_doubt is not None:
            self.get_logger().info(f"the navigation pose fits the known map again ({100 * fit.fit:.0f}% of {fit.cells} cells)")
        self.replanner.pose_doubt = doubt

    def _resolution(self, res: float) -> float:
        """OccupancyGrid carries a float32 resolution (0.05 -> 0.0500000007): snap it to the EDF resolution
        it stands for, so the grid is not resampled for nothing."""
        want = self.map_cfg.map_edf_resolution
        return want if abs(res - want) <= 1e-6 * want else res

    def _on_map(self, msg: OccupancyGrid) -> None:
        try:
            grid = grid_from_msg(msg)
            if abs(grid.origin[2]) > 1e-6:
                raise ValueError(f"rotated map origins (yaw {grid.origin[2]:.3f}) are not supported")
            if msg.header.frame_id and msg.header.frame_id not in (self.ncfg.planner_frame, self.odom_frame):
                raise ValueError(f"map in frame '{msg.header.frame_id}', expected '{self.ncfg.planner_frame}'")
        except ValueError as e:
            self.diag.event(WARN, f"map ignored: {e}")
            self.get_logger().warning(f"map ignored: {e}", throttle_duration_sec=2.0)
            return
        self._pending_map = (stamp_to_sec(msg.header.stamp), msg.header.frame_id, grid)
        self._pair()

    def _on_edf(self, msg: Image) -> None:
        self._pending_edf = (stamp_to_sec(msg.header.stamp), msg)
        self._pair()

    def _pair(self) -> None:
        """A /map and the /edf of the same stamp make one map update: the EDF as published, the obstacles
        from its sign (the mapping node's policy), the unknown cells from /map."""
        if self._pending_map is None or self._pending_edf is None or self._pending_map[0] != self._pending_edf[0]:
            return  # the other half is still on its way (an older unpaired half is replaced by the next)
        (t, frame, grid), (_, msg) = self._pending_map, self._pending_edf
        self._pending_map = self._pending_edf = None
        try:
            if msg.header.frame_id != frame:
                raise ValueError(f"/edf in frame '{msg.header.frame_id}', its /map in '{frame}'")
            values = edf_from_msg(msg)
            if values.shape != grid.data.shape:
                raise ValueError(f"/edf is {values.shape[0]} x {values.shape[1]} cells, its /map "
                                 f"{grid.data.shape[0]} x {grid.data.shape[1]}")
            if not np.all(np.isfinite(values)):
                raise ValueError("/edf holds non-finite distances")
            res = self._resolution(grid.resolution)
            gm = GridMap(values < 0, res, grid.origin[:2], unknown=grid.data < 0)
            edf = published_field(values, res, grid.origin[:2])
        except ValueError as e:
            why = f"map update at {t:.2f} s refused: /map and /edf do not match: {e}"
            self.diag.event(WARN, why)
            self.get_logger().warning(why, throttle_duration_sec=2.0)
            return
        self.replanner.set_map(gm, edf, stamp=t)  # resampled (and its EDF computed) off map_edf_resolution
        self.map_note = f"/map + /edf at {t:.2f} s"

    def _reject_odom(self, why: str) -> None:
        self.odom_rejected += 1
        self.last_odom_rejected = why
        self.get_logger().warning(why, throttle_duration_sec=2.0)
        self.diag.values.update(odom_rejected=self.odom_rejected, last_odom_rejected=why)

    def _on_odom(self, msg: Odometry) -> None:
        try:
            s = odometry_from_msg(msg)
        except ValueError as e:
            return self._reject_odom(f"odometry ignored: {e}")
        # an older pose than the one held is out of order (the robot did not go back), unless the clock went
        # back with it (a sim reset)
        if s.t < self.odom_t and not time_restarted(self, self.odom_t):
            return self._reject_odom(f"odometry ignored: out of order, stamp {s.t:.3f} s before {self.odom_t:.3f} s")
        yaw = s.yaw
        c, si = math.cos(yaw), math.sin(yaw)
        vb = s.lin_vel_body
        # planar twist to the map frame (the odometry frame coincides with it, see the module doc)
        var = max(msg.pose.covariance[0], msg.pose.covariance[7])  # all zeros: not given (ground truth)
        self.robot = RobotState(float(s.pos[0]), float(s.pos[1]), yaw, c * vb[0] - si * vb[1],
                                si * vb[0] + c * vb[1], float(s.ang_vel_body[2]), t=s.t,  # age and trust judged
                                sigma=math.sqrt(var) if math.isfinite(var) and var > 0 else None)  # by the replanner
        self.odom_t = s.t
        self.odom_frame = s.frame_id or self.odom_frame

    def _on_goal(self, msg: PoseStamped) -> None:
        frame = msg.header.frame_id
        accepted = {self.ncfg.planner_frame} | ({self.odom_frame} if self.odom_frame else set())
        if frame not in accepted:
            why = (f"goal rejected: frame '{frame}' is neither '{self.ncfg.planner_frame}' nor the odometry frame"
                   + (f" '{self.odom_frame}'" if self.odom_frame else " (no odometry received yet)"))
            return self._reject(why)
        try:
            x, y, yaw = pose_to_xyyaw(msg.pose)
        except ValueError as e:
            return self._reject(f"goal rejected: {e}")
        ok, why = self.replanner.set_goal(x, y, yaw)
        if not ok:
            return self._reject(why)
        self.get_logger().info(f"goal ({x:.2f}, {y:.2f}, {yaw:.2f}) in '{frame}': {why}")
        self.diag.event(LEVELS[self.replanner.level], why, state=self.replanner.state, reason=why,
                        goal=f"{x:.3f} {y:.3f} {yaw:.3f}")

    def _reject(self, why: str) -> None:
        self.get_logger().warning(why)
        self.diag.event(WARN, why, goal_rejected=why, reason=why, state=self.replanner.state)

    def _on_cancel(self, request, response):
        response.message = self.replanner.cancel(self._now())
        response.success = True
        self.diag.event(OK, response.message, state=self.replanner.state, reason=response.message)
        return response

    # ---- the cycle ----------------------------------------------------------------------------
    def _on_timer(self) -> None:
        t = self._now()
        try:
            self._cycle(t)
        finally:  # this cycle's plan is out: a lockstep sim may run on to the next tick
            self.lockstep.done_until_next(self.timer)

    def _cycle(self, t: float) -> None:
        self.cycles += 1
        robot = self.robot
        try:
            out = self.replanner.step(t, robot)
        except Exception as e:  # never die in the loop: say what broke, keep serving
            self.get_logger().error(f"planning cycle failed: {e}\n{traceback.format_exc()}",
                                    throttle_duration_sec=5.0)
            self.diag.event(ERROR, f"planning cycle failed: {type(e).__name__}: {e}", reason=str(e))
            return
        self._publish(t, out)
        self._diagnose(out, robot)

    def _publish(self, t: float, out) -> None:
        frame = self.ncfg.planner_frame
        if out.reference is not None:
            ts, p, v, a = out.reference
            self.traj_pub.publish(reference_to_msg(Reference(ts, p, v, a, frame)))
            rest = sample_path(self.replanner.plan, t)
            self.path_pub.publish(path_to_msg(rest, frame, t))
        if out.new_plan and out.plan_waypoints is not None:
            self.plan_pub.publish(path_to_msg(out.plan_waypoints, frame, t))
        if out.reference is not None and (out.new_plan or t - self._last_markers >= self.ncfg.planner_markers_period):
            self._last_markers = t
            self.marker_pub.publish(self._markers(t, out))

    def _diagnose(self, out, robot) -> None:
        st = out.stats
        self.cycle_ms.add(st["cycle_ms"] * 1e-3)
        if "replan_ms" in st:
            self.replan_ms.add(st["replan_ms"] * 1e-3)
        if "window_ms" in st:
            self.window_ms.add(st["window_ms"] * 1e-3)
        waiting = st.get("waiting_for", "")  # missing or stale inputs, named with their ages
        ready = not waiting
        state, reason, level = out.state, out.reason, LEVELS[out.level]
        if waiting and (out.goal is None or state == REACHED) and self.replanner.edf is not None and robot is not None:
            # no goal in motion, so the replanner did not say it: an input went stale all the same
            reason, level = f"{reason}; waiting for {waiting}", max(level, WARN)
        elif not ready and out.goal is None:
            missing = " and ".join(n for n, ok in (("a map", self.replanner.edf is not None), ("odometry", robot is not None)) if not ok)
            note = self.map_note if "unusable" in self.map_note else ""
            if self.replanner.edf is None and self._pending_map is not None:
                note = f"/map at {self._pending_map[0]:.2f} s waits for the /edf of its stamp on {self.ncfg.edf_topic}"
            reason, level = f"waiting for {missing}" + (f" ({note})" if note else ""), STALE
        elif state == IDLE and ready and out.reason == "no goal yet":
            reason = "ready: waiting for a goal"
        ocfg = self.replanner.nto_cfg
        ages = {k: st[k] for k in ("pose_age_s", "pose_sigma_m", "map_age_s") if k in st}
        if self.map_fit is not None:
            ages.update(known_map_fit=round(self.map_fit.fit, 3), known_map_fit_cells=self.map_fit.cells)
        values = dict(state=state, reason=reason, ready=ready, map=self.map_note, **ages,
                      ellipse_v_mx=float(ocfg.nto_v_mx), ellipse_v_my=float(ocfg.nto_v_my),
                      goal="-" if out.goal is None else " ".join(f"{g:.3f}" for g in out.goal),
                      **{k: v for k, v in st.items() if isinstance(v, int) and not isinstance(v, bool)},
                      **self.cycle_ms.summary("cycle"), **self.replan_ms.summary("replan"),
                      **self.window_ms.summary("window"))
        # state or reason changed: say it now (while waiting, not every new age of the stale input)
        key = (state, level, ready, re.sub(r"\d+(\.\d+)?", "#", reason) if waiting else reason)
        if key != self._last_key:
            self._last_key = key
            self.diag.event(level, reason, **values)
        else:
            self.diag.set(level, reason, **values)

    def _markers(self, t: float, out) -> MarkerArray:
        header = make_header(self.ncfg.planner_frame, t)
        fp, ocfg = self.replanner.footprint, self.replanner.nto_cfg
        p0 = out.reference[1][0]
        foot = Marker(header=header, ns="footprint", id=0, type=Marker.LINE_LIST, action=Marker.ADD)
        foot.pose.orientation.w = 1.0
        foot.scale.x = 0.02
        foot.color = ColorRGBA(r=0.2, g=0.9, b=0.2, a=1.0)
        centers = fp.centers_world(p0[0], p0[1], p0[2])[0]
        for (cx, cy), r in zip(centers, fp.circles[:, 2]):
            foot.points += _polyline(_circle(cx, cy, r, r, 0.0))
        ell = Marker(header=header, ns="velocity_ellipse", id=1, type=Marker.LINE_LIST, action=Marker.ADD)
        ell.pose.orientation.w = 1.0
        ell.scale.x = 0.015
        ell.color = ColorRGBA(r=0.2, g=0.5, b=1.0, a=0.8)
        vel = Marker(header=header, ns="velocity", id=2, type=Marker.LINE_LIST, action=Marker.ADD)
        vel.pose.orientation.w = 1.0
        vel.scale.x = 0.02
        vel.color = ColorRGBA(r=1.0, g=0.4, b=0.1, a=1.0)
        along = sample_velocities(self.replanner.plan, t)
        scale = 0.25  # metres drawn per m/s
        if along is not None:
            for (x, y, yaw), (vx, vy, _) in zip(*along):
                ell.points += _polyline(_circle(x, y, scale * ocfg.nto_v_mx, scale * ocfg.nto_v_my, yaw))
                vel.points += [Point(x=float(x), y=float(y), z=0.05),
                               Point(x=float(x + scale * vx), y=float(y + scale * vy), z=0.05)]
        return MarkerArray(markers=[foot, ell, vel])


def _circle(cx, cy, a, b, yaw, n: int = 24) -> np.ndarray:
    s = np.linspace(0.0, 2 * np.pi, n + 1)
    c, si = math.cos(yaw), math.sin(yaw)
    ex, ey = a * np.cos(s), b * np.sin(s)
    return np.column_stack([cx + c * ex - si * ey, cy + si * ex + c * ey])


def _polyline(xy: np.ndarray) -> list:
    """LINE_LIST points of a closed polyline."""
    pts = [Point(x=float(x), y=float(y), z=0.05) for x, y in xy]
    return [q for a, b in zip(pts[:-1], pts[1:]) for q in (a, b)]


def main(args=None) -> int:
    return run_node(PlannerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
