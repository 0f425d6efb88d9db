"""Offline evaluation of the perception rooms against a simulated world (tests and scripts/bench_perception).

- `clear_path(world, ...)`: a smooth path along x that keeps clear of the obstacles (dynamic programming
  over lateral offsets on the world's clearance map), with yaw along the direction of travel.
- `KinematicLidar(world, rays)`: the simulator's lidar carried along a path by setting the free joint
  (no walking), returning scans in lidar_link and the true base poses.
- `map_scores(...)`: precision / recall / F1 of a grid's occupied cells against the world's own map.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import mujoco
import numpy as np

from agile_nav.geometry import pose_matrix
from agile_nav.robot import model as robot
from agile_nav.sim.simulator import SimConfig, Simulator
from agile_nav.sim.world import World


def clear_path(world: World, x_range=(1.0, 21.0), step: float = 0.1, y_limit: float = 3.5,
               min_clearance: float = 0.45, resolution: float = 0.05) -> np.ndarray:
    """(N, 3) [x, y, yaw] every `step` m of x, starting and ending on y = 0."""
    occ, origin = world.rasterize(resolution)
    clearance = cv2.distanceTransform((1 - occ).astype(np.uint8), cv2.DIST_L2, 5) * resolution
    xs = np.arange(x_range[0], x_range[1] + 1e-9, step)
    ys = np.arange(-y_limit, y_limit + 1e-9, resolution)
    rows = ((ys - origin[1]) / resolution).astype(int)
    cols = ((xs - origin[0]) / resolution).astype(int)
    C = np.minimum(clearance[np.ix_(rows, cols)].T, 1.2)  # (len(xs), len(ys)): more is better, up to 1.2 m
    cost = np.where(np.abs(ys) < resolution, 0.0, np.inf)
    back = np.zeros((len(xs), len(ys)), int)
    for i in range(1, len(xs)):
        best, arg = np.full(len(ys), np.inf), np.arange(len(ys))
        for dj in range(-2, 3):  # lateral moves of up to 2 cells per step
            src = np.arange(len(ys)) - dj
            ok = (src >= 0) & (src < len(ys))
            tot = np.full(len(ys), np.inf)
            tot[ok] = cost[src[ok]] + 0.3 * abs(dj)
            better = tot < best
            best[better], arg[better] = tot[better], src[better]
        cost = best - 3.0 * C[i] + np.where(C[i] < min_clearance, np.inf, 0.0)
        back[i] = arg
    j = int(np.argmin(cost + np.where(np.abs(ys) < resolution, 0.0, 1e6)))
    path_y = np.zeros(len(xs))
    for i in range(len(xs) - 1, -1, -1):
        path_y[i] = ys[j]
        j = back[i, j]
    path_y = np.convolve(np.pad(path_y, 10, mode="edge"), np.ones(21) / 21, mode="valid")
    yaw = np.arctan2(np.gradient(path_y), np.gradient(xs))
    return np.stack([xs, path_y, yaw], axis=1)


@dataclass
class KinematicLidar:
    """The simulator's lidar moved along a path without physics."""

    world: World
    rays: int = 10000
    seed: int = 0

    def __post_init__(self):
        self.sim = Simulator(SimConfig(lidar_rays=self.rays, seed=self.seed, lidar_stream=False), self.world)
        m = self.sim.model
        self._qa = m.jnt_qposadr[m.joint(robot.FREE_JOINT).id]
        self.height = float(self.sim.data.qpos[self._qa + 2])  # standing trunk height

    def base_pose(self, x: float, y: float, yaw: float) -> np.ndarray:
        return pose_matrix([x, y, self.height, 0.0, 0.0, yaw])

    def scan(self, x: float, y: float, yaw: float) -> np.ndarray:
        """An instantaneous scan (N, 3) float32 in lidar_link with the trunk at (x, y, yaw), standing."""
        d, qa = self.sim.data, self._qa
        d.qpos[qa:qa + 3] = (x, y, self.height)
        d.qpos[qa + 3:qa + 7] = (np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2))
        mujoco.mj_forward(self.sim.model, d)
        return self.sim.lidar_scan()[0]

    def obstacle_geom(self, xy) -> int:
        """Id of the obstacle geom nearest to xy."""
        m = self.sim.model
        ids = [g for g in range(m.ngeom) if (m.geom(g).name or "").startswith("obstacle_")]
        pos = np.array([self.sim.data.geom_xpos[g][:2] for g in ids])
        return ids[int(np.argmin(np.linalg.norm(pos - np.asarray(xy), axis=1)))]

    def remove_geom(self, geom: int) -> None:
        """Move an obstacle far below the floor (the lidar no longer sees it)."""
        self.sim.model.geom_pos[geom] = (0.0, 0.0, -100.0)
        mujoco.mj_forward(self.sim.model, self.sim.data)


@dataclass
class MapScores:
    precision: float
    recall: float
    f1: float
    strict_f1: float  # same cells, no tolerance
    map_cells: int
    truth_cells: int


def map_scores(occupied: np.ndarray, observed: np.ndarray, truth: np.ndarray, tolerance_cells: int = 1) -> MapScores:
    """Occupied cells of a map against the world's map on the same grid.

    Precision: map-occupied cells within `tolerance_cells` of a true obstacle cell. Recall: true obstacle
    cells within the sensor's reach (the cell or a neighbour observed by the map: an obstacle's hidden
    interior and back sides never are) that have a map-occupied cell within the tolerance. The tolerance
    absorbs the half-cell disagreement between where a surface hit lands and the world raster's rule
    (a cell is occupied when its centre is inside the obstacle); `strict_f1` has none.
    """
    k = np.ones((2 * tolerance_cells + 1,) * 2, np.uint8)
    M, G = occupied.astype(bool), truth.astype(bool)
    G_near = cv2.dilate(G.astype(np.uint8), k).astype(bool)
    M_near = cv2.dilate(M.astype(np.uint8), k).astype(bool)
    reach = G & cv2.dilate(observed.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    precision = float(np.sum(M & G_near) / max(M.sum(), 1))
    recall = float(np.sum(reach & M_near) / max(reach.sum(), 1))
    f1 = 2 * precision * recall / max(precision + recall, 1e-12)
    tp, fp, fn = np.sum(M & G), np.sum(M & ~G), np.sum(reach & ~M)
    strict = float(2 * tp / max(2 * tp + fp + fn, 1))
    return MapScores(precision, recall, f1, strict, int(M.sum()), int(reach.sum()))
