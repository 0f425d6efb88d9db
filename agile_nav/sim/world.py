"""Worlds: primitive obstacles on a flat floor, from `config/worlds/<name>.yaml` or from a nav2 map.

One description feeds both the MuJoCo scene (`agile_nav.sim.scene`) and the nav2 map written for
offline planning, so the planner can be tried on the very world the robot drives in.

```yaml
name: doorway
bounds: [xmin, ymin, xmax, ymax]      # map extent, metres
start: [x, y, yaw]
goal: [x, y, yaw]
seed: 1
obstacles:
  - {type: box, center: [x, y], size: [sx, sy], yaw: 0.0, height: 1.0}
  - {type: cylinder, center: [x, y], radius: r, height: 1.0}
  - {type: wall, from: [x0, y0], to: [x1, y1], thickness: 0.1, height: 1.0}
random: {...}                          # optional, see RandomObstacles
```
Walls become boxes on load; `random` obstacles are drawn (seeded) after the explicit ones, each kept
`min_gap` away from everything placed before, and only while start and goal stay connected through free
space at least `min_passage` wide (so a passage is guaranteed by construction).
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Union

import numpy as np
import yaml
from scipy import ndimage

from agile_nav.params import package_root
from agile_nav.gridmap import GridMap

DEFAULT_HEIGHT = 1.0


@dataclass(frozen=True)
class Box:
    """Upright box: centre (x, y), full side lengths (sx, sy) before rotating by yaw."""

    center: tuple[float, float]
    size: tuple[float, float]
    yaw: float = 0.0
    height: float = DEFAULT_HEIGHT

    def contains(self, xy: np.ndarray) -> np.ndarray:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        d = np.asarray(xy, float) - self.center
        lx = c * d[:, 0] + s * d[:, 1]
        ly = -s * d[:, 0] + c * d[:, 1]
        return (np.abs(lx) <= self.size[0] / 2) & (np.abs(ly) <= self.size[1] / 2)

    def aabb(self) -> tuple[float, float, float, float]:
        c, s = abs(math.cos(self.yaw)), abs(math.sin(self.yaw))
        hx = (c * self.size[0] + s * self.size[1]) / 2
        hy = (s * self.size[0] + c * self.size[1]) / 2
        return self.center[0] - hx, self.center[1] - hy, self.center[0] + hx, self.center[1] + hy

    def to_dict(self) -> dict:
        return {"type": "box", "center": list(self.center), "size": list(self.size),
                "yaw": self.yaw, "height": self.height}


@dataclass(frozen=True)
class Cylinder:
    """Upright cylinder: centre (x, y), radius."""

    center: tuple[float, float]
    radius: float
    height: float = DEFAULT_HEIGHT

    def contains(self, xy: np.ndarray) -> np.ndarray:
        d = np.asarray(xy, float) - self.center
        return np.einsum("ij,ij->i", d, d) <= self.radius ** 2

    def aabb(self) -> tuple[float, float, float, float]:
        r = self.radius
        return self.center[0] - r, self.center[1] - r, self.center[0] + r, self.center[1] + r

    def to_dict(self) -> dict:
        return {"type": "cylinder", "center": list(self.center), "radius": self.radius,
                "height": self.height}


Obstacle = Union[Box, Cylinder]


def wall(p0, p1, thickness: float = 0.1, height: float = DEFAULT_HEIGHT) -> Box:
    """A wall segment p0 -> p1 as a box (its ends extended by half the thickness, so corners close)."""
    (x0, y0), (x1, y1) = p0, p1
    length = math.hypot(x1 - x0, y1 - y0) + thickness
    return Box(((x0 + x1) / 2, (y0 + y1) / 2), (length, thickness), math.atan2(y1 - y0, x1 - x0), height)


def obstacle_from_dict(d: dict) -> Obstacle:
    kind = d.get("type")
    h = float(d.get("height", DEFAULT_HEIGHT))
    if kind == "box":
        return Box(_pair(d["center"]), _pair(d["size"]), float(d.get("yaw", 0.0)), h)
    if kind == "cylinder":
        return Cylinder(_pair(d["center"]), float(d["radius"]), h)
    if kind == "wall":
        return wall(_pair(d["from"]), _pair(d["to"]), float(d.get("thickness", 0.1)), h)
    raise ValueError(f"unknown obstacle type {kind!r} in {d!r} (expected box, cylinder or wall)")


def _pair(v) -> tuple[float, float]:
    if len(v) != 2:
        raise ValueError(f"expected [x, y], got {v!r}")
    return float(v[0]), float(v[1])


def _triple(v) -> tuple[float, float, float]:
    if len(v) != 3:
        raise ValueError(f"expected [x, y, yaw], got {v!r}")
    return float(v[0]), float(v[1]), float(v[2])


@dataclass
class RandomObstacles:
    """Seeded random obstacles (the `random:` section of a world file)."""

    count: int = field(default=20, metadata={"help": "obstacles to place (fewer if tries run out)"})
    region: list = field(default_factory=list, metadata={"help": "[xmin, ymin, xmax, ymax] of centres; default bounds"})
    shapes: list = field(default_factory=lambda: ["box", "cylinder"], metadata={"help": "box and/or cylinder"})
    box_size: list = field(default_factory=lambda: [0.3, 1.0], metadata={"help": "side length range, m"})
    cylinder_radius: list = field(default_factory=lambda: [0.15, 0.4], metadata={"help": "radius range, m"})
    random_yaw: bool = field(default=True, metadata={"help": "rotate boxes by a random yaw"})
    height: float = field(default=DEFAULT_HEIGHT, metadata={"help": "obstacle height, m"})
    clear_radius: float = field(default=1.0, metadata={"help": "no obstacle within this of start and goal, m"})
    min_gap: float = field(default=1.2, metadata={"help": "free distance kept to every other obstacle, m"})
    min_passage: float = field(default=1.2, metadata={"help": "start and goal stay connected through gaps this wide, m"})
    max_tries: int = field(default=2000, metadata={"help": "candidate draws before giving up"})
    resolution: float = field(default=0.05, metadata={"help": "grid used for the gap and passage checks, m"})


@dataclass
class World:
    name: str
    bounds: tuple[float, float, float, float]
    start: tuple[float, float, float]
    goal: tuple[float, float, float]
    obstacles: list = field(default_factory=list)
    seed: int = 0
    random: dict | None = None

    # ---------------------------------------------------------------- loading
    @classmethod
    def load(cls, name_or_path: str | os.PathLike, seed: int | None = None) -> "World":
        """A world by name (`config/worlds/<name>.yaml`), by YAML path, or from a nav2 map YAML
        (recognised by its `image:` key). `seed` overrides the file's seed for random obstacles."""
        path = resolve_world_path(name_or_path)
        with open(path) as f:
            doc = yaml.safe_load(f) or {}
        if "image" in doc and "obstacles" not in doc:
            return cls.from_nav2_map(path)
        if seed is not None:
            doc["seed"] = int(seed)
        doc.setdefault("name", path.stem)
        return cls.from_dict(doc)

    @classmethod
    def from_dict(cls, doc: dict) -> "World":
        try:
            bounds = tuple(float(v) for v in doc["bounds"])
            if len(bounds) != 4 or bounds[0] >= bounds[2] or bounds[1] >= bounds[3]:
                raise ValueError(f"bounds must be [xmin, ymin, xmax, ymax], got {doc['bounds']!r}")
            world = cls(
                name=str(doc.get("name", "world")),
                bounds=bounds,
                start=_triple(doc.get("start", [0.0, 0.0, 0.0])),
                goal=_triple(doc.get("goal", [0.0, 0.0, 0.0])),
                obstacles=[obstacle_from_dict(o) for o in doc.get("obstacles", []) or []],
                seed=int(doc.get("seed", 0)),
                random=doc.get("random"),
            )
        except KeyError as e:
            raise ValueError(f"world description lacks {e}") from None
        if world.random:
            spec = RandomObstacles(**world.random)
            world.obstacles += random_obstacles(world, spec, np.random.default_rng(world.seed))
        return world

    def to_dict(self) -> dict:
        """Explicit description (random obstacles already drawn, so no `random:` section)."""
        return {"name": self.name, "bounds": list(self.bounds), "start": list(self.start),
                "goal": list(self.goal), "seed": self.seed,
                "obstacles": [o.to_dict() for o in self.obstacles]}

    # ---------------------------------------------------------------- maps
    def grid_shape(self, resolution: float) -> tuple[int, int]:
        xmin, ymin, xmax, ymax = self.bounds
        return int(round((ymax - ymin) / resolution)), int(round((xmax - xmin) / resolution))

    def rasterize(self, resolution: float = 0.05) -> tuple[np.ndarray, tuple[float, float]]:
        """Occupancy (uint8, 1 = occupied; rows = y upward from row 0, cols = x) and its origin (x0, y0):
        a cell is occupied when its centre lies inside an obstacle."""
        occ = np.zeros(self.grid_shape(resolution), np.uint8)
        for ob in self.obstacles:
            rows, cols, mask = _cells_of(ob, self.bounds, resolution, occ.shape)
            if mask is not None:
                occ[rows, cols] |= mask
        return occ, (self.bounds[0], self.bounds[1])

    def write_nav2_map(self, path_yaml: str | os.PathLike, resolution: float = 0.05) -> Path:
        """nav2 map_server files: `<path>.yaml` and a `.pgm` beside it (occupied black, free white)."""
        occ, origin = self.rasterize(resolution)
        return GridMap(occ > 0, resolution, origin).save_nav2(path_yaml)

    @classmethod
    def from_nav2_map(cls, path_yaml: str | os.PathLike, height: float = DEFAULT_HEIGHT,
                      start=(0.0, 0.0, 0.0), goal=(0.0, 0.0, 0.0)) -> "World":
        """A world whose obstacles are the map's occupied cells extruded to boxes; runs of cells in a row
        and equal runs in consecutive rows are merged, so a wall is one box, not hundreds."""
        grid = GridMap.load_nav2(path_yaml, unknown_is_occupied=False)
        occ, resolution, origin = grid.occupied, grid.resolution, grid.origin_xy
        h, w = occ.shape
        bounds = (origin[0], origin[1], origin[0] + w * resolution, origin[1] + h * resolution)
        boxes = []
        for r0, r1, c0, c1 in merge_cells_into_rectangles(occ):
            cx = origin[0] + (c0 + c1) / 2 * resolution
            cy = origin[1] + (r0 + r1) / 2 * resolution
            boxes.append(Box((cx, cy), ((c1 - c0) * resolution, (r1 - r0) * resolution), 0.0, height))
        return cls(name=Path(path_yaml).stem, bounds=bounds, start=_triple(start), goal=_triple(goal),
                   obstacles=boxes)


def resolve_world_path(name_or_path: str | os.PathLike) -> Path:
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") and p.exists():
        return p
    cand = package_root() / "config" / "worlds" / f"{p.name if p.suffix == '' else p.stem}.yaml"
    if cand.exists():
        return cand
    known = sorted(q.stem for q in (package_root() / "config" / "worlds").glob("*.yaml"))
    raise FileNotFoundError(f"no world {str(name_or_path)!r}: not a file, and not one of {known}")


def list_worlds() -> list[str]:
    return sorted(q.stem for q in (package_root() / "config" / "worlds").glob("*.yaml"))


def _cells_of(ob: Obstacle, bounds, resolution: float, shape):
    """(row slice, col slice, bool mask) of the grid cells whose centres lie inside `ob`."""
    x0, y0, x1, y1 = ob.aabb()
    c0 = max(int(math.floor((x0 - bounds[0]) / resolution)), 0)
    c1 = min(int(math.ceil((x1 - bounds[0]) / resolution)), shape[1])
    r0 = max(int(math.floor((y0 - bounds[1]) / resolution)), 0)
    r1 = min(int(math.ceil((y1 - bounds[1]) / resolution)), shape[0])
    if c0 >= c1 or r0 >= r1:
        return None, None, None
    xs = bounds[0] + (np.arange(c0, c1) + 0.5) * resolution
    ys = bounds[1] + (np.arange(r0, r1) + 0.5) * resolution
    gx, gy = np.meshgrid(xs, ys)
    mask = ob.contains(np.column_stack([gx.ravel(), gy.ravel()])).reshape(gx.shape)
    return slice(r0, r1), slice(c0, c1), mask.astype(np.uint8)


def random_obstacles(world: World, spec: RandomObstacles, rng: np.random.Generator) -> list:
    """Draw obstacles one by one, keeping each only if it stays `min_gap` from all others and start and
    goal remain connected through `min_passage`-wide free space."""
    res = spec.resolution
    region = spec.region or list(world.bounds)
    occ, _ = world.rasterize(res)
    shape = occ.shape
    start_cell = _cell(world.start, world.bounds, res)
    goal_cell = _cell(world.goal, world.bounds, res)
    dist = ndimage.distance_transform_edt(occ == 0) * res
    placed: list = []
    for _ in range(spec.max_tries):
        if len(placed) >= spec.count:
            break
        ob = _draw(spec, region, rng)
        rows, cols, mask = _cells_of(ob, world.bounds, res, shape)
        if mask is None or not mask.any():
            continue
        sel = mask.astype(bool)
        if np.min(dist[rows, cols][sel]) < spec.min_gap:
            continue
        if any(_min_distance(ob, p[:2], rows, cols, sel, world.bounds, res) < spec.clear_radius
               for p in (world.start, world.goal)):
            continue
        trial = occ.copy()
        trial[rows, cols] |= mask
        trial_dist = ndimage.distance_transform_edt(trial == 0) * res
        if not _connected(trial_dist > spec.min_passage / 2, start_cell, goal_cell):
            continue
        occ, dist = trial, trial_dist
        placed.append(ob)
    return placed


def _draw(spec: RandomObstacles, region, rng) -> Obstacle:
    cx = float(rng.uniform(region[0], region[2]))
    cy = float(rng.uniform(region[1], region[3]))
    kind = spec.shapes[int(rng.integers(len(spec.shapes)))]
    if kind == "box":
        sx, sy = (float(v) for v in rng.uniform(spec.box_size[0], spec.box_size[1], 2))
        yaw = float(rng.uniform(-math.pi / 2, math.pi / 2)) if spec.random_yaw else 0.0
        return Box((round(cx, 3), round(cy, 3)), (round(sx, 3), round(sy, 3)), round(yaw, 3), spec.height)
    if kind == "cylinder":
        r = float(rng.uniform(spec.cylinder_radius[0], spec.cylinder_radius[1]))
        return Cylinder((round(cx, 3), round(cy, 3)), round(r, 3), spec.height)
    raise ValueError(f"random shapes must be box or cylinder, got {kind!r}")


def _cell(p, bounds, res) -> tuple[int, int]:
    return int((p[1] - bounds[1]) / res), int((p[0] - bounds[0]) / res)


def _min_distance(ob, p, rows, cols, sel, bounds, res) -> float:
    ys = bounds[1] + (np.arange(rows.start, rows.stop) + 0.5) * res
    xs = bounds[0] + (np.arange(cols.start, cols.stop) + 0.5) * res
    gx, gy = np.meshgrid(xs, ys)
    return float(np.min(np.hypot(gx[sel] - p[0], gy[sel] - p[1])))


def _connected(free: np.ndarray, a: tuple[int, int], b: tuple[int, int]) -> bool:
    h, w = free.shape
    if not (0 <= a[0] < h and 0 <= a[1] < w and 0 <= b[0] < h and 0 <= b[1] < w):
        return False
    if not (free[a] and free[b]):
        return False
    labels, _ = ndimage.label(free)
    return labels[a] == labels[b]


def merge_cells_into_rectangles(occ: np.ndarray) -> list[tuple[int, int, int, int]]:
    """Cover the True cells with rectangles (r0, r1, c0, c1), half-open: runs along each row, then runs
    with the same columns in consecutive rows merged."""
    open_runs: dict[tuple[int, int], int] = {}  # (c0, c1) -> first row
    rects = []
    for r in range(occ.shape[0] + 1):
        runs = set(_row_runs(occ[r])) if r < occ.shape[0] else set()
        for key in list(open_runs):
            if key not in runs:
                rects.append((open_runs.pop(key), r, key[0], key[1]))
        for key in runs:
            open_runs.setdefault(key, r)
    return rects


def _row_runs(row: np.ndarray) -> list[tuple[int, int]]:
    padded = np.concatenate([[False], row.astype(bool), [False]])
    edges = np.flatnonzero(padded[1:] != padded[:-1])
    return list(zip(edges[::2].tolist(), edges[1::2].tolist()))
