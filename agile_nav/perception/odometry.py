"""Lidar odometry of the base_link with KISS-ICP (`kiss_icp.kiss_icp.KissICP`).

`LidarOdometry.register(points, stamp, times)` checks the scan, moves it into base_link with the
lidar extrinsic, registers it with KISS-ICP and returns the base pose in the odom frame (aligned with
the map by `initial_pose`), the body-frame twist and covariances. KISS-ICP itself gives no covariance;
ours follows a drift model (error grows with distance travelled and rotation turned, rates set from
the drift measured on simulated corridor scans), which is what a consumer fusing this odometry needs,
plus what the robot may have done unseen: each registration is judged (`Tracking`) by its overlap with
the previous scan and the time since the last good one, and a scan that does not fit (lost track) adds
`lost_*_sigma_rate` times that time, kept until a reset.
Given the IMU's roll and pitch, the registered pose is levelled against gravity before it enters the
local map (lidar-only ICP drifted 1-2 deg in roll/pitch and 0.3 m in z over 20 m of corridor).
Given the IMU's rates, a scan taken while they say the robot stood still since the previous one holds the
previous pose instead of being registered: KISS-ICP on a standing robot's scans drifts (its threshold never
adapts without motion), and missions start standing.
"""
from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from kiss_icp.config import KISSConfig
from kiss_icp.kiss_icp import KissICP
from kiss_icp.voxelization import voxel_down_sample
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from agile_nav.geometry import pose_matrix, quat_from_rpy, rot_from_quat
from agile_nav.params import check_config
from agile_nav.robot import model as robot


@dataclass
class OdometryConfig:
    voxel_size: float = field(default=0.15, metadata={
        "help": "KISS-ICP voxel size (m); the library default (max_range/100) drifts badly on these scans", "gt": 0})
    max_range: float = field(default=40.0, metadata={"help": "points farther than this from base_link are dropped (m)", "gt": 0})
    min_range: float = field(default=0.3, metadata={"help": "points closer than this to base_link are dropped (m)", "ge": 0})
    max_points_per_voxel: int = field(default=8, metadata={
        "help": "KISS-ICP local map points per voxel (8 instead of the library's 20: 40 % less time, same drift here)", "ge": 1})
    deskew: bool = field(default=True, metadata={
        "help": "motion-compensate with the per-point time offsets (constant-velocity model); the pose is "
                "then the scan's end. Off: the pose of a moving scan is about its middle"})
    initial_threshold: float = field(default=2.0, metadata={"help": "KISS-ICP initial correspondence threshold (m)", "gt": 0})
    min_motion_th: float = field(default=0.1, metadata={"help": "KISS-ICP motion below which the threshold is not adapted (m)", "ge": 0})
    max_num_iterations: int = field(default=500, metadata={"help": "ICP iterations per scan at most", "ge": 1})
    convergence_criterion: float = field(default=1e-3, metadata={
        "help": "ICP stops when the update is smaller (library: 1e-4; 1e-3 cost a third less, no more drift here)", "gt": 0})
    max_num_threads: int = field(default=1, metadata={"help": "KISS-ICP threads (0 = all cores; more did not help on 2 cores)", "ge": 0})
    lidar_extrinsic: list = field(default_factory=lambda: list(robot.LIDAR_EXTRINSIC), metadata={
        "help": "pose of lidar_link in base_link [x, y, z, roll, pitch, yaw] (m, rad); default: the a1.xml site "
                "(agile_nav/robot/model.py)", "len": 6})
    initial_pose: list = field(default_factory=lambda: [0.0, 0.0, 0.0], metadata={
        "help": "base_link pose in odom at the first scan: [x, y, yaw] or [x, y, z, roll, pitch, yaw]", "len": (3, 6)})
    min_points: int = field(default=200, metadata={"help": "scans with fewer valid points are skipped", "ge": 0})
    translation_drift: float = field(default=0.01, metadata={
        "help": "position standard deviation gained per metre travelled (fraction; measured 0.4-0.8 % in the corridor)", "ge": 0})
    yaw_drift_per_m: float = field(default=0.0005, metadata={
        "help": "yaw standard deviation gained per metre travelled (rad/m; measured 0.1-0.4 mrad/m)", "ge": 0})
    yaw_drift_per_rad: float = field(default=0.01, metadata={"help": "yaw standard deviation gained per radian turned", "ge": 0})
    position_sigma_min: float = field(default=0.02, metadata={"help": "floor of the position standard deviation (m)", "gt": 0})
    angle_sigma_min: float = field(default=0.005, metadata={"help": "floor of the roll/pitch/yaw standard deviation (rad)", "gt": 0})
    scan_position_sigma: float = field(default=0.007, metadata={
        "help": "registration error of one scan (m; measured 0.005-0.007 rms), sets the twist covariance", "gt": 0})
    scan_angle_sigma: float = field(default=0.0015, metadata={"help": "registration error of one scan (rad; measured 0.0012 rms)", "gt": 0})

    def validate(self) -> None:
        """Rules between fields (each field's range is in its metadata; `agile_nav.params.check`)."""
        if not self.min_range < self.max_range:
            raise ValueError(f"min_range {self.min_range} must be below max_range {self.max_range}")
    overlap_distance: float = field(default=0.35, metadata={
        "help": "a registered scan point overlaps the previous scan when one of its points lies within this (m)", "gt": 0})
    overlap_range: float = field(default=10.0, metadata={
        "help": "the overlap counts the scan points within this range of base_link (m): farther ones are too sparse "
                "to meet the previous scan's", "gt": 0})
    min_overlap: float = field(default=0.55, metadata={
        "help": "a registration overlapping the previous scan less than this (fraction of its points) lost track. "
                "Measured on a corridor mission's scans: 0.65-1.0 (median 0.93) while tracking, 0.35-0.47 right "
                "after 2 s unseen at walking speed (the pose then 2.6-4.2 m off)", "ge": 0, "le": 1})
    gap_timeout: float = field(default=0.5, metadata={
        "help": "scans farther apart than this (s) interrupt the tracking: the next one says so (the node also "
                "warns 'no scans' after this long without a registered scan)", "gt": 0})
    lost_timeout: float = field(default=2.0, metadata={
        "help": "this long (s) without a registered scan, the odometry node reports lost track (an error, no "
                "longer a warning)", "gt": 0})
    lost_position_sigma_rate: float = field(default=1.0, metadata={
        "help": "position standard deviation gained per second without a good registration while lost (m/s): "
                "about the robot's walking speed, how far it may have gone unseen; kept until a reset", "ge": 0})
    lost_yaw_sigma_rate: float = field(default=0.5, metadata={
        "help": "yaw standard deviation gained per second without a good registration (rad/s); kept until a reset",
        "ge": 0})
    still_gyro_max: float = field(default=0.15, metadata={
        "help": "the robot stands still between two scans when every IMU angular rate between them stays below this "
                "(rad/s) and the specific force's std below still_accel_std: the pose is then held, not registered "
                "(KISS-ICP on a standing robot's scans turned 3 deg in 2 s in a small room and wandered 0.15 m in "
                "25 s in the doorway). Sim IMU standing: 0.03-0.09, walking even at 1-10 cm/s: 0.17-5. 0 disables",
        "ge": 0})
    still_accel_std: float = field(default=0.3, metadata={
        "help": "specific force std (m/s^2) below which the IMU says standing (with still_gyro_max). Sim IMU "
                "standing: 0.04-0.09, walking: 0.7-7.8", "ge": 0})
    still_min_samples: int = field(default=5, metadata={
        "help": "IMU samples between two scans needed to call the robot still (fewer: registered as usual)", "ge": 1})


@dataclass
class Tracking:
    """How far a registration can be trusted. `state`: tracking | interrupted (the first scan that fits
    the previous one after a gap in the scans, or after losing track) | lost (the scan does not overlap the
    previous one: the pose may be off by as much as the robot moved since the last good registration)."""

    state: str = "tracking"
    reason: str = ""
    overlap: float | None = None  # fraction of the scan's points within overlap_distance of the previous scan
    unseen: float = 0.0  # s since the last good registration (0 right after one)
    sigma_lost: float = 0.0  # position std (m) gained while lost since the reset, this stretch included
    interruptions: int = 0  # gaps and lost stretches since the reset


@dataclass
class OdometryEstimate:
    """One registered scan: base_link in odom (pose 4x4), twist in base_link, covariances in ROS order
    (x, y, z, rot x, rot y, rot z)."""

    stamp: float
    pose: np.ndarray
    linear_velocity: np.ndarray
    angular_velocity: np.ndarray
    pose_covariance: np.ndarray
    twist_covariance: np.ndarray
    num_points: int
    process_ms: float
    tracking: Tracking = field(default_factory=Tracking)

    @property
    def position(self) -> np.ndarray:
        return self.pose[:3, 3].copy()

    @property
    def quat_wxyz(self) -> np.ndarray:
        x, y, z, w = Rotation.from_matrix(self.pose[:3, :3]).as_quat()
        return np.array([w, x, y, z])

    @property
    def yaw(self) -> float:
        return float(np.arctan2(self.pose[1, 0], self.pose[0, 0]))


@dataclass
class ScanResult:
    ok: bool
    reason: str = ""
    estimate: OdometryEstimate | None = None
    dropped_points: int = 0  # non-finite or out-of-range points removed before registration



def level_from_imu(R_world_imu: np.ndarray, imu_rpy_in_base=(0.0, 0.0, 0.0)) -> tuple[float, float]:
    """(roll, pitch) of base_link against gravity from the IMU's orientation (3x3) and its mounting."""
    R_base_imu = rot_from_quat(*quat_from_rpy(*imu_rpy_in_base))
    _, pitch, roll = Rotation.from_matrix(np.asarray(R_world_imu) @ R_base_imu.T).as_euler("ZYX")
    return float(roll), float(pitch)


def standing_still(gyro: np.ndarray, accel: np.ndarray, cfg: OdometryConfig) -> bool:
    """Whether IMU samples (K, 3) of angular rate (rad/s) and specific force (m/s^2) over an interval say the
    robot stood still: the gyro never above still_gyro_max and the specific force's magnitude steady (a
    walking quadruped's footfalls shake it by metres per s^2)."""
    gyro, accel = np.asarray(gyro, float).reshape(-1, 3), np.asarray(accel, float).reshape(-1, 3)
    if cfg.still_gyro_max <= 0 or len(gyro) < cfg.still_min_samples or len(accel) != len(gyro):
        return False
    if not (np.all(np.isfinite(gyro)) and np.all(np.isfinite(accel))):
        return False
    return bool(np.linalg.norm(gyro, axis=1).max() < cfg.still_gyro_max
                and np.linalg.norm(accel, axis=1).std() < cfg.still_accel_std)


class ImuWindow:
    """The last `horizon` seconds of IMU angular rates and specific forces, as `LidarOdometry.register`'s
    `imu` wants them (the odometry node and the bag replay both fill one as samples arrive)."""

    def __init__(self, horizon: float = 1.0):
        self.horizon = horizon
        self._samples: deque = deque()

    def add(self, stamp: float, gyro, accel) -> None:
        self._samples.append((float(stamp), np.asarray(gyro, float).reshape(3), np.asarray(accel, float).reshape(3)))
        while self._samples and self._samples[0][0] < stamp - self.horizon:
            self._samples.popleft()

    def arrays(self):
        """(stamps (K,), angular rates (K, 3), specific forces (K, 3)), or None when empty."""
        if not self._samples:
            return None
        t, w, a = zip(*self._samples)
        return np.asarray(t), np.asarray(w), np.asarray(a)


def kiss_config(cfg: OdometryConfig) -> KISSConfig:
    kc = KISSConfig()
    kc.data.max_range = cfg.max_range
    kc.data.min_range = cfg.min_range
    kc.data.deskew = cfg.deskew
    kc.mapping.voxel_size = cfg.voxel_size
    kc.mapping.max_points_per_voxel = cfg.max_points_per_voxel
    kc.registration.max_num_iterations = cfg.max_num_iterations
    kc.registration.convergence_criterion = cfg.convergence_criterion
    kc.registration.max_num_threads = cfg.max_num_threads
    kc.adaptive_threshold.initial_threshold = cfg.initial_threshold
    kc.adaptive_threshold.min_motion_th = cfg.min_motion_th
    return kc


class _LevelledRegistration:
    """KISS-ICP's registration with a correction applied to the pose it returns."""

    def __init__(self, registration, correct):
        self._registration, self._correct = registration, correct

    def align_points_to_map(self, **kwargs) -> np.ndarray:
        return self._correct(self._registration.align_points_to_map(**kwargs))


class LidarOdometry:
    """KISS-ICP on scans expressed in base_link, so its poses are base_link motions."""

    def __init__(self, cfg: OdometryConfig | None = None):
        self.cfg = cfg or OdometryConfig()
        check_config(self.cfg)  # the ranges in OdometryConfig's field metadata and its validate()
        self.base_from_lidar = pose_matrix(self.cfg.lidar_extrinsic)
        self.reset(self.cfg.initial_pose)

    def reset(self, pose=None) -> None:
        """Restart the pipeline (empty local map) with base_link at `pose` ([x, y, yaw] / 6-vector / 4x4)."""
        if pose is None:
            pose = self.cfg.initial_pose
        pose = np.asarray(pose, dtype=float)
        self.odom_from_start = pose.copy() if pose.shape == (4, 4) else pose_matrix(pose)
        self._icp = KissICP(kiss_config(self.cfg))
        self.last_stamp: float | None = None
        self.last: OdometryEstimate | None = None
        self.distance = 0.0  # metres travelled since reset
        self.rotation = 0.0  # radians turned since reset
        self.scans = 0
        self.last_good: float | None = None  # stamp of the last good registration
        self._lost_sigma = np.zeros(2)  # position, yaw std gained unseen (kept until reset)
        self._lost = False  # the last scans did not overlap their predecessors
        self._interruptions = 0
        self._previous: np.ndarray | None = None  # the last registered scan (downsampled, start frame), for the overlap
        self.held = 0  # scans whose pose was held (standing still) since reset

    def register(self, points, stamp: float, times=None, level_rp=None, imu=None) -> ScanResult:
        """Register one scan (N, 3) in lidar_link taken at `stamp` (s); `times` are per-point offsets (s).

        `level_rp` (roll, pitch) of base_link against gravity at the scan (from an IMU), when given,
        replaces the registered roll and pitch: lidar-only ICP drifts 1-2 deg in them over 20 m of
        corridor, which tilts every point height the mapping's height band relies on.
        `imu` (stamps (K,), angular rates (K, 3), specific forces (K, 3)), recent IMU samples, when given:
        if those since the previous scan say the robot stood still (`standing_still`), the previous pose is
        held instead of registering the scan (see still_gyro_max)."""
        t0 = time.perf_counter()
        if not np.isfinite(stamp):
            return ScanResult(False, f"scan stamp {stamp!r} is not a finite time")
        if self.last_stamp is not None and not stamp > self.last_stamp:
            return ScanResult(False, f"out-of-order scan: stamp {stamp:.3f} s is not after {self.last_stamp:.3f} s")
        pts = np.asarray(points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] < 3 or len(pts) == 0:
            return ScanResult(False, f"empty scan (shape {pts.shape})")
        pts = pts[:, :3]
        pts = pts @ self.base_from_lidar[:3, :3].T + self.base_from_lidar[:3, 3]
        r = np.linalg.norm(pts, axis=1)
        keep = np.isfinite(r) & (r > self.cfg.min_range) & (r < self.cfg.max_range)
        n_valid = int(keep.sum())
        dropped = len(pts) - n_valid
        if n_valid < self.cfg.min_points:
            return ScanResult(False, f"scan too small: {n_valid} valid of {len(pts)} points "
                                     f"(need {self.cfg.min_points})", dropped_points=dropped)
        pts = np.ascontiguousarray(pts[keep])
        stamps, end_offset = self._timestamps(times, keep)
        if self._still(stamp, stamp + end_offset, imu):
            return self._hold(stamp, stamp + end_offset, n_valid, dropped, t0)

        frame, source = self._register_frame(pts, stamps, level_rp)
        start_from_base = self._icp.last_pose
        tracking = self._track(stamp, frame, source, start_from_base)
        delta = self._icp.last_delta  # previous base -> this base
        stamp_end = stamp + end_offset  # with deskew, KISS-ICP's pose is the scan's end
        pose = self.odom_from_start @ start_from_base
        lin, ang = np.zeros(3), np.zeros(3)
        if self.last_stamp is not None:
            dt = stamp_end - self.last.stamp
            if dt > 0:
                lin, ang = delta[:3, 3] / dt, Rotation.from_matrix(delta[:3, :3]).as_rotvec() / dt
            self.distance += float(np.linalg.norm(delta[:3, 3]))
            self.rotation += float(np.linalg.norm(Rotation.from_matrix(delta[:3, :3]).as_rotvec()))
        period = (stamp_end - self.last.stamp) if self.last is not None else 0.1
        est = OdometryEstimate(stamp_end, pose, lin, ang, self._pose_covariance(tracking),
                               self._twist_covariance(period), n_valid, (time.perf_counter() - t0) * 1e3, tracking)
        self.last_stamp, self.last = stamp, est
        self.scans += 1
        return ScanResult(True, "", est, dropped)

    def _still(self, stamp: float, stamp_end: float, imu) -> bool:
        """The IMU says the robot stood still since the previous scan, and that scan was tracked without a gap
        (after a gap or a loss the robot may have moved unseen: the scan must be registered)."""
        if imu is None or self.last is None or self._lost or self.last_good is None:
            return False
        if stamp - self.last_good > self.cfg.gap_timeout:
            return False
        t, gyro, accel = (np.asarray(a, float) for a in imu)
        sel = (t > self.last.stamp) & (t <= stamp_end)
        return standing_still(gyro[sel], accel[sel], self.cfg)

    def _hold(self, stamp: float, stamp_end: float, n_valid: int, dropped: int, t0: float) -> ScanResult:
        """The previous pose at this scan's stamp, at rest; KISS-ICP's constant-velocity model restarts from rest.
        The scan does not enter the local map: adding standing scans there (at the held pose) was measured
        worse, 0.87 % mean drift over the seven mission bags against 0.81 % without."""
        self._icp.last_delta = np.eye(4)
        period = stamp_end - self.last.stamp
        tracking = Tracking("tracking", "standing still: pose held", None, 0.0, float(self._lost_sigma[0]),
                            self._interruptions)
        est = OdometryEstimate(stamp_end, self.last.pose.copy(), np.zeros(3), np.zeros(3),
                               self._pose_covariance(tracking), self._twist_covariance(period), n_valid,
                               (time.perf_counter() - t0) * 1e3, tracking)
        self.last_stamp, self.last, self.last_good = stamp, est, stamp
        self.scans += 1
        self.held += 1
        return ScanResult(True, "", est, dropped)

    def _register_frame(self, frame: np.ndarray, timestamps: np.ndarray, level_rp) -> tuple[np.ndarray, np.ndarray]:
        """`KissICP.register_frame`, with the gravity levelling applied to the ICP's pose before the map
        update: the registration step is wrapped (KissICP has no hook between the two)."""
        if level_rp is None:
            return self._icp.register_frame(frame, timestamps)
        registration = self._icp.registration
        self._icp.registration = _LevelledRegistration(registration, lambda pose: self._levelled(pose, level_rp))
        try:
            return self._icp.register_frame(frame, timestamps)
        finally:
            self._icp.registration = registration

    def _levelled(self, start_from_base: np.ndarray, level_rp) -> np.ndarray:
        """The pose with its roll and pitch in the (gravity-aligned) odom frame set to `level_rp`."""
        roll, pitch = (float(v) for v in level_rp)
        if not (np.isfinite(roll) and np.isfinite(pitch)):
            return start_from_base
        odom_from_base = self.odom_from_start @ start_from_base
        R = odom_from_base[:3, :3]
        yaw = np.arctan2(R[1, 0], R[0, 0])
        odom_from_base[:3, :3] = rot_from_quat(*quat_from_rpy(roll, pitch, yaw))
        return np.linalg.inv(self.odom_from_start) @ odom_from_base

    def _timestamps(self, times, keep) -> tuple[np.ndarray, float]:
        """Per-point times for KISS-ICP (empty when not deskewing: KISS-ICP then leaves the scan as is)."""
        if not self.cfg.deskew or times is None:
            return np.empty(0), 0.0
        t = np.asarray(times, dtype=np.float64).ravel()
        if len(t) != len(keep):
            return np.empty(0), 0.0
        t = t[keep]
        if not np.all(np.isfinite(t)) or np.ptp(t) <= 0:  # KISS-ICP normalises by the span
            return np.empty(0), 0.0
        return np.ascontiguousarray(t), float(t.max())

    def _track(self, stamp: float, frame: np.ndarray, source: np.ndarray, start_from_base: np.ndarray) -> Tracking:
        """Judge this registration by its overlap with the previous scan and the time since the last good one.

        After a gap, a scan that overlaps the previous one was re-registered (the ICP found the motion:
        measured 2 cm off after 0.5-1 m unseen, overlap 0.8-0.9); one that does not has lost track (1-2 m
        off after 1.5-2 m unseen, overlap 0.35-0.4). KISS-ICP inserts every scan into its local map whatever
        the fit, so the scans after a lost one fit the misplaced map well: only that scan shows the loss.
        Hence the uncertainty of what the robot did unseen while lost stays until a reset."""
        c = self.cfg
        R, p = start_from_base[:3, :3], start_from_base[:3, 3]
        overlap = None
        near = source[np.linalg.norm(source, axis=1) <= c.overlap_range]
        if len(near) < 50:  # nothing near (an open field): the far points have to do
            near = source
        if self._previous is not None and len(near):
            d, _ = cKDTree(self._previous).query(near @ R.T + p, distance_upper_bound=c.overlap_distance)
            overlap = float(np.mean(np.isfinite(d)))
        self._previous = voxel_down_sample(frame, 0.5 * c.voxel_size) @ R.T + p
        unseen = 0.0 if self.last_good is None else stamp - self.last_good
        rates = np.array([c.lost_position_sigma_rate, c.lost_yaw_sigma_rate])
        if overlap is not None and overlap < c.min_overlap:
            self._interruptions += not self._lost
            self._lost = True
            return Tracking("lost", f"lost track: the scan overlaps the previous one by {overlap:.0%} only (less "
                                    f"than {c.min_overlap:.0%}), {unseen:.1f} s after the last good registration",
                            overlap, unseen, float(self._lost_sigma[0] + rates[0] * unseen), self._interruptions)
        state, reason = "tracking", ""
        if self._lost:  # the first scan that fits again: what happened since the last good one stays uncertain
            self._lost_sigma += rates * unseen
            self._lost = False
            state, reason = "interrupted", f"re-registered after losing track for {unseen:.1f} s"
        elif unseen > c.gap_timeout:
            self._interruptions += 1
            state = "interrupted"
            reason = f"re-registered after a gap in the scans of {unseen:.1f} s (overlap {overlap:.0%})"
        self.last_good = stamp
        return Tracking(state, reason, overlap, 0.0, float(self._lost_sigma[0]), self._interruptions)

    def _pose_covariance(self, tracking: Tracking) -> np.ndarray:
        c = self.cfg
        unseen = self._lost_sigma + np.array([c.lost_position_sigma_rate, c.lost_yaw_sigma_rate]) * tracking.unseen
        # the unseen motion's uncertainty and the drift model's are independent: they add in quadrature
        s_xy = np.hypot(c.position_sigma_min + c.translation_drift * self.distance, unseen[0])
        s_yaw = np.hypot(c.angle_sigma_min + c.yaw_drift_per_m * self.distance + c.yaw_drift_per_rad * self.rotation,
                         unseen[1])
        s_rp = c.angle_sigma_min + c.yaw_drift_per_m * self.distance
        return np.diag(np.square([s_xy, s_xy, s_xy, s_rp, s_rp, s_yaw]))

    def _twist_covariance(self, period: float) -> np.ndarray:
        period = max(period, 1e-3)
        s_v = np.sqrt(2.0) * self.cfg.scan_position_sigma / period
        s_w = np.sqrt(2.0) * self.cfg.scan_angle_sigma / period
        return np.diag(np.square([s_v, s_v, s_v, s_w, s_w, s_w]))
