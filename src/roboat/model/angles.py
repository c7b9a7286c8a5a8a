"""Angles: wrapping a heading as a sensor gives it."""

from __future__ import annotations

import numpy as np

__all__ = ["wrap_angle"]


def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    """Wrap an angle to (-pi, pi]."""
    return np.pi - np.mod(np.pi - np.asarray(a), 2 * np.pi)
