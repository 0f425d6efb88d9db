"""The search after Alg. 1: the inscribed-circle precheck (fast no), the guide field, and the guided search
that solves what the perturbed grid alone cannot (narrow doors, rooms in a row, dense clutter), end to end
through the optimizer and the dense feasibility check; the old worlds keep their figures."""
import math

import numpy as np
import pytest

from agile_nav.geometry import angle_diff
from agile_nav.gridmap import DistanceField, GridMap
from agile_nav.params import from_dict
from agile_nav.planning import guide, kernels, obvp
from agile_nav.planning.cli import load_params, plan_on_map
from agile_nav.planning.feasibility import check_trajectory
from agile_nav.planning.footprint import Footprint
from agile_nav.planning.optimizer import OptimizerConfig
from agile_nav.planning.search import KinodynamicSearch, Reason, SearchConfig, edge_coeffs
from agile_nav.sim.world import World

RES = 0.05
# the search's own cases (doors sized to its inscribed circle, figures measured on it) keep the 0.5 m,
# 3-circle footprint they were built for; the robot's footprint (FootprintConfig) grew to cover the legs
FP = Footprint.from_rectangle(0.5, 0.3, 3)


def world_map(name_or_world):
    w = World.load(name_or_world) if isinstance(name_or_world, str) else name_or_world
    occ, origin = w.rasterize(RES)
    return w, GridMap(occ > 0, RES, origin)


def wall_map(door: float | None, size=(8.0, 6.0), wall_x=4.0, door_y=3.0):
    """A room split by a wall at x = wall_x with one door of width `door` (None: no door)."""
    w, h = int(size[0] / RES), int(size[1] / RES)
    occ = np.zeros((h, w), bool)
    occ[[0, -1], :] = occ[:, [0, -1]] = True
    col = int(wall_x / RES)
    occ[:, col:col + 2] = True
    if door is not None:
        lo, hi = door_y - door / 2, door_y + door / 2
        rows = ((np.arange(h) + 0.5) * RES > lo) & ((np.arange(h) + 0.5) * RES < hi)
        occ[rows, col:col + 2] = False
    return GridMap(occ, RES, (0.0, 0.0))


# ---- fast no ------------------------------------------------------------------------------------
@pytest.mark.parametrize("door", [None, 0.35, 0.40])
def test_impassable_map_is_answered_by_the_precheck(door):
    gm = wall_map(door)
    ks = KinodynamicSearch.from_gridmap(gm, FP, SearchConfig())
    res = ks.plan((1.5, 3.0, 0.0), (6.5, 3.0, 0.0))
    assert not res.ok and res.reason == Reason.UNREACHABLE
    assert res.stats["stage"] == "precheck"
    assert "iterations" not in res.stats  # the roadmap was never searched
    # without the precheck the same answer needs the whole roadmap (and the guided rounds)
    slow = KinodynamicSearch.from_gridmap(gm, FP, SearchConfig(search_precheck=False)).plan(
        (1.5, 3.0, 0.0), (6.5, 3.0, 0.0))
    assert not slow.ok and slow.stats["grid_try"]["iterations"] > 50


def test_precheck_never_rejects_a_passable_door():
    # 0.5 m: 0.03 m wider than the inscribed circle's need (2 x (0.172 + 0.05)); a 0.5 m long robot has to
    # cross it facing through it
    gm = wall_map(0.5)
    edf = DistanceField.from_gridmap(gm)
    assert guide.Passable(edf, FP).connected((1.5, 3.0), (6.5, 3.0))
    res = KinodynamicSearch(edf, FP, gm.bounds, SearchConfig()).plan((1.5, 3.0, 0.0), (6.5, 3.0, 0.0))
    assert res.ok
    t = res.trajectory.uniform_times(0.01)
    p, _, _ = res.trajectory.sample(t)
    at_door = np.abs(p[:, 0] - 4.05) < 0.1
    assert at_door.any()
    # facing through the door (+x or -x), never sideways: sideways needs 0.78 m
    assert np.all(np.abs(np.sin(p[at_door, 2])) < 0.5)
    assert FP.all_free(edf, p[:, 0], p[:, 1], p[:, 2])


def test_guide_path_runs_through_the_middle_of_the_door():
    gm = wall_map(0.7, door_y=1.5)
    edf = DistanceField.from_gridmap(gm)
    field = guide.GuideField(guide.Passable(edf, FP), (6.5, 4.5), 0.3, 3.0)
    path = field.path((1.5, 4.5))
    assert len(path) > 10 and np.hypot(*(path[-1] - (6.5, 4.5))) < 0.15
    cross = path[np.abs(path[:, 0] - 4.05) < 0.15]  # points 0.1 m apart (the guide's 2 x 2 blocks)
    assert len(cross) and np.all(np.abs(cross[:, 1] - 1.5) < 0.08)
    # the cost-to-go is geodesic (through the door), far above the straight 5 m
    h = field.heuristic(np.array([[1.5, 4.5]]))[0]
    assert 7.5 < h < 12.0  # straight 5 m; through the door 7.8 m


def test_connect_yaw_kernel_matches_the_obvp_edges():
    p0, v0 = np.array([0.2, -0.1, 0.3]), np.array([0.4, 0.2, -0.1])
    targets = np.array([[1.0, 0.5, 2.0], [0.3, -0.8, -2.5], [-0.5, 0.2, 0.31]])
    p1, T, dyaw, length = kernels.connect_yaw(p0, v0, targets, 1 / 1.2, 1 / 1.2, True, kernels.GL_W,
                                              kernels.GL_Q, kernels.GL_X)
    np.testing.assert_allclose(dyaw, angle_diff(targets[:, 2], p0[2]), atol=1e-12)
    for k in range(3):
        d = np.hypot(*(targets[k, :2] - p0[:2]))
        assert T[k] == pytest.approx(max(d / 1.2, abs(dyaw[k]) / 1.2, 1e-3))
        c = edge_coeffs(p0, v0, p1[k], T[k], at_rest=(k == 2))
        assert length[k] == pytest.approx(obvp.xy_arc_length(c[None], T[k:k + 1])[0], rel=1e-9)


# ---- the guided search --------------------------------------------------------------------------
def test_a_closed_state_no_longer_blocks_other_yaws():
    """The grid alone fails the 0.55 m narrow door; the guided search finds a way and its yaw."""
    w, gm = world_map("narrow_door")
    grid_only = KinodynamicSearch.from_gridmap(gm, FP, SearchConfig(search_complete=False)).plan(w.start, w.goal)
    assert not grid_only.ok
    res = KinodynamicSearch.from_gridmap(gm, FP, SearchConfig()).plan(w.start, w.goal)
    assert res.ok and res.stats["stage"] == "guided"
    # the guide saw the 0.55 m door's narrow strip of valid origins and skipped the grid try
    assert res.stats["grid_try"]["reason"] in (Reason.UNREACHABLE, Reason.ITERATION_LIMIT, "skipped")
    p, _, _ = res.trajectory.sample(res.trajectory.uniform_times(0.01))
    at_door = np.abs(p[:, 1] + 1.0) < 0.06
    assert at_door.any() and np.all(np.abs(np.cos(p[at_door, 2])) < math.cos(math.radians(50)))


@pytest.mark.parametrize("name", ["rooms", "narrow_door", "clutter"])
def test_new_world_planned_end_to_end_and_feasible(name):
    w, gm = world_map(name)
    params = load_params()
    out = plan_on_map(gm, w.start, w.goal, params, keep_objects=True)
    assert out["ok"], out.get("message")
    assert out["stats"]["trajectory_source"] == "optimizer", out["stats"].get("optimizer_note")
    objs = out["_objects"]
    rep = check_trajectory(objs["trajectory"], objs["edf"], objs["footprint"],
                           from_dict(OptimizerConfig, params, strict=False))
    assert rep.ok, rep.violations
    end = objs["trajectory"].sample(np.array([objs["trajectory"].duration]))[0][0]
    assert np.hypot(*(end[:2] - np.array(w.goal[:2]))) < 1e-6
    assert abs(angle_diff(end[2], w.goal[2])) < 1e-6


def test_clutter_weaves_about_forty_metres():
    w, gm = world_map("clutter")
    res = KinodynamicSearch.from_gridmap(gm, FP, SearchConfig()).plan(w.start, w.goal)
    assert res.ok
    p, _, _ = res.trajectory.sample(res.trajectory.uniform_times(0.01))
    length = float(np.sum(np.hypot(*np.diff(p[:, :2], axis=0).T)))
    assert 34.0 < length < 46.0  # 28 m straight


def test_no_yaw_mode_is_complete_too():
    w, gm = world_map("rooms")
    res = KinodynamicSearch.from_gridmap(gm, FP, SearchConfig()).plan(w.start, w.goal, yaw=False)
    assert res.ok
    p, v, _ = res.trajectory.sample(res.trajectory.uniform_times(0.01))
    assert FP.all_free(DistanceField.from_gridmap(gm), p[:, 0], p[:, 1], p[:, 2])


# ---- the old worlds keep their figures ------------------------------------------------------------
# durations (s) of the search trajectory, measured with the search before the guided stage existed
# (commit 5bece2c): the first, Alg. 1 try is unchanged, so these worlds must come out identical
OLD_FIGURES = {("corridor", True): 23.41433716893397, ("corridor", False): 23.479746461981435,
               ("doorway", True): 8.106125737940717, ("doorway", False): 8.574427050601766,
               ("forest", True): 11.727795878626281, ("forest", False): 11.765385476912035,
               ("open", True): 8.333333333333332, ("open", False): 8.333333333333332}


@pytest.mark.parametrize("name", ["corridor", "doorway", "forest", "open"])
def test_old_worlds_keep_their_figures(name):
    w, gm = world_map(name)
    ks = KinodynamicSearch.from_gridmap(gm, FP, SearchConfig())
    for yaw in (True, False):
        res = ks.plan(w.start, w.goal, yaw=yaw)
        assert res.ok and res.stats["stage"] == "grid"
        assert res.stats["duration_s"] == pytest.approx(OLD_FIGURES[(name, yaw)], rel=1e-12, abs=1e-12)


# ---- Alg. 1's answer rechecked against the guide ----------------------------------------------------
def cave_world(seed: int) -> World:
    """The cave-like field of scripts/bench_search.py (0.6 m passages), rebuilt here."""
    rng = np.random.default_rng(4000 + seed)
    start = [1.0, float(rng.uniform(1.5, 10.5)), float(rng.uniform(-math.pi, math.pi))]
    goal = [11.0, float(rng.uniform(1.5, 10.5)), float(rng.uniform(-math.pi, math.pi))]
    walls = [{"type": "wall", "from": a, "to": b, "thickness": 0.1} for a, b in (
        ([0.05, 0.05], [11.95, 0.05]), ([0.05, 11.95], [11.95, 11.95]),
        ([0.05, 0.05], [0.05, 11.95]), ([11.95, 0.05], [11.95, 11.95]))]
    return World.from_dict({"name": f"cave{seed}", "bounds": [0, 0, 12, 12], "start": start, "goal": goal,
                            "seed": seed, "obstacles": walls,
                            "random": {"count": 90, "region": [1.0, 0.3, 11.0, 11.7], "shapes": ["box", "cylinder"],
                                       "box_size": [0.4, 1.8], "cylinder_radius": [0.3, 0.8], "clear_radius": 0.6,
                                       "min_gap": 0.6, "min_passage": 0.6, "resolution": 0.05,
                                       "max_tries": 1500}})


def test_a_grid_detour_slower_than_the_guide_is_replaced():
    """cave7: Alg. 1 goes round the wrong side of a rock (13.7 s where the guide path at v_ref takes
    11.2 s); the recheck runs the guided search too and keeps its shorter trajectory."""
    w, gm = world_map(cave_world(7))
    plain = KinodynamicSearch.from_gridmap(gm, FP, SearchConfig(search_grid_recheck=0.0)).plan(w.start, w.goal)
    assert plain.ok and plain.stats["stage"] == "grid"
    res = KinodynamicSearch.from_gridmap(gm, FP, SearchConfig()).plan(w.start, w.goal)
    assert res.ok and res.stats["stage"] == "guided" and res.stats["grid_try"]["why"] == "slower than the guide"
    assert res.trajectory.duration < 0.9 * plain.trajectory.duration
    p, _, _ = res.trajectory.sample(res.trajectory.uniform_times(0.01))
    assert FP.all_free(DistanceField.from_gridmap(gm), p[:, 0], p[:, 1], p[:, 2])
