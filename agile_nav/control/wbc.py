"""Whole-body control QP, one per control step (Pinocchio dynamics, proxsuite dense).

Variables z = [qdd (18, Pinocchio's: base part in the body frame), f (12, foot forces, world)].
Equalities: the 6 floating-base rows of M qdd + h = J^T f (no actuator there), stance feet do not
accelerate (J qdd + J_dot v = 0), swing feet carry no force. Inequalities: friction pyramid with
0 <= fz <= fz_max, joint torques within limits. Weighted tasks: contact forces near the MPC's, base
acceleration near the MPC plan's, swing feet on their curves (stiff PD on top of the curve's
acceleration). Joint torques come from the 12 actuated rows, plus the joints' viscous damping.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import proxsuite

from agile_nav.control.robot_model import Kinematics


@dataclass
class WbcSettings:
    mu: float = 0.6
    fz_max: float = 200.0
    torque_limit: float = 33.5
    w_force: float = 1.0
    w_base: float = 5.0
    w_swing: float = 5.0
    w_reg: float = 1e-4
    swing_kp: float = 1700.0
    swing_kd: float = 50.0
    eps_abs: float = 1e-5


@dataclass
class WbcResult:
    qdd: np.ndarray
    forces: np.ndarray   # (4, 3)
    tau: np.ndarray      # (12,)
    ok: bool


class WholeBodyController:
    def __init__(self, settings: WbcSettings, joint_damping: np.ndarray):
        self.s = settings
        self.damping = np.asarray(joint_damping)

    def solve(self, kin: Kinematics, contacts, f_des, base_acc_des, swing_pos, swing_vel, swing_acc) -> WbcResult:
        """contacts (4,) bool; f_des (4, 3); base_acc_des (6,) world [linear; angular];
        swing_* (4, 3) world targets (used for swing feet only)."""
        s = self.s
        nv = 18
        n = nv + 12
        M, h, J = kin.M, kin.h, kin.J_feet
        contacts = np.asarray(contacts, dtype=bool)

        # equality constraints
        A_rows = [np.hstack([M[:6], -J[:, :6].T])]
        b_rows = [-h[:6]]
        for i in range(4):
            r = slice(3 * i, 3 * i + 3)
            row = np.zeros((3, n))
            if contacts[i]:
                row[:, :nv] = J[r]
                b_rows.append(-kin.dJdq_feet[r])
            else:
                row[:, nv + 3 * i:nv + 3 * i + 3] = np.eye(3)
                b_rows.append(np.zeros(3))
            A_rows.append(row)
        A = np.vstack(A_rows)
        b = np.concatenate(b_rows)

        # inequalities: friction pyramid + normal bounds (4 feet), torque limits
        Cf = np.zeros((20, n))
        for i in range(4):
            c = nv + 3 * i
            Cf[5 * i + 0, [c, c + 2]] = [1.0, -s.mu]
            Cf[5 * i + 1, [c, c + 2]] = [-1.0, -s.mu]
            Cf[5 * i + 2, [c + 1, c + 2]] = [1.0, -s.mu]
            Cf[5 * i + 3, [c + 1, c + 2]] = [-1.0, -s.mu]
            Cf[5 * i + 4, c + 2] = 1.0
        lf = np.tile([-1e20, -1e20, -1e20, -1e20, 0.0], 4)
        uf = np.tile([0.0, 0.0, 0.0, 0.0, s.fz_max], 4)
        tau_bias = h[6:] + self.damping * kin.v[6:]
        Ct = np.hstack([M[6:], -J[:, 6:].T])
        C = np.vstack([Cf, Ct])
        lo = np.concatenate([lf, -s.torque_limit - tau_bias])
        hi = np.concatenate([uf, s.torque_limit - tau_bias])

        # tasks, as weighted least squares
        H = s.w_reg * np.eye(n)
        g = np.zeros(n)

        def add(Ai, bi, w):
            nonlocal H, g
            H += w * Ai.T @ Ai
            g -= w * Ai.T @ bi

        Af = np.zeros((12, n))
        Af[:, nv:] = np.eye(12)
        add(Af, np.asarray(f_des).reshape(12), s.w_force)

        # base: world linear acc = R (vdot_b + w_b x v_b), world angular acc = R wdot_b
        R = kin.R
        v_b, w_b = kin.v[:3], kin.v[3:6]
        Ab = np.zeros((6, n))
        Ab[:3, :3] = R
        Ab[3:, 3:6] = R
        bb = np.asarray(base_acc_des, dtype=float).copy()
        bb[:3] -= R @ np.cross(w_b, v_b)
        add(Ab, bb, s.w_base)

        for i in np.flatnonzero(~contacts):
            r = slice(3 * i, 3 * i + 3)
            a_cmd = (swing_acc[i] + s.swing_kp * (swing_pos[i] - kin.feet[i])
                     + s.swing_kd * (swing_vel[i] - kin.feet_vel[i]))
            As = np.zeros((3, n))
            As[:, :nv] = J[r]
            add(As, a_cmd - kin.dJdq_feet[r], s.w_swing)

        qp = proxsuite.proxqp.dense.QP(n, A.shape[0], C.shape[0])
        qp.settings.eps_abs = s.eps_abs
        qp.settings.verbose = False
        qp.init(H, g, A, b, C, lo, hi)
        qp.solve()
        z = qp.results.x
        ok = str(qp.results.info.status).endswith("SOLVED") and np.all(np.isfinite(z))
        if not ok:
            # keep the robot up: gravity/Coriolis plus J^T of the desired forces
            z = np.zeros(n)
            f = np.asarray(f_des).reshape(12) * np.repeat(contacts, 3)
            z[nv:] = f
        qdd, f = z[:nv], z[nv:]
        tau = Ct @ z + tau_bias
        return WbcResult(qdd=qdd, forces=f.reshape(4, 3), tau=np.clip(tau, -s.torque_limit, s.torque_limit), ok=ok)
