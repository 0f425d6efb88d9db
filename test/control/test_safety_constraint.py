"""The velocity safety constraint h_s (agile_nav/control/safety.py): its two switches (the MPC constraint,
in both MPCs, and the cmd_vel clamp) act independently; the controller counts the control steps and
MPC solves run with h_s active; the mission report shows h_s and those steps over time."""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from agile_nav.bagio import TYPESTORE, BagWriter
from agile_nav.control.nmpc import Nmpc, NmpcSettings
from agile_nav.control.reference import ReferenceManager, ReferenceSettings
from agile_nav.control.robot_model import RobotModel
from agile_nav.control.safety import SafetySettings, safety_value
from agile_nav.control.srb_mpc import MpcSettings, SrbMpc
from agile_nav.eval.harness import Profile, load_controller_config, run
from agile_nav.eval.report import make_report
from agile_nav.robot import model as robot
from bag_messages import diagnostics, odometry

MU = 0.6
UNSAFE = (1.5, 0.0, 2.0)  # inside the cmd_vel limits (1.5 x 0.6, 2 rad/s), h_s = 2.25 + 1.2 - 3 = +0.45
WEIGHTS = dict(l1=1.0, ltheta=0.3, threshold=3.0)


# ------------------------------------------------------------------------------------- the two switches
@pytest.mark.parametrize("mpc_constraint", [False, True])
def test_the_clamp_switch_alone_decides_whether_cmd_vel_is_clamped(mpc_constraint):
    for clamp in (False, True):
        ref = ReferenceManager(ReferenceSettings(), SafetySettings(mpc_constraint=mpc_constraint, clamp_cmd_vel=clamp,
                                                                   **WEIGHTS))
        ref.set_cmd_vel(0.0, *UNSAFE)
        h = safety_value(ref.cmd[:2], ref.cmd[2], **WEIGHTS)
        if clamp:
            assert h == pytest.approx(0.0, abs=1e-9) and ref.cmd[0] < UNSAFE[0]
        else:
            assert np.allclose(ref.cmd, UNSAFE)
    # `enabled` false turns the clamp off whatever clamp_cmd_vel says
    ref = ReferenceManager(ReferenceSettings(), SafetySettings(enabled=False, clamp_cmd_vel=True, **WEIGHTS))
    ref.set_cmd_vel(0.0, *UNSAFE)
    assert np.allclose(ref.cmd, UNSAFE)


@pytest.fixture(scope="module")
def rm():
    return RobotModel()


def _standing_solve(rm, kind, safety):
    """One MPC solve from a standing robot towards an unsafe twist (v 1.0 m/s, w 1.5 rad/s against a
    threshold of 0.5: h_s = +0.675), with tracking weights that make the plan want it."""
    weights = (20, 20, 10, 2, 2, 50, 0.5, 0.5, 5.0, 5.0, 5.0, 1.0)
    if kind == "convex":
        s = MpcSettings(weights=weights)
        mpc = SrbMpc(rm.mass, rm.nominal_inertia, s, MU, robot.TORQUE_LIMIT, safety)
    else:
        s = replace(MpcSettings(weights=weights), horizon=13)
        mpc = Nmpc(rm.mass, rm.nominal_inertia, s, NmpcSettings(horizon=13), MU, robot.TORQUE_LIMIT, safety)
    N = s.horizon
    kin = rm.update(np.array([0, 0, robot.STANDING_HEIGHT]), np.array([1.0, 0, 0, 0]), np.zeros(3), np.zeros(3),
                    robot.STANDING_Q, np.zeros(12))
    x0 = np.concatenate([np.zeros(3), kin.com, np.zeros(6)])
    x_ref = np.tile(x0, (N, 1))
    x_ref[:, 9:11] = (1.0, 0.0)
    x_ref[:, 8] = 1.5
    legs = np.array([kin.J_feet[3 * i:3 * i + 3, 6 + 3 * i:9 + 3 * i] for i in range(4)])
    res = mpc.solve(0.0, x0, x_ref, np.ones((N, 4), dtype=bool), np.tile(kin.feet - kin.com, (N, 1, 1)), legs)
    assert res.ok
    return res


@pytest.mark.parametrize("kind", ["convex", "nonlinear"])
def test_the_mpc_switch_alone_decides_whether_the_mpc_imposes_h_s(rm, kind):
    h = dict(l1=1.0, ltheta=0.3, threshold=0.5)
    free = _standing_solve(rm, kind, None)
    h_free = max(safety_value(x[9:11], x[8], **h) for x in free.states[1:])
    assert h_free > 0.2  # the tracking cost alone drives the plan well out of the safe set
    # MPC switch off (clamp on, or everything off): the plan is the unconstrained one
    for safety in (SafetySettings(mpc_constraint=False, clamp_cmd_vel=True, **h),
                   SafetySettings(enabled=False, mpc_constraint=True, **h)):
        res = _standing_solve(rm, kind, safety)
        assert not res.safety_active and np.allclose(res.forces, free.forces, atol=1e-6)
    # MPC switch on, clamp off: the plan is pulled towards the safe set (one linearisation: not onto it)
    res = _standing_solve(rm, kind, SafetySettings(mpc_constraint=True, clamp_cmd_vel=False, **h))
    h_on = max(safety_value(x[9:11], x[8], **h) for x in res.states[1:])
    assert res.safety_active and h_on < 0.5 * h_free


# ------------------------------------------------------------------------------ counting active steps
def _closed_loop(command, mpc_constraint, duration=1.5):
    cfg = load_controller_config(None, {"safety.clamp_cmd_vel": False, "safety.mpc_constraint": mpc_constraint})
    seen = []
    m = run(Profile("h_s", duration, lambda t: command, settle=1.0), cfg,
            on_step=lambda sim, ctl, source: seen.append(ctl.status()) if ctl.control_steps % 250 == 0 else None)
    return m, seen


@pytest.fixture(scope="module")
def closed_loops():
    """Clamp off: a command inside the safe set and the unsafe one, MPC constraint on; the unsafe one off."""
    return {"safe": _closed_loop((0.5, 0.0, 0.5), True), "unsafe": _closed_loop(UNSAFE, True),
            "unsafe_off": _closed_loop(UNSAFE, False)}


def test_no_active_step_inside_the_safe_set(closed_loops):
    m, seen = closed_loops["safe"]
    assert not m["fell"] and m["max_h_s"] < -1.0
    assert m["safety_active_steps"] == 0 and m["safety_active_solves"] == 0 and m["safety_active_fraction"] == 0.0
    assert seen[-1]["control_steps"] == 750 and seen[-1]["h_s"] < 0  # the status a node publishes


def test_active_steps_counted_on_an_unsafe_command(closed_loops):
    m, seen = closed_loops["unsafe"]
    assert not m["fell"] and m["safety_mpc_constraint"] and not m["safety_clamp_cmd_vel"]
    # the reference ramps to the command in 0.75 s; from then on the plans bind h_s
    assert m["safety_active_steps"] > 100 and 0 < m["safety_active_solves"] <= m["mpc_plans"]
    assert m["safety_active_fraction"] == pytest.approx(m["safety_active_steps"] / 750)
    counts = [s["safety_active_steps"] for s in seen]
    assert counts == sorted(counts) and counts[-1] > counts[0]
    # with the MPC switch off nothing binds, and the robot drives faster into h_s > 0
    off, _ = closed_loops["unsafe_off"]
    assert off["safety_active_steps"] == 0 and off["safety_active_solves"] == 0
    assert off["max_h_s"] > m["max_h_s"]


# --------------------------------------------------------------------------------------------- report
def write_safety_bag(path):
    """10 s at 1 m/s, but 1.5 m/s turning at 2 rad/s (h_s = +0.45) for t in [5, 7); the controller reports
    every 0.5 s (250 steps) that its plans had h_s active in the steps of that interval, twice per report
    in [2, 3) (the 1 Hz timer repeating itself), and it restarts its counters at t = 8 s."""
    w = BagWriter(path)
    w.add_topic("/ground_truth/odom", "nav_msgs/msg/Odometry")
    w.add_topic("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray")
    ser = TYPESTORE.serialize_cdr
    x, steps, active, solves, plans = 0.0, 0, 0, 0, 0
    for i in range(1001):
        t = i * 0.01
        turning = 5.0 <= t < 7.0
        vx, wz = (1.5, 2.0) if turning else (1.0, 0.0)
        w.write("/ground_truth/odom", int(round(t * 1e9)), ser(odometry(t, x, 0.0, 0.0, vx, 0.0, wz), "nav_msgs/msg/Odometry"))
        x += vx * 0.01
        if i % 50 == 0 and i > 0:
            if abs(t - 8.0) < 1e-9:
                steps = active = solves = plans = 0  # a restarted controller counts from zero
            steps += 250
            plans += 50
            if 5.0 < t <= 7.0:
                active += 250
                solves += 50
            h_now = 0.45 if 5.0 < t <= 7.0 else -2.0
            vals = dict(h_s=h_now, h_s_max=0.45 if t > 5.0 else -2.0, safety_active_steps=active,
                        safety_active_solves=solves, control_steps=steps, mpc_plans=plans,
                        safety_mpc_constraint=True, safety_clamp_cmd_vel=False, h_s_l1=1.0, h_s_ltheta=0.3,
                        h_s_threshold=3.0)
            for k in range(2 if 2.0 <= t < 3.0 else 1):
                w.write("/diagnostics", int(round((t + 0.001 * k) * 1e9)),
                        ser(diagnostics(t, "controller", **vals), "diagnostic_msgs/msg/DiagnosticArray"))
    w.close()


def test_report_shows_h_s_and_its_active_steps_over_time(tmp_path):
    write_safety_bag(tmp_path / "bag")
    m = make_report(tmp_path / "bag", tmp_path / "out")
    s = m["safety_constraint"]
    # 15 reports of 250 steps up to 7.5 s, 5 more after the restart (the repeated ones count once)
    assert s["control_steps"] == 5000 and s["active_steps"] == 1000 and s["active_fraction"] == pytest.approx(0.2)
    assert s["active_solves"] == 200 and s["mpc_plans"] == 1000
    assert s["first_active_s"] == pytest.approx(5.5)
    assert s["max_h_s_at_solves"] == pytest.approx(0.45)
    assert s["max_h_s_driven"] == pytest.approx(1.5 ** 2 + 0.3 * 4.0 - 3.0)
    assert s["driven_unsafe_fraction"] == pytest.approx(0.2, abs=0.01)
    assert s["mpc_constraint"] is True and s["clamp_cmd_vel"] is False
    assert (tmp_path / "out/safety.png").stat().st_size > 1000 and str(tmp_path / "out/safety.png") in m["figures"]
    md = (tmp_path / "out/report.md").read_text()
    assert "| h_s active: control steps | 1000 of 5000 (20.0 %) |" in md
    assert "| h_s active: MPC solves | 200 of 1000 |" in md


def test_report_without_h_s_diagnostics_has_no_safety_panel(tmp_path):
    w = BagWriter(tmp_path / "bag")
    w.add_topic("/ground_truth/odom", "nav_msgs/msg/Odometry")
    for i in range(200):
        w.write("/ground_truth/odom", i * 10_000_000, TYPESTORE.serialize_cdr(odometry(i * 0.01, i * 0.01, 0.0, 0.0, 1.0, 0.0, 0.0),
                                                                                "nav_msgs/msg/Odometry"))
    w.close()
    m = make_report(tmp_path / "bag", tmp_path / "out")
    assert "safety_constraint" not in m and not (tmp_path / "out/safety.png").exists()
    assert math.isfinite(m["v_max_mps"])
