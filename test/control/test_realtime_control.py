"""The controller running free behind the world (#15): when states are skipped, its gait keeps to time."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from agile_nav.control.controller import MAX_GAIT_CATCH_UP, STATE_PERIOD_WINDOW, Controller, ControllerConfig
from agile_nav.control.state import RobotState
from agile_nav.robot import model as robot


def standing_state() -> RobotState:
    return RobotState(np.array([0.0, 0.0, 0.3]), np.array([1.0, 0, 0, 0]), np.zeros(3), np.zeros(3),
                      robot.STANDING_Q.copy(), np.zeros(12))


@pytest.mark.parametrize("skip", [0, 3])
def test_gait_phase_keeps_to_time_when_periods_are_skipped(skip):
    cfg = replace(ControllerConfig(), gait_mode="walk")
    ctl = Controller(cfg)
    dt = cfg.control_dt
    t = 0.0
    for _ in range(5):
        ctl.update(t, standing_state())
        t += dt
    assert not ctl.gait.standing
    period, before = ctl.gait.gait.period, ctl.gait.phase  # the trot's
    t += skip * dt  # `skip` states never reached the controller
    ctl.update(t, standing_state())
    advanced = (ctl.gait.phase - before) % 1.0
    assert advanced == pytest.approx((skip + 1) * dt / period, abs=1e-9)
    assert ctl.status()["skipped_periods"] == skip


def test_a_stall_longer_than_the_catch_up_bound_resumes_the_gait_where_it_was():
    cfg = replace(ControllerConfig(), gait_mode="walk")
    ctl = Controller(cfg)
    dt = cfg.control_dt
    for k in range(5):
        ctl.update(k * dt, standing_state())
    period, before = ctl.gait.gait.period, ctl.gait.phase
    ctl.update(4 * dt + 2 * MAX_GAIT_CATCH_UP, standing_state())
    assert (ctl.gait.phase - before) % 1.0 == pytest.approx(dt / period, abs=1e-9)
    assert ctl.status()["skipped_periods"] == 0


@pytest.mark.parametrize("state_dt, control_dt", [(0.002, 0.004), (0.004, 0.002)])
def test_states_at_another_period_than_control_dt_are_followed_in_time_and_reported(state_dt, control_dt):
    """A sim or robot whose control period is not the controller's: the gait keeps to the states' time
    (it used to step control_dt per state: twice too fast at 2 ms states for 4 ms) and says so."""
    cfg = replace(ControllerConfig(), gait_mode="walk", control_dt=control_dt)
    ctl = Controller(cfg)
    k = 0
    for k in range(STATE_PERIOD_WINDOW + 1):  # until the period is measured
        ctl.update(k * state_dt, standing_state())
    assert ctl.status()["period_mismatch"] and ctl.status()["state_period_ms"] == pytest.approx(state_dt * 1e3)
    period, before = ctl.gait.gait.period, ctl.gait.phase
    n = 40  # fewer states than a trot cycle (0.1-0.2 s here), so the phase does not wrap
    for j in range(1, n + 1):
        ctl.update((k + j) * state_dt, standing_state())
    assert (ctl.gait.phase - before) % 1.0 == pytest.approx(n * state_dt / period, abs=1e-9)
    assert n * state_dt < period


def test_states_at_control_dt_are_no_mismatch():
    cfg = replace(ControllerConfig(), gait_mode="walk")
    ctl = Controller(cfg)
    for k in range(3 * STATE_PERIOD_WINDOW):
        ctl.update(k * cfg.control_dt, standing_state())
    assert not ctl.status()["period_mismatch"] and ctl.state_period == cfg.control_dt


def _can_fifo() -> bool:
    import shutil
    import subprocess
    return shutil.which("chrt") is not None and subprocess.run(["chrt", "-f", "10", "true"]).returncode == 0


@pytest.mark.skipif(not _can_fifo(), reason="SCHED_FIFO needs root or CAP_SYS_NICE")
def test_the_mpc_process_runs_one_priority_below_a_real_time_control_step():
    import subprocess
    import sys
    probe = ("import os, time\n"
             "from dataclasses import replace\n"
             "from agile_nav.control.controller import Controller, ControllerConfig\n"
             "c = Controller(replace(ControllerConfig(), mpc_mode='latest', mpc_worker='process'))\n"
             "pid = c._worker._proc.pid\n"
             "print(os.sched_getparam(0).sched_priority,"
             " sorted({os.sched_getparam(int(t)).sched_priority for t in os.listdir(f'/proc/{pid}/task')}))\n"
             "c._worker.close()\n")
    out = subprocess.run(["chrt", "-f", "10", sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split(None, 1) == ["10", "[9]\n"], out.stdout
