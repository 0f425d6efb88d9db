"""Phase-based gait schedule: which feet are in stance now and over the MPC horizon.

A gait is a cycle period, a duty factor (stance fraction) and a phase offset per foot. The scheduler
keeps one phase variable in [0, 1) and switches gait only where the switch is harmless:
stand -> walk starts a cycle at phase 0 (the first diagonal pair lifts), walk -> stand waits until the
end of a half cycle when all feet are down, and a period change (trot <-> flying trot) keeps the phase,
so no foot jumps from swing to stance.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Gait:
    name: str
    period: float             # s
    duty: float               # stance fraction of the cycle
    offsets: tuple            # phase at which each foot (FL, FR, RL, RR) lifts off (swing, then stance)

    @property
    def stance_time(self) -> float:
        return self.duty * self.period

    @property
    def swing_time(self) -> float:
        return (1.0 - self.duty) * self.period


STAND = Gait("stand", 0.5, 1.0, (0.0, 0.0, 0.0, 0.0))


def trot(period: float, duty: float, name: str = "trot") -> Gait:
    # Diagonal pairs FL+RR and FR+RL half a cycle apart. At phase 0 the FL/RR pair lifts off while
    # FR/RL (offset 0.5) start their stance: a clean start from standing.
    return Gait(name, period, duty, (0.0, 0.5, 0.5, 0.0))


class GaitScheduler:
    """Holds the current gait and phase; `advance(dt)` moves time on, queries read the schedule."""

    def __init__(self, walk: Gait, fast: Gait | None = None):
        self.walk = walk
        self.fast = fast or walk
        self.reset()

    def reset(self) -> None:
        """Standing, phase 0, nothing pending."""
        self.gait = STAND
        self.phase = 0.0
        self._pending: Gait | None = None

    @property
    def standing(self) -> bool:
        return self.gait is STAND

    def request(self, moving: bool, fast: bool = False) -> None:
        """Ask for walking (fast or normal) or standing; the switch happens at a safe phase."""
        target = (self.fast if fast else self.walk) if moving else STAND
        if target is self.gait:
            self._pending = None
        elif self.standing:
            self.gait, self.phase, self._pending = target, 0.0, None
        else:
            self._pending = target

    def advance(self, dt: float) -> None:
        if self.standing:
            return
        old = self.phase
        self.phase = (self.phase + dt / self.gait.period) % 1.0
        if self._pending is None:
            return
        # crossing a half-cycle boundary = a diagonal pair has just touched down
        crossed = (old < 0.5 <= self.phase) or (self.phase < old)
        if not crossed:
            return
        if self._pending is STAND:
            if self.gait.duty >= 0.5:  # all feet are down at a half-cycle boundary
                self.gait, self.phase, self._pending = STAND, 0.0, None
            else:                       # a flying gait has no all-down instant: trot first
                self.gait = self.walk
        else:
            self.gait, self._pending = self._pending, None

    def _foot_phase(self, phase: float, gait: Gait) -> np.ndarray:
        """Per-foot phase in [0, 1): [0, 1-duty) swing, [1-duty, 1) stance."""
        return (phase - np.asarray(gait.offsets)) % 1.0

    def contact(self) -> np.ndarray:
        if self.standing:
            return np.ones(4, dtype=bool)
        return self._foot_phase(self.phase, self.gait) >= 1.0 - self.gait.duty

    def swing_progress(self) -> np.ndarray:
        """Fraction of the swing done per foot (0..1); 1 for stance feet."""
        if self.standing:
            return np.ones(4)
        fp = self._foot_phase(self.phase, self.gait)
        sw = 1.0 - self.gait.duty
        return np.where(fp < sw, fp / sw, 1.0)

    def stance_progress(self) -> np.ndarray:
        """Fraction of the stance done per foot (0..1); 0 for swing feet."""
        if self.standing:
            return np.zeros(4)
        fp = self._foot_phase(self.phase, self.gait)
        sw = 1.0 - self.gait.duty
        return np.where(fp >= sw, (fp - sw) / self.gait.duty, 0.0)

    def horizon(self, dt: float, n: int) -> np.ndarray:
        """(n, 4) contact table at t + k dt, k = 0..n-1 (assumes the current gait continues, or the
        pending stand begins at the next half-cycle)."""
        if self.standing:
            return np.ones((n, 4), dtype=bool)
        table = np.zeros((n, 4), dtype=bool)
        sw = 1.0 - self.gait.duty
        stop_at = None
        if self._pending is STAND and self.gait.duty >= 0.5:
            stop_at = (0.5 - self.phase) % 0.5 or 0.5  # phase distance to the next half-cycle
        for k in range(n):
            dphi = k * dt / self.gait.period
            if stop_at is not None and dphi >= stop_at:
                table[k] = True
                continue
            fp = self._foot_phase(self.phase + dphi, self.gait)
            table[k] = fp >= sw
        return table
