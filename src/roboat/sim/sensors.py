"""Sensors at the control rate with the paper's noise (Sec. IV-A)."""

from __future__ import annotations

import math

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
    antenna : int, optional
        Hull id whose centre the position fix is taken at (a real platform carries its
        positioning antenna on one hull). ``None`` (default) measures the centre of mass,
        which no real platform can; heading and yaw rate are the rigid body's either way.
    """

    def __init__(self, position_std: float = 0.05, heading_std: float = 0.07,
                 yaw_rate_std: float = 0.01, seed: int | np.random.Generator = 0,
                 antenna: int | None = None):
        for name, v in (("position_std", position_std), ("heading_std", heading_std),
                        ("yaw_rate_std", yaw_rate_std)):
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) \
                    or not np.isfinite(v) or v < 0:
                raise ValueError(f"sensors.{name} must be a finite number >= 0 (got {v!r})")
        if antenna is not None and (isinstance(antenna, bool) or not isinstance(antenna, (int, np.integer))
                                    or antenna < 0):
            raise ValueError(f"sensors.antenna must be a hull id (an integer >= 0) or None (got {antenna!r})")
        self.std = np.array([position_std, position_std, heading_std, yaw_rate_std], dtype=float)
        self.rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        self.antenna = None if antenna is None else int(antenna)

    def measure(self, x: np.ndarray, platform: object | None = None) -> np.ndarray:
        """Noisy measurement ``[E, N, psi (wrapped), r]`` of the true state ``x``.

        With an :attr:`antenna`, ``platform`` (the true :class:`~roboat.model.platform.Platform`
        at this time) places the position fix at that hull's centre.
        """
        y = np.array([x[0], x[1], x[2], x[5]], dtype=float) + self.std * self.rng.standard_normal(4)
        if self.antenna is not None:
            if platform is None:
                raise ValueError("Sensors with an antenna hull need the platform to measure")
            try:
                k = platform.index_of(self.antenna)  # type: ignore[attr-defined]
            except ValueError:
                raise ValueError(f"the antenna hull {self.antenna} is not on the platform "
                                 f"(hull ids {list(platform.hull_ids)})") from None  # type: ignore[attr-defined]
            ox, oy = platform.hull_offsets[k]  # type: ignore[attr-defined]
            c, s = math.cos(x[2]), math.sin(x[2])
            y[0] += c * ox - s * oy
            y[1] += s * ox + c * oy
        y[2] = wrap_angle(y[2])
        return y
