"""Thruster fault detection from the input stream.

The measurement stream carries the generalised force actually applied over the last
sample (eq. 10c). If a thruster stops producing force without being announced, the gap
between what was commanded, ``B f``, and what was applied is ``B_i f_i`` for that
thruster ``i``. :class:`ThrusterMonitor` looks for a gap that one thruster explains
(gain within 20 % of a complete loss) on several consecutive samples, and then names it.
A partial loss (for example weaker reverse thrust) does not trigger it. Thrusters whose
columns of ``B`` are equal (same direction and moment arm, e.g. two hulls in a row)
cannot be told apart from the applied force alone: each candidate is then removed in turn,
which is safe on a redundant platform but may remove a healthy one.
"""

from __future__ import annotations

import numpy as np

__all__ = ["ThrusterMonitor"]


class ThrusterMonitor:
    """Detects thrusters that give no force.

    Parameters
    ----------
    B : ndarray (3, m)
        Actuator matrix.
    confirm : int
        Consecutive samples a thruster must explain the gap before it is declared failed.
    min_force : float
        Only thrusters commanded at least this much (N) are tested.
    min_gap : float
        Gaps smaller than this (N or N m, weighted norm) are ignored (noise, rounding).
    """

    def __init__(self, B: np.ndarray, confirm: int = 3, min_force: float = 1.0,
                 min_gap: float = 0.3):
        self.B = np.asarray(B, dtype=float)
        self.confirm = int(confirm)
        self.min_force = float(min_force)
        self.min_gap = float(min_gap)
        self._candidate: int | None = None
        self._count = 0

    def update(self, f_commanded: np.ndarray, tau_applied: np.ndarray,
               working: np.ndarray) -> int | None:
        """One sample; returns the index of a thruster just found failed, else None."""
        tau_applied = np.asarray(tau_applied, dtype=float)
        if not np.all(np.isfinite(tau_applied)):
            return None
        f = np.asarray(f_commanded, dtype=float)
        gap = self.B @ f - tau_applied
        if float(np.linalg.norm(gap)) < self.min_gap:
            self._candidate, self._count = None, 0
            return None
        best, best_res = None, np.inf
        for i in np.flatnonzero(working & (np.abs(f) >= self.min_force)):
            col = self.B[:, i] * f[i]
            gain = float(col @ gap) / float(col @ col)
            res = float(np.linalg.norm(gap - gain * col))
            if 0.8 <= gain <= 1.2 and res < 0.2 * float(np.linalg.norm(gap)) and res < best_res:
                best, best_res = int(i), res
        if best is None:
            self._candidate, self._count = None, 0
            return None
        self._count = self._count + 1 if best == self._candidate else 1
        self._candidate = best
        if self._count >= self.confirm:
            self._candidate, self._count = None, 0
            return best
        return None
