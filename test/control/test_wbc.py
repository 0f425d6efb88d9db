"""The whole-body QP with only the stance feet's forces as variables gives the solution of the full
formulation (all 12 forces, the swing feet's held at zero by equalities), for every contact set."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import proxsuite
import pytest

from agile_nav.control.robot_model import RobotModel
from agile_nav.control.wbc import WbcSettings, WholeBodyController, friction_pyramid
from agile_nav.robot import model as robot

MU = 0.6


def full_qp(wbc: WholeBodyController, kin, contacts, f_des, base_acc_des, swing_pos, swing_vel, swing_acc):
    """z = [qdd (18), f (12)], swing forces zero by equality rows: the formulation before the reduction."""
    s, nv, n = wbc.s, 18, 30
    M, h, J = kin.M, kin.h, kin.J_feet
    A = [np.hstack([M[:6], -J[:, :6].T])]
    b = [-h[:6]]
    for i in range(4):
        row = np.zeros((3, n))
        if contacts[i]:
            row[:, :nv] = J[3 * i:3 * i + 3]
            b.append(-kin.dJdq_feet[3 * i:3 * i + 3])
        else:
            row[:, nv + 3 * i:nv + 3 * i + 3] = np.eye(3)
            b.append(np.zeros(3))
        A.append(row)
    Cf, lf, uf = friction_pyramid(4, n, nv, wbc.mu, s.fz_max)
    tau_bias = h[6:] + wbc.damping * kin.v[6:]
    Ct = np.hstack([M[6:], -J[:, 6:].T])
    H = s.w_reg * np.eye(n)
    H[nv:, nv:] += s.w_force * np.eye(12)
    g = np.zeros(n)
    g[nv:] = -s.w_force * f_des.reshape(12)
    if s.w_base > 0:
        R, v_b, w_b = kin.R, kin.v[:3], kin.v[3:6]
        bb = base_acc_des.copy()
        bb[:3] -= R @ np.cross(w_b, v_b)
        H[:6, :6] += s.w_base * np.eye(6)
        g[:3] -= s.w_base * R.T @ bb[:3]
        g[3:6] -= s.w_base * R.T @ bb[3:]
    for i in np.flatnonzero(~contacts):
        Ji = J[3 * i:3 * i + 3]
        a = swing_acc[i] + s.swing_kp * (swing_pos[i] - kin.feet[i]) + s.swing_kd * (swing_vel[i] - kin.feet_vel[i])
        H[:nv, :nv] += s.w_swing * Ji.T @ Ji
        g[:nv] -= s.w_swing * Ji.T @ (a - kin.dJdq_feet[3 * i:3 * i + 3])
    qp = proxsuite.proxqp.dense.QP(n, 18, 32)
    qp.settings.eps_abs, qp.settings.verbose = 1e-9, False
    qp.init(H, g, np.vstack(A), np.concatenate(b), np.vstack([Cf, Ct]),
            np.concatenate([lf, -wbc.torque_limit - tau_bias]), np.concatenate([uf, wbc.torque_limit - tau_bias]))
    qp.solve()
    z = qp.results.x
    return z[:nv], z[nv:].reshape(4, 3), Ct @ z + tau_bias


@pytest.mark.parametrize("w_base", [0.0, 10.0])
def test_reduced_qp_equals_the_full_formulation_for_every_contact_set(w_base):
    rm = RobotModel()
    wbc = WholeBodyController(replace(WbcSettings(), w_base=w_base, eps_abs=1e-9), rm.joint_damping, MU,
                              robot.TORQUE_LIMIT)
    rng = np.random.default_rng(7)
    for trial in range(16):
        contacts = np.array([(trial >> i) & 1 for i in range(4)], dtype=bool)  # all 16 contact sets
        quat = np.array([1.0, *rng.normal(scale=0.05, size=3)])
        kin = rm.update(np.array([0.0, 0.0, 0.3]), quat / np.linalg.norm(quat), rng.normal(scale=0.3, size=3),
                        rng.normal(scale=0.3, size=3), robot.STANDING_Q + rng.normal(scale=0.05, size=12),
                        rng.normal(scale=0.5, size=12))
        f_des = np.zeros((4, 3))
        f_des[contacts, 2] = rm.mass * 9.81 / max(1, contacts.sum())
        f_des[contacts, :2] = rng.normal(scale=5.0, size=(contacts.sum(), 2))
        swing_pos = kin.feet + rng.normal(scale=0.02, size=(4, 3))
        swing_vel, swing_acc = rng.normal(scale=0.3, size=(4, 3)), rng.normal(scale=2.0, size=(4, 3))
        base_acc = rng.normal(scale=1.0, size=6)
        res = wbc.solve(kin, contacts, f_des, base_acc, swing_pos, swing_vel, swing_acc)
        qdd, forces, tau = full_qp(wbc, kin, contacts, f_des, base_acc, swing_pos, swing_vel, swing_acc)
        assert res.ok, contacts
        np.testing.assert_allclose(res.forces, forces, atol=1e-5, err_msg=str(contacts))
        np.testing.assert_allclose(res.qdd, qdd, atol=1e-4, err_msg=str(contacts))
        np.testing.assert_allclose(res.tau, np.clip(tau, -wbc.torque_limit, wbc.torque_limit), atol=1e-5)
        assert np.all(res.forces[~contacts] == 0.0)
