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
from agile_nav.params import param


@dataclass
class WbcSettings:
    fz_max: float = param(200.0, "max normal force per foot in the WBC [N]", gt=0)
    w_force: float = param(1.0, "WBC weight: contact forces vs MPC", ge=0)
    w_base: float = param(0.0, "WBC weight: base acceleration vs MPC plan (0: no base task)", ge=0)
    w_swing: float = param(5.0, "WBC weight: swing-foot acceleration", ge=0)
    w_reg: float = param(1e-4, "WBC regularisation weight on every variable", ge=0)
    swing_kp: float = param(1700.0, "swing-foot task stiffness [1/s^2]", ge=0)
    swing_kd: float = param(50.0, "swing-foot task damping [1/s]", ge=0)
    eps_abs: float = param(1e-5, "proxsuite absolute tolerance of the WBC QP", gt=0)


@dataclass
class WbcResult:
    qdd: np.ndarray
    forces: np.ndarray   # (4, 3)
    tau: np.ndarray      # (12,)
    ok: bool


def friction_pyramid(n_feet: int, n_vars: int, first: int, mu: float, fz_max: float):
    """Rows (5 per foot) |fx| <= mu fz, |fy| <= mu fz, 0 <= fz <= fz_max for forces stored from `first`."""
    C = np.zeros((5 * n_feet, n_vars))
    c = first + 3 * np.arange(n_feet)
    r = 5 * np.arange(n_feet)
    C[r, c], C[r + 1, c] = 1.0, -1.0
    C[r + 2, c + 1], C[r + 3, c + 1] = 1.0, -1.0
    C[r, c + 2] = C[r + 1, c + 2] = C[r + 2, c + 2] = C[r + 3, c + 2] = -mu
    C[r + 4, c + 2] = 1.0
    lo = np.tile([-1e20, -1e20, -1e20, -1e20, 0.0], n_feet)
    hi = np.tile([0.0, 0.0, 0.0, 0.0, fz_max], n_feet)
    return C, lo, hi


class WholeBodyController:
    """mu: friction coefficient and torque_limit: joint torque limit [N m], both the controller's (shared
    with the MPC)."""

    def __init__(self, settings: WbcSettings, joint_damping: np.ndarray, mu: float, torque_limit: float):
        self.s = settings
        self.damping = np.asarray(joint_damping)
        self.mu, self.torque_limit = mu, torque_limit
        self._Cf, self._lf, self._uf = friction_pyramid(4, 30, 18, mu, settings.fz_max)
        self._H0 = settings.w_reg * np.eye(30)
        self._H0[18:, 18:] += settings.w_force * np.eye(12)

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
        Cf, lf, uf = self._Cf, self._lf, self._uf
        tau_bias = h[6:] + self.damping * kin.v[6:]
        Ct = np.hstack([M[6:], -J[:, 6:].T])
        C = np.vstack([Cf, Ct])
        lo = np.concatenate([lf, -self.torque_limit - tau_bias])
        hi = np.concatenate([uf, self.torque_limit - tau_bias])

        # tasks, as weighted least squares
        H = self._H0.copy()          # regularisation + force tracking |f - f_des|^2
        g = np.zeros(n)
        g[nv:] = -s.w_force * np.asarray(f_des).reshape(12)

        if s.w_base > 0 and base_acc_des is not None:
            # base: world linear acc = R (vdot_b + w_b x v_b), world angular acc = R wdot_b
            R = kin.R
            v_b, w_b = kin.v[:3], kin.v[3:6]
            bb = np.asarray(base_acc_des, dtype=float).copy()
            bb[:3] -= R @ np.cross(w_b, v_b)
            H[:3, :3] += s.w_base * np.eye(3)
            H[3:6, 3:6] += s.w_base * np.eye(3)
            g[:3] -= s.w_base * R.T @ bb[:3]
            g[3:6] -= s.w_base * R.T @ bb[3:]

        for i in np.flatnonzero(~contacts):
            Ji = J[3 * i:3 * i + 3]
            a_cmd = (swing_acc[i] + s.swing_kp * (swing_pos[i] - kin.feet[i])
                     + s.swing_kd * (swing_vel[i] - kin.feet_vel[i]))
            H[:nv, :nv] += s.w_swing * Ji.T @ Ji
            g[:nv] -= s.w_swing * Ji.T @ (a_cmd - kin.dJdq_feet[3 * i:3 * i + 3])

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
        return WbcResult(qdd=qdd, forces=f.reshape(4, 3), tau=np.clip(tau, -self.torque_limit, self.torque_limit), ok=ok)
