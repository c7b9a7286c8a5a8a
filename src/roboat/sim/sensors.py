"""Sensors at the control rate with the paper's noise (Sec. IV-A)."""

from __future__ import annotations

import numpy as np

from ..model.angles import wrap_angle

__all__ = ["Sensors", "wrap_angle"]


class Sensors:
    """Indoor positioning (E, N), dual-antenna heading and IMU yaw rate.

    Gives ``[E, N, psi, r]`` with independent Gaussian noise; the heading is wrapped to
    (-pi, pi] as a real sensor gives it.

    Parameters
    ----------
    position_std : float
        Position noise sigma (m); paper: 0.05.
    heading_std : float
        Heading noise sigma (rad); paper: 0.07.
    yaw_rate_std : float
        Yaw-rate noise sigma (rad/s); paper: 0.01.
    seed : int or numpy Generator
        Noise seed; a run is reproducible from it.
    """

    def __init__(self, position_std: float = 0.05, heading_std: float = 0.07,
                 yaw_rate_std: float = 0.01, seed: int | np.random.Generator = 0):
        for name, v in (("position_std", position_std), ("heading_std", heading_std),
                        ("yaw_rate_std", yaw_rate_std)):
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) \
                    or not np.isfinite(v) or v < 0:
                raise ValueError(f"sensors.{name} must be a finite number >= 0 (got {v!r})")
        self.std = np.array([position_std, position_std, heading_std, yaw_rate_std], dtype=float)
        self.rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)

    def measure(self, x: np.ndarray) -> np.ndarray:
        """Noisy measurement ``[E, N, psi (wrapped), r]`` of the true state ``x``."""
        y = np.array([x[0], x[1], x[2], x[5]], dtype=float) + self.std * self.rng.standard_normal(4)
        y[2] = wrap_angle(y[2])
        return y
