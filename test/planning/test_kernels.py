"""The compiled search kernels answer exactly what the numpy reference code answers, and the shortcut
pass of the search keeps its promises (same curve when split, lower cost, collision-free)."""
import math

import numpy as np
import pytest

from agile_nav.planning import kernels, obvp
from agile_nav.planning.footprint import Footprint
from agile_nav.gridmap import DistanceField, GridMap
from agile_nav.planning.search import KinodynamicSearch, SearchConfig, connect, split_segments
from agile_nav.planning.trajectory import PiecewisePolynomial

RES = 0.05


def cluttered(seed=0, w=8.0, h=6.0):
    rng = np.random.default_rng(seed)
    ny, nx = int(h / RES), int(w / RES)
    yy, xx = np.mgrid[0:ny, 0:nx]
    occ = np.zeros((ny, nx), bool)
    for _ in range(12):
        c, r = rng.uniform([0, 0], [w, h]), rng.uniform(0.1, 0.5)
        occ |= np.hypot((xx + 0.5) * RES - c[0], (yy + 0.5) * RES - c[1]) < r
    return GridMap(occ, RES, (-1.0, -2.0))


@pytest.fixture(scope="module")
def field():
    gm = cluttered()
    fp = Footprint.from_rectangle()
    edf = DistanceField.from_gridmap(gm)
    return gm, edf, fp, kernels.EdfTables(edf, fp)


def test_pose_check_matches_footprint_everywhere(field):
    gm, edf, fp, tab = field
    rng = np.random.default_rng(1)
    x0, y0, x1, y1 = gm.bounds
    # inside, on the border and well outside the map, plus non-finite poses
    poses = np.column_stack([rng.uniform(x0 - 1, x1 + 1, 4000), rng.uniform(y0 - 1, y1 + 1, 4000),
                             rng.uniform(-4, 4, 4000)])
    poses[:5] = [[np.nan, 0, 0], [0, np.inf, 0], [-np.inf, 0, 0], [0, 0, np.nan], [1e30, -1e30, 0]]
    got = np.array([kernels.poses_free(p[None], tab.values, tab.lower_pad, tab.scalars, tab.ints, tab.circles,
                                       tab.need, tab.outer_need) for p in poses])
    with np.errstate(invalid="ignore"):  # 1e30 overflows the index cast, which lands on the off-map ring
        expected = np.array([fp.all_free_poses(edf, p[None]) for p in poses])
    np.testing.assert_array_equal(got, expected)
    # a pose with a NaN or an infinity, or far off the map, is never free; nor is a batch holding one
    assert not got[:5].any()
    roomy = poses[5:][expected[5:] & (edf.distance(poses[5:, :2]) > 0.6)][:3]  # free at any yaw
    assert len(roomy) == 3 and fp.all_free_poses(edf, roomy)
    assert not fp.all_free_poses(edf, np.vstack([roomy, roomy[:1] * [1, 1, np.nan]]))
    assert 0.2 < expected.mean() < 0.9  # both answers occur often


def test_edge_check_matches_sampled_footprint(field):
    gm, edf, fp, tab = field
    rng = np.random.default_rng(2)
    x0, y0, x1, y1 = gm.bounds
    agree = free = 0
    for _ in range(400):
        p0 = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1), rng.uniform(-3, 3)])
        p1 = p0 + np.array([*rng.uniform(-1.5, 1.5, 2), rng.uniform(-1, 1)])
        v0 = rng.uniform(-1, 1, 3)
        T = float(rng.uniform(0.2, 1.5))
        c = obvp.free_end_coeffs(p0, v0, p1[None], np.array([T]))[0]
        want = fp.all_free_poses(edf, obvp.sample_edge(c, T, 0.01))
        got = kernels.edge_free(c, T, 0.01, tab.values, tab.lower_pad, tab.scalars, tab.ints, tab.circles,
                                tab.need, tab.outer_need, tab.outer_need)
        agree += want == got
        free += want
    assert agree == 400 and 40 < free < 360


def test_connect_matches_numpy_reference():
    rng = np.random.default_rng(3)
    for last in (False, True):
        for goal_yaw in (None, 2.5):
            p, v = np.array([0.3, -0.2, 3.0]), np.array([0.4, -0.1, 0.2])
            targets = rng.uniform(-1.2, 1.2, (28, 2))
            targets[3] = p[:2]  # a target on top of the parent keeps its yaw
            want = connect(p, v, targets, 1 / 1.2, 1 / 1.2, last_is_goal=last, goal_yaw=goal_yaw)
            got = kernels.connect_edges(p, v, targets, 1 / 1.2, 1 / 1.2, last, goal_yaw)
            for a, b in zip(got, want):
                np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)


def test_split_segments_keeps_the_curve():
    rng = np.random.default_rng(4)
    coeffs, durations = rng.normal(size=(3, 4, 3)), np.array([0.4, 2.5, 1.1])
    pieces, piece_t = split_segments(coeffs, durations, 1.0)
    assert len(piece_t) == 1 + 3 + 2 and piece_t.max() <= 1.0 + 1e-12
    a, b = PiecewisePolynomial(durations, coeffs), PiecewisePolynomial(piece_t, pieces)
    t = np.linspace(0, a.duration, 777)
    for k in range(3):
        np.testing.assert_allclose(b.evaluate(t, k), a.evaluate(t, k), atol=1e-9)


def test_shortcut_lowers_cost_and_stays_free():
    gm = cluttered(seed=5, w=14.0, h=8.0)
    fp = Footprint.from_rectangle()
    start, goal = (0.0, -1.0, 0.0), (12.0, 5.0, 1.0)
    plain = KinodynamicSearch.from_gridmap(gm, fp, SearchConfig(search_shortcut=False)).plan(start, goal)
    ks = KinodynamicSearch.from_gridmap(gm, fp, SearchConfig(search_shortcut=True))
    short = ks.plan(start, goal)
    assert plain.ok and short.ok
    assert short.stats["search_path_cost"] == pytest.approx(plain.stats["path_cost"])
    assert short.stats["path_cost"] < plain.stats["path_cost"]
    assert short.trajectory.duration < plain.trajectory.duration
    traj = short.trajectory
    assert traj.durations.max() <= max(ks._piece_time(), plain.trajectory.durations.max()) + 1e-9
    p, _, _ = traj.sample(traj.uniform_times(0.01))
    assert fp.clearance(ks.edf, p[:, 0], p[:, 1], p[:, 2]).min() > 0
    # C1 at every knot, ends at rest with the goal yaw
    t = traj.knot_times[1:-1]
    for k in (0, 1):
        np.testing.assert_allclose(traj.evaluate(t - 1e-9, k), traj.evaluate(t + 1e-9, k), atol=1e-6)
    np.testing.assert_allclose(short.velocities[-1], 0.0, atol=1e-9)
    assert math.isclose(short.waypoints[-1, 2] % (2 * math.pi), 1.0, abs_tol=1e-9)
