"""Simulator: truth plant, sensors, disturbances and the closed-loop runner."""

from .disturbance import Waves
from .events import (CurrentChange, Event, Latch, NanMeasurement, Outlier, SensorDropout,
                     ThrusterFailure, Unlatch)
from .plant import Plant
from .runner import Command, Controller, run_closed_loop
from .sensors import Sensors

__all__ = ["Plant", "Sensors", "Waves", "Command", "Controller", "run_closed_loop", "Event",
           "ThrusterFailure", "SensorDropout", "Outlier", "NanMeasurement", "Latch", "Unlatch",
           "CurrentChange"]
