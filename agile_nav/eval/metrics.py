"""A recorded mission as arrays, and the paper's Table I metrics computed from it (ROS-free).

`MissionData.from_bag(path)` reads what `recorder` wrote (rosbags only, no rclpy), `mission_metrics`
computes time, v_ave, w_ave, v_max, w_max (from ground truth, as Table I) plus safety figures.
A topic missing from the bag leaves its arrays empty and is listed in `missing`; every metric that
can still be computed is.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from agile_nav.bagio import bag_topics, read_bag
from agile_nav.ellipse import VelocityEllipse
from agile_nav.geometry import rpy_from_quat, yaw_from_quat

GT_TOPIC, ODOM_TOPIC, TRAJ_TOPIC, PLAN_TOPIC = "/ground_truth/odom", "/odom", "/trajectory", "/plan"
LEGGED_TOPIC = "/odometry/legged"  # the controller's leg + IMU estimate
GOAL_TOPIC, DIAG_TOPIC = "/goal_pose", "/diagnostics"


def _stamp(h) -> float:
    return h.stamp.sec + h.stamp.nanosec * 1e-9


@dataclass
class Diagnostic:
    t: float  # bag receive time (sim time when recorded with use_sim_time), s
    name: str
    level: int
    message: str
    values: dict


@dataclass
class MissionData:
    # ground truth, world frame pose; body-frame twist (REP-105 Odometry)
    t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    pose: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # x, y, yaw
    twist: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # vx_B, vy_B, wz
    z: np.ndarray = field(default_factory=lambda: np.zeros(0))
    odom_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    odom_pose: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    rp: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # ground-truth roll, pitch
    vz: np.ndarray = field(default_factory=lambda: np.zeros(0))  # ground-truth body-frame vz
    # the leg + IMU estimate: t, [x, y, z, roll, pitch, yaw, vx_B, vy_B, vz_B]
    legged_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    legged: np.ndarray = field(default_factory=lambda: np.zeros((0, 9)))
    references: list = field(default_factory=list)  # (t_first, (N,3) p, (N,3) v) per /trajectory
    plans: list = field(default_factory=list)  # (t, (M,3)) per /plan
    goals: list = field(default_factory=list)  # (t, frame, x, y, yaw)
    diagnostics: list = field(default_factory=list)
    missing: list = field(default_factory=list)

    @classmethod
    def from_bag(cls, path) -> "MissionData":
        topics = bag_topics(path)
        d = cls()
        d.missing = [t for t in (GT_TOPIC, TRAJ_TOPIC, GOAL_TOPIC, DIAG_TOPIC) if t not in topics]
        wanted = [t for t in (GT_TOPIC, ODOM_TOPIC, LEGGED_TOPIC, TRAJ_TOPIC, PLAN_TOPIC, GOAL_TOPIC, DIAG_TOPIC)
                  if t in topics]
        gt, odom, legged = [], [], []
        for m in read_bag(path, wanted):
            msg = m.decode()
            if m.topic in (GT_TOPIC, ODOM_TOPIC, LEGGED_TOPIC):
                p, q = msg.pose.pose.position, msg.pose.pose.orientation
                tw = msg.twist.twist
                rpy = rpy_from_quat(q.w, q.x, q.y, q.z)
                if m.topic == LEGGED_TOPIC:
                    legged.append((_stamp(msg.header), p.x, p.y, p.z, *rpy, tw.linear.x, tw.linear.y, tw.linear.z))
                    continue
                row = (_stamp(msg.header), p.x, p.y, rpy[2], tw.linear.x, tw.linear.y, tw.angular.z, p.z,
                       rpy[0], rpy[1], tw.linear.z)
                (gt if m.topic == GT_TOPIC else odom).append(row)
            elif m.topic == TRAJ_TOPIC and msg.points:
                p = np.array([[pt.transforms[0].translation.x, pt.transforms[0].translation.y,
                               yaw_from_quat(pt.transforms[0].rotation.w, pt.transforms[0].rotation.x,
                                             pt.transforms[0].rotation.y, pt.transforms[0].rotation.z)]
                              for pt in msg.points])
                v = np.array([[pt.velocities[0].linear.x, pt.velocities[0].linear.y,
                               pt.velocities[0].angular.z] if len(pt.velocities) else [0, 0, 0]
                              for pt in msg.points])
                d.references.append((_stamp(msg.header), p, v))
            elif m.topic == PLAN_TOPIC:
                arr = np.array([[ps.pose.position.x, ps.pose.position.y,
                                 yaw_from_quat(ps.pose.orientation.w, ps.pose.orientation.x,
                                               ps.pose.orientation.y, ps.pose.orientation.z)]
                                for ps in msg.poses]).reshape(-1, 3)
                d.plans.append((_stamp(msg.header), arr))
            elif m.topic == GOAL_TOPIC:
                q = msg.pose.orientation
                d.goals.append((m.t_ns * 1e-9, msg.header.frame_id, msg.pose.position.x,
                                msg.pose.position.y, yaw_from_quat(q.w, q.x, q.y, q.z)))
            elif m.topic == DIAG_TOPIC:
                for st in msg.status:
                    lvl = st.level if isinstance(st.level, int) else int.from_bytes(bytes(st.level), "little")
                    d.diagnostics.append(Diagnostic(m.t_ns * 1e-9, st.name, lvl, st.message,
                                                    {kv.key: kv.value for kv in st.values}))
        if gt:
            a = np.array(sorted(gt))
            d.t, d.pose, d.twist, d.z = a[:, 0], a[:, 1:4], a[:, 4:7], a[:, 7]
            d.rp, d.vz = a[:, 8:10], a[:, 10]
            d.pose[:, 2] = np.unwrap(d.pose[:, 2])
        if odom:
            a = np.array(sorted(odom))
            d.odom_t, d.odom_pose = a[:, 0], a[:, 1:4]
        if legged:
            a = np.array(sorted(legged))
            d.legged_t, d.legged = a[:, 0], a[:, 1:]
        return d

    def diagnostics_of(self, name_part: str) -> list[Diagnostic]:
        return [s for s in self.diagnostics if name_part in s.name]


def _float(v, default=np.nan) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return default


ELLIPSE_KEYS = ("ellipse_v_mx", "ellipse_v_my")  # the planner's /diagnostics values: its ellipse's semi-axes


def mission_ellipse(d: MissionData) -> tuple[VelocityEllipse, str]:
    """The velocity ellipse the planner planned with, as its diagnostics in the bag say (the last report
    that has both semi-axes), and where it came from; the planner's defaults when no report has them."""
    found = None
    for s in d.diagnostics_of("planner"):
        v_mx, v_my = (_float(s.values.get(k)) for k in ELLIPSE_KEYS)
        if np.isfinite(v_mx) and np.isfinite(v_my) and v_mx > 0 and v_my > 0:
            found = (v_mx, v_my)
    if found is None:
        return VelocityEllipse(), "planner defaults (no ellipse_v_mx / ellipse_v_my in the planner's diagnostics)"
    return VelocityEllipse(*found), "planner diagnostics"


def mission_metrics(d: MissionData, goal=None, ellipse: VelocityEllipse | None = None,
                    pos_tol: float = 0.2, yaw_tol: float = 0.1, clearance_fn=None) -> dict:
    """Table I columns and safety figures. Mission time runs from the goal (or the first motion)
    to reaching the goal (or the end of the recording). `ellipse`: the velocity ellipse of "max
    ellipse" (Eq. 7's left-hand side); default: the planner's, from the bag (`mission_ellipse`)."""
    out: dict = {"missing_topics": list(d.missing)}
    source = "given"
    if ellipse is None:
        ellipse, source = mission_ellipse(d)
    out["ellipse"] = {"v_mx": ellipse.v_mx, "v_my": ellipse.v_my, "source": source}
    if goal is None and d.goals:
        goal = d.goals[-1][2:]
    out["goal"] = list(goal) if goal is not None else None
    falls = [s for s in d.diagnostics_of("sim") if s.values.get("fallen", "").lower() == "true"]
    coll = [s for s in d.diagnostics_of("sim") if _float(s.values.get("collisions"), 0) > 0]
    out["falls"] = int(bool(falls))
    out["collisions"] = int(max((_float(s.values.get("collisions"), 0) for s in coll), default=0))
    planner_states = [s.values.get("state", "") for s in d.diagnostics_of("planner")]
    out["planner_final_state"] = planner_states[-1] if planner_states else None
    if len(d.t) < 2:
        out["note"] = "no ground truth odometry in the bag: motion metrics not computed"
        out["success"] = False
        return out
    speed = np.hypot(d.twist[:, 0], d.twist[:, 1])
    moving = np.nonzero(speed > 0.05)[0]
    t_start = d.goals[0][0] if d.goals else (d.t[moving[0]] if len(moving) else d.t[0])
    t_start = max(t_start, d.t[0])
    t_end, reached = d.t[-1], False
    if goal is not None:
        err = np.hypot(d.pose[:, 0] - goal[0], d.pose[:, 1] - goal[1])
        yaw_err = np.abs((d.pose[:, 2] - goal[2] + np.pi) % (2 * np.pi) - np.pi)
        ok = np.nonzero((err < pos_tol) & (yaw_err < yaw_tol) & (d.t >= t_start))[0]
        if len(ok):
            t_end, reached = d.t[ok[0]], True
        out["final_position_error_m"] = float(err[-1])
        out["final_yaw_error_rad"] = float(yaw_err[-1])
    sel = (d.t >= t_start) & (d.t <= t_end)
    ts, v, w = d.t[sel], speed[sel], d.twist[sel, 2]
    dt = np.diff(ts)
    duration = float(ts[-1] - ts[0]) if len(ts) > 1 else 0.0
    out.update({
        "time_s": duration,
        "v_ave_mps": float(np.sum(0.5 * (v[1:] + v[:-1]) * dt) / duration) if duration > 0 else 0.0,
        "w_ave_radps": float(np.sum(0.5 * (np.abs(w[1:]) + np.abs(w[:-1])) * dt) / duration)
        if duration > 0 else 0.0,
        "v_max_mps": float(v.max()) if len(v) else 0.0,
        "w_max_radps": float(np.abs(w).max()) if len(w) else 0.0,
        "w_max_signed_radps": float(w[np.argmax(np.abs(w))]) if len(w) else 0.0,
        "path_length_m": float(np.sum(np.hypot(np.diff(d.pose[sel, 0]), np.diff(d.pose[sel, 1])))),
        "max_ellipse": float(np.max(ellipse.value(d.twist[sel, 0], d.twist[sel, 1]))) if sel.any() else 0.0,
        "max_lateral_body_velocity_mps": float(np.abs(d.twist[sel, 1]).max()) if sel.any() else 0.0,
        "reached": reached,
    })
    if clearance_fn is not None:
        out["min_clearance_m"] = float(np.min(clearance_fn(d.pose[sel])))
    out["success"] = bool(reached and not out["falls"] and out["collisions"] == 0)
    for node in TIMED_NODES:
        out[node] = _timing_summary(d.diagnostics_of(node))
    if len(d.legged_t) > 1 and len(d.t) > 1:
        out["estimator"] = estimator_accuracy(d)
    if len(d.odom_t) > 1:
        # odometry against ground truth at the odometry stamps
        gx = np.interp(d.odom_t, d.t, d.pose[:, 0])
        gy = np.interp(d.odom_t, d.t, d.pose[:, 1])
        out["odometry_final_error_m"] = float(np.hypot(gx[-1] - d.odom_pose[-1, 0],
                                                       gy[-1] - d.odom_pose[-1, 1]))
    return out


ESTIMATOR_SETTLE_S = 0.5  # the sim drops the robot from its spawn height; the estimator starts on a falling trunk


def estimator_accuracy(d: MissionData, settle_s: float = ESTIMATOR_SETTLE_S) -> dict:
    """The controller's leg + IMU estimate (/odometry/legged) against ground truth at its stamps: body
    velocity RMSE, roll/pitch and height errors, position drift over the distance walked (its frame
    starts at the world's start pose, so the drift is the final position error). Scored from `settle_s`
    after the first estimate (the spawn drop, as the in-process bench skips it) and only within the ground
    truth's time span (np.interp would hold its first value for an estimate recorded before it)."""
    keep = (d.legged_t >= d.legged_t[0] + settle_s) & (d.legged_t >= d.t[0]) & (d.legged_t <= d.t[-1])
    if not keep.any():
        return {}
    t, est = d.legged_t[keep], d.legged[keep]
    gt = lambda col: np.interp(t, d.t, col)  # noqa: E731
    dv = np.column_stack([est[:, 6] - gt(d.twist[:, 0]), est[:, 7] - gt(d.twist[:, 1]), est[:, 8] - gt(d.vz)])
    e_rp = np.degrees(np.abs(np.column_stack([est[:, 3] - gt(d.rp[:, 0]), est[:, 4] - gt(d.rp[:, 1])])))
    e_z = np.abs(est[:, 2] - gt(d.z))
    e_xy = np.hypot(est[:, 0] - gt(d.pose[:, 0]), est[:, 1] - gt(d.pose[:, 1]))
    walked = float(np.sum(np.hypot(np.diff(d.pose[:, 0]), np.diff(d.pose[:, 1]))))
    return {"velocity_rmse_mps": float(np.sqrt(np.mean(np.sum(dv ** 2, axis=1)))),
            "roll_pitch_max_deg": float(e_rp.max()), "roll_pitch_rms_deg": float(np.sqrt(np.mean(e_rp ** 2))),
            "height_max_error_m": float(e_z.max()), "position_error_final_m": float(e_xy[-1]),
            "drift_percent_of_distance": float(100.0 * e_xy[-1] / walked) if walked > 0 else float("nan"),
            "scored_from_s": float(t[0])}


TIMED_NODES = ("sim", "controller", "mapping", "planner", "odometry")
TIMING_SUFFIXES = ("_ms", "_missed", "_count", "_periods")  # timings and deadline counts


def _timing_summary(statuses: list[Diagnostic]) -> dict:
    """The last reported value of every timing key (nodes report running medians / p95s, and how many
    of their periods missed the deadline out of how many)."""
    out = {}
    for s in statuses:
        for k, v in s.values.items():
            if k.endswith(TIMING_SUFFIXES):
                f = _float(v)
                if np.isfinite(f):
                    out[k] = f
    return out
