"""NTO: MINCO elimination and its adjoint, cost gradients, optimality, the dense feasibility check on every
test world, repair, and the local window re-optimization."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from agile_nav.planning.feasibility import check_trajectory
from agile_nav.planning.footprint import Footprint
from agile_nav.gridmap import DistanceField, GridMap
from agile_nav.planning.minco import Minco, derivatives_at_end, derivatives_at_start
from agile_nav.planning.optimizer import (SOLVERS, NTOProblem, OptimizerConfig, optimize,
                                          reoptimize_window)
from agile_nav.planning.search import KinodynamicSearch, SearchConfig
from agile_nav.planning.trajectory import PiecewisePolynomial
from agile_nav.sim.world import World

FOOTPRINT = Footprint.from_rectangle()


def world_map(name):
    w = World.load(name)
    occ, origin = w.rasterize(0.05)
    gm = GridMap(occ.astype(bool), 0.05, origin)
    return w, gm, DistanceField.from_gridmap(gm)


@pytest.fixture(scope="module")
def box_map():
    """10 x 5 m room with a block in the middle."""
    occ = np.zeros((100, 200), bool)
    occ[40:60, 80:100] = True
    gm = GridMap(occ, 0.05, (0.0, 0.0))
    return gm, DistanceField.from_gridmap(gm)


@pytest.fixture(scope="module")
def corridor():
    w, gm, edf = world_map("corridor")
    search = KinodynamicSearch(edf, FOOTPRINT, gm.bounds, SearchConfig(search_v_ref=1.5, search_w_ref=1.0))
    sr = search.plan(w.start, w.goal)
    assert sr.ok
    res = optimize(sr, edf, FOOTPRINT, OptimizerConfig())
    return w, gm, edf, sr, res


def rest_state(pose):
    s = np.zeros((4, 3))
    s[0] = pose
    return s


# ---- MINCO ---------------------------------------------------------------------------------------
def test_minco_meets_its_equalities_and_adjoint_matches_finite_differences():
    rng = np.random.default_rng(0)
    N = 5
    head, tail = rng.normal(size=(4, 3)), rng.normal(size=(4, 3))
    q, T = rng.normal(size=(N - 1, 3)), rng.uniform(0.3, 1.5, N)
    m = Minco(N)
    c = m.solve(head, tail, q, T)
    E, S = derivatives_at_end(c, T, 6), derivatives_at_start(c, 6)
    assert np.abs(E[:-1] - S[1:]).max() < 1e-9          # C^6 at every junction
    assert np.abs(E[:-1, 0] - q).max() < 1e-12          # through the waypoints
    assert np.abs(S[0, :4] - head).max() < 1e-12 and np.abs(E[-1, :4] - tail).max() < 1e-9

    W, wT = rng.normal(size=c.shape), rng.normal(size=N)  # J = <W, c> + <wT, T>

    def J(q_, T_):
        return float((W * Minco(N).solve(head, tail, q_, T_)).sum() + wT @ T_)
    m.solve(head, tail, q, T)
    gq, gT, _, _ = m.propagate_grad(W, wT)
    eps = 1e-6
    for idx in [(0, 0), (1, 2), (3, 1)]:
        d = np.zeros_like(q); d[idx] = eps
        assert (J(q + d, T) - J(q - d, T)) / (2 * eps) == pytest.approx(gq[idx], rel=1e-5, abs=1e-6)
    for j in range(N):
        d = np.zeros(N); d[j] = eps
        assert (J(q, T + d) - J(q, T - d)) / (2 * eps) == pytest.approx(gT[j], rel=1e-5, abs=1e-6)


# ---- cost gradient ---------------------------------------------------------------------------------
@pytest.mark.parametrize("tie_yaw", [False, True])
def test_cost_gradient_matches_finite_differences(box_map, tie_yaw):
    _, edf = box_map
    # a wobbly fast path past the block: every term (ellipse, bounds, obstacle, clearance) is active
    cfg = OptimizerConfig(nto_tie_yaw_to_heading=tie_yaw, nto_d_th=0.8)
    rng = np.random.default_rng(1)
    N = 6
    wp = np.column_stack([np.linspace(1, 9, N + 1), 2.5 + 0.3 * rng.normal(size=N + 1), 0.5 * rng.normal(size=N + 1)])
    head = rest_state(wp[0]); head[1] = [0.5, 0.1, 0.2]; head[2] = [0.3, -0.2, 0.1]
    problem = NTOProblem(head, rest_state(wp[-1]), N, edf, FOOTPRINT, cfg)
    x = problem.pack(wp[1:-1], np.full(N, 0.6))
    terms = problem.terms(x)
    for name in ("energy", "time", "ellipse", "velocity", "acceleration", "obstacle", "clearance"):
        assert terms[name] > 0, name
    J, g = problem(x)
    eps = 1e-6
    num = np.array([(problem(x + eps * e)[0] - problem(x - eps * e)[0]) / (2 * eps) for e in np.eye(len(x))])
    assert np.abs(num - g).max() <= 1e-6 * np.abs(g).max()


# ---- optimality ------------------------------------------------------------------------------------
def test_already_optimal_trajectory_stays_put(box_map):
    _, edf = box_map
    cfg = OptimizerConfig(nto_max_iterations=1000)
    wp = np.array([[1.0, 1.0, 0.0], [3.0, 1.3, 0.2], [5.0, 1.0, 0.0], [7.0, 1.2, -0.1], [9.0, 1.0, 0.0]])
    first = optimize(wp, edf, FOOTPRINT, cfg)
    assert first.ok and first.stats["solver_reason"] in ("cost converged", "gradient tolerance")
    again = optimize(first, edf, FOOTPRINT, cfg)
    assert again.ok and not again.stats["repairs"]
    assert again.stats["iterations"] <= 5
    a, b = first.trajectory, again.trajectory
    assert abs(a.duration - b.duration) < 1e-3
    t = np.linspace(0.0, min(a.duration, b.duration), 400)
    assert np.abs(a.sample(t)[0] - b.sample(t)[0]).max() < 2e-3
    assert again.stats["cost"] <= first.stats["cost"] + 1e-9
    assert again.stats["cost"] == pytest.approx(first.stats["cost"], rel=1e-5)
    # while the (non-optimal) initial guess did move
    guess = optimize(wp, edf, FOOTPRINT, dataclasses.replace(cfg, nto_max_iterations=0))
    assert first.trajectory.duration < 0.8 * guess.trajectory.duration


# ---- every test map passes the dense check -----------------------------------------------------------
@pytest.mark.parametrize("name,yaw", [("doorway", True), ("doorway", False), ("forest", True), ("open", True)])
def test_result_passes_dense_feasibility_check(name, yaw):
    w, gm, edf = world_map(name)
    scfg = SearchConfig(search_v_ref=0.8, search_w_ref=1.2)
    sr = KinodynamicSearch(edf, FOOTPRINT, gm.bounds, scfg).plan(w.start, w.goal, yaw=yaw)
    assert sr.ok
    cfg = OptimizerConfig(nto_tie_yaw_to_heading=not yaw)
    res = optimize(sr, edf, FOOTPRINT, cfg)
    assert res.ok, res.reason
    _assert_feasible(res.trajectory, edf, cfg, start=sr.waypoints[0], goal=sr.waypoints[-1])
    if yaw:  # the yaw-aware plan starts and ends at the requested poses
        assert np.allclose(sr.waypoints[0], w.start) and np.allclose(sr.waypoints[-1], w.goal)
    # stats come from the dense check
    assert res.stats["duration_s"] == pytest.approx(res.trajectory.duration)
    assert res.stats["max_ellipse"] <= 1.0 and res.stats["min_clearance_m"] >= FOOTPRINT.margin
    assert res.trajectory.duration < sr.trajectory.duration * 1.5


def test_corridor_result_is_feasible(corridor):
    w, gm, edf, sr, res = corridor
    assert res.ok, res.reason
    _assert_feasible(res.trajectory, edf, OptimizerConfig(), start=w.start, goal=w.goal)


def _assert_feasible(traj, edf, cfg, start, goal):
    """Independent dense check (not the optimizer's own report)."""
    t = np.arange(0.0, traj.duration, 0.01)
    p, v, a = traj.sample(t)
    c, s = np.cos(p[:, 2]), np.sin(p[:, 2])
    vbx, vby = c * v[:, 0] + s * v[:, 1], -s * v[:, 0] + c * v[:, 1]
    assert ((vbx / cfg.nto_v_mx) ** 2 + (vby / cfg.nto_v_my) ** 2).max() <= 1.0
    assert np.abs(v[:, :2]).max() <= cfg.nto_v_max and np.abs(v[:, 2]).max() <= cfg.nto_w_max
    assert np.abs(a[:, :2]).max() <= cfg.nto_a_max and np.abs(a[:, 2]).max() <= cfg.nto_w_dot_max
    assert FOOTPRINT.clearance(edf, p[:, 0], p[:, 1], p[:, 2]).min() >= FOOTPRINT.margin
    for k in range(4):  # continuity of p, v, a, j at the junctions
        left = traj.evaluate(traj.knot_times[1:-1] - 1e-9, k)
        right = traj.evaluate(traj.knot_times[1:-1] + 1e-9, k)
        assert np.abs(left - right).max() < 1e-5 * (1 + np.abs(left).max())
    assert np.abs(traj.evaluate([0.0])[0] - start).max() < 1e-9
    assert np.abs(traj.evaluate([traj.duration])[0] - goal).max() < 1e-9
    for k in (1, 2):
        assert np.abs(traj.evaluate([0.0, traj.duration], k)).max() < 1e-9


def test_checker_rejects_search_trajectory_and_time_compression(corridor):
    _, _, edf, sr, res = corridor
    cfg = OptimizerConfig()
    assert not check_trajectory(sr.trajectory, edf, FOOTPRINT, cfg).ok  # KD-T: C1 cubic, too hard
    fast = PiecewisePolynomial(res.trajectory.durations / 1.3,
                               res.trajectory.coeffs * 1.3 ** np.arange(8)[None, :, None])
    rep = check_trajectory(fast, edf, FOOTPRINT, cfg)
    assert not rep.ok and "velocity" in rep.violations and "acceleration" in rep.violations


def test_yaw_tied_to_heading_keeps_lateral_velocity_small():
    w, gm, edf = world_map("doorway")
    search = KinodynamicSearch(edf, FOOTPRINT, gm.bounds, SearchConfig(search_v_ref=0.8, search_w_ref=1.2))
    free = optimize(search.plan(w.start, w.goal, yaw=True), edf, FOOTPRINT, OptimizerConfig())
    tied = optimize(search.plan(w.start, w.goal, yaw=False), edf, FOOTPRINT,
                    OptimizerConfig(nto_tie_yaw_to_heading=True))
    assert free.ok and tied.ok
    assert tied.feasibility.max_lateral_velocity < 0.1 < free.feasibility.max_lateral_velocity


# ---- repair ---------------------------------------------------------------------------------------
def test_repair_stretches_time_until_the_check_passes(box_map):
    _, edf = box_map
    # no safety margin and only 3 cost samples per segment: the limits hold at the samples but not between
    # them, so the dense check fails and the repair must fix it
    cfg = OptimizerConfig(nto_constraint_margin=0.0, nto_samples_per_segment=2)
    wp = np.array([[1.0, 1.0, 0.0], [4.0, 1.0, 0.0], [7.0, 1.5, 0.0], [9.0, 1.0, 0.0]])
    res = optimize(wp, edf, FOOTPRINT, cfg)
    assert any(r.startswith("time scaling") for r in res.stats["repairs"])
    assert res.ok, res.reason
    assert res.feasibility.max_speed_xy <= cfg.nto_v_max * (1 + cfg.nto_check_tolerance)


def test_moving_start_state_is_kept_and_limits_hold(box_map):
    _, edf = box_map
    # a fast, jerky start (as when replanning from a followed reference): stretching time alone cannot
    # remove an acceleration peak that the fixed start state drives, re-optimizing must
    head = np.array([[1.0, 1.0, 0.1], [0.5, 0.95, 0.7], [0.8, 0.9, 0.6], [3.4, -3.2, -2.9]])
    wp = np.array([[1.0, 1.0, 0.1], [3.0, 1.5, 0.5], [6.0, 1.2, 0.0], [9.0, 1.0, 0.0]])
    for its in (30, 200):
        res = optimize(wp, edf, FOOTPRINT, OptimizerConfig(nto_max_iterations=its), start_state=head)
        assert res.ok, res.reason
        for k in range(4):
            assert np.abs(res.trajectory.evaluate([0.0], k)[0] - head[k]).max() < 1e-6


def test_failing_result_says_so(box_map):
    _, edf = box_map
    # goal inside the block: no trajectory can be feasible
    wp = np.array([[1.0, 1.0, 0.0], [3.0, 2.0, 0.0], [4.5, 2.5, 0.0]])
    res = optimize(wp, edf, FOOTPRINT, OptimizerConfig(nto_repair_rounds=1, nto_max_iterations=50))
    assert not res.ok and "clearance" in res.reason
    assert res.trajectory is not None and not res.feasibility.ok


@pytest.mark.parametrize("bad", [np.zeros((1, 3)), np.full((3, 3), np.nan), np.zeros((4, 2))])
def test_bad_initial_guess_is_a_clear_failure(box_map, bad):
    _, edf = box_map
    res = optimize(bad, edf, FOOTPRINT)
    assert not res.ok and res.reason.startswith("bad initial guess")


# ---- solvers --------------------------------------------------------------------------------------
@pytest.mark.parametrize("solver", SOLVERS)
def test_every_solver_gives_a_feasible_trajectory(box_map, solver):
    _, edf = box_map
    wp = np.array([[1.0, 1.0, 0.0], [3.0, 1.2, 0.0], [5.0, 1.0, 0.5], [7.0, 1.2, 0.0], [9.0, 1.0, 0.0]])
    res = optimize(wp, edf, FOOTPRINT, OptimizerConfig(nto_solver=solver, nto_max_iterations=100))
    assert res.ok, res.reason
    assert res.trajectory.duration < 12.0  # faster than the initial guess at half the limits (~13.3 s)


@pytest.mark.parametrize("bad,match", [({"nto_solver": "x"}, "nto_solver = 'x' .*one of lbfgs"), ({"nto_v_my": 0.0}, "nto_v_my"),
                                       ({"nto_samples_per_segment": 1}, "samples")])
def test_bad_config_is_a_clear_error(box_map, bad, match):
    with pytest.raises(ValueError, match=match):
        optimize(np.array([[1.0, 1.0, 0.0], [3.0, 1.0, 0.0]]), box_map[1], FOOTPRINT, OptimizerConfig(**bad))


# ---- local window ---------------------------------------------------------------------------------
def test_window_keeps_the_followed_state_and_the_rest(corridor):
    _, _, edf, _, res = corridor
    traj, cfg = res.trajectory, OptimizerConfig()
    t_now = 0.37 * traj.duration
    win = reoptimize_window(traj, t_now, edf, FOOTPRINT, cfg)
    assert win.ok, win.reason
    new = win.trajectory
    for k in range(4):  # the start state (p, v, a, j) is the followed one
        assert np.abs(new.evaluate([0.0], k) - traj.evaluate([t_now], k)).max() < 1e-6
    n_win = win.stats["window_segments"]
    assert n_win == cfg.nto_window_segments
    # the part after the window is unchanged, continuous up to jerk at the splice
    assert np.array_equal(new.coeffs[n_win:], traj.coeffs[-(new.num_segments - n_win):])
    assert new.duration == pytest.approx(traj.duration - t_now, abs=0.5)
    # the spliced trajectory passes the dense check, including continuity and both end states
    start = np.stack([traj.evaluate([t_now], k)[0] for k in range(4)])
    rep = check_trajectory(new, edf, FOOTPRINT, cfg, start_state=start, goal_state=rest_state(traj.knot_states(0)[-1]))
    assert rep.ok, rep.summary()


def test_window_avoids_a_new_obstacle(corridor):
    w, gm, edf, _, res = corridor
    traj = res.trajectory
    t_now = 0.3 * traj.duration
    # drop a 0.4 m block onto the trajectory 1.5 s ahead
    ahead = traj.evaluate([t_now + 1.5])[0]
    occ = gm.occupied.copy()
    r, c = gm.world_to_cell(ahead[None, :2])[0]
    occ[r - 4:r + 4, c - 4:c + 4] = True
    edf2 = DistanceField.from_gridmap(dataclasses.replace(gm, occupied=occ))
    assert not check_trajectory(traj, edf2, FOOTPRINT, OptimizerConfig()).ok
    win = reoptimize_window(traj, t_now, edf2, FOOTPRINT, OptimizerConfig())
    assert win.ok, win.reason
    assert win.feasibility.min_clearance_m >= FOOTPRINT.margin


def test_window_reports_a_blocked_trajectory_beyond_the_window(corridor):
    w, gm, edf, _, res = corridor
    traj = res.trajectory
    t_now = 0.1 * traj.duration
    beyond = traj.evaluate([traj.duration - 2.0])[0]  # far past the 5-segment window
    occ = gm.occupied.copy()
    r, c = gm.world_to_cell(beyond[None, :2])[0]
    occ[r - 4:r + 4, c - 4:c + 4] = True
    edf2 = DistanceField.from_gridmap(dataclasses.replace(gm, occupied=occ))
    win = reoptimize_window(traj, t_now, edf2, FOOTPRINT, OptimizerConfig())
    assert win.stats["window_feasible"] and not win.ok
    assert "after it" in win.reason and "clearance" in win.feasibility.violations


def test_replan_from_a_moving_state_keeps_it(corridor):
    _, _, edf, sr, res = corridor
    t_now = 3.0
    state = np.stack([res.trajectory.evaluate([t_now], k)[0] for k in range(4)])
    # the rest of the search path as initial guess, started from the followed state (p, v, a, j)
    later = sr.times > sr.times[-1] * 0.2
    wp = np.vstack([state[0], sr.waypoints[later]])
    again = optimize(wp, edf, FOOTPRINT, OptimizerConfig(), start_state=state)
    assert again.ok, again.reason
    for k in range(4):
        assert np.abs(again.trajectory.evaluate([0.0], k)[0] - state[k]).max() < 1e-6
    assert not optimize(wp, edf, FOOTPRINT, start_state=np.full((2, 3), np.nan)).ok


def test_window_rejects_bad_time(corridor):
    _, _, edf, _, res = corridor
    assert not reoptimize_window(res.trajectory, float("nan"), edf, FOOTPRINT).ok
    assert not reoptimize_window(res.trajectory, res.trajectory.duration, edf, FOOTPRINT).ok


def test_a_start_inside_the_margin_plans_out_and_never_gets_closer():
    """A map that grew around a standing robot leaves it inside the margin (not in collision): the search
    and the optimizer plan it out, keeping at least the start's clearance until it is out of the margin;
    a start in collision is still refused."""
    occ = np.zeros((120, 200), bool)
    occ[:, 100:104] = True  # a wall at x = 5.0 .. 5.2
    occ[50:70, 100:104] = False  # with a 1 m door at y 2.5 .. 3.5
    gm = GridMap(occ, 0.05, (0.0, 0.0))
    fp = Footprint.from_rectangle(0.5, 0.3, 3)  # the footprint the start poses below were placed for
    edf = DistanceField.from_gridmap(gm)
    start = (4.64, 1.0, 0.0)  # 2 cm from the wall: inside the 0.05 m margin
    c0 = float(fp.clearance(edf, *start)[0])
    assert 0.0 <= c0 < fp.margin
    found = KinodynamicSearch(edf, fp, gm.bounds, SearchConfig()).plan(start, (8.0, 3.0, 0.0))
    assert found.ok, found.stats.get("message")
    res = optimize(found, edf, fp, OptimizerConfig())
    assert res.ok, res.reason
    ts = np.linspace(0.0, res.trajectory.duration, 400)
    p = res.trajectory.evaluate(ts, 0)
    clear = fp.clearance(edf, p[:, 0], p[:, 1], p[:, 2])
    out = int(np.flatnonzero(clear >= fp.margin)[0])
    assert clear[:out].min() >= c0 - 2e-3 and clear[out:].min() >= fp.margin - 2e-3
    bad = KinodynamicSearch(edf, fp, gm.bounds, SearchConfig()).plan((4.7, 1.0, 0.0), (8.0, 3.0, 0.0))
    assert bad.reason == "start_in_collision"
