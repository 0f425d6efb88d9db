"""Worlds: YAML -> obstacles -> occupancy / nav2 map and back; seeded random obstacles keep a passage."""
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage

from agile_nav.sim.world import Box, Cylinder, World, list_worlds, merge_cells_into_rectangles, wall

ROOT = Path(__file__).resolve().parents[2]


def _clearance(world, res=0.05):
    occ, _ = world.rasterize(res)
    occ[[0, -1], :] = 1  # the map border counts as an obstacle, as in the planners' EDF
    occ[:, [0, -1]] = 1
    return ndimage.distance_transform_edt(occ == 0) * res


def _connected(world, width, res=0.05):
    free = _clearance(world, res) > width / 2
    labels, _ = ndimage.label(free)
    cell = lambda p: (int((p[1] - world.bounds[1]) / res), int((p[0] - world.bounds[0]) / res))  # noqa: E731
    a, b = cell(world.start), cell(world.goal)
    return bool(free[a] and free[b] and labels[a] == labels[b])


def test_shipped_worlds_load():
    assert {"corridor", "doorway", "open", "forest"} <= set(list_worlds())
    corridor = World.load("corridor")
    assert corridor.start == (1.0, 0.0, 0.0) and corridor.goal == (29.0, 0.0, 0.0)
    assert len(corridor.obstacles) >= 4 + 15  # four walls and the random clutter
    doorway = World.load("doorway")
    assert doorway.start == (0.0, 0.0, 0.0) and doorway.goal == (9.0, -2.0, 0.0)
    assert World.load("open").obstacles == []
    forest = World.load("forest")
    assert all(isinstance(o, Cylinder) for o in forest.obstacles) and len(forest.obstacles) >= 30
    assert np.hypot(forest.goal[0] - forest.start[0], forest.goal[1] - forest.start[1]) >= 4.0


def test_rasterize_puts_cells_where_the_obstacles_are():
    w = World("t", (0.0, 0.0, 4.0, 2.0), (0, 0, 0), (1, 1, 0),
              [Box((1.02, 1.02), (0.5, 0.5)), Cylinder((3.0, 1.0), 0.3)])
    occ, origin = w.rasterize(0.1)
    assert occ.shape == (20, 40) and origin == (0.0, 0.0) and occ.dtype == np.uint8
    assert occ[10, 10] == 1 and occ[10, 30] == 1 and occ[2, 2] == 0 and occ[10, 20] == 0
    assert occ[:, :20].sum() == 25  # 0.5 x 0.5 m box = 5 x 5 cells of 0.1 m
    assert abs(occ[:, 20:].sum() * 0.01 - np.pi * 0.09) < 0.05
    # a yawed wall covers its length in cells
    w2 = World("t", (0.0, 0.0, 4.0, 4.0), (0, 0, 0), (1, 1, 0), [wall((0.5, 0.5), (3.5, 3.5), 0.2)])
    occ2, _ = w2.rasterize(0.05)
    assert occ2[40, 40] == 1 and occ2[40, 60] == 0
    # (at 45 deg a 0.2 m band holds 5 or 6 diagonals of 0.05 m cell centres: lattice error up to ~15%)
    assert occ2.sum() * 0.0025 == pytest.approx((np.hypot(3, 3) + 0.2) * 0.2, rel=0.15)


def test_nav2_map_round_trip(tmp_path):
    world = World.load("doorway")
    path = world.write_nav2_map(tmp_path / "doorway.yaml", 0.05)
    assert path.exists() and (tmp_path / "doorway.pgm").exists()
    back = World.from_nav2_map(path)
    assert back.bounds == pytest.approx(world.bounds)
    occ, _ = world.rasterize(0.05)
    occ_back, _ = back.rasterize(0.05)
    np.testing.assert_array_equal(occ, occ_back)
    # merged into a handful of boxes, not one per cell
    assert len(back.obstacles) < 20 and occ.sum() > 1000
    # World.load recognises a nav2 map file
    assert len(World.load(path).obstacles) == len(back.obstacles)


def test_merge_cells_covers_exactly_the_cells():
    rng = np.random.default_rng(3)
    occ = rng.random((30, 40)) < 0.3
    occ[5:15, 10:20] = True
    cover = np.zeros_like(occ, int)
    rects = merge_cells_into_rectangles(occ)
    for r0, r1, c0, c1 in rects:
        cover[r0:r1, c0:c1] += 1
    np.testing.assert_array_equal(cover, occ.astype(int))
    assert len(rects) < occ.sum()


def test_random_obstacles_are_seeded_and_keep_a_passage():
    a, b = World.load("corridor"), World.load("corridor")
    assert a.obstacles == b.obstacles
    c = World.load("corridor", seed=2)
    assert c.obstacles != a.obstacles
    for world in (a, c, World.load("forest")):
        gap = world.random["min_passage"]
        assert _connected(world, gap - 0.1)
    # every random corridor obstacle keeps min_gap (less a cell) from all others and the walls
    walls = a.obstacles[:4]
    for i, ob in enumerate(a.obstacles[4:]):
        others = World("t", a.bounds, a.start, a.goal, walls + [o for j, o in enumerate(a.obstacles[4:]) if j != i])
        d = ndimage.distance_transform_edt(others.rasterize(0.05)[0] == 0) * 0.05
        mine = World("t", a.bounds, a.start, a.goal, [ob]).rasterize(0.05)[0].astype(bool)
        assert d[mine].min() >= a.random["min_gap"] - 0.08


def test_doorway_forces_the_door():
    world = World.load("doorway")
    # a 0.5 m long robot fits through sideways (needs 0.5 m), but nothing 0.85 m wide gets to the goal
    assert _connected(world, 0.6)
    assert not _connected(world, 0.85)
    # the door is in the wall between start and goal, parallel to the start heading
    occ, _ = world.rasterize(0.05)
    row = int((-1.0 - world.bounds[1]) / 0.05)
    inside = slice(int((2.0 - world.bounds[0]) / 0.05), int((7.0 - world.bounds[0]) / 0.05))
    gap = np.flatnonzero(occ[row, inside] == 0)
    assert len(gap) * 0.05 == pytest.approx(0.8, abs=0.06)


def test_bad_world_descriptions_fail_clearly():
    with pytest.raises(FileNotFoundError, match="corridor"):
        World.load("no_such_world")
    with pytest.raises(ValueError, match="unknown obstacle type"):
        World.from_dict({"bounds": [0, 0, 1, 1], "obstacles": [{"type": "sphere"}]})
    with pytest.raises(ValueError, match="bounds"):
        World.from_dict({"bounds": [0, 0, -1, 1]})


def test_make_maps_script(tmp_path):
    out = subprocess.run([sys.executable, str(ROOT / "scripts/make_maps.py"), "--out", str(tmp_path),
                          "doorway", "open"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "doorway.yaml").exists() and (tmp_path / "open.pgm").exists()
    bad = subprocess.run([sys.executable, str(ROOT / "scripts/make_maps.py"), "--out", str(tmp_path),
                          "nowhere"], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "nowhere" in bad.stderr
