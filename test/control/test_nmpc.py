"""The nonlinear SRB MPC (agile_nav/control/nmpc.py): its model, its QP, real-time iteration, its lever
arms and the controller's choice of MPC. The closed loop with it is in test_control.py
(test_closed_loop_nonlinear)."""
from __future__ import annotations

from dataclasses import replace

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.spatial.transform import Rotation

from agile_nav.control.controller import Controller, ControllerConfig
from agile_nav.control.nmpc import (Nmpc, NmpcSettings, compile_function, future_footholds, rk4_step, rot_zyx,
                                    srb_dynamics)
from agile_nav.control.robot_model import RobotModel
from agile_nav.control.safety import SafetySettings, safety_value
from agile_nav.control.srb_mpc import MpcSettings
from agile_nav.params import ParameterError, from_dict
from agile_nav.robot import model as robot

MU = 0.6


@pytest.fixture(scope="module")
def rm():
    return RobotModel()


@pytest.fixture(scope="module")
def standing(rm):
    kin = rm.update(np.array([0, 0, robot.STANDING_HEIGHT]), np.array([1.0, 0, 0, 0]), np.zeros(3), np.zeros(3),
                    robot.STANDING_Q, np.zeros(12))
    x0 = np.concatenate([np.zeros(3), kin.com, np.zeros(6)])
    legs = np.array([kin.J_feet[3 * i:3 * i + 3, 6 + 3 * i:9 + 3 * i] for i in range(4)])
    return kin, x0, legs


def _nmpc(rm, horizon=13, safety=None, iterations=1, eps_abs=NmpcSettings().eps_abs, **mpc):
    s = replace(MpcSettings(), horizon=horizon, **mpc)
    return Nmpc(rm.mass, rm.nominal_inertia, s, NmpcSettings(horizon=horizon, iterations=iterations, eps_abs=eps_abs),
                MU, robot.TORQUE_LIMIT, safety)


def _trot(N, half=5):
    c = np.zeros((N, 4), dtype=bool)
    for k in range(N):
        c[k, [0, 3] if (k // half) % 2 == 0 else [1, 2]] = True
    return c


def _body_h(states, c):
    """h_s of each state on its body-frame velocities (scipy's rotation, not the MPC's)."""
    out = []
    for x in states:
        R = Rotation.from_euler("ZYX", x[2::-1]).as_matrix()
        vb, wb = R.T @ x[9:12], R.T @ x[6:9]
        out.append(safety_value(vb[:2], wb[2], *c))
    return np.array(out)


def _problem(kin, x0, N, v_ref=(0.0, 0.0), wz_ref=0.0):
    x_ref = np.tile(x0, (N, 1))
    x_ref[:, 9:11] = v_ref
    x_ref[:, 8] = wz_ref
    return x_ref, np.tile(kin.feet - kin.com, (N, 1, 1))


# ------------------------------------------------------------------------------------------------ model
def test_model_matches_an_independent_rigid_body_integration(rm):
    """Euler angles, world angular velocity and RK4 against a rotation-matrix Newton-Euler integration
    (scipy, tight tolerances) of the same forces and lever arms, tumbling well beyond small angles."""
    mpc = _nmpc(rm, horizon=5)
    rng = np.random.default_rng(0)
    x0 = np.concatenate([[0.4, -0.3, 2.0], [0.1, 0.2, 0.3], [1.5, -2.0, 2.5], [1.0, -0.5, 0.2]])
    forces = rng.normal(0.0, 20.0, size=(5, 4, 3)) + [0.0, 0.0, 30.0]
    arms = rng.normal(0.0, 0.15, size=(5, 4, 3)) + [0.0, 0.0, -0.28]
    X = mpc.rollout(x0, forces, arms)                                   # RK4, one step per 0.04 s
    fine = rk4_step(srb_dynamics(rm.mass, rm.nominal_inertia), mpc.s.dt, 16)
    X_fine, x = [], x0
    for k in range(5):
        x = np.asarray(fine(x, forces[k].ravel(), arms[k].ravel())[0]).ravel()
        X_fine.append(x)
    I_b = rm.nominal_inertia

    def rhs(_, y, f, r):
        R, w_b, v = y[:9].reshape(3, 3), y[12:15], y[15:18]
        tau = np.cross(r, f).sum(axis=0)
        dw_b = np.linalg.solve(I_b, R.T @ tau - np.cross(w_b, I_b @ w_b))
        skew = np.array([[0, -w_b[2], w_b[1]], [w_b[2], 0, -w_b[0]], [-w_b[1], w_b[0], 0]])
        return np.concatenate([(R @ skew).ravel(), v, dw_b, f.sum(axis=0) / rm.mass + [0, 0, -9.81]])

    R0 = Rotation.from_euler("ZYX", x0[2::-1]).as_matrix()
    y = np.concatenate([R0.ravel(), x0[3:6], R0.T @ x0[6:9], x0[9:12]])
    for k in range(5):
        y = solve_ivp(rhs, (0, mpc.s.dt), y, args=(forces[k], arms[k]), rtol=1e-11, atol=1e-12).y[:, -1]
        R = y[:9].reshape(3, 3)
        rpy = Rotation.from_matrix(R).as_euler("ZYX")[::-1]
        truth = np.concatenate([rpy, y[9:12], R @ y[12:15], y[15:18]])    # w: world angular velocity
        np.testing.assert_allclose(X_fine[k], truth, atol=1e-8)         # the model is exact
        np.testing.assert_allclose(X[k], truth, atol=2e-3)              # RK4 at the MPC's step: close
    assert np.abs(X[:, :2]).max() > 0.5                                # far from small angles


def test_linearisation_matches_rollout_and_finite_differences(rm):
    """The compiled multiple-shooting linearisation: at a consistent Xbar it is the rollout; its
    Jacobians (forces -> states, forces -> h_s) match central differences of the nonlinear model."""
    N = 4
    mpc = _nmpc(rm, horizon=N)
    rng = np.random.default_rng(1)
    x0 = np.concatenate([[0.1, -0.05, 0.7], [0.0, 0.0, 0.28], [0.2, -0.3, 1.2], [1.1, 0.4, 0.0]])
    forces = rng.normal(0.0, 8.0, size=(N, 4, 3)) + [0.0, 0.0, 32.0]
    arms = np.tile(np.array([[0.18, 0.13, -0.28], [0.18, -0.13, -0.28], [-0.18, 0.13, -0.28],
                             [-0.18, -0.13, -0.28]]), (N, 1, 1))
    c = np.array([1.0, 0.3, 1.5])
    Xr = mpc.rollout(x0, forces, arms)
    X, J, h, Jh, _ = mpc.linearise(x0, Xr, forces, arms, c)
    np.testing.assert_allclose(X, Xr, atol=1e-12)

    def h_of(states):
        return _body_h(states, c)

    np.testing.assert_allclose(h, h_of(Xr), atol=1e-12)
    eps = 1e-5
    fd, fdh = np.zeros_like(J), np.zeros_like(Jh)
    for j in range(12 * N):
        dp, dm = forces.copy().reshape(-1), forces.copy().reshape(-1)
        dp[j] += eps
        dm[j] -= eps
        Xp, Xm = mpc.rollout(x0, dp.reshape(N, 4, 3), arms), mpc.rollout(x0, dm.reshape(N, 4, 3), arms)
        fd[:, j] = (Xp - Xm).ravel() / (2 * eps)
        fdh[:, j] = (h_of(Xp) - h_of(Xm)) / (2 * eps)
    np.testing.assert_allclose(J, fd, atol=1e-7)
    np.testing.assert_allclose(Jh, fdh, atol=1e-7)
    # away from the rollout (the previous plan after a push) the prediction is first order in the defect
    X2 = mpc.linearise(x0, Xr + 0.01, forces, arms, c)[0]
    assert np.abs(X2 - Xr).max() < 0.01


# -------------------------------------------------------------------------------------------------- QP
def test_at_rest_it_holds_the_weight_within_contacts_friction_and_torque_limits(rm, standing):
    kin, x0, legs = standing
    N = 13
    mpc = _nmpc(rm, horizon=N, torque_margin=0.0)
    x_ref, arms = _problem(kin, x0, N)
    res = mpc.solve(0.0, x0, x_ref, np.ones((N, 4), dtype=bool), arms, legs)
    assert res.ok
    total = res.forces[:-3].sum(axis=1)             # (no terminal cost: the last steps matter little)
    np.testing.assert_allclose(total[:, 2], rm.mass * 9.81, rtol=0.02)
    assert np.abs(total[:, :2]).max() < 1.0
    assert np.abs(res.states[1:, 3:6] - x0[3:6]).max() < 2e-3        # it stays where it stands
    # two diagonal feet, walking off at 1 m/s, low torque limit: contacts, pyramid and torque rows hold
    mpc = Nmpc(rm.mass, rm.nominal_inertia, replace(MpcSettings(), horizon=N, torque_margin=0.0),
               NmpcSettings(), MU, 12.0)
    contacts = _trot(N)
    x_ref, arms = _problem(kin, x0, N, v_ref=(1.0, 0.0))
    res = mpc.solve(0.0, x0, x_ref, contacts, arms, legs)
    assert res.ok
    f = res.forces
    assert np.all(f[~contacts] == 0.0)
    fz = f[:, :, 2]
    assert np.all(fz >= -0.1) and np.all(fz <= MpcSettings().fz_max + 0.1)
    assert np.all(np.abs(f[:, :, :2]) <= MU * fz[:, :, None] + 0.1)
    tau = np.einsum("kfi,fij->kfj", f, legs)        # f^T J_leg: the joint torques of each foot
    assert np.abs(tau).max() <= 12.0 + 0.1
    assert np.abs(tau).max() > 11.0                  # the limit binds here
    assert f[:, :, 0].sum(axis=1).max() > 5.0        # it pushes forward


def test_safety_constraint_holds_in_the_prediction_and_costs_nothing_inside_the_safe_set(rm, standing):
    kin, x0, legs = standing
    N = 13
    h = dict(l1=1.0, ltheta=0.3, threshold=0.5)
    w = (20, 20, 10, 2, 2, 50, 0.5, 0.5, 5.0, 5.0, 5.0, 1.0)
    contacts = _trot(N)

    def run(enabled, v_ref, wz_ref, x_start=x0, cycles=6):
        mpc = _nmpc(rm, horizon=N, safety=SafetySettings(enabled=enabled, **h), weights=w)
        x_ref, arms = _problem(kin, x_start, N, v_ref, wz_ref)
        for _ in range(cycles):          # RTI cycles on the same problem
            res = mpc.solve(0.0, x_start, x_ref, contacts, arms, legs)
            assert res.ok
        X = mpc.rollout(x_start, res.forces, arms)      # the plan through the nonlinear model
        return mpc, res, _body_h(X, list(h.values()))

    _, off, h_off = run(False, (1.0, 0.0), 1.5)
    mpc, on, h_on = run(True, (1.0, 0.0), 1.5)
    assert h_off.max() > 0.3                     # the tracking cost alone goes well beyond the safe set
    assert on.safety_active and mpc.qp_kind == "hard"
    assert h_on.max() < 0.01                     # the nonlinear constraint holds along the whole plan
    assert h_on.max() > -0.05                    # and binds
    # inside the safe set: the same plan with or without h_s, and not active (the exact penalty is zero)
    _, off, _ = run(False, (0.4, 0.0), 0.5)
    _, on, h_in = run(True, (0.4, 0.0), 0.5)
    assert h_in.max() < -0.1 and not on.safety_active
    np.testing.assert_allclose(on.forces, off.forces, atol=1e-6)
    # measured state already unsafe (after a push): no infeasible QP, the slack takes it back in
    x_fast = x0.copy()
    x_fast[9], x_fast[8] = 1.2, 1.2
    mpc, res, h_push = run(True, (1.0, 0.0), 1.5, x_start=x_fast, cycles=3)
    _, _, h_free = run(False, (1.0, 0.0), 1.5, x_start=x_fast, cycles=3)
    assert res.ok and mpc.qp_kind == "soft"
    assert _body_h([x_fast], list(h.values()))[0] > 1.0
    assert h_push.max() < 0.05 and h_push[-1] < 0.01 and h_free.min() > 0.5


def _nlp_solution(mpc, x0, x_ref, contacts, arms, safety):
    """The same optimal control problem solved by ipopt (single shooting on the same model): forces."""
    s, N = mpc.s, mpc.s.horizon
    cols = np.flatnonzero(np.repeat(contacts.reshape(-1), 3))
    z = ca.SX.sym("z", len(cols))
    U = ca.SX.zeros(12 * N)
    for j, c in enumerate(cols):
        U[int(c)] = z[j]
    x, cost, g = ca.DM(x0), 0, []
    for k in range(N):
        x = mpc._step(x, U[12 * k:12 * k + 12], ca.DM(arms[k].ravel()))[0]
        e = x - ca.DM(x_ref[k])
        cost += ca.sum1(ca.DM(s.weights) * e * e)
        Rk = rot_zyx(x[0:3])
        vb, wb = Rk.T @ x[9:12], Rk.T @ x[6:9]
        g.append(safety.l1 * (vb[0] ** 2 + vb[1] ** 2) + safety.ltheta * wb[2] ** 2 - safety.threshold)
    cost += s.force_weight * ca.sumsqr(z)
    fx, fy, fz = z[0::3], z[1::3], z[2::3]
    g += [fx - MU * fz, -fx - MU * fz, fy - MU * fz, -fy - MU * fz]
    nlp = ca.nlpsol("nlp", "ipopt", {"x": z, "f": cost, "g": ca.vertcat(*g)},
                    {"print_time": False, "ipopt": {"print_level": 0, "tol": 1e-10}})
    lbx = np.tile([-np.inf, -np.inf, 0.0], len(cols) // 3)
    ubx = np.tile([np.inf, np.inf, s.fz_max], len(cols) // 3)
    z0 = np.tile([0.0, 0.0, 60.0], len(cols) // 3)
    r = nlp(x0=z0, lbx=lbx, ubx=ubx, ubg=0.0)
    assert nlp.stats()["success"]
    out = np.zeros(12 * N)
    out[cols] = np.asarray(r["x"]).ravel()
    return out.reshape(N, 4, 3)


def test_warm_started_rti_converges_to_the_full_sqp_solution(rm, standing):
    """Real-time iteration (one SQP step a cycle, from the previous plan) reaches within a few cycles
    the solution of full SQP, which is the optimum ipopt finds for the same problem (compared in the
    predicted states: two feet leave the forces a null space that moves neither the body nor the cost)."""
    kin, x0, _ = standing
    N = 5
    h = SafetySettings(enabled=True, l1=1.0, ltheta=0.3, threshold=0.5)
    tight = dict(eps_abs=1e-8, max_iter=5000, weights=[20, 20, 10, 2, 2, 50, 0.5, 0.5, 5.0, 5.0, 5.0, 1.0])
    x_start = x0.copy()
    x_start[[0, 1, 8]] = 0.15, -0.1, 0.5                                  # tilted, turning
    x_ref, arms = _problem(kin, x0, N, v_ref=(1.0, 0.3), wz_ref=1.5)     # beyond the safe set
    contacts = _trot(N, half=3)
    full = _nmpc(rm, horizon=N, safety=h, iterations=40, **tight)
    sqp = full.solve(0.0, x_start, x_ref, contacts, arms, None)
    nlp = full.rollout(x_start, _nlp_solution(full, x_start, x_ref, contacts, arms, h), arms)
    np.testing.assert_allclose(sqp.states[1:], nlp, atol=1e-4)
    assert _body_h(sqp.states[1:], [h.l1, h.ltheta, h.threshold]).max() < 1e-5    # on the boundary
    rti = _nmpc(rm, horizon=N, safety=h, **tight)
    err = [np.abs(rti.solve(0.0, x_start, x_ref, contacts, arms, None).states - sqp.states).max()
           for _ in range(12)]
    assert err[0] > 0.1                           # the first step from the reference is not the answer
    assert err[5] < 1e-2 and err[-1] < 1e-4       # a few cycles are

def _turning(kin, x_com, yaw, N, speed=1.0, wz=1.75, dt=MpcSettings().dt):
    """A state turning at wz while walking forward at speed, heading yaw, and its reference (N steps on)."""
    x = np.concatenate([[0.0, 0.0, yaw], x_com, [0.0, 0.0, wz], speed * np.array([np.cos(yaw), np.sin(yaw), 0.0])])
    yaws = yaw + wz * dt * np.arange(1, N + 1)
    x_ref = np.tile(x, (N, 1))
    x_ref[:, 2] = yaws
    x_ref[:, 9], x_ref[:, 10] = speed * np.cos(yaws), speed * np.sin(yaws)
    x_ref[:, 3:5] = x_com[:2] + np.cumsum(x_ref[:, 9:11] * dt, axis=0)
    return x, x_ref


def test_a_yaw_wrap_between_solves_changes_nothing(rm, standing):
    """The measured yaw wraps at +-pi, the plan carried over from the last solve does not: the solve just
    after the wrap gets the plan of the same state 2 pi on (linearised about a plan 2 pi off, the
    1.15 m/s, 1.75 rad/s turn predicted 283 rad/s off its own rollout, and the robot fell)."""
    kin, x_stand, legs = standing
    N, period = 13, 0.01
    contacts = _trot(N)
    yaw0 = np.pi - 0.01                                    # a period at 1.75 rad/s later it is past pi
    c, s = np.cos(yaw0), np.sin(yaw0)
    arms = np.tile((kin.feet - kin.com) @ np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]]), (N, 1, 1))
    x_a, ref_a = _turning(kin, x_stand[3:6], yaw0, N)
    x_b, ref_b = _turning(kin, x_stand[3:6] + x_a[9:12] * period, yaw0 + 1.75 * period, N)
    assert x_b[2] > np.pi
    x_wrapped, ref_wrapped = x_b.copy(), ref_b.copy()
    x_wrapped[2] -= 2 * np.pi                              # as the measured yaw comes: in (-pi, pi]
    ref_wrapped[:, 2] -= 2 * np.pi                         # the reference is unwrapped near it
    plans = []
    for x_now, ref_now in ((x_b, ref_b), (x_wrapped, ref_wrapped)):
        mpc = _nmpc(rm, horizon=N)
        for _ in range(3):                                 # a settled plan up to the wrap
            mpc.solve(0.0, x_a, ref_a, contacts, arms, legs)
        plans.append(mpc.solve(period, x_now, ref_now, contacts, arms, legs))
    straight, wrapped = plans
    assert straight.ok and wrapped.ok
    np.testing.assert_allclose(wrapped.forces, straight.forces, atol=1e-3)
    shift = np.zeros(12)
    shift[2] = 2 * np.pi
    np.testing.assert_allclose(wrapped.states + shift, straight.states, atol=1e-6)


def test_a_diverged_or_failed_plan_is_not_linearised_about_again(rm, standing, monkeypatch):
    """A carried-over plan that ran away (tilted over) is not linearised about again but dropped for the
    reference, as at the first solve, and so is the plan before a failed QP: the solve is then the first
    solve's, with no numpy overflow."""
    kin, x0, legs = standing
    N = 13
    contacts = _trot(N)
    x_ref, arms = _problem(kin, x0, N, v_ref=(1.0, 0.0), wz_ref=1.0)
    first = _nmpc(rm, horizon=N).solve(0.01, x0, x_ref, contacts, arms, legs)
    mpc = _nmpc(rm, horizon=N)
    mpc.solve(0.0, x0, x_ref, contacts, arms, legs)
    mpc.prev.states[2:, 1] = 3.0                            # pitched over, as the plan after a wrap came out
    with np.errstate(all="raise"):
        res = mpc.solve(0.01, x0, x_ref, contacts, arms, legs)
    assert res.ok
    np.testing.assert_allclose(res.forces, first.forces, atol=1e-9)
    assert mpc.guess_resets == 1
    kept = mpc.solve(0.02, x0, x_ref, contacts, arms, legs)  # a plan that holds is carried over
    assert mpc.guess_resets == 1
    assert np.abs(kept.forces - first.forces).max() > 1e-3
    monkeypatch.setattr(mpc, "_qp", lambda *a: (None, None))
    assert not mpc.solve(0.03, x0, x_ref, contacts, arms, legs).ok
    monkeypatch.undo()
    again = mpc.solve(0.04, x0, x_ref, contacts, arms, legs)
    np.testing.assert_allclose(again.forces, _nmpc(rm, horizon=N).solve(0.04, x0, x_ref, contacts, arms, legs).forces,
                               atol=1e-9)


# ------------------------------------------------------------------------------------------- plumbing
def test_compiled_code_is_built_once_and_cached(tmp_path, monkeypatch):
    x = ca.SX.sym("x", 2)
    fn = ca.Function("nmpc_cache_probe", [x], [ca.sin(x) * x[0]])
    s = NmpcSettings(cache_dir=str(tmp_path))
    compiled = compile_function(fn, s)
    np.testing.assert_allclose(np.asarray(compiled([0.5, 2.0])).ravel(), np.sin([0.5, 2.0]) * 0.5)
    libs = list(tmp_path.glob("nmpc_cache_probe_*.so"))
    assert len(libs) == 1

    def no_compiler(*a, **k):
        raise AssertionError("compiled again")

    monkeypatch.setattr("agile_nav.control.nmpc.subprocess.run", no_compiler)
    compile_function(fn, s)                                  # loads the cached library
    assert list(tmp_path.glob("nmpc_cache_probe_*.so")) == libs
    with pytest.raises(RuntimeError, match="no_such_cc"):
        compile_function(fn, replace(s, compiler="no_such_cc"))
    with pytest.raises(ValueError, match="nmpc.compile"):
        compile_function(fn, replace(s, compile="magic"))


def test_controller_builds_the_chosen_mpc(rm):
    ctl = Controller(ControllerConfig(mpc_kind="nonlinear"))
    assert isinstance(ctl.mpc, Nmpc) and isinstance(ctl.mpc_stand, Nmpc)
    assert ctl.mpc.s.horizon * ctl.mpc.s.dt >= 0.5 and ctl.cfg.mpc.period <= 0.01
    assert not isinstance(Controller(ControllerConfig()).mpc, Nmpc)     # convex stays the default
    with pytest.raises(ValueError, match="mpc_kind"):
        Controller(ControllerConfig(mpc_kind="quadratic"))
    with pytest.raises(ParameterError, match="mpc_kind"):
        from_dict(ControllerConfig, {"mpc_kind": "quadratic"})


def test_future_footholds_replace_a_foot_for_its_next_stance():
    contacts = _trot(10)                      # feet 0, 3 stand for steps 0-4, then swing; 1, 2 the reverse
    feet_now = np.arange(12.0).reshape(4, 3)
    com = np.column_stack([0.1 * np.arange(10), np.zeros(10), np.full(10, 0.3)])
    mid = com + [0.05, 0.0, 0.0]              # the path at the steps' middles (it moves 0.1 a step)
    arms = future_footholds(contacts, feet_now, com, lambda i, k: np.array([i, k, -1.0]))
    np.testing.assert_allclose(arms[:, 0], feet_now[0] - mid)        # one stance only: where it stands
    np.testing.assert_allclose(arms[:, 1], feet_now[1] - mid)        # swinging now: lands on its foothold
    contacts[8:, [0, 3]] = True                                       # feet 0, 3 land again at step 8
    arms = future_footholds(contacts, feet_now, com, lambda i, k: np.array([i, k, -1.0]))
    np.testing.assert_allclose(arms[:5, 0], feet_now[0] - mid[:5])
    np.testing.assert_allclose(arms[8:, 0], [0, 8, -1.0] - mid[8:])   # there it stands, the body moving on
    np.testing.assert_allclose(arms[8:, 3], [3, 8, -1.0] - mid[8:])


def test_lever_arms_are_each_steps_mean():
    """The model holds a lever arm over a step: it is the step's mean of foot minus the CoM (on a sideways
    arc, 0.55 m/s at 1.5 rad/s), not its value at the step's start, v dt / 2 = 11 mm off."""
    dt, N, v, w = 0.04, 10, 0.55, 1.5
    radius = v / w

    def com(t):
        return np.column_stack([-radius * (1 - np.cos(w * t)), radius * np.sin(w * t), np.full(len(t), 0.3)])

    foot = np.array([0.2, 0.1, 0.02])
    contacts = np.ones((N, 4), dtype=bool)
    starts = com(dt * np.arange(N + 1))
    fine = [com(dt * (k + np.linspace(0.0, 1.0, 201))) for k in range(N)]
    exact = np.array([foot - c.mean(axis=0) for c in fine])
    never = lambda i, k: pytest.fail("no foot lands again")               # noqa: E731
    for path in (starts, starts[:N]):                                       # with the last step's end, without
        arms = future_footholds(contacts, np.tile(foot, (4, 1)), path, never)
        np.testing.assert_allclose(arms[:, 2], exact, atol=1e-3)
    assert np.abs((foot - starts[:N]) - exact).max() > 0.01                # the step's start is well off
