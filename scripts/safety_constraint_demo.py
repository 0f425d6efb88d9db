#!/usr/bin/env python3
"""The paper's velocity safety constraint h_s = l_1 (v_Bx^2 + v_By^2) + l_th w^2 - h_th < 0, on and off.

Runs the same high-speed + high-yaw-rate command twice in MuJoCo (harness, ground-truth state) and prints
speeds reached, the largest h_s seen and falls side by side.

    .venv/bin/python scripts/safety_constraint_demo.py [--vx 2.5] [--wz 4.0] [--duration 8] [--out demo.json]
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a source checkout

from agile_nav.eval.harness import Profile, load_controller_config, run
from agile_nav.params import replace_leaves


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--vx", type=float, default=2.5, help="forward command, m/s")
    ap.add_argument("--wz", type=float, default=4.0, help="yaw-rate command, rad/s")
    ap.add_argument("--duration", type=float, default=8.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    base = load_controller_config()
    # widen the command limits so the command itself is not what limits the robot
    ref = base.reference
    base = replace_leaves(base, {"reference.v_max_x": max(ref.v_max_x, abs(a.vx) + 0.1),
                                 "reference.w_max": max(ref.w_max, abs(a.wz) + 0.1)})
    cmd = (a.vx, 0.0, a.wz)
    rows = {}
    for label, on in (("constraint off", False), ("constraint on", True)):
        cfg = replace_leaves(base, {"safety.enabled": on})
        m = run(Profile(f"safety_{'on' if on else 'off'}", a.duration, lambda t: cmd, settle=1.0), cfg, seed=a.seed)
        vx, vy, wz = m["mean_v"]
        rows[label] = {"fell": m["fell"], "fall_time": m["fall_time"], "mean_vx": vx, "mean_vy": vy, "mean_wz": wz,
                       "peak_vx_1s": m["max_forward_speed_1s"], "peak_wz_1s": m["max_yaw_rate_1s"],
                       "max_h_s": m["max_h_s"], "min_height": m["min_height"], "fall_reason": m["fall_reason"]}
    h = base.safety
    print(f"command vx {a.vx} m/s, wz {a.wz} rad/s; h_s = {h.l1} |v|^2 + {h.ltheta} w^2 - {h.threshold}")
    print("mean over t >= 1 s (gait-cycle averaged body twist); peak = best 1 s mean")
    print(f"{'':16s}{'fell':>6s}{'at [s]':>8s}{'vx':>8s}{'vy':>8s}{'wz':>8s}{'peak vx':>9s}{'peak wz':>9s}"
          f"{'max h_s':>9s}{'min z':>8s}")
    for label, r in rows.items():
        at = f"{r['fall_time']:.2f}" if r["fall_time"] is not None else "-"
        print(f"{label:16s}{str(r['fell']):>6s}{at:>8s}{r['mean_vx']:8.2f}{r['mean_vy']:8.2f}{r['mean_wz']:8.2f}"
              f"{r['peak_vx_1s']:9.2f}{r['peak_wz_1s']:9.2f}{r['max_h_s']:9.2f}{r['min_height']:8.3f}")
    if a.out:
        with open(a.out, "w") as f:
            json.dump({"command": cmd, "results": rows}, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
