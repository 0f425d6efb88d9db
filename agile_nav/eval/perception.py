"""Offline evaluation of the perception rooms against a simulated world (tests and scripts/bench_perception).

- `clear_path(world, ...)`: a smooth path along x that keeps clear of the obstacles (dynamic programming
  over lateral offsets on the world's clearance map), with yaw along the direction of travel.
- `KinematicLidar(world, rays)`: the simulator's lidar carried along a path by setting the free joint
  (no walking), returning scans in lidar_link and the true base poses.
- `map_scores(...)`: precision / recall / F1 of a grid's occupied cells against the world's own map.
- `OdometryBag.from_bag(path)`: a recorded mission's scans, IMU, ground truth and published /odom as
  arrays; `replay_odometry(bag, cfg)` runs `LidarOdometry` over its scans as the odometry node does
  (IMU levelling included) and `odometry_errors` scores a trajectory against the ground truth
  (scripts/bench_odometry.py).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from agile_nav.geometry import pose_matrix, rot_from_quat
from agile_nav.perception.odometry import ImuWindow, LidarOdometry, OdometryConfig, level_from_imu
from agile_nav.perception.pose_buffer import PoseBuffer
from agile_nav.robot import model as robot
from agile_nav.sim.simulator import SimConfig, Simulator
from agile_nav.sim.world import World


def clear_path(world: World, x_range=(1.0, 21.0), step: float = 0.1, y_limit: float = 3.5,
               min_clearance: float = 0.45, resolution: float = 0.05) -> np.ndarray:
    """(N, 3) [x, y, yaw] every `step` m of x, starting and ending on y = 0."""
    occ, origin = world.rasterize(resolution)
    clearance = cv2.distanceTransform((1 - occ).astype(np.uint8), cv2.DIST_L2, 5) * resolution
    xs = np.arange(x_range[0], x_range[1] + 1e-9, step)
    ys = np.arange(-y_limit, y_limit + 1e-9, resolution)
    rows = ((ys - origin[1]) / resolution).astype(int)
    cols = ((xs - origin[0]) / resolution).astype(int)
    C = np.minimum(clearance[np.ix_(rows, cols)].T, 1.2)  # (len(xs), len(ys)): more is better, up to 1.2 m
    cost = np.where(np.abs(ys) < resolution, 0.0, np.inf)
    back = np.zeros((len(xs), len(ys)), int)
    for i in range(1, len(xs)):
        best, arg = np.full(len(ys), np.inf), np.arange(len(ys))
        for dj in range(-2, 3):  # lateral moves of up to 2 cells per step
            src = np.arange(len(ys)) - dj
            ok = (src >= 0) & (src < len(ys))
            tot = np.full(len(ys), np.inf)
            tot[ok] = cost[src[ok]] + 0.3 * abs(dj)
            better = tot < best
            best[better], arg[better] = tot[better], src[better]
        cost = best - 3.0 * C[i] + np.where(C[i] < min_clearance, np.inf, 0.0)
        back[i] = arg
    j = int(np.argmin(cost + np.where(np.abs(ys) < resolution, 0.0, 1e6)))
    path_y = np.zeros(len(xs))
    for i in range(len(xs) - 1, -1, -1):
        path_y[i] = ys[j]
        j = back[i, j]
    path_y = np.convolve(np.pad(path_y, 10, mode="edge"), np.ones(21) / 21, mode="valid")
    yaw = np.arctan2(np.gradient(path_y), np.gradient(xs))
    return np.stack([xs, path_y, yaw], axis=1)


@dataclass
class KinematicLidar:
    """The simulator's lidar moved along a path without physics."""

    world: World
    rays: int = 10000
    seed: int = 0

    def __post_init__(self):
        self.sim = Simulator(SimConfig(lidar_rays=self.rays, seed=self.seed, lidar_stream=False), self.world)
        m = self.sim.model
        self._qa = m.jnt_qposadr[m.joint(robot.FREE_JOINT).id]
        self.height = float(self.sim.data.qpos[self._qa + 2])  # standing trunk height

    def base_pose(self, x: float, y: float, yaw: float) -> np.ndarray:
        return pose_matrix([x, y, self.height, 0.0, 0.0, yaw])

    def scan(self, x: float, y: float, yaw: float) -> np.ndarray:
        """An instantaneous scan (N, 3) float32 in lidar_link with the trunk at (x, y, yaw), standing."""
        d, qa = self.sim.data, self._qa
        d.qpos[qa:qa + 3] = (x, y, self.height)
        d.qpos[qa + 3:qa + 7] = (np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2))
        mujoco.mj_forward(self.sim.model, d)
        return self.sim.lidar_scan()[0]

    def obstacle_geom(self, xy) -> int:
        """Id of the obstacle geom nearest to xy."""
        m = self.sim.model
        ids = [g for g in range(m.ngeom) if (m.geom(g).name or "").startswith("obstacle_")]
        pos = np.array([self.sim.data.geom_xpos[g][:2] for g in ids])
        return ids[int(np.argmin(np.linalg.norm(pos - np.asarray(xy), axis=1)))]

    def remove_geom(self, geom: int) -> None:
        """Move an obstacle far below the floor (the lidar no longer sees it)."""
        self.sim.model.geom_pos[geom] = (0.0, 0.0, -100.0)
        mujoco.mj_forward(self.sim.model, self.sim.data)


@dataclass
class MapScores:
    precision: float
    recall: float
    f1: float
    strict_f1: float  # same cells, no tolerance
    map_cells: int
    truth_cells: int


def map_scores(occupied: np.ndarray, observed: np.ndarray, truth: np.ndarray, tolerance_cells: int = 1) -> MapScores:
    """Occupied cells of a map against the world's map on the same grid.

    Precision: map-occupied cells within `tolerance_cells` of a true obstacle cell. Recall: true obstacle
    cells within the sensor's reach (the cell or a neighbour observed by the map: an obstacle's hidden
    interior and back sides never are) that have a map-occupied cell within the tolerance. The tolerance
    absorbs the half-cell disagreement between where a surface hit lands and the world raster's rule
    (a cell is occupied when its centre is inside the obstacle); `strict_f1` has none.
    """
    k = np.ones((2 * tolerance_cells + 1,) * 2, np.uint8)
    M, G = occupied.astype(bool), truth.astype(bool)
    G_near = cv2.dilate(G.astype(np.uint8), k).astype(bool)
    M_near = cv2.dilate(M.astype(np.uint8), k).astype(bool)
    reach = G & cv2.dilate(observed.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    precision = float(np.sum(M & G_near) / max(M.sum(), 1))
    recall = float(np.sum(reach & M_near) / max(reach.sum(), 1))
    f1 = 2 * precision * recall / max(precision + recall, 1e-12)
    tp, fp, fn = np.sum(M & G), np.sum(M & ~G), np.sum(reach & ~M)
    strict = float(2 * tp / max(2 * tp + fp + fn, 1))
    return MapScores(precision, recall, f1, strict, int(M.sum()), int(reach.sum()))


# ---------------------------------------------------------------- odometry on recorded bags
def _stamp(header) -> float:
    return header.stamp.sec + header.stamp.nanosec * 1e-9


def _pose_of(msg) -> np.ndarray:
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    T = np.eye(4)
    T[:3, :3] = rot_from_quat(q.w, q.x, q.y, q.z)
    T[:3, 3] = (p.x, p.y, p.z)
    return T


@dataclass
class OdometryBag:
    """What a replay of the odometry node needs from a recorded mission. `imu_*` keep the bag's order
    (receive time) so that a scan only sees the IMU samples the node had received before it."""

    name: str
    scan_stamp: np.ndarray  # (S,) header stamps (s)
    scan_recv: np.ndarray  # (S,) bag receive times (ns)
    scans: list  # (N, 3) float32 points in lidar_link per scan
    scan_times: list  # (N,) per-point offsets (s) or None
    imu_t: np.ndarray  # (I,) stamps (s)
    imu_recv: np.ndarray  # (I,) receive times (ns)
    imu_q: np.ndarray  # (I, 4) wxyz
    imu_gyro: np.ndarray  # (I, 3) angular velocity in imu_link (rad/s)
    imu_accel: np.ndarray  # (I, 3) specific force in imu_link (m/s^2)
    gt_t: np.ndarray  # ground truth (world frame)
    gt_pose: np.ndarray  # (G, 4, 4)
    odom_t: np.ndarray  # /odom as the node published it
    odom_pose: np.ndarray
    legged_t: np.ndarray = field(default_factory=lambda: np.zeros(0))  # /odometry/legged
    legged_pose: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 4)))

    @classmethod
    def from_bag(cls, path) -> "OdometryBag":
        from agile_nav.bagio import read_bag
        from agile_nav.conversions import cloud_from_msg

        out = {k: [] for k in ("ss", "sr", "sc", "st", "it", "ir", "iq", "iw", "ia", "gt", "gp", "ot", "op", "lt", "lp")}
        for m in read_bag(path, ["/points", "/imu", "/ground_truth/odom", "/odom", "/odometry/legged"]):
            msg = m.decode()
            if m.topic == "/points":
                c = cloud_from_msg(msg)
                out["ss"].append(_stamp(msg.header)); out["sr"].append(m.t_ns)
                out["sc"].append(c.xyz); out["st"].append(c.time)
            elif m.topic == "/imu":
                q = msg.orientation
                w, f = msg.angular_velocity, msg.linear_acceleration
                out["it"].append(_stamp(msg.header)); out["ir"].append(m.t_ns); out["iq"].append((q.w, q.x, q.y, q.z))
                out["iw"].append((w.x, w.y, w.z)); out["ia"].append((f.x, f.y, f.z))
            else:
                key = {"/ground_truth/odom": "g", "/odom": "o", "/odometry/legged": "l"}[m.topic]
                out[key + "t"].append(_stamp(msg.header)); out[key + "p"].append(_pose_of(msg))
        a = lambda k, shape=(0,): np.asarray(out[k], float) if out[k] else np.zeros(shape)  # noqa: E731
        name = Path(path).name if Path(path).name != "bag" else Path(path).parent.name  # <run>/bag: the run's name
        return cls(name, a("ss"), np.asarray(out["sr"], np.int64), out["sc"], out["st"], a("it"),
                   np.asarray(out["ir"], np.int64), a("iq", (0, 4)), a("iw", (0, 3)), a("ia", (0, 3)), a("gt"), a("gp", (0, 4, 4)), a("ot"),
                   a("op", (0, 4, 4)), a("lt"), a("lp", (0, 4, 4)))

    def truth_at(self, t) -> np.ndarray:
        """Ground-truth poses (K, 4, 4) at times t: the nearest sample (ground truth comes at 500 Hz)."""
        i = np.clip(np.searchsorted(self.gt_t, t), 1, len(self.gt_t) - 1)
        i = np.where(np.abs(self.gt_t[i - 1] - t) < np.abs(self.gt_t[i] - t), i - 1, i)
        return self.gt_pose[i]

    def initial_pose(self, deskew: bool = True) -> list:
        """[x, y, z, roll, pitch, yaw] the replay starts at: the /odom the node published for the bag's first
        scan (the recorder may have missed the node's first scans: the node had been running before them),
        else its first /odom, else the ground truth at the first scan."""
        times = self.scan_times[0]
        end = float(np.nanmax(times)) if deskew and times is not None and len(times) else 0.0
        t0 = float(self.scan_stamp[0]) + end
        if len(self.odom_t):
            i = int(np.argmin(np.abs(self.odom_t - t0)))
            T = self.odom_pose[i] if abs(self.odom_t[i] - t0) < 1e-3 else self.odom_pose[0]
        else:
            T = self.truth_at(np.array([t0]))[0]
        roll, pitch, yaw = Rotation.from_matrix(T[:3, :3]).as_euler("xyz")[[0, 1, 2]]
        return [float(v) for v in (*T[:3, 3], roll, pitch, yaw)]


@dataclass
class Replay:
    stamp: np.ndarray  # (K,) pose stamps (the scan's end with deskew)
    pose: np.ndarray  # (K, 4, 4)
    ms: np.ndarray  # (K,) LidarOdometry.register wall ms
    cpu_ms: np.ndarray  # (K,) its CPU ms (this process's; KISS-ICP runs on one thread): load-independent
    skipped: int
    states: list  # Tracking.state per registered scan
    held: int = 0  # scans whose pose was held (standing still)


def replay_odometry(bag: OdometryBag, cfg: OdometryConfig | None = None, imu_rotation=None, imu_max_age: float = 0.05,
                    level: bool = True) -> Replay:
    """`LidarOdometry` over the bag's scans as agile_nav/nodes/odometry_node.py runs it: initial_pose from
    the bag's /odom (`OdometryBag.initial_pose`), each scan levelled by the IMU (the node's PoseBuffer, fed
    the samples received before the scan, looked up at the scan's end within imu_max_age) and given the
    last second of IMU rates received before it (the standstill check)."""
    from agile_nav.robot import model as robot

    cfg = cfg or OdometryConfig()
    if cfg.initial_pose == OdometryConfig().initial_pose:
        cfg = OdometryConfig(**{**cfg.__dict__, "initial_pose": bag.initial_pose(cfg.deskew)})
    imu_rotation = robot.IMU_ROTATION if imu_rotation is None else imu_rotation
    odo, imu, rates = LidarOdometry(cfg), PoseBuffer(horizon=1.0, max_gap=0.1), ImuWindow(horizon=1.0)
    stamps, poses, ms, cpu, states, skipped, k = [], [], [], [], [], 0, 0
    for s in range(len(bag.scans)):
        while k < len(bag.imu_t) and bag.imu_recv[k] <= bag.scan_recv[s]:
            T = np.eye(4)
            q = bag.imu_q[k]
            T[:3, :3] = rot_from_quat(*(q / np.linalg.norm(q)))
            imu.add(float(bag.imu_t[k]), T)
            rates.add(float(bag.imu_t[k]), bag.imu_gyro[k], bag.imu_accel[k])
            k += 1
        times, stamp = bag.scan_times[s], float(bag.scan_stamp[s])
        end = float(np.nanmax(times)) if cfg.deskew and times is not None and len(times) else 0.0
        rp = None
        if level:
            R = imu.nearest(stamp + end, imu_max_age)
            rp = None if R is None else level_from_imu(R[:3, :3], imu_rotation)
        t0, c0 = time.perf_counter(), time.process_time()
        r = odo.register(bag.scans[s], stamp, times, rp, rates.arrays())
        dt, dc = (time.perf_counter() - t0) * 1e3, (time.process_time() - c0) * 1e3
        if not r.ok:
            skipped += 1
            continue
        stamps.append(r.estimate.stamp); poses.append(r.estimate.pose); ms.append(dt); cpu.append(dc)
        states.append(r.estimate.tracking.state)
    return Replay(np.asarray(stamps), np.asarray(poses), np.asarray(ms), np.asarray(cpu), skipped, states, odo.held)


def _yaw(T) -> np.ndarray:
    return np.arctan2(T[..., 1, 0], T[..., 0, 0])


def odometry_errors(bag: OdometryBag, t: np.ndarray, pose: np.ndarray, at_walked=(1.0, 5.0, 10.0)) -> dict:
    """A trajectory (poses at t) against the ground truth: final and max planar position error (m), final
    drift as % of the distance walked (ground-truth path length over the trajectory's span), final yaw
    error (deg), the error against time (`err`, `yaw_err`) and against the distance walked so far
    (`walked_at`), and `at` {d: error when the walk first reached d m (nan if it never did)}."""
    truth = bag.truth_at(t)
    err = np.linalg.norm(pose[:, :2, 3] - truth[:, :2, 3], axis=1)
    dyaw = _yaw(pose) - _yaw(truth)
    dyaw = np.rad2deg(np.arctan2(np.sin(dyaw), np.cos(dyaw)))
    sel = (bag.gt_t >= t[0]) & (bag.gt_t <= t[-1])
    steps = np.linalg.norm(np.diff(bag.gt_pose[sel, :2, 3], axis=0), axis=1)
    walked = float(np.sum(steps))
    # distance walked by each stamp of t, from the 500 Hz ground truth (the scans' 10 Hz would cut corners)
    cumulative = np.concatenate([[0.0], np.cumsum(steps)])
    walked_at = cumulative[np.clip(np.searchsorted(bag.gt_t[sel], t), 0, len(cumulative) - 1)]
    at = {}
    for d in at_walked:
        i = int(np.searchsorted(walked_at, d))
        at[d] = float(err[i]) if i < len(err) else float("nan")
    return {"final": float(err[-1]), "drift_pct": 100.0 * float(err[-1]) / max(walked, 1e-9), "max": float(err.max()),
            "yaw_deg": float(dyaw[-1]), "walked": walked, "err": err, "yaw_err": dyaw, "walked_at": walked_at,
            "at": at}


def trajectory_gap(t_a, pose_a, t_b, pose_b) -> np.ndarray:
    """Planar distance (m) between two trajectories at the stamps of a that b also has (within 1 ms)."""
    i = np.clip(np.searchsorted(t_b, t_a), 1, len(t_b) - 1)
    i = np.where(np.abs(t_b[i - 1] - t_a) < np.abs(t_b[i] - t_a), i - 1, i)
    ok = np.abs(t_b[i] - t_a) < 1e-3
    return np.linalg.norm(pose_a[ok, :2, 3] - pose_b[i[ok], :2, 3], axis=1)
