"""Simulator: truth plant, sensors, disturbances, fault events and the closed-loop runner."""

from .disturbance import Waves
from .events import (CurrentChange, Event, Latch, NanMeasurement, Outlier, SensorDropout,
                     ThrusterFailure, Unlatch)
from .plant import Plant
from .runner import run_closed_loop
from .sensors import Sensors

__all__ = ["Plant", "Sensors", "Waves", "run_closed_loop", "Event",
           "ThrusterFailure", "SensorDropout", "Outlier", "NanMeasurement", "Latch", "Unlatch",
           "CurrentChange"]


def __getattr__(name: str):
    if name in ("Command", "Controller"):  # moved to roboat.control (one release)
        import warnings

        from ..control import command

        warnings.warn(f"roboat.sim.{name} has moved to roboat.control.{name}", DeprecationWarning,
                      stacklevel=2)
        return getattr(command, name)
    raise AttributeError(f"module 'roboat.sim' has no attribute {name!r}")
