"""OBVP edges (Eq. 1), the yaw-aware cost (Eq. 2, Fig. 3) and the kinodynamic LazyPRM* search."""
import numpy as np
import pytest

from agile_nav.geometry import angle_diff
from agile_nav.planning import obvp
from agile_nav.planning.footprint import Footprint
from agile_nav.gridmap import GridMap
from agile_nav.planning.roadmap import Roadmap, neighbour_offsets
from agile_nav.planning.search import KinodynamicSearch, Reason, SearchConfig, path_cost

RES = 0.05


def random_map(seed, size=(12.0, 8.0), n_obstacles=14):
    """Seeded boxes and discs, keeping 1 m around the start (1, 1) and the goal (size - 1)."""
    rng = np.random.default_rng(seed)
    w, h = int(size[0] / RES), int(size[1] / RES)
    yy, xx = np.mgrid[0:h, 0:w]
    cx, cy = (xx + 0.5) * RES, (yy + 0.5) * RES
    occ = np.zeros((h, w), bool)
    start, goal = np.array([1.0, 1.0]), np.array([size[0] - 1.0, size[1] - 1.0])
    placed = 0
    while placed < n_obstacles:
        c = rng.uniform([1.5, 0.5], [size[0] - 1.5, size[1] - 0.5])
        if min(np.hypot(*(c - start)), np.hypot(*(c - goal))) < 1.8:
            continue
        if rng.random() < 0.5:
            r = rng.uniform(0.2, 0.5)
            occ |= np.hypot(cx - c[0], cy - c[1]) < r
        else:
            sx, sy = rng.uniform(0.3, 1.2, 2)
            occ |= (np.abs(cx - c[0]) < sx / 2) & (np.abs(cy - c[1]) < sy / 2)
        placed += 1
    return GridMap(occ, RES, (0.0, 0.0)), (*start, 0.0), (*goal, 0.0)


def searcher(gm, **cfg):
    return KinodynamicSearch.from_gridmap(gm, Footprint.from_rectangle(), SearchConfig(**cfg))


def dense_clearance(ks, traj, dt=0.01):
    p, _, _ = traj.sample(traj.uniform_times(dt))
    return ks.footprint.clearance(ks.edf, p[:, 0], p[:, 1], p[:, 2])


# ---- OBVP -----------------------------------------------------------------------------------------
def test_obvp_free_end_boundary_conditions_and_energy():
    rng = np.random.default_rng(0)
    n = 50
    p0, v0, p1 = rng.normal(size=(n, 3)), rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    T = rng.uniform(0.2, 3.0, n)
    c = obvp.free_end_coeffs(p0, v0, p1, T)
    alpha = obvp.free_end_alpha(p0, v0, p1, T)
    np.testing.assert_allclose(alpha, -3 * (p1 - p0 - v0 * T[:, None]) / T[:, None] ** 3)
    pe, ve = obvp.end_state(c, T)
    np.testing.assert_allclose(c[:, 0], p0)
    np.testing.assert_allclose(c[:, 1], v0)
    np.testing.assert_allclose(pe, p1, atol=1e-9)
    np.testing.assert_allclose(ve, 1.5 * (p1 - p0) / T[:, None] - 0.5 * v0, atol=1e-9)
    a_end = 2 * c[:, 2] + 6 * c[:, 3] * T[:, None]
    np.testing.assert_allclose(a_end, 0.0, atol=1e-9)  # free final velocity: u(T) = 0
    # J = sum_mu alpha^2 T^3 / 3 = the numerical integral of |a|^2
    closed_form = (alpha ** 2).sum(axis=1) * T ** 3 / 3
    np.testing.assert_allclose(obvp.energy(c, T), closed_form, rtol=1e-10)
    for i in range(5):
        t = np.linspace(0, T[i], 20001)
        a = 2 * c[i, 2] + 6 * c[i, 3] * t[:, None]
        np.testing.assert_allclose(np.trapezoid((a ** 2).sum(axis=1), t), closed_form[i], rtol=1e-6)


def test_obvp_free_end_is_the_minimum_over_final_velocities():
    rng = np.random.default_rng(1)
    p0, v0, p1, T = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3), 1.3
    best = obvp.energy(obvp.free_end_coeffs(p0[None], v0[None], p1[None], np.array([T])), np.array([T]))[0]
    v_free = obvp.end_state(obvp.free_end_coeffs(p0[None], v0[None], p1[None], np.array([T])), np.array([T]))[1][0]
    for dv in rng.normal(scale=0.5, size=(20, 3)):
        c = obvp.fixed_end_coeffs(p0, v0, p1, v_free + dv, T)
        assert obvp.energy(c[None], np.array([T]))[0] > best
    # the search's single-edge builder is the same OBVP
    from agile_nav.planning.search import edge_coeffs
    np.testing.assert_allclose(edge_coeffs(p0, v0, p1, T), obvp.free_end_coeffs(p0[None], v0[None], p1[None], np.array([T]))[0])
    np.testing.assert_allclose(edge_coeffs(p0, v0, p1, T, at_rest=True), obvp.fixed_end_coeffs(p0, v0, p1, np.zeros(3), T))
    # the fixed-end (Hermite) edge meets its end velocity
    c = obvp.fixed_end_coeffs(p0, v0, p1, np.zeros(3), T)
    pe, ve = obvp.end_state(c[None], np.array([T]))
    np.testing.assert_allclose(pe[0], p1, atol=1e-12)
    np.testing.assert_allclose(ve[0], 0.0, atol=1e-12)


def test_reference_duration_and_arc_length():
    T = obvp.reference_duration(np.array([1.2, 0.1]), np.array([0.1, -2.4]), 1.2, 1.2)
    np.testing.assert_allclose(T, [1.0, 2.0])
    # a straight edge from rest: arc length = chord
    c = obvp.free_end_coeffs(np.zeros(3), np.zeros(3), np.array([[3.0, 4.0, 0.0]]), np.array([2.0]))
    np.testing.assert_allclose(obvp.xy_arc_length(c, np.array([2.0])), 5.0, rtol=1e-9)
    # a curved edge is longer than its chord and matches a dense polyline
    c = obvp.free_end_coeffs(np.zeros(3), np.array([0.0, 2.0, 0.0]), np.array([[2.0, 0.0, 0.0]]), np.array([1.5]))
    p = obvp.sample_edge(c[0], 1.5, 1e-4)
    poly = np.hypot(*np.diff(p[:, :2], axis=0).T).sum()
    np.testing.assert_allclose(obvp.xy_arc_length(c, np.array([1.5]))[0], poly, rtol=1e-3)
    # the coefficient-free form used by the search agrees
    rng = np.random.default_rng(2)
    dp, v0, T = rng.normal(size=(30, 2)), rng.normal(size=2), rng.uniform(0.3, 2.0, 30)
    c = obvp.free_end_coeffs(np.zeros(3), np.append(v0, 0.0), np.column_stack([dp, np.zeros(30)]), T)
    np.testing.assert_allclose(obvp.free_end_xy_arc_length(dp, v0, T), obvp.xy_arc_length(c, T), rtol=1e-12)


# ---- Eq. 2 / Fig. 3 ---------------------------------------------------------------------------------
def test_fig3_yaw_cost_ordering():
    """(a) and (b): same translation (3 unit edges), (b) turns less; (b) and (c): the same total turn,
    spread over more edges in (c). The quadratic yaw cost ranks a > b > c."""
    def polyline(headings_deg, step):
        pts, p = [], np.zeros(2)
        for hd in headings_deg:
            p = p + step * np.array([np.cos(np.radians(hd)), np.sin(np.radians(hd))])
            pts.append(p.copy())
        return pts

    cfg = SearchConfig()
    a = polyline([0, 90, 0], 1.0)
    b = polyline([0, 45, 0], 1.0)
    c = polyline([0, 22.5, 45, 22.5, 0, 0], 0.5)
    costs = {}
    for name, pts in (("a", a), ("b", b), ("c", c)):
        goal = (*pts[-1], 0.0)
        costs[name] = path_cost((0.0, 0.0, 0.0), pts[:-1], goal, cfg)
    # total absolute turn: a 180 deg, b and c 90 deg
    assert costs["a"]["yaw"] > costs["b"]["yaw"] > costs["c"]["yaw"] > 0
    np.testing.assert_allclose(costs["b"]["yaw"], cfg.search_lambda_yaw * 2 * (np.pi / 4) ** 2)
    np.testing.assert_allclose(costs["c"]["yaw"], cfg.search_lambda_yaw * 4 * (np.pi / 8) ** 2)
    # with the curved OBVP edges the sharper turns also lengthen (a), so it ranks last overall too
    assert costs["a"]["total"] > costs["b"]["total"]
    assert costs["a"]["length"] > costs["b"]["length"]


# ---- roadmap ----------------------------------------------------------------------------------------
def test_roadmap_perturbed_grid_seeded_and_window_stable():
    rm = Roadmap((0.0, 0.0, 12.0, 8.0), 0.4, 0.2, seed=1)
    assert (rm.nx, rm.ny) == (30, 20)
    centres = np.stack(np.meshgrid((np.arange(30) + 0.5) * 0.4, (np.arange(20) + 0.5) * 0.4), axis=-1)
    jitter = rm.xy - centres
    assert np.abs(jitter).max() <= 0.2 + 1e-12 and jitter.std() > 0.08  # uniform in [-0.2, 0.2]
    np.testing.assert_array_equal(rm.xy, Roadmap((0.0, 0.0, 12.0, 8.0), 0.4, 0.2, seed=1).xy)
    assert not np.allclose(rm.xy, Roadmap((0.0, 0.0, 12.0, 8.0), 0.4, 0.2, seed=2).xy)
    # a window shifted by whole cells sees the same states where it overlaps the first
    moved = Roadmap((2.0, 1.2, 14.0, 9.2), 0.4, 0.2, seed=1)
    np.testing.assert_allclose(moved.xy[:-3, :-5], rm.xy[3:, 5:])
    off = neighbour_offsets(3)
    assert len(off) == 28 and np.all((off ** 2).sum(axis=1) <= 9) and not np.any(np.all(off == 0, axis=1))


# ---- search -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", range(8))
def test_search_paths_are_collision_free_and_consistent(seed):
    gm, start, goal = random_map(seed)
    ks = searcher(gm)
    for yaw in (True, False):
        res = ks.plan(start, goal, yaw=yaw)
        assert res.ok, (seed, yaw, res.reason, res.stats)
        traj = res.trajectory
        assert traj.order == 3
        # the footprint sampled every 0.01 s never touches an obstacle; the margin holds up to the
        # motion between the search's own samples (< 0.01 s * 1.5 m/s * sqrt 2)
        clear = dense_clearance(ks, traj)
        assert clear.min() > 0 and clear.min() >= ks.footprint.margin - 0.02, (seed, yaw, clear.min())
        np.testing.assert_allclose(res.waypoints[0, :2], start[:2], atol=1e-12)
        np.testing.assert_allclose(res.waypoints[-1, :2], goal[:2], atol=1e-9)
        np.testing.assert_allclose(res.velocities[-1], 0.0, atol=1e-9)  # ends at rest
        np.testing.assert_allclose(res.velocities[0], 0.0, atol=1e-12)
        assert np.all(np.diff(res.times) > 0) and res.times[-1] == pytest.approx(traj.duration)
        p, v, _ = traj.sample(res.times)
        np.testing.assert_allclose(p, res.waypoints, atol=1e-9)
        np.testing.assert_allclose(v, res.velocities, atol=1e-9)
        st = res.stats
        assert st["edges_checked"] < st["edges_generated"]  # lazy: most candidate edges are never checked
        assert st["expanded"] <= st["iterations"] <= SearchConfig().search_max_iterations
        if yaw:
            assert abs(angle_diff(res.waypoints[-1, 2], goal[2])) < 1e-9
            assert abs(angle_diff(res.waypoints[0, 2], start[2])) < 1e-12
        else:  # yaw follows the direction of travel wherever the robot moves
            t = traj.uniform_times(0.01)
            p, v, _ = traj.sample(t)
            moving = np.hypot(v[:, 0], v[:, 1]) > 0.2
            err = np.abs(angle_diff(p[moving, 2], np.arctan2(v[moving, 1], v[moving, 0])))
            assert np.median(err) < 0.02 and err.max() < 0.3


def test_search_is_repeatable_for_a_seed():
    gm, start, goal = random_map(5)
    r1 = searcher(gm, search_seed=3).plan(start, goal)
    r2 = searcher(gm, search_seed=3).plan(start, goal)
    r3 = searcher(gm, search_seed=4).plan(start, goal)
    assert r1.ok and r2.ok and r3.ok
    np.testing.assert_array_equal(r1.waypoints, r2.waypoints)
    np.testing.assert_array_equal(r1.trajectory.coeffs, r2.trajectory.coeffs)
    assert r1.stats["expanded"] == r2.stats["expanded"]
    assert r1.waypoints.shape != r3.waypoints.shape or not np.allclose(r1.waypoints, r3.waypoints)


def test_start_velocity_is_kept():
    gm, start, goal = random_map(6)
    res = searcher(gm).plan(start, goal, start_velocity=(0.5, 0.3, 0.2))
    assert res.ok
    np.testing.assert_allclose(res.trajectory.evaluate([0.0], 1)[0], [0.5, 0.3, 0.2], atol=1e-12)


def open_map(w=10.0, h=6.0):
    return GridMap(np.zeros((int(h / RES), int(w / RES)), bool), RES, (0.0, 0.0))


def test_failure_reasons():
    gm = open_map()
    gm.occupied[40:80, 60:100] = True  # block x 3..5, y 2..4
    ks = searcher(gm)
    cases = {
        Reason.START_IN_COLLISION: ((4.0, 3.0, 0.0), (8.0, 3.0, 0.0)),
        Reason.GOAL_IN_COLLISION: ((1.0, 1.0, 0.0), (4.0, 3.0, 0.0)),  # 1 m deep: nothing safe within 0.5 m
        Reason.GOAL_OUTSIDE_MAP: ((1.0, 1.0, 0.0), (12.0, 3.0, 0.0)),
        Reason.START_OUTSIDE_MAP: ((-1.0, 1.0, 0.0), (8.0, 3.0, 0.0)),
        Reason.INVALID_INPUT: ((1.0, np.nan, 0.0), (8.0, 3.0, 0.0)),
    }
    for reason, (s, g) in cases.items():
        res = ks.plan(s, g)
        assert not res.ok and res.reason == reason, (reason, res.reason, res.stats)
        assert res.trajectory is None and len(res.waypoints) == 0 and res.stats["message"]
    assert ks.plan((1.0, 1.0, 0.0), (8.0, 3.0, np.inf)).reason == Reason.INVALID_INPUT
    assert ks.plan((1.0, 1.0, 0.0), (8.0, 3.0, 0.0), start_velocity=(np.nan, 0, 0)).reason == Reason.INVALID_INPUT
    assert ks.plan((1.0, 1.0), (8.0, 3.0, 0.0)).reason == Reason.INVALID_INPUT


def test_unreachable_and_iteration_limit():
    gm = open_map()
    yy, xx = np.mgrid[0:gm.shape[0], 0:gm.shape[1]]
    ring = np.abs(np.hypot((xx + 0.5) * RES - 7.5, (yy + 0.5) * RES - 3.0) - 1.5) < 0.1
    gm.occupied |= ring  # the goal sits inside a closed ring wall
    res = searcher(gm).plan((1.0, 3.0, 0.0), (7.5, 3.0, 0.0))
    assert not res.ok and res.reason == Reason.UNREACHABLE and res.stats["stage"] == "precheck"
    # Alg. 1 alone (no precheck, no guided stage) exhausts the roadmap and still reports its tree
    res = searcher(gm, search_precheck=False, search_complete=False).plan((1.0, 3.0, 0.0), (7.5, 3.0, 0.0))
    assert not res.ok and res.reason == Reason.UNREACHABLE
    assert res.tree is not None and len(res.tree) > 0  # the explored tree is still reported
    res = searcher(open_map(), search_max_iterations=3, search_complete=False).plan((1.0, 1.0, 0.0), (9.0, 5.0, 0.0))
    assert not res.ok and res.reason == Reason.ITERATION_LIMIT


def test_goal_in_margin_moves_to_a_safe_state():
    gm = open_map()
    gm.occupied[:, 160:] = True  # wall from x = 8
    ks = searcher(gm)
    goal = (7.75, 3.0, 0.0)  # footprint nose reaches 8.09: in the wall
    assert not ks.footprint.is_free(ks.edf, *goal)[0]
    res = ks.plan((1.0, 3.0, 0.0), goal)
    assert res.ok and res.reason == Reason.GOAL_MOVED
    assert 0 < res.stats["goal_moved_m"] <= SearchConfig().search_goal_snap_radius
    end = res.waypoints[-1]
    assert ks.footprint.is_free(ks.edf, end[0], end[1], end[2])[0]
    assert abs(angle_diff(end[2], goal[2])) < 1e-9
    assert "moved" in res.stats["message"]


def test_bad_configuration_is_rejected():
    gm = open_map()
    for bad in ({"search_v_ref": 0.0}, {"search_neighbor_radius": 0}, {"search_lambda_yaw": -1.0},
                {"search_grid_size": float("nan")}, {"search_collision_dt": -0.01}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            searcher(gm, **bad)
