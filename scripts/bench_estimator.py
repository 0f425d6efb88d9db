#!/usr/bin/env python3
"""Leg-kinematics + IMU estimator benchmark (not a test): its error against the sim's ground truth.

    .venv/bin/python scripts/bench_estimator.py [--duration 12] [--seed 0] [--no-closed-loop]
        [--imu-timing fresh|node] [--param estimator.NAME=VALUE ...]

Runs the in-process harness (sim IMU noise and biases on, the defaults of SimConfig) trotting at
1.5 m/s forward, 0.6 m/s sideways and 1.5 rad/s yaw. "shadow": the controller balances on ground truth
and the estimator runs beside it on the IMU, joint encoders and the gait's contact phase; "closed":
the controller balances on the estimate. Prints body-velocity RMSE (targets <= 0.05 m/s), roll/pitch
error (<= 1 deg), height error (<= 1 cm) and leg-odometry drift as % of the distance walked (<= 3 %;
turning in place "walked" is only the trunk's sway). "bias x": mean body-x velocity error.
`--imu-timing node` feeds the shadow estimator the IMU as the controller node gets it in a mission: 250 Hz
against 500 Hz joint states, the sample of a period arriving after that period's joint state (so 2 or
4 ms old), with its stamp; `fresh` (the default, and always in "closed") reads the sim's IMU at each step.
`--param` overrides controller settings (e.g. estimator.gyro_extrapolation=0) for an A/B run.
Baseline in the same run: the raw leg-kinematics velocity (mean over stance feet, no filter) and the
IMU's roll/pitch.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from types import SimpleNamespace

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a source checkout

from agile_nav.control.state import EstimatorSource  # noqa: E402
from agile_nav.eval.harness import Profile, load_controller_config, run  # noqa: E402
from agile_nav.geometry import rot_from_quat, rpy_from_quat  # noqa: E402
from agile_nav.params import replace_leaves  # noqa: E402

CASES = {"forward 1.5 m/s": (1.5, 0.0, 0.0), "sideways 0.6 m/s": (0.0, 0.6, 0.0), "yaw 1.5 rad/s": (0.0, 0.0, 1.5)}


class Recorder:
    """Per step: the estimate next to the sim's truth (read after the step, for the next control step)."""

    def __init__(self, shadow: EstimatorSource | None, imu_timing: str = "fresh"):
        self.shadow = shadow
        self.imu_timing = imu_timing
        self.rows = []
        self._truth = None  # closed loop: the truth at the time the controller's estimate was made
        self._steps = 0
        self._arrived = None  # node timing: the newest IMU sample the node has, stamped

    def __call__(self, sim, ctl, source):
        pos, quat, v, _ = sim.base_state()
        truth = np.concatenate([[sim.time], pos, quat, v])
        if self.shadow is not None and self.imu_timing == "node":
            q, dq, _ = sim.joint_state()
            sample = sim.imu()
            if self._arrived is None:
                self._arrived = _stamped(sample, sim.time)
            src, est = self.shadow, self.shadow.update(sim.time, self._arrived, q, dq, ctl.contact_phase())
            if self._steps % 2 == 0:  # 250 Hz, sent after this period's joint state: there for the next one
                self._arrived = _stamped(sample, sim.time)
            self._steps += 1
        elif self.shadow is not None:
            src, est = self.shadow, self.shadow.from_simulator(sim, ctl.contact_phase())
        else:  # the source's state was made from the sensors before this step
            src, est, truth, self._truth = source, source.state(), self._truth, truth
            if truth is None:
                return
        e = src.estimator
        rel, rel_vel, omega = e.foot_kinematics(est.quat, est.ang_vel, est.q, est.dq)
        stance = est.contacts
        raw = (-rel_vel + np.cross(omega, [0, 0, e.s.foot_radius]))[stance].mean(axis=0) if stance.any() else \
            np.full(3, np.nan)
        self.rows.append(np.concatenate([truth, est.pos, est.quat, est.lin_vel, raw]))

    def figures(self, t_from=0.5):
        a = np.array(self.rows)
        a = a[a[:, 0] >= t_from]
        t, p, qt, v, pe, qe, ve, vraw = (a[:, 0], a[:, 1:4], a[:, 4:8], a[:, 8:11], a[:, 11:14], a[:, 14:18],
                                         a[:, 18:21], a[:, 21:24])
        Rt = np.array([rot_from_quat(*q) for q in qt])
        Re = np.array([rot_from_quat(*q) for q in qe])
        vb_t = np.einsum("nji,nj->ni", Rt, v)
        vb_e = np.einsum("nji,nj->ni", Re, ve)
        vb_raw = np.einsum("nji,nj->ni", Re, vraw)
        err = np.linalg.norm(vb_e - vb_t, axis=1)
        ok = np.all(np.isfinite(vb_raw), axis=1)
        err_raw = np.linalg.norm(vb_raw[ok] - vb_t[ok], axis=1)
        rp_t = np.array([rpy_from_quat(*q)[:2] for q in qt])
        rp_e = np.array([rpy_from_quat(*q)[:2] for q in qe])
        rp_err = np.degrees(np.abs(rp_e - rp_t))
        dz = np.abs(pe[:, 2] - p[:, 2])
        walked = float(np.sum(np.linalg.norm(np.diff(p[:, :2], axis=0), axis=1)))
        drift = float(np.linalg.norm((pe[-1, :2] - pe[0, :2]) - (p[-1, :2] - p[0, :2])))
        return {
            "v_rmse": float(np.sqrt(np.mean(err ** 2))), "v_rmse_xyz": np.sqrt(np.mean((vb_e - vb_t) ** 2, axis=0)),
            "v_bias_x": float(np.mean(vb_e[:, 0] - vb_t[:, 0])),
            "v_rmse_raw": float(np.sqrt(np.mean(err_raw ** 2))),
            "rp_rms": float(np.sqrt(np.mean(rp_err ** 2))), "rp_max": float(rp_err.max()),
            "z_rms": float(np.sqrt(np.mean(dz ** 2))) * 100, "z_max": float(dz.max()) * 100,
            "walked": walked, "drift": drift, "drift_pct": 100 * drift / walked if walked > 0 else float("nan"),
        }


def _stamped(sample, t):
    """An IMU sample as the node holds it: the sim's reading plus its stamp."""
    return SimpleNamespace(t=t, orientation=sample.orientation, angular_velocity=sample.angular_velocity,
                           linear_acceleration=sample.linear_acceleration)


def _parse_params(items):
    out = {}
    for item in items:
        name, eq, value = item.partition("=")
        if not eq:
            raise SystemExit(f"--param {item!r}: expected NAME=VALUE")
        out[name] = yaml.safe_load(value)
    return out


def run_case(cmd, duration, seed, closed: bool, imu_timing="fresh", params=None):
    overrides = dict(params or {})
    if closed:
        overrides["state_source"] = "estimator"
    cfg = replace_leaves(load_controller_config(), overrides) if overrides else load_controller_config()
    profile = Profile("bench_estimator", duration, lambda t: cmd, settle=2.0)
    shadow = None if closed else EstimatorSource(cfg.estimator, start=profile.start)
    rec = Recorder(shadow, imu_timing)
    metrics = run(profile, cfg, seed=seed, on_step=rec)
    return rec.figures(), metrics


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=12.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-closed-loop", action="store_true")
    ap.add_argument("--imu-timing", choices=["fresh", "node"], default="fresh",
                    help="shadow runs: the sim's IMU at each step, or as the controller node gets it (see above)")
    ap.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                    help="controller setting override, dotted (estimator.trust_window=0.03); repeatable")
    a = ap.parse_args(argv)
    params = _parse_params(a.param)
    modes = ["shadow"] + ([] if a.no_closed_loop else ["closed"])
    print(f"{a.duration:.0f} s per run, seed {a.seed}, sim IMU noise and biases on; figures from t = 0.5 s; "
          f"shadow IMU timing {a.imu_timing}" + (f"; overrides {params}" if params else ""))
    head = (f"{'case':18s} {'mode':6s} {'v RMSE':>7s} {'(x, y, z)':>20s} {'bias x':>7s} {'raw legs':>8s} "
            f"{'roll/pitch':>13s} {'height':>12s} {'drift':>14s} {'fell':>4s} {'track':>6s}")
    print(head)
    print(f"{'':18s} {'':6s} {'m/s':>7s} {'m/s':>20s} {'m/s':>7s} {'m/s':>8s} {'rms/max deg':>13s} {'rms/max cm':>12s} "
          f"{'m / walked m':>14s} {'':>4s} {'m/s':>6s}")
    worst = {"v_rmse": 0.0, "rp_max": 0.0, "z_max": 0.0, "drift_pct": 0.0}
    for name, cmd in CASES.items():
        for mode in modes:
            f, m = run_case(cmd, a.duration, a.seed, mode == "closed", a.imu_timing, params)
            for k in worst:
                worst[k] = max(worst[k], f[k])
            xyz = ", ".join(f"{x:.3f}" for x in f["v_rmse_xyz"])
            print(f"{name:18s} {mode:6s} {f['v_rmse']:7.3f} {xyz:>20s} {f['v_bias_x']:+7.3f} {f['v_rmse_raw']:8.3f} "
                  f"{f['rp_rms']:6.2f}/{f['rp_max']:.2f} {f['z_rms']:6.2f}/{f['z_max']:.2f} "
                  f"{f['drift']:5.2f}/{f['walked']:5.1f} {f['drift_pct']:4.1f}% {'yes' if m['fell'] else 'no':>4s} "
                  f"{m['rmse_lin']:6.3f}", flush=True)
    print(f"worst: v RMSE {worst['v_rmse']:.3f} m/s (target 0.05), roll/pitch max {worst['rp_max']:.2f} deg (1), "
          f"height max {worst['z_max']:.2f} cm (1), drift {worst['drift_pct']:.1f} % (3)")
    print("'track': the harness's velocity-tracking RMSE of the true motion (gait-cycle mean) against the command")
    return 0


if __name__ == "__main__":
    sys.exit(main())
