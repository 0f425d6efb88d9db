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
    with the MPC).

    Only the stance feet's forces are variables: a swing foot's force is zero, so leaving it out gives the
    same solution from a smaller QP (24 variables in a trot, not 30), and the matrices are filled into
    arrays kept per stance count instead of stacked anew, into one QP object per size."""

    def __init__(self, settings: WbcSettings, joint_damping: np.ndarray, mu: float, torque_limit: float):
        self.s = settings
        self.damping = np.asarray(joint_damping)
        self.mu, self.torque_limit = mu, torque_limit
        self._by_stance = {k: self._templates(k) for k in range(5)}

    def _templates(self, k: int):
        """Per stance-foot count k: H's constant part, the friction rows and their bounds."""
        nv, s = 18, self.s
        n = nv + 3 * k
        H0 = s.w_reg * np.eye(n)
        H0[nv:, nv:] += s.w_force * np.eye(3 * k)
        Cf, lf, uf = friction_pyramid(k, n, nv, self.mu, s.fz_max)
        # one QP object per size, initialised anew each step (init, not update: no warm start, the same
        # solution as a fresh QP, without its allocation)
        qp = proxsuite.proxqp.dense.QP(n, 6 + 3 * k, 5 * k + 12)
        qp.settings.eps_abs = s.eps_abs
        qp.settings.verbose = False
        return H0, Cf, lf, uf, qp

    def solve(self, kin: Kinematics, contacts, f_des, base_acc_des, swing_pos, swing_vel, swing_acc) -> WbcResult:
        """contacts (4,) bool; f_des (4, 3); base_acc_des (6,) world [linear; angular];
        swing_* (4, 3) world targets (used for swing feet only)."""
        s = self.s
        nv = 18
        M, h, J = kin.M, kin.h, kin.J_feet
        contacts = np.asarray(contacts, dtype=bool)
        stance, swing = np.flatnonzero(contacts), np.flatnonzero(~contacts)
        k = len(stance)
        nf = 3 * k
        n = nv + nf
        rows = (3 * stance[:, None] + np.arange(3)).ravel()  # the stance feet's rows of J
        Js = J[rows]
        H0, Cf, lf, uf, qp = self._by_stance[k]

        # equalities: the floating base's 6 rows of M qdd + h = J^T f; stance feet do not accelerate
        A = np.empty((6 + nf, n))
        A[:6, :nv] = M[:6]
        A[:6, nv:] = -Js[:, :6].T
        A[6:, :nv] = Js
        A[6:, nv:] = 0.0
        b = np.empty(6 + nf)
        b[:6] = -h[:6]
        b[6:] = -kin.dJdq_feet[rows]

        # inequalities: friction pyramid + normal bounds (stance feet), torque limits
        tau_bias = h[6:] + self.damping * kin.v[6:]
        C = np.empty((5 * k + 12, n))
        C[:5 * k] = Cf
        C[5 * k:, :nv] = M[6:]
        C[5 * k:, nv:] = -Js[:, 6:].T
        lo = np.concatenate([lf, -self.torque_limit - tau_bias])
        hi = np.concatenate([uf, self.torque_limit - tau_bias])

        # tasks, as weighted least squares
        H = H0.copy()  # regularisation + force tracking |f - f_des|^2
        g = np.zeros(n)
        f_stance = np.asarray(f_des)[stance].reshape(nf)
        g[nv:] = -s.w_force * f_stance

        if s.w_base > 0 and base_acc_des is not None:
            # base: world linear acc = R (vdot_b + w_b x v_b), world angular acc = R wdot_b
            R = kin.R
            v_b, w_b = kin.v[:3], kin.v[3:6]
            bb = np.asarray(base_acc_des, dtype=float).copy()
            bb[:3] -= R @ np.cross(w_b, v_b)
            H[:6, :6] += s.w_base * np.eye(6)
            g[:3] -= s.w_base * R.T @ bb[:3]
            g[3:6] -= s.w_base * R.T @ bb[3:]

        if len(swing):  # swing feet on their curves: stiff PD on top of the curve's acceleration
            sw_rows = (3 * swing[:, None] + np.arange(3)).ravel()
            Jw = J[sw_rows]
            a_cmd = (np.asarray(swing_acc)[swing] + s.swing_kp * (np.asarray(swing_pos)[swing] - kin.feet[swing])
                     + s.swing_kd * (np.asarray(swing_vel)[swing] - kin.feet_vel[swing])).reshape(-1)
            H[:nv, :nv] += s.w_swing * (Jw.T @ Jw)
            g[:nv] -= s.w_swing * (Jw.T @ (a_cmd - kin.dJdq_feet[sw_rows]))

        qp.init(H, g, A, b, C, lo, hi)
        qp.solve()
        z = qp.results.x
        ok = str(qp.results.info.status).endswith("SOLVED") and np.all(np.isfinite(z))
        if not ok:
            # keep the robot up: gravity/Coriolis plus J^T of the desired forces
            z = np.zeros(n)
            z[nv:] = f_stance
        qdd = z[:nv]
        forces = np.zeros((4, 3))
        forces[stance] = z[nv:].reshape(k, 3)
        tau = C[5 * k:] @ z + tau_bias
        return WbcResult(qdd=qdd, forces=forces, tau=np.clip(tau, -self.torque_limit, self.torque_limit), ok=ok)
