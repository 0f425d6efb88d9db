#!/usr/bin/env python3
"""Lidar odometry on recorded missions (not a test): each bag's /points replayed offline through
`LidarOdometry` as the odometry node runs it (IMU levelling and standstill check, initial_pose from the
bag's /odom), scored against /ground_truth/odom, with several configurations side by side (defaults first).

    nice -n 10 .venv/bin/python scripts/bench_odometry.py [BAG ...] [--config NAME:FIELD=VALUE,...]
        [--cache DIR] [--check] [--trace]

Default bags: the closed-loop missions on /odom of scripts/experiments.py, /work/exp/docs/experiments/
{doorway_full,rooms_full,clutter_full,corridor_full,doorway_full-id,clutter_full-id,corridor_full-id}/bag
(a bag directory holding only its metadata.yaml is refused: record it again with scripts/experiments.py
or scripts/demo.sh, or pass other bags). `--config` adds a configuration: OdometryConfig field overrides
(Python literals), e.g. `--config v10:voxel_size=0.1`, `--config no_hold:still_gyro_max=0`.
Per bag and configuration: distance walked, final planar position error, drift (% of the distance
walked), max error, final yaw error, the error when the walk reached 1, 5 and 10 m, CPU ms per scan
(p50 / p95; KISS-ICP runs on one thread, so this is what the scan costs whatever else runs on the cores),
the wall-clock p95 (inflated by the machine's load) and the scans held (standing still), skipped, lost;
then per configuration the mean and worst drift and errors at 5 and 10 m over the bags.
gap50 / gapmax: median and max planar distance between the replay and the /odom the node published in
the bag (the replay reproduces the node only for the configuration the bag was recorded with, and only as
far as these are small); `--check` also scores that published /odom. `--trace` prints the error every 5 s of
the baseline and the last configuration. Decoded bags are cached as pickles in --cache.
"""
from __future__ import annotations

import argparse
import ast
import dataclasses
import pickle
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from agile_nav.eval.perception import OdometryBag, odometry_errors, replay_odometry, trajectory_gap  # noqa: E402
from agile_nav.perception.odometry import OdometryConfig  # noqa: E402

# the closed-loop missions on /odom of scripts/experiments.py (docs/experiments/<world>_<method>/bag)
EXPERIMENTS = Path("/work/exp/docs/experiments")
BAGS = [str(EXPERIMENTS / name / "bag") for name in
        ("doorway_full", "rooms_full", "clutter_full", "corridor_full", "doorway_full-id", "clutter_full-id",
         "corridor_full-id")]


def parse_config(text: str) -> tuple[str, OdometryConfig]:
    name, _, body = text.partition(":")
    kw = {}
    for item in filter(None, body.split(",")):
        key, _, value = item.partition("=")
        try:
            kw[key.strip()] = ast.literal_eval(value.strip())
        except (ValueError, SyntaxError):
            kw[key.strip()] = value.strip()
    return name, dataclasses.replace(OdometryConfig(), **kw)


CACHE_VERSION = 2  # bump when OdometryBag changes: older pickles lack its new fields


def bag_name(path: str) -> str:
    p = Path(path)
    return p.parent.name if p.name == "bag" else p.name  # runs keep their bag in <run>/bag


def load(path: str, cache: Path | None) -> OdometryBag:
    if cache is not None:
        f = cache / (bag_name(path) + f".v{CACHE_VERSION}.pkl")
        if f.exists() and f.stat().st_mtime >= max(p.stat().st_mtime for p in Path(path).iterdir()):
            return pickle.loads(f.read_bytes())
    bag = OdometryBag.from_bag(path)
    if cache is not None:
        cache.mkdir(parents=True, exist_ok=True)
        f.write_bytes(pickle.dumps(bag, protocol=pickle.HIGHEST_PROTOCOL))
    return bag


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("bags", nargs="*", default=BAGS)
    ap.add_argument("--config", action="append", default=[], help="NAME:FIELD=VALUE,... (repeatable)")
    ap.add_argument("--cache", type=Path, default=Path("/tmp/agile_nav_bench_odometry"))
    ap.add_argument("--check", action="store_true", help="also score the /odom the node published in each bag")
    ap.add_argument("--trace", action="store_true", help="error every 5 s: baseline and last configuration")
    args = ap.parse_args()
    empty = [p for p in args.bags if Path(p).is_dir() and not any(f.suffix in (".mcap", ".db3") for f in Path(p).iterdir())]
    if empty:
        print("no recorded data (only metadata) in: " + ", ".join(empty) + "; record the missions again "
              "(scripts/experiments.py --rows WORLD/METHOD) or pass other bags", file=sys.stderr)
        return 2
    configs = [("defaults", OdometryConfig())] + [parse_config(c) for c in args.config]
    print(f"{'bag':16s} {'config':14s} {'walked':>6s} {'final m':>7s} {'drift %':>7s} {'max m':>6s} {'yaw deg':>7s} "
          f"{'@1m':>5s} {'@5m':>5s} {'@10m':>5s} {'cpu p50':>7s} {'cpu p95':>7s} {'wall95':>6s} {'held':>4s} "
          f"{'skip':>4s} {'lost':>4s} {'gap50':>6s} {'gapmax':>6s}")
    rows = {name: [] for name, _ in configs}
    for path in args.bags:
        bag = load(path, args.cache)
        if args.check and len(bag.odom_t):
            e_pub = odometry_errors(bag, bag.odom_t, bag.odom_pose)
            print(f"{bag.name:16s} published   {e_pub['walked']:6.1f} {e_pub['final']:7.3f} {e_pub['drift_pct']:7.2f} "
                  f"{e_pub['max']:6.3f} {e_pub['yaw_deg']:7.2f} {e_pub['at'][1.0]:5.2f} {e_pub['at'][5.0]:5.2f} "
                  f"{e_pub['at'][10.0]:5.2f}   (the node's /odom in the bag)")
        traces = []
        for name, cfg in configs:
            r = replay_odometry(bag, cfg)
            e = odometry_errors(bag, r.stamp, r.pose)
            cpu95 = float(np.percentile(r.cpu_ms, 95))
            rows[name].append((e["drift_pct"], e["at"][5.0], e["at"][10.0], cpu95))
            lost = sum(s == "lost" for s in r.states)
            # the replay against the node's own /odom: small only for the configuration the bag was recorded with
            gap = trajectory_gap(r.stamp, r.pose, bag.odom_t, bag.odom_pose) if len(bag.odom_t) else np.array([np.nan])
            print(f"{bag.name:16s} {name:14s} {e['walked']:6.1f} {e['final']:7.3f} {e['drift_pct']:7.2f} {e['max']:6.3f} "
                  f"{e['yaw_deg']:7.2f} {e['at'][1.0]:5.2f} {e['at'][5.0]:5.2f} {e['at'][10.0]:5.2f} "
                  f"{np.percentile(r.cpu_ms, 50):7.1f} {cpu95:7.1f} {np.percentile(r.ms, 95):6.1f} {r.held:4d} "
                  f"{r.skipped:4d} {lost:4d} {np.median(gap):6.3f} {np.max(gap):6.3f}", flush=True)
            traces.append((name, r, e))
        if args.trace:
            for name, r, e in (traces[0], traces[-1]) if len(traces) > 1 else traces[:1]:
                marks = np.arange(r.stamp[0], r.stamp[-1], 5.0)
                idx = np.searchsorted(r.stamp, marks)
                row = " ".join(f"{r.stamp[i]:.0f}s/{e['walked_at'][i]:.0f}m:{e['err'][i]:.2f}/{e['yaw_err'][i]:+.1f}"
                               for i in idx)
                print(f"  trace {name}: t/walked:err m/yaw deg  {row}")
    print(f"{'summary':16s} {'config':14s} {'drift % mean':>12s} {'worst':>6s} {'@5m mean':>8s} {'worst':>6s} "
          f"{'@10m mean':>9s} {'worst':>6s} {'cpu p95 worst':>13s}")
    for name, v in rows.items():
        a = np.array(v, float)
        # a short mission never walks 10 m: nan there, and the worst over the bags that did
        m = [f"{np.mean(c[np.isfinite(c)]) if np.isfinite(c).any() else np.nan:.3f}" for c in a[:, 1:3].T]
        w = [f"{np.max(c[np.isfinite(c)]) if np.isfinite(c).any() else np.nan:.3f}" for c in a[:, 1:3].T]
        print(f"{'summary':16s} {name:14s} {np.mean(a[:, 0]):12.2f} {np.max(a[:, 0]):6.2f} {m[0]:>8s} {w[0]:>6s} "
              f"{m[1]:>9s} {w[1]:>6s} {np.max(a[:, 3]):13.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
