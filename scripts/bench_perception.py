#!/usr/bin/env python3
"""Perception benchmark (not a test): odometry ms per scan and drift at 10k / 20k rays, mapping update ms,
EDF ms, and map F1, on the simulator's lidar carried along a clear path through the `corridor` world.

    .venv/bin/python scripts/bench_perception.py [--length 20] [--rays 10000 20000] [--voxel 0.15]

Wall-clock ms suffer from whatever else runs on the 2 cores; `cpu` is this process's CPU time per scan
(KISS-ICP runs single-threaded here), the figure to compare between runs. Baseline in the same run:
the kiss-icp library's KissICP with its default voxel (max_range / 100), registering the same scans
in lidar_link. Targets: < 50 ms per 10k-ray scan; map + EDF < 20 ms.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from kiss_icp.config import KISSConfig  # noqa: E402
from kiss_icp.kiss_icp import KissICP  # noqa: E402

from agile_nav.eval.perception import KinematicLidar, clear_path, map_scores  # noqa: E402
from agile_nav.perception.occupancy import LocalMapper, MappingConfig, edf_on_grid  # noqa: E402
from agile_nav.perception.odometry import LidarOdometry, OdometryConfig  # noqa: E402
from agile_nav.sim.world import World  # noqa: E402


def stats(ms) -> str:
    ms = np.asarray(ms)
    return f"median {np.median(ms):6.1f} ms  p95 {np.percentile(ms, 95):6.1f} ms"


def timed(fn, arg_tuples) -> tuple[list, list]:
    """Wall and CPU ms of fn(*args) for each args."""
    ms, cpu = [], []
    for args in arg_tuples:
        t0, c0 = time.perf_counter(), time.process_time()
        fn(*args)
        ms.append((time.perf_counter() - t0) * 1e3)
        cpu.append((time.process_time() - c0) * 1e3)
    return ms, cpu


def drift(pose, truth, travelled) -> tuple[float, float]:
    err = float(np.linalg.norm(pose[:2, 3] - truth[:2, 3]))
    dyaw = np.arctan2(pose[1, 0], pose[0, 0]) - np.arctan2(truth[1, 0], truth[0, 0])
    return err / travelled * 100.0, abs(np.rad2deg(np.arctan2(np.sin(dyaw), np.cos(dyaw)))) / travelled * 10.0


def run_odometry(path, lidar, scans, cfg: OdometryConfig, level: bool):
    odo = LidarOdometry(cfg)
    ms, cpu, poses = [], [], []
    for k, scan in enumerate(scans):
        t0, c0 = time.perf_counter(), time.process_time()
        r = odo.register(scan, 0.1 * k, None, (0.0, 0.0) if level else None)
        ms.append((time.perf_counter() - t0) * 1e3)
        cpu.append((time.process_time() - c0) * 1e3)
        poses.append(r.estimate.pose if r.ok else poses[-1])
    return ms, cpu, poses


def run_library_default(scans, base_from_lidar):
    kc = KISSConfig()
    kc.data.max_range, kc.data.min_range, kc.data.deskew = 40.0, 0.3, False
    kc.mapping.voxel_size = kc.data.max_range / 100.0  # what kiss-icp's load_config would pick
    kc.registration.max_num_threads = 1
    icp = KissICP(kc)
    ms, cpu = [], []
    for scan in scans:
        t0, c0 = time.perf_counter(), time.process_time()
        icp.register_frame(np.asarray(scan, np.float64), np.empty(0))
        ms.append((time.perf_counter() - t0) * 1e3)
        cpu.append((time.process_time() - c0) * 1e3)
    return ms, cpu, base_from_lidar @ icp.last_pose @ np.linalg.inv(base_from_lidar)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--length", type=float, default=20.0, help="path length along x (m)")
    ap.add_argument("--rays", type=int, nargs="+", default=[10000, 20000])
    ap.add_argument("--voxel", type=float, default=OdometryConfig().voxel_size)
    args = ap.parse_args()

    world = World.load("corridor")
    path = clear_path(world, x_range=(1.0, 1.0 + args.length))
    travelled = float(np.sum(np.hypot(*np.diff(path[:, :2], axis=0).T)))
    print(f"corridor path: {len(path)} scans over {travelled:.2f} m (0.1 m per scan, 10 Hz)\n")

    for rays in args.rays:
        lidar = KinematicLidar(world, rays=rays)
        t0 = time.perf_counter()
        scans = [lidar.scan(*p) for p in path]
        cast_ms = (time.perf_counter() - t0) * 1e3 / len(scans)
        truth = [lidar.base_pose(*p) for p in path]
        cfg = OdometryConfig(voxel_size=args.voxel, initial_pose=[path[0, 0], path[0, 1], lidar.height, 0.0, 0.0, path[0, 2]])
        print(f"== {rays} rays ({np.mean([len(s) for s in scans]):.0f} returns per scan, lidar cast {cast_ms:.1f} ms)")
        base_ms, base_cpu, base_pose = run_library_default(scans, LidarOdometry(cfg).base_from_lidar)
        rel = np.linalg.inv(truth[0]) @ truth[-1]
        b_t, b_y = drift(truth[0] @ base_pose, truth[0] @ rel, travelled)
        print(f"  baseline KissICP, library voxel 0.4 m : {stats(base_ms)}  cpu {np.median(base_cpu):5.1f} ms  "
              f"drift {b_t:5.2f} % , {b_y:.2f} deg/10 m")
        for level in (False, True):
            ms, cpu, poses = run_odometry(path, lidar, scans, cfg, level)
            d_t, d_y = drift(poses[-1], truth[-1], travelled)
            name = f"LidarOdometry voxel {args.voxel} m" + (" + IMU level" if level else "")
            print(f"  {name:37s} : {stats(ms)}  cpu {np.median(cpu):5.1f} ms  drift {d_t:5.2f} % , "
                  f"{d_y:.2f} deg/10 m  (x {np.median(cpu) / np.median(base_cpu):.2f} baseline cpu)")
        if rays == args.rays[0]:
            odo_poses = poses
            map_scans, map_lidar = scans, lidar

    print("\n== mapping (first ray count), grid of the world's bounds at 0.05 m")
    occ, _ = world.rasterize(0.05)
    for label, poses in (("true poses", [map_lidar.base_pose(*p) for p in path]), ("odometry poses", odo_poses)):
        mapper = LocalMapper(MappingConfig(bounds=list(world.bounds)))
        ms, cpu = timed(lambda T, scan: mapper.integrate(scan, T), zip(poses, map_scans))
        edf_ms, edf_cpu = timed(lambda: edf_on_grid(mapper.distance_field(), mapper.grid), [()] * 20)
        s = map_scores(mapper.grid.occupied(), mapper.grid.observed, occ)
        print(f"  {label:15s}: integrate {stats(ms)} cpu {np.median(cpu):.1f} ms | EDF {mapper.grid.height}x"
              f"{mapper.grid.width} {stats(edf_ms)} cpu {np.median(edf_cpu):.1f} ms | map + EDF "
              f"{np.median(ms) + np.median(edf_ms):.1f} ms (cpu {np.median(cpu) + np.median(edf_cpu):.1f} ms)")
        print(f"  {'':15s}  F1 {s.f1:.3f} (precision {s.precision:.3f}, recall {s.recall:.3f}, 1-cell tolerance; "
              f"strict {s.strict_f1:.3f})")
    big = LocalMapper(MappingConfig())  # the default 40 m x 20 m grid
    for T, scan in zip([map_lidar.base_pose(*p) for p in path[:20]], map_scans[:20]):
        big.integrate(scan, T)
    edf_ms, edf_cpu = timed(lambda: edf_on_grid(big.distance_field(), big.grid), [()] * 20)
    print(f"  EDF on the default {big.grid.height}x{big.grid.width} grid: {stats(edf_ms)} cpu {np.median(edf_cpu):.1f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
