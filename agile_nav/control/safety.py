"""The paper's velocity safety constraint (Sec. II-D-2), shared by the MPC and the reference clamp.

    h_s = l_1 (v_Bx^2 + v_By^2) + l_th w_B^2 - h_th <= 0        (v_B: planar body velocity, w_B: yaw rate)

One `SafetySettings` configures both users, each with a switch of its own: the MPCs constrain their
predicted velocities with it (`mpc_constraint`: `agile_nav.control.srb_mpc`, `agile_nav.control.nmpc`)
and the reference manager clamps cmd_vel onto its safe set (`clamp_cmd_vel`); `enabled` false turns
both off. With the clamp on, a cmd_vel never asks the MPC for an unsafe twist, so the MPC constraint
binds only on trajectories (never clamped) and transients: to see what the MPC constraint does, turn
the clamp off (scripts/safety_constraint_demo.py).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agile_nav.params import param


@dataclass
class SafetySettings:
    enabled: bool = param(True, "velocity safety constraint h_s at all: false turns off both its users, the MPC "
                          "constraint and the cmd_vel clamp (mpc_constraint, clamp_cmd_vel)")
    mpc_constraint: bool = param(True, "h_s <= 0 constrains the MPC's predicted body velocities (convex and "
                                 "nonlinear MPC), when enabled")
    clamp_cmd_vel: bool = param(True, "cmd_vel is scaled radially onto h_s's safe set before the MPC sees it, when "
                                "enabled (trajectories are not clamped)")
    l1: float = param(1.0, "h_s weight lambda_1 on planar speed squared", ge=0)
    ltheta: float = param(0.3, "h_s weight lambda_theta on yaw rate squared", ge=0)
    threshold: float = param(3.0, "h_s threshold h_th: planar speed alone up to 1.73 m/s; 1.5 m/s leaves 1.58 rad/s", gt=0)

    @property
    def constrains_mpc(self) -> bool:
        """Whether the MPCs impose h_s on their prediction."""
        return self.enabled and self.mpc_constraint

    @property
    def clamps_cmd_vel(self) -> bool:
        """Whether the reference manager clamps cmd_vel onto the safe set."""
        return self.enabled and self.clamp_cmd_vel

    def value(self, v_xy, wz) -> float:
        """h_s of a planar velocity and yaw rate: negative inside the safe set."""
        return safety_value(v_xy, wz, self.l1, self.ltheta, self.threshold)


def safety_value(v_xy, wz, l1, ltheta, threshold):
    """h_s of the paper: negative inside the safe set."""
    v_xy = np.asarray(v_xy)
    return l1 * float(v_xy @ v_xy) + ltheta * float(wz) ** 2 - threshold


def clamp_to_safe_set(vx, vy, wz, l1, ltheta, threshold):
    """Scale the twist radially onto {l1 |v|^2 + ltheta w^2 <= threshold} (the MPC's h_s sublevel set)."""
    q = l1 * (vx * vx + vy * vy) + ltheta * wz * wz
    if q <= threshold:
        return vx, vy, wz
    k = np.sqrt(threshold / q)
    return vx * k, vy * k, wz * k
