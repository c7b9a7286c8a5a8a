"""The declarative nonlinear least-squares OCP that the RTI engine and the IPOPT
transcription solve."""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

__all__ = ["LsqOcp"]


@dataclass
class LsqOcp:
    """A nonlinear least-squares OCP on the engine.

    Parameters
    ----------
    nx, nu, N, n_p, n_p0 : int
        State, control, interval counts; stage-parameter and initial-parameter sizes.
    dynamics : casadi.Function
        ``F(x, u, p) -> x_next`` (one shooting interval).
    stage_residual : casadi.Function
        ``r(x, u, p) -> r`` for k = 0..N-1.
    terminal_residual : casadi.Function
        ``rN(x, p) -> r`` at k = N (uses stage parameters p_N).
    initial_residual : casadi.Function, optional
        ``r0(x, p0) -> r`` on x_0 (arrival cost); needs ``x0_fixed=False``.
    x0_fixed : bool
        True for NMPC-type problems where x_0 is given at feedback time.
    soft_idx : sequence of int
        State components with (softened) bounds on k = 1..N.
    soft_weight : tuple of float
        (linear, quadratic) penalty on each slack.
    du_weight : ndarray (nu,), optional
        Weights of the input-rate residual ``W_du (u_k - u_{k-1})``; u_{-1} is ``u_prev``.
    arrival : bool
        A moving-horizon estimator whose arrival cost is carried forward: the initial
        residual is ``W (x_0 - m)`` with ``p0 = [m, W (row-major), q_abs, q_rel]``
        (``n_p0 = nx (nx + 3)``), and ``shift_estimator(arrival=True)`` replaces ``(m, W)`` by
        the filtering update (:func:`roboat.ocp.rti_functions.arrival_function`).
    name : str
        For messages and code generation.
    """

    nx: int
    nu: int
    N: int
    n_p: int
    dynamics: ca.Function
    stage_residual: ca.Function
    terminal_residual: ca.Function
    initial_residual: ca.Function | None = None
    n_p0: int = 0
    x0_fixed: bool = True
    soft_idx: tuple[int, ...] = ()
    soft_weight: tuple[float, float] = (1e3, 1e4)
    du_weight: np.ndarray | None = None
    arrival: bool = False
    name: str = "ocp"

    def __post_init__(self) -> None:
        if self.arrival and (self.x0_fixed or self.initial_residual is None
                             or self.n_p0 != self.nx * (self.nx + 3)):
            raise ValueError(f"{self.name}: a carried-forward arrival cost needs a free x_0, an "
                             f"initial residual and n_p0 = nx (nx + 3) = {self.nx * (self.nx + 3)}")
