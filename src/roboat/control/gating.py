"""What every estimator of the sample shares: the measurement gate's settings and counters
(and the still-water test's state).

:class:`GatedEstimator` holds them in the two arrays both executions of a sample use (the
native sample points to them): :attr:`~GatedEstimator.settings_array`
(:class:`~roboat.control.rules.GateSettings`) and :attr:`~GatedEstimator.counters`
(:data:`~roboat.control.rules.GATE_COUNTERS`). The NMHE and its EKF peer derive from it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from .rules import (DROPPED, FLOAT, GATE_COUNTERS, MISSING_RUN, REJECTED, REJECTED_RUN, SAMPLES,
                    TAU_CORRECTIONS, GateSettings, gate)

__all__ = ["GatedEstimator"]

_SET = GateSettings._fields


class GatedEstimator:
    """Gate settings and counters of an estimator (a base class)."""

    def _init_gate(self, Ts: float, gates: Sequence[float], resync_after: int) -> None:
        self.counters = np.zeros(len(GATE_COUNTERS), dtype=np.int64)
        """The estimator's counters (:data:`~roboat.control.rules.GATE_COUNTERS`), in the one
        place both executions of a sample update them."""
        self.settings_array = np.array(GateSettings(Ts=Ts), dtype=float)
        """The gating settings (:class:`~roboat.control.rules.GateSettings` order), read by
        both executions of a sample; change them through :attr:`gates` and
        :attr:`resync_after`."""
        self.gates = tuple(gates)  # type: ignore[assignment]
        self.resync_after = resync_after

    def _gate(self, y: Sequence[float], pred: list[float]) -> tuple[list, list, bool]:
        """The gate on the newest measurement (:func:`~roboat.control.rules.gate`) with the
        counters updated; returns ``(vals, ok, all_used)``."""
        c = self.counters
        vals, ok, all_used, bad, c[REJECTED_RUN], c[MISSING_RUN] = gate(
            [float(v) for v in y[:4]], pred, int(c[SAMPLES]), int(c[REJECTED_RUN]),
            int(c[MISSING_RUN]), self.settings, FLOAT)
        if bad:
            c[REJECTED] += 1
        if not (ok[0] and ok[1] and ok[2]):
            c[DROPPED] += 1
        return vals, ok, all_used

    # the still-water test's state (``filter_state``, ``still_settings``: arrays the
    # estimator defines, which the native sample shares)
    @property
    def still_water_probability(self) -> float:
        """The probability of still water after the last sample (0 when the test is off)."""
        return float(self.filter_state[1])  # type: ignore[attr-defined]

    @property
    def still_water_on(self) -> bool:
        """Whether the still-water test runs (see the estimator's ``set_still_water``)."""
        return bool(self.still_settings[0])  # type: ignore[attr-defined]

    @property
    def settings(self) -> GateSettings:
        """What the estimator accepts as a measurement."""
        return GateSettings(*self.settings_array.tolist())

    @property
    def gates(self) -> tuple[float, float, float]:
        """Innovation gates (position m, heading rad, yaw rate rad/s)."""
        s = self.settings
        return float(s.position_gate), float(s.heading_gate), float(s.yaw_rate_gate)

    @gates.setter
    def gates(self, value: Sequence[float]) -> None:
        try:
            g = tuple(float(v) for v in value)
        except (TypeError, ValueError):
            g = ()
        if len(g) != 3 or not all(math.isfinite(v) and v > 0 for v in g):
            raise ValueError(f"outlier_gate, heading_gate and yaw_rate_gate must be 3 numbers > 0 (got {value!r})")
        self.settings_array[[_SET.index(n) for n in ("position_gate", "heading_gate", "yaw_rate_gate")]] = g

    @property
    def resync_after(self) -> int:
        """Consecutive rejections after which measurements are trusted again."""
        return int(self.settings.resync_after)

    @resync_after.setter
    def resync_after(self, value: int) -> None:
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer)) or int(value) != value or value < 1:
            raise ValueError(f"resync_after must be an integer >= 1 (got {value!r})")
        self.settings_array[_SET.index("resync_after")] = int(value)

    def _counter(i: int, doc: str):  # type: ignore[misc]
        return property(lambda self: int(self.counters[i]), doc=doc)

    n_samples = _counter(SAMPLES, "Samples fused so far.")
    dropped_measurements = _counter(DROPPED, "Samples whose pose measurement was missing or rejected.")
    rejected_measurements = _counter(REJECTED, "Measurements rejected as implausible by the gates.")
    tau_corrections = _counter(TAU_CORRECTIONS, "Intervals re-linearised with a measured force that "
                                                "differed from the one sent.")
    del _counter
