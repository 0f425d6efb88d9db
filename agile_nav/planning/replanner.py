"""The planner's online loop (paper Sections II, III-A/B) without ROS: goal -> replanned COM reference.

`Replanner.step(t, robot)` runs once per cycle (10 Hz). First its inputs: with the map or the pose missing,
or stale (the pose's stamp `robot.t` older than `replanner_pose_timeout`, its uncertainty `robot.sigma`
above `replanner_pose_sigma_max`, the map's stamp older than `replanner_map_timeout`), nothing is planned: a reference in motion brakes to a stop along its path, the
stop is held, and the goal waits (state planning, the reason names the input and its age; error when an
input went stale); once every input is fresh again the goal is planned anew, as a new goal. A
reference never outlives its source. Then a cycle (`_cycle`) runs these steps in this order and ends with the
first one that acts:
  1. a new goal: plan from the reference state `lead_time` ahead when the robot is on a reference in
     motion, else from the robot, to a local target (the goal, or the best point toward it within
     `horizon`, see `frontier.GoalGuidance`; when no point makes progress on its capped ranking, the goal is
     ranked by path length from then on); a goal that came before the map is checked against it first;
  2. reached: nothing to do until the next goal;
  3. failed: try again every `retry_period`; give the goal up after failing for `retry_time`. No point
     closer to the goal while the way toward it crosses unobserved space is not a failure at first: the
     robot stands and retries for `observe_time` (state planning) while the map fills in;
  4. the remaining reference against the newest EDF: an obstacle less than `lead_time` ahead -> brake
     along the path to a stop and fail (step 3 retries); later -> replan from the reference `lead_time`
     ahead (the first `lead_time` seconds stay exactly as published, and p, v, a, j are continuous after
     them); when no plan leaves that state (too fast to turn), try from the reference slowed down along
     its path, then from a stop along it; nothing safe -> brake along the current path to a stop, say so
     (step 3 retries);
  5. the robot drifted beyond a tolerance -> replan from the robot's own state;
  6. the goal in use was moved off the requested one (its footprint collided, e.g. with unknown space)
     and the requested one is free now -> replan to it;
  7. the final reference has ended: reached when position and wrapped yaw are within tolerance, else
     replan from the robot once `settle_time` has passed;
  8. an intermediate target running out, or a better one on a grown map -> replan (receding horizon);
  9. otherwise re-optimize the local window ahead (`optimizer.reoptimize_window`).
Every plan ends at rest, so a reference that is not refreshed still stops the robot.

A plan is the planning pipeline (`pipeline.Pipeline.plan`: search, then the optimizer with the head state
replaced by the reference's p, v, a, j, which is what keeps the reference continuous).
"""
from __future__ import annotations

import dataclasses

import math
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from agile_nav.geometry import angle_diff
from agile_nav.gridmap import DistanceField, GridMap, MapConfig
from agile_nav.params import from_dict
from agile_nav.planning import optimizer as nto
from agile_nav.planning.footprint import Footprint, FootprintConfig
from agile_nav.planning.frontier import GoalGuidance, Target, nearest_free_pose
from agile_nav.planning.minco import NSTATE
from agile_nav.planning.pipeline import Pipeline
from agile_nav.planning.reference import (BrakeTrajectory, TimedTrajectory, as_polynomial, first_collision,
                                          sample_reference, state_at)
from agile_nav.planning.search import SearchConfig
from agile_nav.planning.trajectory import PiecewisePolynomial, concat, crop

IDLE, PLANNING, FOLLOWING, REACHED, FAILED = "idle", "planning", "following", "reached", "failed"


@dataclass
class ReplannerConfig:
    replanner_lead_time: float = field(default=0.5, metadata={
        "help": "replans start from the reference this far ahead (s); that part is kept as published", "ge": 0})
    replanner_horizon: float = field(default=8.0, metadata={
        "help": "path length (m) of a plan: farther goals get an intermediate target toward them", "gt": 0})
    replanner_guidance_cell: float = field(default=0.2, metadata={"help": "cell of the coarse goal guidance grid (m)", "gt": 0})
    replanner_detour_factor: float = field(default=3.0, metadata={
        "help": "guidance ranks cells not connected to the goal by this times their straight distance", "gt": 0})
    replanner_search_cpu_limit: float = field(default=0.5, metadata={
        "help": "CPU seconds one search call of the replanner may take before it gives up (its search_cpu_limit "
                "when that is 0): a cycle that thinks for seconds leaves the robot on a stale reference", "ge": 0})
    replanner_passage_slack: float = field(default=0.01, metadata={
        "help": "targets lie beyond a passage only where its EDF exceeds the footprint's inscribed circle plus "
                "margin by this much (m): a half-seen door stays a frontier until the lidar sees it", "ge": 0})
    replanner_refresh_remaining: float = field(default=3.0, metadata={
        "help": "replan toward the goal when an intermediate plan has this little time left (s)", "ge": 0})
    replanner_refresh_gain: float = field(default=1.5, metadata={
        "help": "replan when a new map offers a target this much closer to the goal (m of cost-to-go)", "ge": 0})
    replanner_min_replan_interval: float = field(default=1.0, metadata={
        "help": "at least this long (s) between replans that are not forced by a collision", "ge": 0})
    replanner_collision_clearance: float = field(default=0.02, metadata={
        "help": "the remaining reference is in collision where its footprint clearance drops below this (m)", "ge": 0})
    replanner_check_dt: float = field(default=0.05, metadata={"help": "sampling of the collision check (s)", "gt": 0})
    replanner_drift_position: float = field(default=0.6, metadata={"help": "robot-reference distance that forces a replan (m)", "gt": 0})
    replanner_drift_yaw: float = field(default=0.8, metadata={"help": "robot-reference yaw error that forces a replan (rad)", "gt": 0})
    replanner_goal_tolerance: float = field(default=0.2, metadata={"help": "reached: position error below this (m)", "gt": 0})
    replanner_goal_yaw_tolerance: float = field(default=0.2, metadata={"help": "reached: wrapped yaw error below this (rad)", "gt": 0})
    replanner_settle_time: float = field(default=3.0, metadata={
        "help": "after the final reference ends, replan from the robot when it is not at the goal within this (s)", "ge": 0})
    replanner_goal_snap_radius: float = field(default=0.5, metadata={
        "help": "a goal whose footprint collides moves to the nearest free pose within this radius (m), else it is rejected", "ge": 0})
    replanner_optimize: bool = field(default=True, metadata={"help": "optimize the search trajectory (false: KD-T)"})
    replanner_plan_yaw: bool = field(default=True, metadata={"help": "plan yaw freely (false: tie it to the direction of travel)"})
    replanner_replan_iterations: int = field(default=30, metadata={
        "help": "optimizer iterations of a replan (window re-optimizations refine it later)", "ge": 1})
    replanner_reoptimize: bool = field(default=True, metadata={"help": "re-optimize the local window ahead every cycle"})
    replanner_reoptimize_period: float = field(default=0.0, metadata={
        "help": "at least this long (s) between window re-optimizations (0: every cycle)", "ge": 0})
    replanner_brake_deceleration: float = field(default=1.6, metadata={"help": "deceleration of a brake to a stop (m/s^2)", "gt": 0})
    replanner_retry_period: float = field(default=0.5, metadata={"help": "after a failure, try again this often (s)", "gt": 0})
    replanner_retry_time: float = field(default=10.0, metadata={"help": "give a goal up after failing this long (s)", "ge": 0})
    replanner_observe_time: float = field(default=5.0, metadata={
        "help": "no reachable point is closer to the goal, but the way toward it crosses never-observed space: "
                "stand and retry this long (s, state planning) for the map to show it before failing (a restarted "
                "mapping node fills its map in a few scans)", "ge": 0})
    replanner_reference_horizon: float = field(default=3.0, metadata={"help": "length of the published reference (s, >= 2)", "ge": 2})
    replanner_reference_dt: float = field(default=0.05, metadata={"help": "sampling step of the published reference (s)", "gt": 0})
    replanner_pose_timeout: float = field(default=1.0, metadata={
        "help": "a navigation pose older than this (s, by its stamp, on the planner's clock) is stale: the "
                "reference brakes to a stop and the goal waits for a fresh pose (lidar odometry on a loaded "
                "2-core machine was 0.4-0.5 s old at times while tracking)", "gt": 0})
    replanner_map_timeout: float = field(default=2.0, metadata={
        "help": "a map older than this (s, by its stamp: the newest scan in it) is stale: the reference brakes "
                "to a stop and the goal waits for a fresh map (the mapping node updates at 2 Hz); a static map never ages", "gt": 0})
    replanner_pose_sigma_max: float = field(default=1.5, metadata={
        "help": "a navigation pose whose position standard deviation (from its covariance) exceeds this (m) is not "
                "trusted: the reference brakes to a stop until a trustworthy pose comes. Lidar odometry that lost "
                "track adds ~1 m per second unseen until a reset; its drift model 1 % of the distance travelled",
        "gt": 0})


@dataclass
class RobotState:
    """Planar robot state in the map frame; velocity in the world frame; `t` the time it was measured
    (the step's clock; None: now); `sigma` the standard deviation of its position (m; None: unknown)."""
    x: float
    y: float
    yaw: float
    vx: float = 0.0
    vy: float = 0.0
    wz: float = 0.0
    t: float | None = None
    sigma: float | None = None


@dataclass
class PlannerOutput:
    state: str
    reason: str
    level: str  # ok | warn | error
    reference: tuple | None  # (t (N,), p (N,3), v (N,3), a (N,3)) absolute times, or None
    plan_waypoints: np.ndarray | None  # search waypoints of the newest plan
    new_plan: bool  # a new plan (not a window re-optimization) was made this cycle
    goal: np.ndarray | None
    stats: dict = field(default_factory=dict)


# ---- the loop ---------------------------------------------------------------------------------
class Replanner:
    def __init__(self, cfg: ReplannerConfig | None = None, search_cfg: SearchConfig | None = None,
                 nto_cfg: nto.OptimizerConfig | None = None, footprint: Footprint | None = None,
                 map_resolution: float | None = None):
        self.cfg = cfg or ReplannerConfig()
        search_cfg = search_cfg or SearchConfig()
        if search_cfg.search_cpu_limit == 0:
            search_cfg = dataclasses.replace(search_cfg, search_cpu_limit=self.cfg.replanner_search_cpu_limit)
        self.pipeline = Pipeline(search_cfg, nto_cfg, footprint, yaw=self.cfg.replanner_plan_yaw,
                                 optimize=self.cfg.replanner_optimize, map_resolution=map_resolution)
        self.search_cfg, self.nto_cfg = self.pipeline.search_cfg, self.pipeline.nto_cfg
        self.footprint = self.pipeline.footprint
        self.map_version = 0
        self.map_stamp: float | None = None  # time of the newest data in the map (None: a map that does not age)
        # why the navigation pose cannot be trusted on this map, from outside (the node's known-map fit check)
        self.pose_doubt: str | None = None
        self._stale_since: float | None = None  # since when an input is stale or missing (the goal waits)
        self._goal_why = "new goal"  # what the next plan of a pending goal is for
        self._guidance: GoalGuidance | None = None
        self._uncapped = False  # this goal's guidance ranks by path length (a basin of the capped one was met)
        self.goal: np.ndarray | None = None  # goal in use (moved out of collision if needed)
        self.requested_goal: np.ndarray | None = None  # the goal as asked for
        self._goal_pending = False
        self._goal_unchecked = False
        self.plan = None  # TimedTrajectory | BrakeTrajectory | None
        self._history: deque = deque()  # (since, plan) of the recent references, to judge a pose by its stamp
        self.target: Target | None = None
        self.waypoints: np.ndarray | None = None
        self.state, self.reason, self.level = IDLE, "no goal yet", "ok"
        self._last_replan = -math.inf
        self._last_window = -math.inf
        self._fail_since: float | None = None
        self._observe_since: float | None = None  # since when no target makes progress on a map still unseen
        self._way_unseen = False  # the last `_target_from` found no progress, its way through unseen space
        self._last_retry = -math.inf
        self._new_plan = False
        self.counts = {"plans": 0, "replans_collision": 0, "replans_drift": 0, "replans_horizon": 0,
                       "windows": 0, "windows_rejected": 0, "brakes": 0, "failed_plans": 0,
                       "ranked_by_path_length": 0}

    # ---- inputs -------------------------------------------------------------------------------
    @property
    def gridmap(self) -> GridMap | None:
        return self.pipeline.gridmap

    @property
    def edf(self) -> DistanceField | None:
        return self.pipeline.edf

    def set_map(self, gridmap: GridMap, edf: DistanceField | None = None, stamp: float | None = None) -> None:
        """Plan on this map from the next cycle on; its EDF as given, or computed (`Pipeline.set_map`).
        `stamp`: the time of its newest data (it goes stale `replanner_map_timeout` later); None: a
        known map that does not age."""
        self.pipeline.set_map(gridmap, edf)
        self.map_stamp = None if stamp is None else float(stamp)
        self.map_version += 1
        self._guidance = None

    def set_goal(self, x: float, y: float, yaw: float) -> tuple[bool, str]:
        """Accept a goal (it preempts the current one at the next step) or say why not."""
        goal = np.array([x, y, yaw], dtype=float)
        if not np.all(np.isfinite(goal)):
            return False, f"goal rejected: not finite ({x}, {y}, {yaw})"
        requested = goal.copy()  # what the user asked for; the goal in use may be moved off it
        msg = "goal accepted"
        if self.edf is not None and not self._inside_map(goal):  # the map never grows: it cannot be reached
            x0, y0, x1, y1 = self.gridmap.bounds
            return False, (f"goal rejected: ({x:.6g}, {y:.6g}) lies outside the map [{x0:.2f}, {y0:.2f}, "
                           f"{x1:.2f}, {y1:.2f}]")
        if self.edf is not None and self._inside_map(goal) and not self._unknown_at(goal):
            moved = nearest_free_pose(self.edf, self.footprint, goal, self.cfg.replanner_goal_snap_radius)
            if moved is None:
                return False, (f"goal rejected: its footprint collides and no free pose lies within "
                               f"{self.cfg.replanner_goal_snap_radius} m")
            if np.hypot(*(moved[:2] - goal[:2])) > 1e-9:
                msg = f"goal moved {np.hypot(*(moved[:2] - goal[:2])):.2f} m out of collision"
            goal = moved
        elif self.edf is None:
            msg = "goal accepted; waiting for a map"
        self._goal_unchecked = self.edf is None
        self.goal, self.requested_goal, self._goal_pending = goal, requested, True
        self._goal_why = "new goal"
        self._guidance, self._uncapped = None, False
        self._fail_since = self._observe_since = None
        self.state, self.reason, self.level = PLANNING, msg, "ok" if "moved" not in msg else "warn"
        return True, msg

    def cancel(self, t: float) -> str:
        self.goal, self._goal_pending, self.target = None, False, None
        if self.plan is not None and self.plan.t_end > t:
            self._brake(t)
            msg = "cancelled: braking to a stop"
        else:
            msg = "cancelled"
        self.state, self.reason, self.level = IDLE, msg, "ok"
        return msg

    # ---- the cycle ----------------------------------------------------------------------------
    def step(self, t: float, robot: RobotState | None) -> PlannerOutput:
        t0, c0 = time.perf_counter(), time.thread_time()
        self._new_plan = False
        stats: dict = {"event": "none"}
        waiting, stale = self._inputs(t, robot, stats)
        if waiting:
            if self.goal is not None and self.state != REACHED:
                self._wait_for_inputs(t, waiting, stale)
        else:
            self._resume(t)
            if self.goal is not None:
                self._cycle(t, robot, stats)
        stats["cycle_ms"] = (time.perf_counter() - t0) * 1e3
        stats["cycle_cpu_ms"] = (time.thread_time() - c0) * 1e3  # this thread's CPU: less noisy on a shared machine
        stats.update(self.counts)
        return PlannerOutput(self.state, self.reason, self.level, self._reference(t), self.waypoints,
                             self._new_plan, None if self.goal is None else self.goal.copy(), stats)

    # ---- stale inputs: a reference never outlives its source ------------------------------------
    def _inputs(self, t: float, robot: RobotState | None, stats: dict) -> tuple[list[str], bool]:
        """What the goal waits for (missing or stale inputs, named with their ages), and whether an
        input went stale (it was there, but is too old now); the ages go into stats."""
        cfg, waiting, stale = self.cfg, [], False
        if self.edf is None:
            waiting.append("map")
        elif self.map_stamp is not None:
            age = stats["map_age_s"] = t - self.map_stamp
            if age > cfg.replanner_map_timeout:
                waiting.append(f"a fresh map (the map is {age:.2f} s old, limit {cfg.replanner_map_timeout:g} s)")
                stale = True
        if robot is None:
            waiting.append("odometry")
        elif robot.t is not None:
            age = stats["pose_age_s"] = t - robot.t
            if age > cfg.replanner_pose_timeout:
                waiting.append(f"a fresh pose (the navigation pose is {age:.2f} s old, limit "
                               f"{cfg.replanner_pose_timeout:g} s)")
                stale = True
        if robot is not None and robot.sigma is not None:
            stats["pose_sigma_m"] = robot.sigma
            if robot.sigma > cfg.replanner_pose_sigma_max:
                waiting.append(f"a trustworthy pose (the navigation pose is uncertain by {robot.sigma:.2f} m, "
                               f"limit {cfg.replanner_pose_sigma_max:g} m)")
                stale = True
        if self.pose_doubt:
            waiting.append(self.pose_doubt)
            stale = True
        stats["waiting_for"] = " and ".join(waiting)
        return waiting, stale

    def _wait_for_inputs(self, t: float, waiting: list[str], stale: bool) -> None:
        """No planning on a stale pose or map: a reference in motion brakes to a stop along its path (once:
        the stop is then held), and the goal waits; `_resume` plans again once every input is fresh."""
        if self._stale_since is None:
            self._stale_since = t
            self._brake(t)
        how = "" if self.plan is None else "; braking to a stop" if self.plan.t_end > t else "; holding the stop"
        self._set(PLANNING, f"goal waiting for {' and '.join(waiting)}{how}", "error" if stale else "warn")

    def _resume(self, t: float) -> None:
        """Every input fresh again after a wait: plan anew (from the robot, unless it is still on a
        reference in motion), with a fresh retry budget."""
        if self._stale_since is None:
            return
        waited, self._stale_since = t - self._stale_since, None
        if self.goal is not None and self.state != REACHED and not self._goal_pending:
            self._goal_pending, self._fail_since, self._observe_since = True, None, None
            self._goal_why = f"inputs fresh again after {waited:.1f} s"

    def _cycle(self, t: float, robot: RobotState, stats: dict) -> None:
        """The steps of the module docstring, in order; the first that acts ends the cycle."""
        for step_ in (self._new_goal, self._reached, self._retry, self._avoid_collision, self._correct_drift,
                      self._requested_goal_free, self._final_reference_ended, self._recede_horizon,
                      self._refine_window):
            if step_(t, robot, stats):
                return

    def _new_goal(self, t: float, robot: RobotState, stats: dict) -> bool:
        """1. a new goal (checked against the map when it came before one): plan to it."""
        if not self._goal_pending:
            return False
        self._goal_pending = False
        if self._goal_unchecked:
            ok, msg = self.set_goal(*self.goal)  # a goal that came before the map: check it now
            self._goal_pending = False
            if not ok:
                self.goal = None
                self._stop(t, FAILED, msg, "error")
                return True
        self._replan(t, robot, self._goal_why, stats, from_robot=not self._following(t, robot))
        return True

    def _reached(self, t: float, robot: RobotState, stats: dict) -> bool:
        """2. reached: nothing to do."""
        return self.state == REACHED

    def _retry(self, t: float, robot: RobotState, stats: dict) -> bool:
        """3. failed (or standing to observe): retry every retry_period, give up after retry_time."""
        if self.state != FAILED and not (self.state == PLANNING and self._observe_since is not None):
            return False
        cfg = self.cfg
        if self._fail_since is not None and t - self._fail_since > cfg.replanner_retry_time:
            self.goal = None
            self._set(FAILED, f"gave the goal up after {cfg.replanner_retry_time:g} s: {self.reason}", "error")
        elif t - self._last_retry >= cfg.replanner_retry_period:
            self._last_retry = t
            self._replan(t, robot, "retry", stats, from_robot=not self._following(t, robot))
        return True

    def _avoid_collision(self, t: float, robot: RobotState, stats: dict) -> bool:
        """4. the remaining reference against the newest EDF: brake, or replan from the reference."""
        cfg = self.cfg
        t_hit = self._first_collision(t)
        if t_hit is None:
            return False
        self.counts["replans_collision"] += 1
        if t_hit < t + cfg.replanner_lead_time:
            self._brake(t)
            self._stop(t, FAILED, f"obstacle {t_hit - t:.2f} s ahead on the reference: braking", "error")
            return True
        self._replan(t, robot, f"reference in collision {t_hit - t:.1f} s ahead", stats, from_robot=False,
                     brake_on_failure=True)
        return True

    def _correct_drift(self, t: float, robot: RobotState, stats: dict) -> bool:
        """5. the robot drifted off the reference: replan from the robot."""
        cfg = self.cfg
        err_p, err_y = self._off_reference(t, robot)
        stats.update(tracking_error_m=err_p, tracking_error_yaw=err_y)
        if not ((err_p > cfg.replanner_drift_position or err_y > cfg.replanner_drift_yaw)
                and t - self._last_replan >= cfg.replanner_min_replan_interval):
            return False
        self.counts["replans_drift"] += 1
        self._replan(t, robot, f"robot drifted {err_p:.2f} m / {err_y:.2f} rad from the reference", stats,
                     from_robot=True)
        return True

    def _requested_goal_free(self, t: float, robot: RobotState, stats: dict) -> bool:
        """6. a goal moved off the requested one (e.g. still unknown space then) is free now: go there."""
        if not (self.target is not None and self.target.final and self.requested_goal is not None
                and np.hypot(*(self.goal[:2] - self.requested_goal[:2])) > 1e-9
                and t - self._last_replan >= self.cfg.replanner_min_replan_interval
                and self.footprint.is_free(self.edf, *self.requested_goal)[0]):
            return False
        self.goal = self.requested_goal.copy()
        self._replan(t, robot, "the requested goal is free on the current map", stats, from_robot=False)
        return True

    def _final_reference_ended(self, t: float, robot: RobotState, stats: dict) -> bool:
        """7. the final reference has ended: reached, or (after settle_time) replan from the robot."""
        cfg = self.cfg
        if not (self.target is not None and self.target.final and t >= self.plan.t_end):
            return False
        e_p = float(np.hypot(robot.x - self.goal[0], robot.y - self.goal[1]))
        e_y = abs(float(angle_diff(robot.yaw, self.goal[2])))
        if e_p <= cfg.replanner_goal_tolerance and e_y <= cfg.replanner_goal_yaw_tolerance:
            self._set(REACHED, f"goal reached ({e_p:.3f} m, {e_y:.3f} rad)", "ok")
        elif t - self.plan.t_end > cfg.replanner_settle_time:
            self.counts["replans_drift"] += 1
            self._replan(t, robot, f"reference ended {e_p:.2f} m / {e_y:.2f} rad from the goal", stats,
                         from_robot=True)
        return True

    def _recede_horizon(self, t: float, robot: RobotState, stats: dict) -> bool:
        """8. receding horizon: the intermediate target is close, or a grown map offers a better one."""
        cfg = self.cfg
        if not (self.target is not None and not self.target.final and isinstance(self.plan, TimedTrajectory)
                and t - self._last_replan >= cfg.replanner_min_replan_interval):
            return False
        why = None
        if self.plan.t_end - t < cfg.replanner_refresh_remaining:
            why = "intermediate target close"
        elif self._guidance is None:  # the map changed: would a new target be much better?
            new, _ = self._target_from(state_at(self.plan, t + cfg.replanner_lead_time)[0])
            if new is not None and (new.final or self.target.cost_to_go - new.cost_to_go > cfg.replanner_refresh_gain):
                why = "the map grew: better target"
        if not why:
            return False
        self.counts["replans_horizon"] += 1
        self._replan(t, robot, why, stats, from_robot=False)
        return True

    def _refine_window(self, t: float, robot: RobotState, stats: dict) -> bool:
        """9. re-optimize the local window ahead."""
        cfg = self.cfg
        if cfg.replanner_reoptimize and cfg.replanner_optimize and isinstance(self.plan, TimedTrajectory) \
                and t - self._last_window >= cfg.replanner_reoptimize_period:
            self._reoptimize_window(t, stats)
        return True

    # ---- planning -----------------------------------------------------------------------------
    def _following(self, t: float, robot: RobotState) -> bool:
        """A reference is in motion and the robot is on it: replan from the reference."""
        if self.plan is None or t >= self.plan.t_end:
            return False
        err_p, err_y = self._off_reference(t, robot)
        return err_p <= self.cfg.replanner_drift_position and err_y <= self.cfg.replanner_drift_yaw

    def _set_plan(self, t: float, plan) -> None:
        """The reference from t on; the ones before stay known for a while (poses come a little late)."""
        self.plan = plan
        self._history.append((t, plan))
        keep = t - self.cfg.replanner_pose_timeout - 1.0
        while len(self._history) > 1 and self._history[1][0] <= keep:
            self._history.popleft()

    def _off_reference(self, t: float, robot: RobotState) -> tuple[float, float]:
        """Position and yaw error of the robot from the reference that was in effect when the pose was
        taken: a pose a few tenths of a second old (lidar odometry) is not a drift."""
        t_pose = t if robot.t is None else min(robot.t, t)
        plan = next((p for since, p in reversed(self._history) if since <= t_pose),
                    self._history[0][1] if self._history else self.plan)
        ref = state_at(plan, t_pose)[0]
        return float(np.hypot(robot.x - ref[0], robot.y - ref[1])), abs(float(angle_diff(robot.yaw, ref[2])))

    @staticmethod
    def _now(t: float, robot: RobotState) -> RobotState:
        """The robot's state at t: a pose taken earlier moved on with its velocity."""
        dt = 0.0 if robot.t is None else max(t - robot.t, 0.0)
        return RobotState(robot.x + robot.vx * dt, robot.y + robot.vy * dt, robot.yaw + robot.wz * dt,
                          robot.vx, robot.vy, robot.wz, t)

    def _replan(self, t: float, robot: RobotState, why: str, stats: dict, from_robot: bool,
                brake_on_failure: bool = False) -> None:
        cfg = self.cfg
        t_p0, c_p0 = time.perf_counter(), time.thread_time()
        self._last_replan = t
        stats["event"] = "replan"
        stats["replan_reason"] = why
        if from_robot:
            robot = self._now(t, robot)
            yaw_ref = state_at(self.plan, t)[0, 2] if self.plan is not None else robot.yaw
            yaw = yaw_ref + float(angle_diff(robot.yaw, yaw_ref))  # keep yaw unwrapped along the reference
            head = np.zeros((NSTATE, 3))
            head[0] = (robot.x, robot.y, yaw)
            lim = self.nto_cfg
            head[1] = (np.clip(robot.vx, -lim.nto_v_max, lim.nto_v_max), np.clip(robot.vy, -lim.nto_v_max, lim.nto_v_max),
                       np.clip(robot.wz, -lim.nto_w_max, lim.nto_w_max))
            if np.hypot(head[1, 0], head[1, 1]) < 0.05 and abs(head[1, 2]) < 0.05:
                head[1] = 0.0  # standing: odometry noise is not a velocity to plan from
            t_start, prefix = t, None
        else:
            t_start = t + cfg.replanner_lead_time
            head = state_at(self.plan, t_start)
            prefix = self._prefix(t, t_start)
        target, msg = self._target_from(head[0])
        if target is None:
            return self._plan_failed(t, msg, brake_on_failure, observe=self._way_unseen)
        target_note = msg if msg.startswith("goal moved") else ""
        plan, msg = self._plan_to(head, target)
        if plan is None and not target.final and msg.startswith("search failed"):
            # the coarse guidance saw a way the roadmap does not (e.g. a narrow known region): go half as far
            near, _ = self._target_from(head[0], 0.5 * cfg.replanner_horizon)
            if near is not None:
                target = near
                plan, msg = self._plan_to(head, target)
        slow = self._brake_profile(t) if plan is None and prefix is not None else None
        if slow is not None:
            # too fast to turn onto a new plan: slow down along the reference first, or stop and go
            for t_from, how in ((t_start, "after slowing down"), (slow.t_end, "after stopping")):
                if how == "after stopping" and self._first_collision(t, slow) is not None:
                    break
                head = state_at(slow, t_from)
                plan, msg2 = self._plan_to(head, target)
                if plan is not None:
                    prefix, msg = as_polynomial(slow, t, t_from), f"{msg2}, {how}"
                    break
        stats["replan_ms"] = (time.perf_counter() - t_p0) * 1e3
        stats["replan_cpu_ms"] = (time.thread_time() - c_p0) * 1e3
        if plan is None:
            return self._plan_failed(t, msg, brake_on_failure)
        self.counts["plans"] += 1
        self.target = target
        self._set_plan(t, TimedTrajectory(plan if prefix is None else concat(prefix, plan),
                                          t if prefix is not None else t_start))
        self._new_plan = True
        self._fail_since = self._observe_since = None
        self._last_window = t
        kind = "goal" if target.final else "intermediate target toward the goal"
        self._set(FOLLOWING, f"{why}: planned to the {kind} ({msg}{'; ' + target_note if target_note else ''})",
                  "warn" if target_note else "ok")

    def _plan_to(self, head: np.ndarray, target: Target):
        """(PiecewisePolynomial from head to target | None, message)."""
        # a few optimizer iterations (window re-optimizations refine later); the full budget only from
        # rest, where a long cycle cannot put the reference behind the robot
        budgets = [self.cfg.replanner_replan_iterations]
        if not np.any(np.abs(head[1:]) > 1e-9):
            budgets.append(self.nto_cfg.nto_max_iterations)
        plan = self.pipeline.plan(head[0], target.pose, start_velocity=head[1], start_state=head, budgets=budgets)
        found = plan.search
        if not found.ok:
            return None, f"search failed: {found.reason} ({found.stats.get('message', '')})"
        self.waypoints = found.waypoints
        if not self.cfg.replanner_optimize:
            return found.trajectory, "search trajectory (KD-T)"
        if plan.exception is not None:
            raise plan.exception
        if plan.optimized.ok:
            return plan.trajectory, f"search {found.stats['search_ms']:.0f} ms, optimized ({plan.iterations} iterations)"
        return None, f"optimizer failed: {plan.optimized.reason}"  # never hand out a reference that fails the check

    def _target_from(self, start_pose, horizon: float | None = None) -> tuple[Target | None, str]:
        self._way_unseen = False
        if self._guidance is None:
            self._guidance = GoalGuidance(self.gridmap, self.edf, self.footprint, self.goal,
                                          self.cfg.replanner_guidance_cell, self.cfg.replanner_detour_factor,
                                          self.cfg.replanner_passage_slack, cap_detours=not self._uncapped)
        horizon = self.cfg.replanner_horizon if horizon is None else horizon
        tg = self._guidance.target(start_pose, horizon, 1.5 * self.cfg.replanner_horizon, max_candidates=25)
        if tg is None:
            return None, "the start is not on free space of the map"
        if isinstance(tg, Target):  # the final goal. The map may have changed since the goal was accepted: snap the requested goal anew
            free = nearest_free_pose(self.edf, self.footprint, self.requested_goal,
                                     self.cfg.replanner_goal_snap_radius)
            if free is None:
                return None, (f"goal in collision: no free pose within {self.cfg.replanner_goal_snap_radius} m "
                              "of it on the current map")
            moved = float(np.hypot(*(free[:2] - self.requested_goal[:2])))
            self.goal = tg.pose = free
            return tg, "goal" if moved < 1e-9 else f"goal moved {moved:.2f} m out of collision on the current map"
        # the best ranked point toward the goal with a free pose near it (facing along the way, or else
        # any of 8 yaws); a point next to the start, or not closer to the goal than it, is no progress
        here = self._guidance.cost_to_go(np.asarray(start_pose)[:2])
        far = [c for c in tg if np.hypot(*(c.pose[:2] - np.asarray(start_pose)[:2])) >= 2 * self.cfg.replanner_guidance_cell
               and c.cost_to_go < here - self.cfg.replanner_guidance_cell]
        if not far and not self._uncapped:
            # a basin of the capped ranking: the goal behind a wall whose way round is longer than the cap
            # (`frontier` module). Rank by path length for the rest of this goal, so the way round does not
            # lead back into the basin
            self._uncapped, self._guidance = True, None
            self.counts["ranked_by_path_length"] += 1
            return self._target_from(start_pose, horizon)
        if not far:
            self._way_unseen = self._guidance.way_unknown(start_pose)
            return None, "no reachable point closer to the goal on the map" + (
                " (the way toward it crosses unobserved space)" if self._way_unseen else "")
        for c in far:
            for dyaw in (0.0, *np.arange(1, 8) * (np.pi / 4)):
                free = nearest_free_pose(self.edf, self.footprint, c.pose + (0.0, 0.0, dyaw),
                                         self.cfg.replanner_goal_snap_radius)
                if free is not None:
                    c.pose = free
                    return c, "intermediate"
        return None, "no free pose near the best points toward the goal"

    def _prefix(self, t: float, t_start: float) -> PiecewisePolynomial:
        """The reference on [t, t_start], exactly as published (polynomial) or matched to jerk (brake)."""
        if isinstance(self.plan, TimedTrajectory):
            return crop(self.plan.traj, t - self.plan.t0, t_start - self.plan.t0)
        return as_polynomial(self.plan, t, t_start)

    def _reoptimize_window(self, t: float, stats: dict) -> None:
        plan, t_start = self.plan, t + self.cfg.replanner_lead_time
        if plan.t_end - t_start < 2 * self.nto_cfg.nto_min_segment_duration:
            return
        self._last_window = t
        c0 = time.thread_time()
        res = nto.reoptimize_window(plan.traj, t_start - plan.t0, self.edf, self.footprint, self.nto_cfg)
        stats["event"] = "window"
        stats["window_ms"] = float(res.stats.get("optimize_ms", 0.0))
        stats["window_cpu_ms"] = (time.thread_time() - c0) * 1e3
        if res.ok and res.trajectory is not None:
            self._set_plan(t, TimedTrajectory(concat(self._prefix(t, t_start), res.trajectory), t))
            self.counts["windows"] += 1
        else:
            self.counts["windows_rejected"] += 1
            self._last_window = t + 0.5  # do not retry a rejected window every cycle

    def _first_collision(self, t: float, plan=None) -> float | None:
        """Absolute time of the first sample of the remaining reference (or `plan`) in collision, or None."""
        return first_collision(self.plan if plan is None else plan, t, self.edf, self.footprint,
                               self.cfg.replanner_collision_clearance, self.cfg.replanner_check_dt)

    # ---- failure and braking ------------------------------------------------------------------
    def _plan_failed(self, t: float, msg: str, brake: bool, observe: bool = False) -> None:
        """No plan: follow the previous reference while it is safe, else stop and fail (step 3 retries);
        with `observe` (no progress, the way through unobserved space) first stand and retry for
        `replanner_observe_time`, as the map may not show the way yet (a restarted mapping node)."""
        self.counts["failed_plans"] += 1
        moving = self.plan is not None and self.plan.t_end > t
        if moving and not brake and self.state == FOLLOWING and self._first_collision(t) is None:
            self._set(FOLLOWING, f"replan failed, following the previous reference: {msg}", "warn")
            return
        if observe and self._fail_since is None:
            self._observe_since = t if self._observe_since is None else self._observe_since
            waited = t - self._observe_since
            if waited < self.cfg.replanner_observe_time:
                self._last_retry = t
                if moving:
                    self._brake(t)
                self._set(PLANNING, f"waiting for the map to show a way toward the goal ({waited:.1f} of "
                                    f"{self.cfg.replanner_observe_time:g} s): {msg}"
                          + ("; braking to a stop" if moving else ""), "warn")
                return
        if self._fail_since is None:
            self._fail_since = t
        self._last_retry = t
        if moving:
            self._brake(t)
        self._set(FAILED, f"no safe plan: {msg}" + ("; braking to a stop" if moving else ""), "error")

    def _brake_profile(self, t: float) -> BrakeTrajectory | None:
        """A stop along the reference from t, or None when it stops sooner on its own."""
        if self.plan is None or self.plan.t_end <= t:
            return None
        v = state_at(self.plan, t)[1]
        T = max(1.5 * float(np.hypot(v[0], v[1])) / self.cfg.replanner_brake_deceleration,
                1.5 * abs(float(v[2])) / self.nto_cfg.nto_w_dot_max, 0.2)
        if self.plan.t_end - t <= 0.5 * T:
            return None
        return BrakeTrajectory(self.plan, t, T)

    def _brake(self, t: float) -> None:
        """Replace the reference after t by a stop along its own path."""
        brake = self._brake_profile(t)
        if brake is not None:
            self._set_plan(t, brake)
            self.counts["brakes"] += 1

    def _stop(self, t: float, state: str, msg: str, level: str) -> None:
        if self._fail_since is None and state == FAILED:
            self._fail_since = t
        self._set(state, msg, level)

    def _set(self, state: str, reason: str, level: str) -> None:
        self.state, self.reason, self.level = state, reason, level

    # ---- output -------------------------------------------------------------------------------
    def _reference(self, t: float):
        return sample_reference(self.plan, t, self.cfg.replanner_reference_horizon, self.cfg.replanner_reference_dt)

    def _unknown_at(self, pose) -> bool:
        """The pose lies on a cell never observed (its collision is judged once the map shows it)."""
        gm = self.gridmap
        if gm is None or gm.unknown is None:
            return False
        r, c = gm.world_to_cell(np.asarray(pose)[:2])[0]
        return bool(gm.unknown[r, c])

    def _inside_map(self, pose) -> bool:
        return self.gridmap is not None and bool(self.gridmap.contains(np.asarray(pose)[:2])[0])


def replanner_from_params(params: dict) -> Replanner:
    """A Replanner from the flat parameters of `config/planner.yaml` (unknown keys ignored)."""
    rc, sc, oc, fc, mc = (from_dict(cls, params, strict=False)
                          for cls in (ReplannerConfig, SearchConfig, nto.OptimizerConfig, FootprintConfig, MapConfig))
    return Replanner(rc, sc, oc, Footprint.from_config(fc), map_resolution=mc.map_edf_resolution)
