"""The compiled NTO objective (cost_kernels: MINCO solve, cost, adjoint; lbfgs' two-loop) answers what the
numpy reference answers (costs.TrajectoryCost.reference, minco.Minco), and nothing is compiled at call time
once the kernels are warmed up."""
import functools
import json
import subprocess
import sys

import numpy as np
import pytest

from agile_nav.gridmap import DistanceField, GridMap
from agile_nav.planning import cost_kernels, kernels, lbfgs, optimizer
from agile_nav.planning.costs import TrajectoryCost
from agile_nav.planning.footprint import Footprint
from agile_nav.planning.minco import Minco
from agile_nav.planning.optimizer import NTOProblem, OptimizerConfig, initial_guess, optimize
from agile_nav.planning.search import KinodynamicSearch, SearchConfig

RES = 0.05
FOOTPRINT = Footprint.from_rectangle()
REL = 1e-9


def cluttered(seed=0, w=10.0, h=5.0):
    rng = np.random.default_rng(seed)
    ny, nx = int(h / RES), int(w / RES)
    yy, xx = np.mgrid[0:ny, 0:nx]
    occ = np.zeros((ny, nx), bool)
    for _ in range(10):
        c, r = rng.uniform([2, 0], [w - 2, h]), rng.uniform(0.1, 0.35)
        occ |= np.hypot((xx + 0.5) * RES - c[0], (yy + 0.5) * RES - c[1]) < r
    return GridMap(occ, RES, (0.0, -h / 2))


@pytest.fixture(scope="module")
def scene():
    kernels.warm_up()
    gm = cluttered()
    edf = DistanceField.from_gridmap(gm)
    found = KinodynamicSearch(edf, FOOTPRINT, gm.bounds, SearchConfig()).plan((0.5, 0.0, 0.0), (9.5, 0.0, 0.0))
    assert found.ok
    return gm, edf, found


def close(a, b, rel=REL):
    """Equal to `rel` of the larger magnitude of the two (per array)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    scale = max(np.abs(a).max(initial=0.0), np.abs(b).max(initial=0.0), 1e-300)
    return np.abs(a - b).max(initial=0.0) <= rel * scale


def trial_points(problem, x0, rng):
    """The initial guess, perturbed ones (waypoints pushed into obstacles, durations too short and too
    long: every penalty active somewhere) and one with the trajectory leaving the map."""
    xs = [x0]
    for scale in (0.02, 0.15, 0.5):
        x = x0 + scale * rng.normal(size=x0.shape)
        xs.append(x)
    far = x0.copy()
    far[: problem.nq: 3] += 30.0  # every inner waypoint 30 m off the map in x
    xs.append(far)
    return xs


@pytest.mark.parametrize("tie_yaw", [False, True])
def test_objective_matches_the_numpy_reference(scene, tie_yaw):
    gm, edf, found = scene
    cfg = OptimizerConfig(nto_tie_yaw_to_heading=tie_yaw)
    head, tail, q, T = initial_guess(found, cfg)
    compiled = NTOProblem(head, tail, len(T), edf, FOOTPRINT, cfg)
    reference = NTOProblem(head, tail, len(T), edf, FOOTPRINT, cfg, compiled=False)
    rng = np.random.default_rng(1)
    for x in trial_points(reference, reference.pack(q, T), rng):
        J_ref, g_ref = reference(x)
        J, g = compiled(x)
        assert J == pytest.approx(J_ref, rel=REL) and close(g, g_ref)
        assert compiled.lower_bound(x) == pytest.approx(reference.lower_bound(x), rel=REL)
        assert compiled.lower_bound(x) <= J * (1 + 1e-12)
        # the early exit above stop_above: energy and time only, in both
        stop = 0.5 * reference.lower_bound(x)
        assert compiled.lower_bound(x, stop) == pytest.approx(reference.lower_bound(x, stop), rel=REL)
    # durations out of range or NaN: infinite cost, zero gradient, as the reference
    for bad in (-10.0, 10.0, np.nan):
        x = reference.pack(q, T)
        x[-1] = bad
        (J_ref, g_ref), (J, g) = reference(x), compiled(x)
        assert J == J_ref == np.inf and not g.any() and not g_ref.any()
        assert compiled.lower_bound(x) == np.inf
    # a NaN waypoint: a non-finite cost (rejected by the line search), no crash
    x = reference.pack(q, T)
    x[0] = np.nan
    assert not np.isfinite(compiled(x)[0])


@pytest.mark.parametrize("tie_yaw", [False, True])
def test_cost_terms_and_partials_match_the_reference(scene, tie_yaw):
    gm, edf, found = scene
    cfg = OptimizerConfig(nto_tie_yaw_to_heading=tie_yaw)
    head, tail, q, T = initial_guess(found, cfg)
    compiled, reference = TrajectoryCost(cfg, edf, FOOTPRINT), TrajectoryCost(cfg, edf, FOOTPRINT, compiled=False)
    rng = np.random.default_rng(2)
    active = set()
    for scale in (0.0, 0.1, 0.4):
        T_ = T * np.exp(scale * rng.normal(size=T.shape))
        c = Minco(len(T)).solve(head, tail, q + scale * rng.normal(size=q.shape), T_)
        terms, terms_ref = {}, {}
        J, gc, gT = compiled(c, T_, terms)
        J_ref, gc_ref, gT_ref = reference(c, T_, terms_ref)
        assert J == pytest.approx(J_ref, rel=REL) and close(gc, gc_ref) and close(gT, gT_ref)
        assert list(terms) == list(terms_ref)
        for name, val in terms_ref.items():
            assert terms[name] == pytest.approx(val, rel=REL, abs=1e-12 * J_ref)
            active |= {name} if val > 0 else set()
        assert compiled.lower_bound(c, T_) == pytest.approx(reference.lower_bound(c, T_), rel=REL)
    expected = {"energy", "time", "ellipse", "velocity", "acceleration", "obstacle", "clearance"}
    assert active >= expected | ({"heading"} if tie_yaw else set())  # every term was exercised


def test_minco_kernel_matches_minco(scene):
    rng = np.random.default_rng(3)
    for n_seg in (1, 2, 7, 40):
        head, tail = rng.normal(size=(4, 3)), rng.normal(size=(4, 3))
        q, T = rng.normal(size=(n_seg - 1, 3)), rng.uniform(0.05, 3.0, n_seg)
        want = Minco(n_seg).solve(head, tail, q, T)
        got, _, _, ok = cost_kernels.minco_coeffs(head, tail, np.ascontiguousarray(q), T,
                                                  TrajectoryCost(OptimizerConfig(), scene[1], FOOTPRINT).fall)
        assert ok and close(got, want, 1e-10)


def test_distance_gradient_matches_the_field(scene):
    gm, edf, _ = scene
    tab = kernels.EdfTables(edf, FOOTPRINT)
    rng = np.random.default_rng(4)
    x0, y0, x1, y1 = gm.bounds
    xy = np.column_stack([rng.uniform(x0 - 1, x1 + 1, 3000), rng.uniform(y0 - 1, y1 + 1, 3000)])
    d_ref, g_ref = edf.query(xy)
    got = np.array([cost_kernels._distance_grad(x, y, tab.values, tab.scalars, tab.ints) for x, y in xy])
    np.testing.assert_allclose(got[:, 0], d_ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(got[:, 1:], g_ref, rtol=1e-12, atol=1e-9)
    assert np.isnan(cost_kernels._distance_grad(np.nan, 0.0, tab.values, tab.scalars, tab.ints)[0])


def test_two_loop_direction_matches_the_textbook_recursion():
    rng = np.random.default_rng(5)
    n, memory = 9, 4
    S, Y = rng.normal(size=(memory, n)), rng.normal(size=(memory, n))
    Y += 3 * S  # positive curvature
    rho = 1.0 / np.einsum("ij,ij->i", S, Y)
    g = rng.normal(size=n)
    start, count = 2, 4  # oldest pair in slot 2, then 3, 0, 1
    order = [(start + t) % memory for t in range(count)]
    d, alphas = -g, []
    for i in reversed(order):
        alphas.append(rho[i] * (S[i] @ d))
        d = d - alphas[-1] * Y[i]
    d *= (S[order[-1]] @ Y[order[-1]]) / (Y[order[-1]] @ Y[order[-1]])
    for i, al in zip(order, reversed(alphas)):
        d = d + (al - rho[i] * (Y[i] @ d)) * S[i]
    np.testing.assert_allclose(lbfgs._direction(g, S, Y, rho, start, count), d, rtol=1e-12)
    np.testing.assert_allclose(lbfgs._direction(g, S, Y, rho, 0, 0), -g / max(1.0, np.linalg.norm(g)))


def test_compiled_and_reference_optimizers_agree(scene, monkeypatch):
    gm, edf, found = scene
    cfg = OptimizerConfig()
    head, tail, q, T = initial_guess(found, cfg)
    runs = {}
    for compiled in (True, False):
        problem = NTOProblem(head, tail, len(T), edf, FOOTPRINT, cfg, compiled=compiled)
        runs[compiled] = lbfgs.lbfgs(problem, problem.pack(q, T), max_iterations=10, memory=cfg.nto_lbfgs_memory,
                                     lower_bound=problem.lower_bound)
    # the same steps: after 10 iterations the ~1e-13 rounding differences have grown to ~1e-11. (They keep
    # growing, ~1e-3 after 200 iterations, as they do between two numpy runs whose start differs by 1e-15:
    # the hinge penalties make the iteration sensitive, not the kernel inexact.)
    a, b = runs[True], runs[False]
    assert a.evaluations == b.evaluations and a.f == pytest.approx(b.f, rel=1e-8) and close(a.x, b.x, 1e-7)
    # the whole optimizer, compiled and in numpy: both feasible, costs within a percent
    res = optimize(found, edf, FOOTPRINT, cfg)
    monkeypatch.setattr(optimizer, "NTOProblem", functools.partial(NTOProblem, compiled=False))
    ref = optimize(found, edf, FOOTPRINT, cfg)
    assert res.ok and ref.ok and res.feasibility.ok
    assert res.stats["cost"] == pytest.approx(ref.stats["cost"], rel=1e-2)
    assert res.trajectory.duration == pytest.approx(ref.trajectory.duration, rel=1e-2)


def test_nothing_compiles_after_warm_up(scene):
    gm, edf, found = scene
    dispatchers = [cost_kernels.nto_objective, cost_kernels.trajectory_cost, cost_kernels.minco_coeffs,
                   lbfgs._direction]
    before = [len(d.signatures) for d in dispatchers]
    assert all(before)
    optimize(found, edf, FOOTPRINT, OptimizerConfig())
    optimize(found, edf, FOOTPRINT, OptimizerConfig(nto_tie_yaw_to_heading=True))
    assert [len(d.signatures) for d in dispatchers] == before


def test_a_fresh_process_loads_every_kernel_from_the_cache(scene):
    # the fixture warmed up (and so wrote the cache); a new process must only load
    code = """
import json, numpy as np
from agile_nav.planning import kernels, cost_kernels, lbfgs
from agile_nav.planning.optimizer import optimize, OptimizerConfig
from agile_nav.planning.footprint import Footprint
from agile_nav.gridmap import DistanceField
kernels.warm_up()
occ = np.zeros((60, 120), bool); occ[25:35, 55:65] = True
edf = DistanceField.from_gridmap(__import__("agile_nav.gridmap", fromlist=["GridMap"]).GridMap(occ, 0.05, (0, 0)))
r = optimize(np.array([[0.5, 1.5, 0.0], [3.0, 0.5, 0.5], [5.5, 1.5, 0.0]]), edf, Footprint.from_rectangle())
ds = [getattr(kernels, n) for n in ("edge_free", "poses_free", "connect", "connect_yaw", "grid_dijkstra", "descend")]
ds += [cost_kernels.nto_objective, cost_kernels.trajectory_cost, cost_kernels.minco_coeffs, lbfgs._direction]
print(json.dumps({"ok": bool(r.ok), "misses": sum(sum(d.stats.cache_misses.values()) for d in ds),
                  "hits": sum(sum(d.stats.cache_hits.values()) for d in ds)}))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    stats = json.loads(out.stdout.strip().splitlines()[-1])
    assert stats["ok"] and stats["misses"] == 0 and stats["hits"] >= 10
