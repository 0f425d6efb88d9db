"""The motion-envelope identification (agile_nav/eval/identify.py): the fits on synthetic data with a
known answer, the sweep's bookkeeping on a fake robot, and on the real closed loop that a weakened
robot (lower motor torque limit) gets a smaller envelope from the same tool."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
import yaml

from agile_nav.eval import identify as ident
from agile_nav.eval.identify import Grid, Robot, SafeThresholds


# ---- fits on synthetic data ---------------------------------------------------------------------

def test_ellipse_fit_recovers_a_known_ellipse():
    theta = np.radians(np.arange(0.0, 360.0, 22.5))
    r = ident.ellipse_radius(theta, 1.9, 0.8)
    el = ident.fit_ellipse(theta, r)
    assert el["v_mx"] == pytest.approx(1.9, rel=1e-6)
    assert el["v_my"] == pytest.approx(0.8, rel=1e-6)
    assert el["rms_residual"] < 1e-6 and el["inscribed_scale"] == pytest.approx(1.0, abs=1e-6)


def test_ellipse_fit_with_noise_and_few_directions():
    rng = np.random.default_rng(3)
    theta = np.radians(np.arange(0.0, 360.0, 22.5))
    r = ident.ellipse_radius(theta, 2.4, 1.2) + rng.normal(0.0, 0.03, len(theta))
    el = ident.fit_ellipse(theta, r)
    assert el["v_mx"] == pytest.approx(2.4, abs=0.06)
    assert el["v_my"] == pytest.approx(1.2, abs=0.04)
    assert el["inscribed_scale"] < 1.0  # noisy points: the shrunk ellipse lies inside all of them
    two = ident.fit_ellipse(np.radians([0.0, 90.0]), [1.5, 0.7])
    assert (two["v_mx"], two["v_my"]) == pytest.approx((1.5, 0.7), rel=1e-6)


def test_safety_constraint_fit_recovers_known_weights():
    ltheta, h_th = 0.25, 4.0  # l1 = 1: v^2 + 0.25 w^2 <= 4
    w = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
    v = np.sqrt(h_th - ltheta * w ** 2)
    ls = ident.fit_safety_constraint(v, w, "ls")
    assert ls["l1"] == 1.0
    assert ls["ltheta"] == pytest.approx(ltheta, rel=1e-9)
    assert ls["threshold"] == pytest.approx(h_th, rel=1e-9)
    ins = ident.fit_safety_constraint(v, w, "inscribed")
    assert ins["ltheta"] == pytest.approx(ltheta, rel=0.02)
    assert ins["threshold"] == pytest.approx(h_th, rel=0.02)
    with pytest.raises(ValueError):
        ident.fit_safety_constraint([1.0], [0.0])


def test_inscribed_safety_fit_allows_nothing_measured_unsafe():
    # a boundary that falls much faster with yaw rate than h_s's quadratic form (as measured)
    v, w = np.array([2.5, 1.0, 0.5, 0.25]), np.array([0.0, 1.5, 3.0, 4.5])
    ls = ident.fit_safety_constraint(v, w, "ls")
    ins = ident.fit_safety_constraint(v, w, "inscribed", w_spin=4.5)
    assert ls["max_speed_over"] > 0.3           # least squares allows more than was safe somewhere
    assert ins["max_speed_over"] <= 1e-9        # inscribed never does
    assert ins["threshold"] > 0 and ins["ltheta"] > 0
    assert math.sqrt(ins["threshold"] / ins["ltheta"]) <= 4.5 + 1e-9  # no faster spin than measured


def test_ripple_margin_is_the_in_stride_excess_in_ellipse_units():
    # forward at 1.0 of a 2 x 1 ellipse (level 0.5); the raw twist swings +-0.2 m/s forward -> 0.6
    raw = np.column_stack([1.0 + 0.2 * np.sin(np.linspace(0, 20 * np.pi, 2001)), np.zeros(2001)])
    m = ident.ripple_margin({0.0: ((1.0, 0.0), raw)}, 2.0, 1.0, quantile=100.0)
    assert m["ripple"] == pytest.approx(0.1, abs=1e-4)


# ---- the sweep on a fake robot ------------------------------------------------------------------

TRUE_MX, TRUE_MY = 2.2, 1.0
TRUE_LTHETA, TRUE_TH = 0.25, TRUE_MX ** 2   # forward: v^2 + 0.25 w^2 <= 4.84; spin up to 4.4 rad/s


def fake_trial(robot, direction, speed, yaw_rate, seed, duration, settle):
    """A robot that is safe inside a known ellipse and (forward) a known h_s; it rides at 1.05x the
    command in stride. Weaker motors scale its envelope."""
    scale = 1.0 if robot.torque_limit is None else robot.torque_limit / 33.5
    a = math.radians(direction)
    cap = scale * float(ident.ellipse_radius(a, TRUE_MX, TRUE_MY))
    hs = speed ** 2 + TRUE_LTHETA * yaw_rate ** 2 - (scale ** 2) * TRUE_TH
    ok = speed <= cap + 1e-9 and hs <= 1e-9
    cmd = (speed * math.cos(a), speed * math.sin(a))
    raw = [[1.05 * cmd[0], 1.05 * cmd[1], yaw_rate], [0.95 * cmd[0], 0.95 * cmd[1], yaw_rate]] * 20
    return {"fell": not ok, "fall_reason": "fake", "rmse_lin": 0.02, "rmse_wz": 0.02, "speed": speed,
            "yaw_rate": yaw_rate, "torque_margin": 0.3, "min_height": 0.27, "gait": "trot", "raw_v": raw,
            "seed": seed}


FAKE_GRID = Grid(directions=16, speeds=[0.5, 1.0, 1.5, 2.0, 2.5, 3.0], yaw_rates=[1.0, 2.0, 3.0, 4.0, 5.0],
                 yaw_directions=[0.0, 90.0], seeds=[0, 1], refine=3)


def test_sweep_finds_the_fake_envelope_and_fit_recovers_it(tmp_path):
    cache = tmp_path / "trials.json"
    lines_progress = []
    result = ident.identify(Robot(), FAKE_GRID, SafeThresholds(), str(cache), lines_progress.append, fake_trial)
    trans = [ln for ln in result["lines"] if ln["yaw_rate"] == 0.0]
    assert len(trans) == 16 and lines_progress
    for ln in trans:
        true = float(ident.ellipse_radius(math.radians(ln["direction_deg"]), TRUE_MX, TRUE_MY))
        # refined to 1/8 of the 0.5 m/s step, and never above the truth
        assert true - 0.07 <= ln["safe_speed"] <= true + 1e-9
        assert ln["first_unsafe"] > true
    f = ident.fit(result, ellipse_fit="ls")
    assert f["ellipse"]["v_mx"] == pytest.approx(TRUE_MX, abs=0.08)
    assert f["ellipse"]["v_my"] == pytest.approx(TRUE_MY, abs=0.05)
    # the default: inside every measured safe speed, and no faster a turn than h_s allows at rest
    fi = ident.fit(result)
    assert fi["ellipse"]["fit"] == "inscribed" and fi["ellipse"]["v_mx"] < f["ellipse"]["v_mx"]
    for ln in trans:
        r = float(ident.ellipse_radius(math.radians(ln["direction_deg"]), fi["ellipse"]["v_mx"], fi["ellipse"]["v_my"]))
        assert r <= ln["safe_speed"] + 1e-9
    hs = fi["safety"]
    assert fi["w_max"] == pytest.approx(min(fi["w_max_spin"], math.sqrt(hs["threshold"] / hs["ltheta"])))
    assert ident.overlay(fi)["planner"]["ros__parameters"]["nto_w_max"] == round(fi["w_max"], 3)
    # the in-stride 5 % overshoot, measured: ~0.05 of the axes, minus the optimizer's 0.03
    assert f["ripple"]["ripple"] == pytest.approx(0.05, abs=0.01)
    assert f["nto_ellipse_margin"] == pytest.approx(0.02, abs=0.01)
    assert f["w_max_spin"] == 4.0  # 5 rad/s on the spot is beyond 4.4
    s = f["safety"]  # inscribed in the grid-quantised boundary: a little inside the truth
    assert s["max_speed_over"] <= 1e-9
    assert s["threshold"] == pytest.approx(TRUE_TH, rel=0.15) and s["threshold"] <= TRUE_TH
    assert s["ltheta"] == pytest.approx(TRUE_LTHETA, rel=0.3)
    sl = f["safety_ls"]
    assert sl["ltheta"] == pytest.approx(TRUE_LTHETA, rel=0.25)
    assert sl["threshold"] == pytest.approx(TRUE_TH, rel=0.1)

    # resumable: everything comes from the cache now
    def no_trials(*args):
        raise AssertionError("trial re-run")

    again = ident.identify(Robot(), FAKE_GRID, SafeThresholds(), str(cache), None, no_trials)
    assert again["lines"] == result["lines"]
    # another robot is another setup: its trials are not taken from this cache
    assert ident.setup_hash(Robot(torque_limit=20.0), FAKE_GRID) != result["setup"]["hash"]


def test_overlay_and_plot(tmp_path):
    result = ident.identify(Robot(), FAKE_GRID, SafeThresholds(), None, None, fake_trial)
    f = ident.fit(result)
    out = tmp_path / "identified.yaml"
    ident.write_overlay(str(out), f, result["setup"])
    doc = yaml.safe_load(out.read_text())
    planner = doc["planner"]["ros__parameters"]
    assert set(planner) >= {"nto_v_mx", "nto_v_my", "nto_ellipse_margin", "nto_w_max"}
    ctl = doc["controller"]["ros__parameters"]
    assert set(ctl["safety"]) == {"l1", "ltheta", "threshold"}
    # the overlay is valid for the planner's optimizer and the controller configs
    from agile_nav.control.controller import ControllerConfig
    from agile_nav.params import from_dict
    from agile_nav.planning.optimizer import OptimizerConfig
    assert from_dict(OptimizerConfig, planner, strict=False).nto_v_mx == planner["nto_v_mx"]
    assert from_dict(ControllerConfig, ctl).safety.ltheta == ctl["safety"]["ltheta"]
    png = tmp_path / "envelope.png"
    ident.plot(result, f, str(png), {"l1": 1.0, "ltheta": 0.3, "threshold": 3.0})
    assert png.stat().st_size > 10000


def test_cli_fit_only_from_cache(tmp_path, capsys):
    cache = tmp_path / "trials.json"
    g = FAKE_GRID
    ident.identify(Robot(), g, SafeThresholds(), str(cache), None, fake_trial)
    args = ["--cache", str(cache), "--fit-only", "--quiet", "--out", str(tmp_path / "o.yaml"),
            "--summary", str(tmp_path / "s.json"), "--directions", "16", "--speeds", *map(str, g.speeds),
            "--yaw-rates", *map(str, g.yaw_rates), "--yaw-directions", "0", "90", "--seeds", "0", "1",
            "--refine", "3"]
    assert ident.main(args) == 0
    summary = json.loads((tmp_path / "s.json").read_text())
    assert TRUE_MX - 0.3 <= summary["overlay"]["planner"]["ros__parameters"]["nto_v_mx"] <= TRUE_MX
    # a grid the cache does not hold: --fit-only refuses instead of running trials
    assert ident.main(args[:-2] + ["--refine", "4"]) == 2


def test_lifted_limits_reach_the_controller_config():
    cfg = ident.controller_config(Robot(torque_limit=20.0))
    assert not cfg.safety.enabled
    assert cfg.reference.v_max_x >= 10 and cfg.reference.v_max_y >= 10 and cfg.reference.w_max >= 10
    assert cfg.torque_limit == 20.0


# ---- the real closed loop: weaker motors, smaller envelope --------------------------------------

def test_weakened_robot_gets_a_smaller_envelope(tmp_path):
    grid = Grid(directions=[0.0, 90.0], speeds=[0.6, 1.2, 1.8], yaw_rates=[], yaw_directions=[],
                seeds=[0], duration=3.0, settle=1.5, refine=0)
    th = SafeThresholds()
    strong = ident.identify(Robot(), grid, th, str(tmp_path / "strong.json"))
    weak = ident.identify(Robot(torque_limit=10.0), grid, th, str(tmp_path / "weak.json"))

    def safe(result):
        return {ln["direction_deg"]: ln["safe_speed"] or 0.0 for ln in result["lines"]}

    s, w = safe(strong), safe(weak)
    assert all(w[d] <= s[d] for d in s), (s, w)
    assert sum(w.values()) <= sum(s.values()) - 0.5, (s, w)  # at least one grid step smaller
    assert s[0.0] >= 1.2 and s[90.0] >= 1.2, s  # the full-strength robot is no slouch
