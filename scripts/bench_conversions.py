#!/usr/bin/env python3
"""Benchmark: numpy <-> sensor_msgs/PointCloud2 for a 20k-point scan (x, y, z, intensity, t).

Prints the median and p95 of each direction, and the ratio to a naive per-point baseline measured
in the same run (struct.pack / unpack of each point, what a port of sensor_msgs_py's
read_points-as-list costs).
"""
import statistics
import struct
import time

import numpy as np

from agile_nav.conversions import cloud_from_msg, cloud_to_msg


def timeit(fn, reps):
    out = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t0) * 1e3)
    out.sort()
    return statistics.median(out), out[int(0.95 * (len(out) - 1))]


def main(n=20000):
    rng = np.random.default_rng(0)
    xyz = rng.normal(size=(n, 3)).astype(np.float32) * 10
    inten = rng.uniform(0, 255, n).astype(np.float32)
    t = np.linspace(0, 0.1, n).astype(np.float32)
    msg = cloud_to_msg(xyz, "lidar_link", 1.0, inten, t)
    to_med, to_p95 = timeit(lambda: cloud_to_msg(xyz, "lidar_link", 1.0, inten, t), 200)
    from_med, from_p95 = timeit(lambda: cloud_from_msg(msg), 200)
    data = bytes(msg.data)
    fmt = struct.Struct("<5f")

    def naive_from():
        return [fmt.unpack_from(data, i * 20) for i in range(n)]

    def naive_to():
        return b"".join(fmt.pack(*xyz[i], inten[i], t[i]) for i in range(n))

    nf_med, _ = timeit(naive_from, 5)
    nt_med, _ = timeit(naive_to, 5)
    print(f"PointCloud2 conversion, {n} points (x, y, z, intensity, t), {len(data) / 1e6:.2f} MB")
    print(f"{'direction':<22}{'median ms':>10}{'p95 ms':>10}{'naive ms':>10}{'speed-up':>10}")
    print(f"{'numpy -> PointCloud2':<22}{to_med:>10.3f}{to_p95:>10.3f}{nt_med:>10.1f}{nt_med / to_med:>9.0f}x")
    print(f"{'PointCloud2 -> numpy':<22}{from_med:>10.3f}{from_p95:>10.3f}{nf_med:>10.1f}{nf_med / from_med:>9.0f}x")


if __name__ == "__main__":
    main()
