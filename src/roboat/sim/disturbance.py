"""Environmental disturbances: water current (in the plant) and wave forces."""

from __future__ import annotations

import numpy as np

__all__ = ["Waves"]


class Waves:
    """First-order wave force: a sum of sinusoids acting on the platform.

    The force in the world frame is ``F(t) = n_hulls * amplitude * sum_i w_i sin(omega_i t +
    phi_i) * [cos beta, sin beta]`` with ``components`` frequencies spread around
    ``2 pi / period`` and seeded random phases; a yaw moment of ``yaw_arm`` times the
    force magnitude is added with its own phases. It is rotated into the body frame.

    Parameters
    ----------
    amplitude : float
        Peak force per hull (N), >= 0.
    period : float
        Dominant wave period (s), > 0.
    direction : float
        Direction the waves travel towards, radians from east (CCW).
    components : int
        Number of sinusoids, 1 to 1000.
    yaw_arm : float
        Moment arm (m) of the wave yaw moment.
    seed : int
        Seed of the random phases and frequency spread.
    """

    def __init__(self, amplitude: float = 1.0, period: float = 2.0, direction: float = 0.0,
                 components: int = 5, yaw_arm: float = 0.1, seed: int = 0):
        if not np.isfinite(amplitude) or amplitude < 0:
            raise ValueError(f"waves.amplitude must be >= 0 N (got {amplitude!r})")
        if not np.isfinite(period) or period <= 0:
            raise ValueError(f"waves.period must be > 0 s (got {period!r})")
        if isinstance(components, bool) or not isinstance(components, (int, float, np.integer)) \
                or not np.isfinite(components) or int(components) != components \
                or not 1 <= components <= 1000:
            raise ValueError(f"waves.components must be an integer in [1, 1000] (got {components!r})")
        rng = np.random.default_rng(seed)
        w0 = 2 * np.pi / period
        self.omega = w0 * (1.0 + 0.3 * (rng.random(int(components)) - 0.5))
        self.phase = rng.random(int(components)) * 2 * np.pi
        self.phase_yaw = rng.random(int(components)) * 2 * np.pi
        self.weights = np.full(int(components), 1.0 / int(components))  # |sum| <= 1: amplitude is the peak
        self.amplitude = float(amplitude)
        self.direction = float(direction)
        self.yaw_arm = float(yaw_arm)
        self.period = float(period)

    def force(self, t: float, psi: float, n_hulls: int = 1) -> np.ndarray:
        """Body-frame generalised force [X, Y, N] (N, N, N m) at time ``t``."""
        s = float(self.weights @ np.sin(self.omega * t + self.phase))
        sy = float(self.weights @ np.sin(self.omega * t + self.phase_yaw))
        mag = n_hulls * self.amplitude
        fe, fn = mag * s * np.cos(self.direction), mag * s * np.sin(self.direction)
        c, sn = np.cos(psi), np.sin(psi)
        return np.array([c * fe + sn * fn, -sn * fe + c * fn, mag * self.yaw_arm * sy])
