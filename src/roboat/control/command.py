"""What a controller is and what it returns each sample."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["Command", "Controller", "TIMING_KEYS"]

TIMING_KEYS: dict[str, str] = {
    "mhe_feedback": "input-stream check, gating and the NMHE's QP on the newest measurement",
    "nmpc_feedback": "the NMPC's QP from the new estimate",
    "allocation": "tau -> thruster forces",
    "feedback": "the whole latency path: measurement in -> forces out (incl. the above)",
    "mhe_prepare": "shift and linearise the NMHE for the next sample",
    "nmpc_prepare": "shift and linearise the NMPC for the next sample",
    "prepare": "the whole preparation (incl. the two above)",
    "mhe": "mhe_feedback + mhe_prepare",
    "nmpc": "nmpc_feedback + nmpc_prepare",
    "total": "feedback + prepare: the sample's compute",
}
"""The keys of :attr:`Command.timing` of the LB-NMPC (seconds of compute; a baseline reports
``total`` only). From :meth:`LBNMPC.step <roboat.control.lbnmpc.LBNMPC.step>` the preparation
is the one that followed this sample's feedback; from ``feedback()`` alone, the one before it.
The closed-loop runner adds ``step`` (wall time of the whole ``step`` call, measured outside)."""


@dataclass
class Command:
    """What a controller returns each sample.

    Only ``forces`` is required; the others are logged when given.

    Attributes
    ----------
    forces : ndarray (m,)
        Thruster forces (N), one per thruster in the platform's column order
        (``platform.thruster_names``); always finite and within the thruster limits.
    tau : ndarray (3,), optional
        The generalised force the controller asked for ``[tau_u, tau_v, tau_r]``.
    alpha : ndarray or float, optional
        The learned parameters (``LBNMPC.param_names`` order).
    x_hat : ndarray (6,), optional
        The state estimate ``[E, N, psi, u, v, r]`` the command was computed from.
    timing : dict of str to float
        Compute time per phase (s); the keys are :data:`TIMING_KEYS`.
    saturated : bool
        The allocation could not reproduce ``tau`` within the thruster limits.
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
    over the previous sample; or ``y = [E, N, psi, r]`` when there is no thrust echo (the
    estimator then uses the commanded force). Missing measurements are NaN.
    """

    def step(self, t: float, y: np.ndarray) -> Command: ...
