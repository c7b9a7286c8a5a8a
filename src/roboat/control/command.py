"""What a controller is and what it returns each sample."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["Command", "Controller"]


@dataclass
class Command:
    """What a controller returns each sample.

    Only ``forces`` is required; the others are logged when given.
    """

    forces: np.ndarray
    tau: np.ndarray | None = None
    alpha: np.ndarray | float | None = None
    x_hat: np.ndarray | None = None
    timing: dict[str, float] = field(default_factory=dict)
    saturated: bool = False


@runtime_checkable
class Controller(Protocol):
    """Anything with ``step(t, y) -> Command``.

    ``y = [E, N, psi, r, tau_u, tau_v, tau_r]`` (eq. 10c): the measured pose (heading
    wrapped to (-pi, pi]) and yaw rate at ``t``, then the generalised force applied
    over the previous sample. Missing measurements are NaN.
    """

    def step(self, t: float, y: np.ndarray) -> Command: ...
