"""One hull of the 1:4 scale Roboat: identified parameters and thruster layout.

The values are those of Sec. IV-B of Kayacan et al. (single hull, alpha = 1) and the
thruster layout of the Roboat: four thrusters in a "+", two pushing forward on the
port and starboard sides, two pushing to port at bow and stern.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Hull", "ROBOAT_HULL"]


def _default_thruster_positions() -> np.ndarray:
    return np.array([[0.0, 0.225], [0.0, -0.225], [0.45, 0.0], [-0.45, 0.0]])


def _default_thruster_directions() -> np.ndarray:
    return np.array([[1.0, 0.0], [1.0, 0.0], [0.0, 1.0], [0.0, 1.0]])


@dataclass(frozen=True, eq=False)
class Hull:
    """Parameters of one identical hull.

    Parameters
    ----------
    m11, m22, m33 : float
        Surge mass (kg), sway mass (kg) and yaw inertia (kg m^2), added mass included.
    zeta_u, zeta_v, zeta_r : float
        Linear damping in surge (kg/s), sway (kg/s) and yaw (kg m^2/s).
    length, width : float
        Hull footprint (m): x extent and y extent. Also the latch grid pitch.
    thruster_positions : ndarray, shape (4, 2)
        Thruster positions (x forward, y to port) from the hull centre, metres.
    thruster_directions : ndarray, shape (4, 2)
        Unit vectors along which each thruster pushes for a positive command.
    f_max : float
        Largest force one thruster gives, newtons (symmetric limit +-f_max).
    """

    m11: float = 21.67
    m22: float = 39.08
    m33: float = 14.56
    zeta_u: float = 23.52
    zeta_v: float = 22.32
    zeta_r: float = 3.762
    length: float = 0.90
    width: float = 0.45
    thruster_positions: np.ndarray = field(default_factory=_default_thruster_positions)
    thruster_directions: np.ndarray = field(default_factory=_default_thruster_directions)
    f_max: float = 35.0

    def __post_init__(self) -> None:
        for name in ("m11", "m22", "m33", "zeta_u", "zeta_v", "zeta_r", "length", "width", "f_max"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"Hull: {name} must be a finite number > 0 (got {value!r})")
        pos = np.asarray(self.thruster_positions, dtype=float)
        dirs = np.asarray(self.thruster_directions, dtype=float)
        if pos.ndim != 2 or pos.shape[1] != 2 or dirs.shape != pos.shape:
            raise ValueError(
                "Hull: thruster_positions and thruster_directions must both have shape (n, 2) "
                f"(got {pos.shape} and {dirs.shape})"
            )
        norms = np.linalg.norm(dirs, axis=1)
        if not np.allclose(norms, 1.0, atol=1e-9):
            raise ValueError(f"Hull: thruster_directions must be unit vectors (norms {norms})")
        object.__setattr__(self, "thruster_positions", pos)
        object.__setattr__(self, "thruster_directions", dirs)

    @property
    def n_thrusters(self) -> int:
        """Thrusters per hull."""
        return int(self.thruster_positions.shape[0])

    @property
    def mass(self) -> np.ndarray:
        """Diagonal of the inertia matrix M = diag(m11, m22, m33)."""
        return np.array([self.m11, self.m22, self.m33])

    @property
    def damping(self) -> np.ndarray:
        """Diagonal of the damping matrix D = diag(zeta_u, zeta_v, zeta_r)."""
        return np.array([self.zeta_u, self.zeta_v, self.zeta_r])


ROBOAT_HULL = Hull()
"""The identified 1:4 scale Roboat hull (Sec. IV-B)."""
