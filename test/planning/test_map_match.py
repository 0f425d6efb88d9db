"""The known-map fit check (`planning.map_match`): obstacles observed at the right pose lie on the known
map; observed at a pose 1 m and 0.3 rad off (a wrong initial pose), most do not."""
import math

import numpy as np

from agile_nav.gridmap import DistanceField, GridMap
from agile_nav.planning.map_match import MapFit, MapFitConfig, map_fit, observed_obstacles
from agile_nav.sim.world import World


def _known(name: str):
    world = World.load(name)
    occ, origin = world.rasterize(0.05)
    gm = GridMap(occ, 0.05, origin)
    return world, gm, DistanceField.from_gridmap(gm)


def _seen_from(gm: GridMap, xy, radius: float = 5.0) -> np.ndarray:
    """The surface cells of the known obstacles within `radius` of xy (what a lidar there would hit)."""
    occ = gm.occupied
    free_nb = np.zeros_like(occ)
    free_nb[1:, :] |= ~occ[:-1, :]
    free_nb[:-1, :] |= ~occ[1:, :]
    free_nb[:, 1:] |= ~occ[:, :-1]
    free_nb[:, :-1] |= ~occ[:, 1:]
    values = np.where(occ & free_nb, 100, 0).astype(np.int8)
    pts = observed_obstacles(values, gm.resolution, gm.origin_xy, 65)
    return pts[np.hypot(*(pts - xy).T) < radius]


def _moved(pts, about, dxy, dyaw):
    """Points as mapped from a pose that is off by (dxy, dyaw): rotated about the robot, then shifted."""
    c, s = math.cos(dyaw), math.sin(dyaw)
    rel = pts - about
    return about + np.column_stack([c * rel[:, 0] - s * rel[:, 1], s * rel[:, 0] + c * rel[:, 1]]) + dxy


def test_obstacles_seen_at_the_right_pose_fit_and_a_wrong_pose_does_not():
    cfg = MapFitConfig()
    for name in ("doorway", "rooms", "clutter", "forest"):
        world, gm, known = _known(name)
        robot = np.array(world.start[:2])
        pts = _seen_from(gm, robot)
        assert len(pts) > cfg.map_fit_min_cells
        right = map_fit(known, pts, cfg.map_fit_tolerance)
        assert right.fits(cfg) and right.fit > 0.95, (name, right)
        # 5 cm of lidar and mapping noise is no wrong pose
        noisy = map_fit(known, pts + np.random.default_rng(0).normal(0, 0.05, pts.shape), cfg.map_fit_tolerance)
        assert noisy.fits(cfg), (name, noisy)
        for dxy, dyaw in (((1.0, 0.0), 0.3), ((0.8, 0.5), 0.0), ((0.0, 0.0), 0.3)):
            wrong = map_fit(known, _moved(pts, robot, np.array(dxy), dyaw), cfg.map_fit_tolerance)
            assert wrong.fits(cfg) is False, (name, dxy, dyaw, wrong)


def test_too_few_cells_or_none_inside_the_known_map_is_not_judged():
    _, gm, known = _known("doorway")
    cfg = MapFitConfig()
    assert map_fit(known, np.zeros((0, 2)), 0.2).fits(cfg) is None
    assert map_fit(known, np.array([[500.0, 500.0]] * 100), 0.2).cells == 0
    few = map_fit(known, np.array([[0.0, 0.0]] * (cfg.map_fit_min_cells - 1)), 0.2)  # free space, too few
    assert few.fit == 0.0 and few.fits(cfg) is None
    assert MapFit(0.0, 1000).fits(MapFitConfig(map_fit_min=0.0)) is None  # 0 turns the check off
