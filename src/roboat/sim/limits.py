"""Fixed size caps and the physical sanity limits of a simulated run.

Checked before anything is allocated (:func:`check_run_size`) and at every sample
(:func:`diverged`); the scenario layer checks the same numbers when a file is loaded, so
that a mistake is reported with the key that caused it.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["MAX_DURATION_S", "MAX_LOG_VALUES", "MAX_SPEED", "MAX_YAW_RATE", "check_run_size",
           "log_columns", "diverged"]

MAX_DURATION_S = 86_400.0
"""Longest simulated run: one day (s)."""

MAX_LOG_VALUES = 50_000_000
"""Largest run log: samples x logged signals (50 million numbers = 400 MB in memory and
about 1 GB of CSV). A day at 5 Hz is 432,001 samples: it fits for platforms of up to
about 45 hulls (4 thrusters each, two logged forces per thruster)."""

MAX_SPEED = 50.0
"""Speed over ground (m/s) beyond any surface vessel (about 100 knots): a plant state above
it has diverged (the run fails)."""

MAX_YAW_RATE = 50.0
"""Yaw rate (rad/s, about 8 turns per second) beyond which the plant state has diverged."""


def log_columns(n_thrusters: int, n_params: int = 3) -> int:
    """Logged numbers per sample: states, references, measurements, estimates, tau (both),
    two forces per thruster, learned parameters and about a dozen timings."""
    return 6 + 6 + 4 + 6 + 3 + 3 + 2 * int(n_thrusters) + int(n_params) + 14


def check_run_size(duration: float, dt: float, n_thrusters: int, what: str = "duration") -> int:
    """The number of samples of a run; ``ValueError`` naming ``what`` above a cap."""
    if duration > MAX_DURATION_S:
        raise ValueError(f"{what} must be at most {MAX_DURATION_S:g} s (one simulated day; got "
                         f"{duration:g} s)")
    n = int(math.floor(duration / dt + 1e-9)) + 1
    values = n * log_columns(n_thrusters)
    if values > MAX_LOG_VALUES:
        raise ValueError(f"{what}: {duration:g} s at a control period of {dt:g} s is {n:,} samples of "
                         f"{log_columns(n_thrusters)} logged numbers ({values:,}), above the cap of "
                         f"{MAX_LOG_VALUES:,} (400 MB); shorten the run or lengthen the period")
    return n


def diverged(x: np.ndarray) -> str | None:
    """Why the plant state ``x = [E, N, psi, u, v, r]`` is not physical, or None."""
    x = np.asarray(x, dtype=float)
    if not np.all(np.isfinite(x)):
        bad = [n for n, v in zip(("E", "N", "psi", "u", "v", "r"), x) if not math.isfinite(v)]
        return f"the plant state is not finite ({', '.join(bad)})"
    speed = math.hypot(float(x[3]), float(x[4]))
    if speed > MAX_SPEED:
        return (f"the plant's speed is {speed:.3g} m/s, beyond any surface vessel "
                f"({MAX_SPEED:g} m/s)")
    if abs(float(x[5])) > MAX_YAW_RATE:
        return f"the plant's yaw rate is {float(x[5]):.3g} rad/s, beyond {MAX_YAW_RATE:g} rad/s"
    return None
