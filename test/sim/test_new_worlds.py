"""The worlds of the complete search: rooms, narrow_door and clutter load, have the doors and density their
files promise, and write nav2 maps that read back."""
import numpy as np
import pytest
from scipy import ndimage

from agile_nav.gridmap import GridMap
from agile_nav.sim.world import World, list_worlds


def _free_run_widths(world, x, y0, y1, res=0.01):
    """Widths (m) of the free runs along the vertical line x between y0 and y1 (a wall's doors)."""
    occ, origin = world.rasterize(res)
    col = int(round((x - origin[0]) / res))
    ys = origin[1] + (np.arange(occ.shape[0]) + 0.5) * res
    column = (occ[:, col] == 0) & (ys > y0) & (ys < y1)
    labels, n = ndimage.label(column)
    return sorted(np.bincount(labels.ravel())[1:] * res)


def test_new_worlds_are_listed():
    assert {"rooms", "narrow_door", "clutter"} <= set(list_worlds())


def test_rooms_have_offset_doors_of_055_to_08_m():
    w = World.load("rooms")
    doors = []
    for x in (4.0, 8.0, 12.0):
        widths = _free_run_widths(w, x, -3.0, 3.0)  # inside the outer walls
        assert len(widths) == 1  # one door per wall
        doors.append(widths[0])
    assert doors == pytest.approx([0.8, 0.65, 0.55], abs=0.02)


def test_narrow_door_is_the_doorway_scene_with_a_055_m_door():
    w, d = World.load("narrow_door"), World.load("doorway")
    assert (w.bounds, w.start, w.goal) == (d.bounds, d.start, d.goal)
    occ, origin = w.rasterize(0.01)
    xs = origin[0] + (np.arange(occ.shape[1]) + 0.5) * 0.01
    row = (occ[int(round((-1.0 - origin[1]) / 0.01))] == 0) & (xs > -1.85) & (xs < 10.85)  # inside the room
    labels, _ = ndimage.label(row)
    widths = np.bincount(labels.ravel())[1:] * 0.01
    assert len(widths) == 1 and widths[0] == pytest.approx(0.55, abs=0.02)


def test_clutter_is_dense():
    w = World.load("clutter")
    assert (w.bounds[2] - w.bounds[0], w.bounds[3] - w.bounds[1]) == (31.0, 9.0)
    assert len(w.obstacles) >= 60  # walls, baffles and the random clutter
    occ, _ = w.rasterize(0.05)
    corridor, _ = World.load("corridor").rasterize(0.05)
    assert occ.mean() > 1.4 * corridor.mean()  # 9.2 % of the map against the corridor's 6.1 %


@pytest.mark.parametrize("name", ["rooms", "narrow_door", "clutter"])
def test_new_world_nav2_map_round_trip(tmp_path, name):
    w = World.load(name)
    path = w.write_nav2_map(tmp_path / f"{name}.yaml")
    back = GridMap.load_nav2(path)
    occ, _ = w.rasterize(0.05)
    np.testing.assert_array_equal(back.occupied, occ > 0)
