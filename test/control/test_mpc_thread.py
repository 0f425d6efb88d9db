"""The MPC off the WBC's critical path (ControllerConfig.mpc_mode threaded): a plan set up from the state
at t is used from the first step at or after t + mpc_delay, however slow the solve, so the closed loop in
sim time does not depend on the machine; a step that needs a plan still being solved waits for it, and
those waits are counted (Controller.mpc_late, and mpc_wait_* / mpc_late on the node's /diagnostics)."""
from __future__ import annotations

import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.parameter import Parameter

from agile_nav.control.controller import Controller, ControllerConfig
from agile_nav.eval.harness import Profile, load_controller_config, run
from agile_nav.nodes.common import diagnostic_values
from agile_nav.params import replace_leaves
from conftest import collect, make_node, spin_until

DT = 0.002


def _slow(controller, seconds: float) -> None:
    """Every MPC solve of `controller` takes `seconds` longer (its result unchanged)."""
    for mpc in (controller.mpc, controller.mpc_stand):
        solve = mpc.solve

        def slow(*args, _solve=solve, **kwargs):
            time.sleep(seconds)
            return _solve(*args, **kwargs)
        mpc.solve = slow


def _closed_loop(params: dict, slow: float = 0.0):
    """Harness run (walking 0.8 m/s turning 0.5 rad/s, ground truth) from the standard config with
    `params`: per step (t, the plan's set-up time, the sim state after the step), the MPC set-up times
    solved, and the controller (closed)."""
    cfg = replace_leaves(load_controller_config(), {"state_source": "ground_truth", **params})
    log, setups, box = [], [], []

    def on_step(sim, ctl, _source):
        if not box:  # after step 0, whose MPC (due at t = 0) was set up unwrapped
            box.append(ctl)
            setups.append(0.0)
            for mpc in (ctl.mpc, ctl.mpc_stand):
                solve = mpc.solve

                def record(*args, _solve=solve, **kwargs):
                    setups.append(args[0])
                    if slow:
                        time.sleep(slow)
                    return _solve(*args, **kwargs)
                mpc.solve = record
        log.append((round(sim.time - DT, 9), ctl.plan_time, np.concatenate([sim.data.qpos, sim.data.qvel])))

    # 0.4 s: one gait cycle, the harness's shortest run (its averaging window)
    m = run(Profile("turn", 0.4, lambda t: (0.8, 0.0, 0.5)), cfg, seed=1, on_step=on_step)
    ctl = box[0]
    ctl.close()
    assert not m["fell"]
    return log, setups, ctl


def test_threaded_mpc_schedule_is_independent_of_solve_time_and_late_plans_are_counted():
    delay = 0.01
    fast, fast_setups, fast_ctl = _closed_loop({"mpc_mode": "threaded", "mpc_delay": delay})
    # each solve 100 ms longer: beyond the wall time of the 5 steps it has (unless this machine runs
    # below 0.1x real time), so most plans come late
    slow, slow_setups, slow_ctl = _closed_loop({"mpc_mode": "threaded", "mpc_delay": delay}, slow=0.1)
    assert len(fast) == len(slow) == 200
    assert slow_setups == fast_setups  # the same problems at the same sim times...
    assert [r[1] for r in slow] == [r[1] for r in fast]  # ...their plans used at the same steps
    for a, b in zip(fast, slow):  # and the same motion (the solvers' own round-off is ~1e-11 run to run)
        np.testing.assert_allclose(a[2], b[2], atol=1e-6)
    # the delay rule: at step t, the newest plan set up at or before t - mpc_delay (none before the first)
    for t, plan_time, _ in slow[1:]:
        due = [s for s in slow_setups if s + delay <= t + 1e-9]
        assert plan_time == (max(due) if due else -np.inf), t
    # the slow run waited for its plans, and counted every wait
    waits = np.asarray(slow_ctl.mpc_wait_ms)
    assert slow_ctl.mpc_plans >= 20 and len(waits) == slow_ctl.mpc_plans
    assert slow_ctl.mpc_late == np.count_nonzero(waits) >= slow_ctl.mpc_plans // 4 and waits.max() > 10.0
    assert slow_ctl.status()["mpc_late"] == slow_ctl.mpc_late


def test_threaded_mpc_without_delay_is_the_inline_schedule_and_process_matches_thread():
    inline, inline_setups, _ = _closed_loop({"mpc_mode": "inline"})
    now, now_setups, _ = _closed_loop({"mpc_mode": "threaded", "mpc_delay": 0.0})
    assert now_setups == inline_setups and [r[1] for r in now] == [r[1] for r in inline]
    for a, b in zip(inline, now):
        np.testing.assert_allclose(a[2], b[2], atol=1e-6)
    # solved in a process of its own: the thread's schedule and motion
    thread, _, _ = _closed_loop({"mpc_mode": "threaded", "mpc_worker": "thread"})
    proc, _, proc_ctl = _closed_loop({"mpc_mode": "threaded", "mpc_worker": "process"})
    assert [r[1] for r in proc] == [r[1] for r in thread] != [r[1] for r in inline]
    for a, b in zip(thread, proc):
        np.testing.assert_allclose(a[2], b[2], atol=1e-6)
    assert proc_ctl.mpc_plans > 0


def test_bad_mpc_mode_is_refused():
    with pytest.raises(ValueError, match="mpc_mode must be one of inline, threaded, latest"):
        Controller(ControllerConfig(state_source="ground_truth", mpc_mode="parallel"))


def test_node_reports_late_mpc_plans_on_diagnostics(ros_context, executor):
    from agile_nav.nodes.controller_node import ControllerNode
    from agile_nav.nodes.sim_node import SimNode

    sim_params = {"world": "open", "lockstep": True, "lockstep_timeout": 0.5, "lidar_rays": 200,
                  "use_world_start": False, "start": [0.0, 0.0, 0.0], "lidar_stream": False}
    sim = SimNode(context=ros_context, parameter_overrides=[Parameter(k, value=v) for k, v in sim_params.items()])
    params = {"diagnostics_every": 50, "state_source": "ground_truth", "mpc_mode": "threaded"}
    ctl = ControllerNode(context=ros_context, parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
    _slow(ctl.controller, 0.06)  # standing: a plan every 20 ms of sim time, each due 10 ms after its state
    executor.add_node(sim)
    executor.add_node(ctl)
    probe = make_node(ros_context, executor, "probe")
    diags = collect(probe, DiagnosticArray, "/diagnostics")
    assert spin_until(executor, lambda: sim.sim.time >= 0.4, 60.0), f"sim time {sim.sim.time}"

    def late_reported():
        vals = [diagnostic_values(s) for d in diags for s in d.status if s.name == "controller"]
        return next((v for v in reversed(vals) if "mpc_wait_missed" in v), None)
    assert spin_until(executor, lambda: late_reported() is not None, 10.0)
    v = late_reported()
    assert v["mpc_mode"] == "threaded" and int(v["mpc_late"]) >= 5
    assert int(v["mpc_wait_missed"]) >= 5 and float(v["mpc_wait_p95_ms"]) > 10.0
    assert not ctl.controller.fallen and not sim.sim.fallen
