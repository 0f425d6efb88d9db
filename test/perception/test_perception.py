"""Perception cores: log-odds occupancy + EDF and KISS-ICP odometry, on synthetic and simulated scans.

Synthetic scans come from a small numpy ray caster against axis-aligned boxes and the floor (below);
the must-show figures (drift, map F1) come from the simulator's lidar driven along a known path
through the `corridor` world (test_perception_sim section at the end).
"""
from __future__ import annotations

import numpy as np
import pytest

from agile_nav.perception.occupancy import LocalMapper, MappingConfig, OccupancyGrid, edf_on_grid
from agile_nav.geometry import pose_matrix
from agile_nav.perception.odometry import LidarOdometry, OdometryConfig

TRUNK_Z = 0.3


# ---------------------------------------------------------------- a tiny ray caster for unit tests
def mid360_dirs(n: int, rng) -> np.ndarray:
    """Unit directions spread like a Livox Mid-360 (360 deg x -7..52 deg), seeded."""
    az = rng.uniform(-np.pi, np.pi, n)
    el = np.deg2rad(rng.uniform(-7.0, 52.0, n))
    return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1)


def cast(origin, dirs, boxes, max_range: float = 40.0) -> np.ndarray:
    """First hits (K, 3) of rays from `origin` against boxes (M, 6: xmin ymin zmin xmax ymax zmax) and
    the floor z = 0; rays without a hit within max_range are dropped."""
    o = np.asarray(origin, float)
    t_best = np.full(len(dirs), np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / dirs
        for b in np.asarray(boxes, float).reshape(-1, 6):
            t1, t2 = (b[:3] - o) * inv, (b[3:] - o) * inv
            tmin = np.nanmax(np.minimum(t1, t2), axis=1)
            tmax = np.nanmin(np.maximum(t1, t2), axis=1)
            hit = (tmax >= tmin) & (tmin > 0)
            t_best = np.where(hit & (tmin < t_best), tmin, t_best)
        t_floor = -o[2] / dirs[:, 2]
    floor = (dirs[:, 2] < 0) & (t_floor < t_best)
    t_best = np.where(floor, t_floor, t_best)
    ok = t_best < max_range
    return o + t_best[ok, None] * dirs[ok]


def base_pose(x, y, yaw, z=TRUNK_Z) -> np.ndarray:
    return pose_matrix([x, y, z, 0.0, 0.0, yaw])


def scan_at(T_map_base, base_from_lidar, boxes, rng, n=10000, noise=0.01) -> np.ndarray:
    """A scan in lidar_link (float32) taken with base_link at T_map_base."""
    T = T_map_base @ base_from_lidar
    pts = cast(T[:3, 3], mid360_dirs(n, rng) @ T[:3, :3].T, boxes)
    local = (pts - T[:3, 3]) @ T[:3, :3]
    return (local + rng.normal(0.0, noise, local.shape)).astype(np.float32)


ROOM = np.array([  # a 22 m x 6 m walled room with five 1 m tall boxes
    [-1.1, -3.1, 0, 21.1, -3.0, 1.0], [-1.1, 3.0, 0, 21.1, 3.1, 1.0],
    [-1.1, -3.0, 0, -1.0, 3.0, 1.0], [21.0, -3.0, 0, 21.1, 3.0, 1.0],
    [3.0, 1.0, 0, 3.5, 1.6, 1.0], [6.0, -2.0, 0, 6.8, -1.5, 1.0], [9.0, 0.5, 0, 9.4, 2.0, 1.0],
    [13.0, -1.2, 0, 13.5, -0.4, 1.0], [16.0, 1.0, 0, 17.0, 1.5, 1.0],
])


def cell_of(grid: OccupancyGrid, x, y) -> tuple[int, int]:
    return int((y - grid.origin_xy[1]) / grid.resolution), int((x - grid.origin_xy[0]) / grid.resolution)


# ---------------------------------------------------------------- occupancy grid
BOX = [[3.0, -0.5, 0.0, 3.4, 0.5, 1.0]]  # 1 m tall, its face 3 m in front of the robot at the origin


@pytest.fixture
def mapper():
    return LocalMapper(MappingConfig(bounds=[-2.0, -4.0, 10.0, 4.0]))


def scan_box(mapper: LocalMapper, scans: int, seed: int, boxes=BOX) -> np.ndarray:
    """Integrate `scans` scans of `boxes` from the origin; returns the base pose used."""
    rng = np.random.default_rng(seed)
    T = base_pose(0.0, 0.0, 0.0)
    for _ in range(scans):
        mapper.integrate(scan_at(T, mapper.base_from_lidar, boxes, rng), T)
    return T


def test_box_marked_free_space_cleared(mapper):
    scan_box(mapper, 3, seed=1)
    g = mapper.grid
    occ = g.occupied()
    # the face towards the sensor is occupied, the space in front free, the box's shadow unknown
    assert occ[cell_of(g, 3.02, 0.0)] and occ[cell_of(g, 3.02, 0.4)]
    p = g.probabilities()
    for x in (0.8, 1.5, 2.5, 2.85):
        assert p[cell_of(g, x, 0.0)] < 0.5 and g.observed[cell_of(g, x, 0.0)]
    assert not g.observed[cell_of(g, 4.5, 0.0)]
    # the floor is never an obstacle: everything occupied lies on the box's surface
    rows, cols = np.nonzero(occ)
    xs = g.origin_xy[0] + (cols + 0.5) * g.resolution
    ys = g.origin_xy[1] + (rows + 0.5) * g.resolution
    assert len(xs) > 10
    assert np.all((xs > 2.9) & (xs < 3.5) & (np.abs(ys) < 0.6))


def test_height_band_ignores_ground_clutter_and_overhang(mapper):
    rng = np.random.default_rng(2)
    low = [2.0, -1.0, 0.0, 2.5, 1.0, 0.05]  # 5 cm: below trunk - 0.2 m
    overhang = [3.0, -1.0, 1.0, 3.5, 1.0, 1.5]  # starts 0.7 m above the trunk
    post = [4.0, 2.0, 0.0, 4.2, 2.2, 1.0]
    T = base_pose(0.0, 0.0, 0.0)
    mapper.integrate(scan_at(T, mapper.base_from_lidar, [low, overhang, post], rng), T)
    g = mapper.grid
    occ = g.occupied()
    assert occ[cell_of(g, 4.01, 2.1)]
    assert not occ[cell_of(g, 2.25, 0.0)] and not occ[cell_of(g, 3.25, 0.0)]
    # beams passing under the overhang clear the floor area below it
    assert g.probabilities()[cell_of(g, 3.25, 0.0)] < 0.5


def test_log_odds_clamped_and_removed_obstacle_fades(mapper):
    T = scan_box(mapper, 20, seed=3)
    rng = np.random.default_rng(33)
    g = mapper.grid
    face = cell_of(g, 3.02, 0.0)
    assert g.log_odds[face] == pytest.approx(g.l_max, abs=1e-5)
    assert g.log_odds.min() >= g.l_min - 1e-6
    # saturated at p_max: k scans of misses bring it below the threshold, k = ceil((l_max - l_occ) / |l_miss|),
    # l_occ the log-odds whose probability rounds to occupied_percent
    l_occ = np.log((g.cfg.occupied_percent - 0.5) / (100.5 - g.cfg.occupied_percent))
    bound = int(np.ceil((g.l_max - l_occ) / -g.l_miss))
    (r0, c0), (r1, c1) = cell_of(g, 3.0, -0.5), cell_of(g, 3.4, 0.5)
    assert g.occupied()[r0:r1 + 1, c0:c1 + 1].any()
    scans_to_clear = None
    for k in range(1, 20):
        mapper.integrate(scan_at(T, mapper.base_from_lidar, [], rng), T)
        if not g.occupied()[r0:r1 + 1, c0:c1 + 1].any():
            scans_to_clear = k
            break
    # not faster than the clamp allows, and gone within 3 map updates at 2 Hz (5 scans each at 10 Hz)
    assert scans_to_clear is not None and bound <= scans_to_clear <= 15, (scans_to_clear, bound)


def test_outside_grid_counted_and_window_bounds_updates():
    cfg = MappingConfig(bounds=[-2.0, -2.0, 2.0, 2.0], local_radius=6.0)
    m = LocalMapper(cfg)
    rng = np.random.default_rng(4)
    T = base_pose(0.0, 0.0, 0.0)
    st = m.integrate(scan_at(T, m.base_from_lidar, [[3.0, -1.0, 0.0, 3.2, 1.0, 1.0]], rng), T)
    assert st.outside_grid > 100 and st.hits == 0
    assert m.outside_grid_total == st.outside_grid
    assert not m.grid.occupied().any() and m.grid.observed.any()

    small = LocalMapper(MappingConfig(bounds=[-2.0, -4.0, 10.0, 4.0], local_radius=2.0))
    st = small.integrate(scan_at(T, small.base_from_lidar, [[3.0, -1.0, 0.0, 3.2, 1.0, 1.0]], rng), T)
    assert st.outside_window > 100 and st.hits == 0
    rows, cols = np.nonzero(small.grid.observed)
    xs = small.grid.origin_xy[0] + cols * small.grid.resolution
    assert xs.max() < 2.0 + 1e-9


def test_nan_points_and_empty_scan_are_harmless(mapper):
    T = base_pose(0.0, 0.0, 0.0)
    before = mapper.grid.log_odds.copy()
    assert mapper.integrate(np.zeros((0, 3)), T).points == 0
    assert mapper.integrate(np.full((50, 3), np.nan), T).points == 0
    np.testing.assert_array_equal(before, mapper.grid.log_odds)


def test_edf_signed_on_map_grid_and_ros_values(mapper):
    scan_box(mapper, 3, seed=5)
    edf = mapper.distance_field()
    d, grad = edf.query(np.array([[2.0, 0.0], [3.1, 0.0]]))
    assert d[0] == pytest.approx(1.0, abs=0.08)  # the box face is at x = 3
    assert grad[0, 0] < -0.9  # distance grows away from the face
    values = edf_on_grid(edf, mapper.grid)
    assert values.shape == mapper.grid.log_odds.shape
    assert values[cell_of(mapper.grid, 3.02, 0.0)] < 0
    ros = mapper.grid.ros_values()
    assert ros.dtype == np.int8 and set(np.unique(ros)) <= set(range(-1, 101))
    assert ros[cell_of(mapper.grid, 3.02, 0.0)] >= 90 and ros[cell_of(mapper.grid, 9.0, 3.5)] == -1


def test_a_mapped_door_keeps_its_width():
    """A 0.55 m door scanned from in front with 2 cm range noise: endpoints land anywhere in their cells
    and on both sides of the wall face, so with the surfaces at the cell edges the door came out two cells
    narrower (EDF 0.225 m at its middle for the true 0.275), leaving the 0.5 x 0.3 m footprint (0.222 m
    with its margin) a strip of 7 mm; `surface_offset` gives back 2 cm a side."""
    wall = [[3.0, -4.0, 0.0, 3.1, -0.275, 1.0], [3.0, 0.275, 0.0, 3.1, 4.0, 1.0]]
    edf_mid = {}
    for offset in (0.0, 0.02):
        m = LocalMapper(MappingConfig(bounds=[-2.0, -4.0, 10.0, 4.0], surface_offset=offset))
        rng = np.random.default_rng(4)
        for k in range(20):
            T = base_pose(1.0 + 0.05 * k, 0.3 * np.sin(k), 0.0)
            m.integrate(scan_at(T, m.base_from_lidar, wall, rng, noise=0.02), T)
        ys = np.linspace(-0.2, 0.2, 81)
        edf_mid[offset] = float(m.distance_field().distance(np.column_stack([np.full_like(ys, 3.05), ys])).max())
    assert edf_mid[0.0] < 0.23, edf_mid
    assert edf_mid[0.02] == pytest.approx(edf_mid[0.0] + 0.02, abs=1e-6) and edf_mid[0.02] >= 0.24, edf_mid
    with pytest.raises(ValueError, match="surface_offset"):
        LocalMapper(MappingConfig(surface_offset=0.03))  # half a cell would turn thin obstacles free


def test_bad_grid_parameters_rejected():
    with pytest.raises(ValueError):
        OccupancyGrid(MappingConfig(bounds=[0.0, 0.0, -1.0, 1.0]))
    with pytest.raises(ValueError):
        OccupancyGrid(MappingConfig(p_hit=0.4))


# ---------------------------------------------------------------- odometry on synthetic scans
def path_pose(k: int) -> np.ndarray:
    return base_pose(0.08 * k, 0.3 * np.sin(0.05 * k), 0.2 * np.sin(0.03 * k))


def test_odometry_tracks_synthetic_room_and_survives_bad_scans():
    rng = np.random.default_rng(6)
    start = path_pose(0)
    odo = LidarOdometry(OdometryConfig(initial_pose=[0.0, 0.0, TRUNK_Z, 0.0, 0.0, 0.0]))
    bad = {10: np.zeros((0, 3), np.float32), 20: np.ones((5, 3), np.float32),
           30: np.full((5000, 3), np.nan, np.float32), 40: np.zeros((10, 2), np.float32)}
    reasons = []
    errors = []
    for k in range(60):
        T = path_pose(k)
        if k in bad:
            r = odo.register(bad[k], 0.1 * k - 0.05)
            assert not r.ok
            reasons.append(r.reason)
        r = odo.register(scan_at(T, odo.base_from_lidar, ROOM, rng, n=6000), 0.1 * k)
        assert r.ok, r.reason
        errors.append(np.linalg.norm(r.estimate.pose[:3, 3] - T[:3, 3]))
        if k == 50:  # a scan from the past
            late = odo.register(scan_at(T, odo.base_from_lidar, ROOM, rng, n=6000), 0.1 * k - 0.3)
            assert not late.ok and "out-of-order" in late.reason
    assert "empty" in reasons[0] and "too small" in reasons[1] and "too small" in reasons[2]
    assert "empty" in reasons[3]
    np.testing.assert_allclose(errors[0], 0.0, atol=1e-9)  # the first scan sits at initial_pose
    assert max(errors) < 0.05, max(errors)
    est = r.estimate
    yaw_true = 0.2 * np.sin(0.03 * 59)
    assert abs(est.yaw - yaw_true) < np.deg2rad(0.5)
    # body-frame twist: about 0.8 m/s forward at 10 Hz
    assert est.linear_velocity[0] == pytest.approx(0.8 * np.cos(0.0), abs=0.15)
    assert odo.distance == pytest.approx(np.linalg.norm(path_pose(59)[:2, 3] - start[:2, 3]), rel=0.1)


def test_odometry_covariance_grows_with_distance_and_reset():
    rng = np.random.default_rng(7)
    odo = LidarOdometry(OdometryConfig(initial_pose=[0.0, 0.0, TRUNK_Z, 0.0, 0.0, 0.0]))
    covs = []
    for k in range(15):
        r = odo.register(scan_at(path_pose(k), odo.base_from_lidar, ROOM, rng, n=5000), 0.1 * k)
        covs.append(r.estimate.pose_covariance)
    assert np.all(np.linalg.eigvalsh(covs[-1]) > 0) and np.all(np.linalg.eigvalsh(r.estimate.twist_covariance) > 0)
    assert covs[-1][0, 0] > covs[0][0, 0] and covs[-1][5, 5] > covs[0][5, 5]
    # reset at a given pose: the next scan is registered there, with a fresh covariance
    T = path_pose(30)
    odo.reset([T[0, 3], T[1, 3], T[2, 3], 0.0, 0.0, np.arctan2(T[1, 0], T[0, 0])])
    r = odo.register(scan_at(T, odo.base_from_lidar, ROOM, rng, n=5000), 0.05)  # time may restart
    assert r.ok
    np.testing.assert_allclose(r.estimate.pose, T, atol=1e-9)
    np.testing.assert_allclose(r.estimate.pose_covariance, covs[0])


def test_odometry_with_rotated_lidar_mount():
    """A lidar mounted yawed by 90 deg and pitched: the extrinsic brings its motion back to base_link."""
    rng = np.random.default_rng(8)
    ext = [0.1, 0.02, 0.12, 0.0, 0.1, np.pi / 2]
    odo = LidarOdometry(OdometryConfig(lidar_extrinsic=ext, initial_pose=[0.0, 0.0, TRUNK_Z, 0.0, 0.0, 0.0]))
    for k in range(25):
        T = path_pose(k)
        r = odo.register(scan_at(T, pose_matrix(ext), ROOM, rng, n=5000), 0.1 * k)
    assert np.linalg.norm(r.estimate.pose[:3, 3] - T[:3, 3]) < 0.05
    assert r.estimate.linear_velocity[0] > 0.6  # forward is base x, not lidar x


def test_bad_config_rejected():
    with pytest.raises(ValueError):
        LidarOdometry(OdometryConfig(voxel_size=0.0))
    with pytest.raises(ValueError):
        LidarOdometry(OdometryConfig(initial_pose=[0.0, 1.0]))


# ---------------------------------------------------------------- the simulator's lidar in the corridor world
# Scans of the `sim` lidar (10k rays, 2 cm range noise) carried along a clear 20 m path through the
# `corridor` world, generated here (about 2 s) instead of a stored bag.
@pytest.fixture(scope="module")
def corridor():
    from agile_nav.eval.perception import KinematicLidar, clear_path
    from agile_nav.sim.world import World
    world = World.load("corridor")
    path = clear_path(world, x_range=(1.0, 21.0))
    lidar = KinematicLidar(world, rays=10000)
    scans = [lidar.scan(*p) for p in path]
    return world, path, lidar, scans


def test_corridor_odometry_drift_under_targets_and_bad_scans_survived(corridor):
    world, path, lidar, scans = corridor
    x0, y0, yaw0 = path[0]
    odo = LidarOdometry(OdometryConfig(initial_pose=[x0, y0, lidar.height, 0.0, 0.0, yaw0]))
    rng = np.random.default_rng(9)
    bad = {50: np.zeros((0, 3), np.float32),
           80: np.vstack([np.full((5000, 3), np.nan, np.float32), scans[80][:100]]),
           120: scans[120][:50]}
    skipped = []
    for k, scan in enumerate(scans):
        if k in bad:
            r = odo.register(bad[k], 0.1 * k - 0.05)
            assert not r.ok
            skipped.append(r.reason)
        level = rng.normal(0.0, 0.001, 2)  # an IMU's roll/pitch (truth: level) with its noise
        r = odo.register(scan, 0.1 * k, None, level)
        assert r.ok, r.reason
        if k == 150:
            assert not odo.register(scan, 0.1 * k, None, level).ok  # the same stamp again
    assert len(skipped) == 3
    est = r.estimate
    truth = lidar.base_pose(*path[-1])
    travelled = float(np.sum(np.hypot(*np.diff(path[:, :2], axis=0).T)))
    err_xy = float(np.linalg.norm(est.pose[:2, 3] - truth[:2, 3]))
    err_yaw = abs(float(np.rad2deg(np.arctan2(np.sin(est.yaw - path[-1, 2]), np.cos(est.yaw - path[-1, 2])))))
    print(f"\ncorridor odometry over {travelled:.2f} m: {err_xy:.3f} m ({100 * err_xy / travelled:.2f} %), "
          f"yaw {err_yaw:.3f} deg ({10 * err_yaw / travelled:.3f} deg per 10 m), z {est.pose[2, 3] - truth[2, 3]:+.3f} m")
    assert travelled > 19.0
    assert err_xy < 0.01 * travelled
    assert err_yaw < travelled / 10.0
    # the twist is the path's: 0.1 m per 0.1 s scan, in base_link
    assert est.linear_velocity[0] == pytest.approx(1.0, abs=0.2)


def test_corridor_map_matches_world_map(corridor):
    from agile_nav.eval.perception import map_scores
    world, path, lidar, scans = corridor
    mapper = LocalMapper(MappingConfig(bounds=list(world.bounds)))
    for p, scan in zip(path, scans):
        mapper.integrate(scan, lidar.base_pose(*p))
    truth, origin = world.rasterize(mapper.grid.resolution)
    assert truth.shape == mapper.grid.log_odds.shape and tuple(origin) == mapper.grid.origin_xy
    s = map_scores(mapper.grid.occupied(), mapper.grid.observed, truth)
    print(f"\ncorridor map vs world map: precision {s.precision:.3f} recall {s.recall:.3f} F1 {s.f1:.3f} "
          f"(1-cell tolerance; strict F1 {s.strict_f1:.3f}), {s.map_cells} occupied, {s.truth_cells} true in reach")
    assert s.f1 >= 0.9 and s.truth_cells > 2000
    # the EDF agrees with the world's own EDF in the free space the robot saw
    from agile_nav.gridmap import DistanceField, GridMap
    mine = edf_on_grid(mapper.distance_field(), mapper.grid)
    ref = edf_on_grid(DistanceField.from_gridmap(GridMap(truth.astype(bool), 0.05, origin)), mapper.grid)
    seen = mapper.grid.observed & (ref > 0.2) & (ref < 1.0)
    assert np.median(np.abs(mine[seen] - ref[seen])) < 0.05


def test_removed_obstacle_cleared_within_few_updates(corridor):
    world, path, lidar, _ = corridor
    mapper = LocalMapper(MappingConfig(bounds=list(world.bounds)))
    x, y, yaw = 9.0, 0.3, 0.0  # looking at the cylinder at (11.93, -0.17)
    geom = lidar.obstacle_geom((11.925, -0.165))
    T = lidar.base_pose(x, y, yaw)
    for _ in range(10):
        mapper.integrate(lidar.scan(x, y, yaw), T)
    g = mapper.grid
    cx, cy = lidar.sim.data.geom_xpos[geom][:2]
    rows, cols = np.mgrid[0:g.height, 0:g.width]
    near = np.hypot(g.origin_xy[0] + (cols + 0.5) * g.resolution - cx,
                    g.origin_xy[1] + (rows + 0.5) * g.resolution - cy) < 0.267 + 0.1
    assert g.occupied()[near].sum() > 10
    lidar.remove_geom(geom)
    scans_per_update = 5  # 10 Hz scans, 2 Hz map
    for k in range(1, 31):
        mapper.integrate(lidar.scan(x, y, yaw), T)
        if not g.occupied()[near].any():
            break
    updates = int(np.ceil(k / scans_per_update))
    print(f"\nremoved obstacle cleared after {k} scans = {updates} map updates at 2 Hz")
    assert not g.occupied()[near].any() and updates <= 3
    assert g.observed[near].mean() > 0.5  # seen free, not just forgotten


def test_config_files_load_strictly_into_the_node_configs():
    """config/odometry.yaml and config/mapping.yaml hold only the nodes' parameters (no typos), and they
    load into the configs (test/ground/test_parameters.py checks that they restate no default)."""
    from agile_nav.nodes.mapping_node import MappingNodeConfig
    from agile_nav.nodes.odometry_node import OdometryNodeConfig
    from agile_nav.params import config_path, flatten, from_dict, read_ros_params
    for node, classes in (("odometry", (OdometryNodeConfig, OdometryConfig)),
                          ("mapping", (MappingNodeConfig, MappingConfig))):
        values = flatten(read_ros_params(config_path(node), node))
        names = {f for cls in classes for f in cls.__dataclass_fields__} | {"use_sim_time"}
        assert set(values) <= names, node
        for cls in classes:
            from_dict(cls, {k: v for k, v in values.items() if k in cls.__dataclass_fields__})
    LidarOdometry(from_dict(OdometryConfig, {k: v for k, v in read_ros_params(config_path("odometry"), "odometry").items()
                                             if k in OdometryConfig.__dataclass_fields__}))


def test_pose_buffer_interpolates_waits_and_explains():
    from agile_nav.perception.pose_buffer import WAIT, PoseBuffer
    buf = PoseBuffer(horizon=2.0, max_gap=0.5)
    assert buf.lookup(1.0).status == WAIT
    buf.add(1.0, base_pose(0.0, 0.0, 0.0))
    buf.add(1.2, base_pose(0.2, 0.1, 0.4))
    mid = buf.lookup(1.1).pose
    np.testing.assert_allclose(mid[:3, 3], [0.1, 0.05, TRUNK_Z], atol=1e-12)
    assert np.arctan2(mid[1, 0], mid[0, 0]) == pytest.approx(0.2)
    np.testing.assert_allclose(buf.lookup(1.2).pose, base_pose(0.2, 0.1, 0.4))
    assert buf.lookup(1.3).status == WAIT  # odometry of that time not here yet
    assert "older" in buf.lookup(0.5).status
    buf.add(2.0, base_pose(1.0, 0.0, 0.0))
    assert "gap" in buf.lookup(1.5).status
    assert buf.nearest(2.03, max_dt=0.05) is not None and buf.nearest(2.2, max_dt=0.05) is None
    buf.add(0.1, base_pose(5.0, 0.0, 0.0))  # time went back (a sim reset): history restarts
    assert len(buf) == 1 and buf.latest_time == 0.1
    assert not buf.add(0.2, np.full((4, 4), np.nan))


def test_timed_scan_of_a_turning_robot_is_placed_point_by_point():
    """A scan fired over 0.1 s while the robot turns at 2 rad/s: with each point at its own time's
    pose the walls stay sharp; with one pose for the whole scan they smear."""
    rng = np.random.default_rng(10)
    ext = pose_matrix(OdometryConfig().lidar_extrinsic)
    pose_at = lambda t: base_pose(5.0, 0.0, 2.0 * t)  # noqa: E731
    chunks, times = [], []
    for k in range(10):
        t = 0.01 * k + 0.005
        chunks.append(scan_at(pose_at(t), ext, ROOM, rng, n=1000, noise=0.005))
        times.append(np.full(len(chunks[-1]), t))
    pts, times = np.vstack(chunks), np.concatenate(times)

    def precision(m: LocalMapper) -> float:
        g = m.grid
        rows, cols = np.nonzero(g.occupied())
        x = g.origin_xy[0] + (cols + 0.5) * g.resolution
        y = g.origin_xy[1] + (rows + 0.5) * g.resolution
        tol = g.resolution * 1.5
        near = np.zeros(len(x), bool)
        for b in ROOM:
            near |= (x > b[0] - tol) & (x < b[3] + tol) & (y > b[1] - tol) & (y < b[4] + tol)
        return float(near.mean())

    timed = LocalMapper(MappingConfig(bounds=[-2.0, -4.0, 22.0, 4.0]))
    assert timed.integrate_timed(pts, times, pose_at) is not None
    single = LocalMapper(MappingConfig(bounds=[-2.0, -4.0, 22.0, 4.0]))
    single.integrate(pts, pose_at(0.0))
    assert timed.grid.occupied().sum() > 300
    print(f"\nturning scan: {precision(timed):.3f} of occupied cells on a wall with per-point poses, "
          f"{precision(single):.3f} with one pose")
    assert precision(timed) > 0.97 and precision(single) < 0.8
    # a pose the odometry cannot give: no update at all
    assert timed.integrate_timed(pts, times, lambda t: None) is None


def streamed_flight_errors(deskew: bool) -> tuple[float, float, float]:
    """Odometry on the sim's streamed scans (each ray fired at its own time, as the sim node publishes
    them) of a trunk flying at 1 m/s while turning at 0.5 rad/s (zero gravity, so the motion is exact).
    Returns the translation (m) and yaw (deg) error of the motion between the 9th and the last estimate,
    and the final yaw rate."""
    import mujoco

    from agile_nav.geometry import rpy_from_quat, yaw_from_quat
    from agile_nav.robot import model as robot
    from agile_nav.sim.simulator import SimConfig, Simulator
    from agile_nav.sim.world import World
    sim = Simulator(SimConfig(lidar_stream=True, command_timeout=0.0), World.load("corridor"))
    m, d = sim.model, sim.data
    m.opt.gravity[:] = 0.0
    qa, va = m.jnt_qposadr[m.joint(robot.FREE_JOINT).id], m.jnt_dofadr[m.joint(robot.FREE_JOINT).id]
    sim.reset((1.5, 0.0, 0.0))
    d.qpos[qa + 2] += 0.03  # feet off the floor
    d.qvel[va:va + 3] = (1.0, 0.0, 0.0)
    d.qvel[va + 5] = 0.5
    mujoco.mj_forward(m, d)
    odo = LidarOdometry(OdometryConfig(deskew=deskew, initial_pose=[1.5, 0.0, float(d.qpos[qa + 2]), 0.0, 0.0, 0.0]))
    truth, est = {}, []
    while sim.time < 2.5:
        sim.step()
        bs = sim.base_state()
        truth[round(sim.time, 3)] = (bs.pos[0], bs.pos[1], yaw_from_quat(*bs.quat))
        scan = sim.pop_scan()
        if scan is not None:
            r = odo.register(scan.points, scan.stamp, scan.times, rpy_from_quat(*bs.quat)[:2])
            end = scan.stamp + float(scan.times.max())
            assert r.ok and r.estimate.stamp == pytest.approx(end if deskew else scan.stamp)
            est.append(r.estimate)
    assert not sim.collisions and len(est) >= 24
    a, b = est[8], est[-1]  # after the start-up: the constant-velocity model starts from rest
    shift = 0.0 if deskew else 0.05  # without deskew the pose is about the scan's middle
    ta, tb = truth[round(a.stamp + shift, 3)], truth[round(b.stamp + shift, 3)]
    rel = np.linalg.inv(a.pose) @ b.pose
    c, s = np.cos(ta[2]), np.sin(ta[2])
    rel_true = np.array([c * (tb[0] - ta[0]) + s * (tb[1] - ta[1]), -s * (tb[0] - ta[0]) + c * (tb[1] - ta[1])])
    dyaw = np.arctan2(rel[1, 0], rel[0, 0]) - (tb[2] - ta[2])
    return float(np.linalg.norm(rel[:2, 3] - rel_true)), float(np.rad2deg(dyaw)), float(b.angular_velocity[2])


def test_deskew_of_streamed_scans_of_a_turning_robot():
    """Deskewed estimates are stamped at the scans' ends and follow the true motion; without deskew the
    same flight is several times worse."""
    on_xy, on_yaw, on_rate = streamed_flight_errors(True)
    off_xy, off_yaw, _ = streamed_flight_errors(False)
    print(f"\nstreamed turning scans over 1.6 m: deskew {on_xy:.3f} m / {on_yaw:.2f} deg, "
          f"no deskew {off_xy:.3f} m / {off_yaw:.2f} deg")
    assert on_xy < 0.05 and abs(on_yaw) < 0.5 and on_rate == pytest.approx(0.5, abs=0.05)
    assert off_xy > 2 * on_xy


# ---------------------------------------------------------------- standing still; replaying a recorded mission
IMU_RATE = 250.0


def imu_samples(t0: float, t1: float, walking: bool, rng) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """IMU rates between t0 and t1 like the sim's: standing, noise only (gyro 0.005 rad/s, accel 0.05 m/s^2);
    walking, the trot's footfalls (gyro ~0.5 rad/s, specific force swinging by ~3 m/s^2)."""
    t = np.arange(t0, t1, 1.0 / IMU_RATE)
    gyro = rng.normal(0.0, 0.005, (len(t), 3))
    accel = np.tile([0.0, 0.0, 9.81], (len(t), 1)) + rng.normal(0.0, 0.05, (len(t), 3))
    if walking:
        gyro += 0.5 * np.sin(2 * np.pi * 2.5 * t)[:, None]
        accel[:, 2] += 3.0 * np.sin(2 * np.pi * 2.5 * t)
    return t, gyro, accel


def test_standing_still_holds_the_pose_until_the_imu_says_walking_or_after_a_gap():
    from agile_nav.perception.odometry import standing_still
    rng = np.random.default_rng(11)
    cfg = OdometryConfig(initial_pose=[0.0, 0.0, TRUNK_Z, 0.0, 0.0, 0.0])
    _, gyro, accel = imu_samples(0.0, 0.1, False, rng)
    assert standing_still(gyro, accel, cfg)
    assert not standing_still(*imu_samples(0.0, 0.1, True, rng)[1:], cfg)
    assert not standing_still(gyro[:3], accel[:3], cfg)  # too few samples to tell
    assert not standing_still(gyro, accel, OdometryConfig(still_gyro_max=0.0))  # disabled
    odo = LidarOdometry(cfg)
    T = path_pose(0)
    poses, t = [], 0.0
    for k in range(6):  # standing: the first scan is registered, the next ones hold its pose
        r = odo.register(scan_at(T, odo.base_from_lidar, ROOM, rng, n=5000), t, imu=imu_samples(t - 0.5, t, False, rng))
        assert r.ok, r.reason
        poses.append(r.estimate.pose)
        t += 0.1
    assert odo.held == 5 and r.estimate.tracking.reason.startswith("standing still")
    assert all(np.array_equal(p, poses[0]) for p in poses) and np.all(r.estimate.linear_velocity == 0)
    # walking rates: the scan is registered (and finds the 0.08 m the robot went)
    r = odo.register(scan_at(path_pose(1), odo.base_from_lidar, ROOM, rng, n=5000), t,
                     imu=imu_samples(t - 0.1, t, True, rng))
    assert odo.held == 5 and np.linalg.norm(r.estimate.pose[:2, 3] - path_pose(1)[:2, 3]) < 0.03
    # after a gap in the scans the robot may have moved unseen: registered, whatever the IMU says now
    t += 1.0
    r = odo.register(scan_at(path_pose(3), odo.base_from_lidar, ROOM, rng, n=5000), t,
                     imu=imu_samples(t - 0.1, t, False, rng))
    assert odo.held == 5 and np.linalg.norm(r.estimate.pose[:2, 3] - path_pose(3)[:2, 3]) < 0.03


def synthetic_bag(rng, standing: int = 8, walking: int = 22):
    """An OdometryBag of a robot standing `standing` scans, then walking path_pose through ROOM at 10 Hz,
    its IMU at 250 Hz and ground truth at 500 Hz; /odom is the ground truth shifted by 0.1 m in x."""
    from agile_nav.eval.perception import OdometryBag
    base_from_lidar = pose_matrix(OdometryConfig().lidar_extrinsic)

    def truth(t):  # standing at path_pose(0), then 0.1 s per path step
        return path_pose(max(0.0, t - 0.1 * standing) * 10.0)

    stamps = 0.1 * np.arange(standing + walking)
    scans = [scan_at(truth(t), base_from_lidar, ROOM, rng, n=5000) for t in stamps]
    parts = [imu_samples(t - 0.1, t, t > 0.1 * standing, rng) for t in stamps]
    imu_t, gyro, accel = (np.concatenate([p[i] for p in parts]) for i in range(3))
    gt_t = np.arange(0.0, stamps[-1] + 0.05, 0.002)
    gt = np.array([truth(t) for t in gt_t])
    odom = gt[::50].copy()
    odom[:, 0, 3] += 0.1
    recv = lambda t: np.round(np.asarray(t) * 1e9).astype(np.int64)  # noqa: E731  (received as stamped)
    return OdometryBag("synthetic", stamps, recv(stamps), scans, [None] * len(scans), imu_t, recv(imu_t),
                       np.tile([1.0, 0.0, 0.0, 0.0], (len(imu_t), 1)), gyro, accel, gt_t, gt, gt_t[::50], odom)


def test_replay_of_a_recorded_mission_scored_against_ground_truth():
    from agile_nav.eval.perception import odometry_errors, replay_odometry, trajectory_gap
    rng = np.random.default_rng(12)
    bag = synthetic_bag(rng)
    start = bag.initial_pose()  # the /odom at the first scan: here the truth + 0.1 m
    np.testing.assert_allclose(start[:3], [0.1, 0.0, TRUNK_Z], atol=1e-9)
    r = replay_odometry(bag, OdometryConfig(initial_pose=[0.0, 0.0, TRUNK_Z, 0.0, 0.0, 0.0]))
    # standing at 0-0.8 s (it leaves after the 0.8 s scan): all but the first of those 9 scans held
    assert len(r.stamp) == 30 and r.skipped == 0 and r.held == 8
    e = odometry_errors(bag, r.stamp, r.pose)
    walked = np.sum(np.linalg.norm(np.diff([path_pose(k)[:2, 3] for k in np.arange(0, 21.01, 0.05)], axis=0), axis=1))
    assert e["walked"] == pytest.approx(walked, rel=0.02)
    assert e["max"] < 0.05 and e["drift_pct"] == pytest.approx(100 * e["final"] / e["walked"])
    assert np.isnan(e["at"][10.0]) and e["at"][1.0] < 0.05  # the walk is 1.7 m long
    assert np.all(np.diff(e["walked_at"]) >= 0) and e["walked_at"][7] == 0.0  # standing: nothing walked yet
    # scored against a trajectory 0.1 m off: the error is that offset; the gap to it too
    off = r.pose.copy()
    off[:, 1, 3] += 0.1
    assert odometry_errors(bag, r.stamp, off)["final"] == pytest.approx(np.hypot(0.1, e["final"]), abs=0.05)
    gap = trajectory_gap(bag.odom_t, bag.odom_pose, bag.gt_t, bag.gt_pose)
    np.testing.assert_allclose(gap, 0.1, atol=1e-9)
    # left to itself the replay starts where the node's /odom did
    r2 = replay_odometry(bag)
    np.testing.assert_allclose(r2.pose[0][:3, 3], [0.1, 0.0, TRUNK_Z], atol=1e-9)
