"""Which sample a time stamp belongs to (one rule for the simulator and the runtime).

A controller plans its next sample at ``t_planned = t_prev + dt``. A measurement stamped
within :data:`STAMP_TOLERANCE` ``* dt`` of that time *is* that sample: it takes the
planned (fast) path and the estimator treats the offset as measurement noise (it keeps
its fixed sample time). Only a larger gap re-plans the horizon.
"""

from __future__ import annotations

__all__ = ["STAMP_TOLERANCE", "is_planned_sample"]

STAMP_TOLERANCE = 0.25
"""Fraction of the sample time by which a stamp may differ from the planned sample time."""


def is_planned_sample(t: float, t_planned: float, dt: float) -> bool:
    """Whether a measurement stamped ``t`` is the sample planned for ``t_planned``."""
    return abs(t - t_planned) <= STAMP_TOLERANCE * dt
