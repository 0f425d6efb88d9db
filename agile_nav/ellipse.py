"""The body-frame velocity ellipse of the paper's Eq. 7, with one meaning everywhere.

    value = (v_Bx / v_mx)^2 + (v_By / v_my)^2,    feasible: value <= 1

"Ellipse value" (the optimizer's constraint, the planner's checks, every report and benchmark column
"max ellipse") is always this left-hand side of Eq. 7, never its square root. A velocity at value e lies
at sqrt(e) of the ellipse's axes along its direction (e.g. value 0.706 = 0.84 of the axes).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agile_nav.geometry import world_to_body_xy

# Eq. 7's semi-axes as in the paper's Fig. 6 experiments (m/s): the planner's default.
PAPER_V_MX, PAPER_V_MY = 2.4, 1.2


@dataclass(frozen=True)
class VelocityEllipse:
    v_mx: float = PAPER_V_MX  # semi-axis along body x (m/s)
    v_my: float = PAPER_V_MY  # semi-axis along body y (m/s)

    def __post_init__(self):
        if not (np.isfinite(self.v_mx) and np.isfinite(self.v_my) and self.v_mx > 0 and self.v_my > 0):
            raise ValueError(f"velocity ellipse semi-axes must be positive, got {self.v_mx!r}, {self.v_my!r}")

    def value(self, vbx, vby):
        """Eq. 7's left-hand side of body-frame velocities (scalar or array)."""
        return (np.asarray(vbx) / self.v_mx) ** 2 + (np.asarray(vby) / self.v_my) ** 2

    def value_world(self, vx, vy, yaw):
        """Eq. 7's left-hand side of world-frame velocities at heading yaw."""
        return self.value(*world_to_body_xy(vx, vy, yaw))

    def limit(self, vbx: float, vby: float) -> tuple[float, float]:
        """(vbx, vby) scaled radially onto the ellipse when it lies outside; unchanged inside."""
        e = float(self.value(vbx, vby))
        if e <= 1.0:
            return vbx, vby
        s = 1.0 / np.sqrt(e)
        return vbx * s, vby * s
