#!/usr/bin/env python3
"""Write the nav2 map (YAML + PGM) of every world in config/worlds/, or of the worlds named.

    python scripts/make_maps.py --out /tmp/maps [--resolution 0.05] [--png] [corridor doorway ...]
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from agile_nav.sim.world import World, list_worlds  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("worlds", nargs="*", help="world names or YAML paths (default: all in config/worlds)")
    ap.add_argument("--out", required=True, help="output directory")
    ap.add_argument("--resolution", type=float, default=0.05, help="cell size, m")
    ap.add_argument("--seed", type=int, default=None, help="override the worlds' random seed")
    ap.add_argument("--png", action="store_true", help="also write a PNG preview with start and goal")
    args = ap.parse_args(argv)
    if args.resolution <= 0:
        print("--resolution must be positive", file=sys.stderr)
        return 2
    out = Path(args.out)
    for name in args.worlds or list_worlds():
        try:
            world = World.load(name, seed=args.seed)
        except (FileNotFoundError, ValueError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        path = world.write_nav2_map(out / f"{world.name}.yaml", args.resolution)
        print(f"{world.name}: {len(world.obstacles)} obstacles -> {path}")
        if args.png:
            _preview(world, out / f"{world.name}.png", args.resolution)
    return 0


def _preview(world: World, path: Path, resolution: float) -> None:
    import cv2
    import numpy as np

    occ, origin = world.rasterize(resolution)
    img = np.where(occ > 0, 0, 255).astype(np.uint8)
    img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    for (x, y, _), color in ((world.start, (0, 0, 255)), (world.goal, (0, 160, 0))):
        c = int((x - origin[0]) / resolution), int((y - origin[1]) / resolution)
        cv2.circle(img, c, max(2, int(0.25 / resolution)), color, -1)
    cv2.imwrite(str(path), img[::-1])


if __name__ == "__main__":
    sys.exit(main())
