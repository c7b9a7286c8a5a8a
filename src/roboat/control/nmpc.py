"""Nonlinear MPC of the platform on the learned model (Sec. III-C, eq. 24-27).

Stage cost ``||x_r - x||_Q^2 + ||tau - tau_ref||_R^2``, terminal ``||x_r - x||_{Q_N}^2``
with ``R = R_base * A(p)^2`` (eq. 26b) and the model CVDM updated from the learned
parameters every sample. The parameters are stage data of the OCP (its state is the
vessel's six): the estimate of one sample is linearised into the QP of the next
(:meth:`NMPC.feedback` records it, :meth:`NMPC.prepare`/:meth:`NMPC.advance` use it): one
sample of delay for quantities that change slowly, and a QP of the vessel's size.

``input_reference="hold"`` (default) penalises ``tau - tau_ref`` with ``tau_ref`` the thrust
that holds the reference motion under the current model, ``A^-1 [C(nu_r) nu_r + D nu_r]``;
``"zero"`` is the paper's literal cost (25a), which lags a moving reference by metres.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..model.dynamics import ParameterSet, cvdm_rhs_sym, hold_thrust_sym, parameter_set, rk4
from ..ocp.problem import LsqOcp
from ..ocp.rti import RtiSolver
from . import rules
from .rules import FLOAT, MPC_STAGE
from ..model.vessel import ROBOAT_HULL, Hull

__all__ = ["NMPC", "Weights", "WEIGHT_PRESETS"]


@dataclass(frozen=True)
class Weights:
    """NMPC weights: ``Q`` (6), ``R`` base (3) and terminal factor (Q_N = factor * Q)."""

    Q: tuple[float, ...]
    R: tuple[float, ...]
    terminal: float = 10.0
    du: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if len(self.Q) != 6 or any(not np.isfinite(q) or q < 0 for q in self.Q):
            raise ValueError(f"weights.Q must be 6 finite numbers >= 0 (got {self.Q})")
        if len(self.R) != 3 or any(not np.isfinite(r) or r <= 0 for r in self.R):
            raise ValueError(f"weights.R must be 3 finite numbers > 0 (got {self.R})")
        if not np.isfinite(self.terminal) or self.terminal < 0:
            raise ValueError(f"weights.terminal must be >= 0 (got {self.terminal})")
        if self.du is not None and (len(self.du) != 3 or any(d < 0 for d in self.du)):
            raise ValueError(f"weights.du must be 3 numbers >= 0 (got {self.du})")


WEIGHT_PRESETS: dict[str, Weights] = {
    "default": Weights(Q=(3.0e4, 3.0e4, 9.0e3, 0.0, 0.0, 0.0), R=(0.5, 0.5, 2.0), terminal=10.0),
    "paper": Weights(Q=(1.0, 1.0, 0.3, 0.0, 0.0, 0.0), R=(0.5, 0.5, 2.0), terminal=10.0),
    "tuned": Weights(Q=(1000.0, 1000.0, 300.0, 0.0, 0.0, 0.0), R=(0.5, 0.5, 2.0), terminal=10.0,
                     du=(0.5, 0.5, 1.0)),
}
"""``paper``: eq. (26) as printed. ``tuned``: the same ratios inside Q and inside R, the
position weight raised 1000x against R, plus a small input-rate penalty (the default before
issue 13). ``default``: the same ratios, the position weight 3e4x, no input-rate penalty
(R scales with the learned input gains, a rate penalty does not: on a 9-hull platform it
held the start back, max error 0.15 vs 0.06 m with the true model). Measured with the
carried-forward estimator: 3e4 beats 1e3 and 1e4 on every shape (less sensitive to
parameter error), 1e5 loses with a 0.3 s thruster lag; tau changes by ~0.6 N per sample on
one hull."""


class NMPC:
    """NMPC on the RTI engine.

    Parameters
    ----------
    hull : Hull
        Single-hull parameters.
    N, Ts : int, float
        Horizon intervals and sample time; paper: 15, 0.2 s.
    learn : str or ParameterSet
        Model parameterisation (must match the estimator).
    weights : str or Weights
        ``"default"``, ``"tuned"``, ``"paper"`` or a :class:`Weights`.
    input_reference : {"hold", "zero"}
        ``tau_ref`` of the input cost (see module docstring).
    tau_max : float or sequence of 3
        ``|tau_i| <= tau_max`` (eq. 27; 40 N, 40 N, 40 N m).
    area : (E_min, E_max, N_min, N_max), optional
        Operating area X (soft bounds on position).
    speed_limits : (u_max, v_max, r_max), optional
        Speed set V (soft bounds on |u|, |v|, |r|).
    integrator_steps : int
        RK4 steps per interval.
    compiled : bool
        Use the native (generated C) preparation kernel; False: CasADi VM.
    """

    def __init__(self, hull: Hull = ROBOAT_HULL, N: int = 15, Ts: float = 0.2,
                 learn: str | ParameterSet = "alpha", weights: str | Weights = "default",
                 input_reference: str = "hold", tau_max: float | Sequence[float] = 40.0,
                 area: Sequence[float] | None = None,
                 speed_limits: Sequence[float] | None = None, integrator_steps: int = 1,
                 compiled: bool = True):
        if int(N) != N or N < 1:
            raise ValueError(f"NMPC horizon N must be an integer >= 1 (got {N!r})")
        if not Ts > 0:
            raise ValueError(f"NMPC Ts must be > 0 s (got {Ts!r})")
        if input_reference not in ("hold", "zero"):
            raise ValueError(f"input_reference must be 'hold' or 'zero' (got {input_reference!r})")
        if isinstance(weights, str):
            if weights not in WEIGHT_PRESETS:
                raise ValueError(f"weights must be one of {', '.join(WEIGHT_PRESETS)} or a Weights (got {weights!r})")
            weights = WEIGHT_PRESETS[weights]
        self.weights = weights
        self.pset = parameter_set(learn)
        self.hull, self.N, self.Ts = hull, int(N), float(Ts)
        self.input_reference = input_reference
        self.nz = 6
        self.npar = self.pset.n
        self.p_model = np.array(self.pset.default, dtype=float)
        """The parameters the next preparation linearises with (the last estimate; read and
        written by both executions of a sample)."""
        tm = np.broadcast_to(np.asarray(tau_max, dtype=float), (3,)).copy()
        if np.any(~np.isfinite(tm)) or np.any(tm <= 0):
            raise ValueError(f"tau_max must be > 0 (got {tau_max})")
        self.tau_max = tm
        soft_idx: list[int] = []
        lbx: list[float] = []
        ubx: list[float] = []
        if area is not None:
            a = [float(v) for v in area]
            if len(a) != 4 or a[0] >= a[1] or a[2] >= a[3]:
                raise ValueError(f"area must be (E_min, E_max, N_min, N_max) with min < max (got {area})")
            soft_idx += [0, 1]
            lbx += [a[0], a[2]]
            ubx += [a[1], a[3]]
        if speed_limits is not None:
            v = [float(s) for s in speed_limits]
            if len(v) != 3 or any(s <= 0 for s in v):
                raise ValueError(f"speed_limits must be 3 numbers > 0 (u, v, r) (got {speed_limits})")
            soft_idx += [3, 4, 5]
            lbx += [-s for s in v]
            ubx += v
        du = None if weights.du is None else np.sqrt(np.asarray(weights.du, float))
        self.solver = RtiSolver(self._build(int(integrator_steps), tuple(soft_idx), du),
                                compiled=compiled)
        s = self.solver
        s.lbu, s.ubu = -self.tau_max, self.tau_max.copy()
        s.lbx, s.ubx = np.asarray(lbx), np.asarray(ubx)
        self.q_run = np.sqrt(np.asarray(weights.Q, float))
        """sqrt(Q) of a running stage (read by both executions of a sample)."""
        self._qN = np.sqrt(np.asarray(weights.Q, float) * weights.terminal)
        self._r = np.sqrt(np.asarray(weights.R, float))
        self._mode = 1.0 if input_reference == "hold" else 0.0
        self._initialized = False

    def _build(self, steps: int, soft_idx: tuple[int, ...], du: np.ndarray | None) -> LsqOcp:
        hull, pset = self.hull, self.pset
        x = ca.SX.sym("x", 6)
        u = ca.SX.sym("tau", 3)
        p = ca.SX.sym("p", MPC_STAGE.n + self.npar)
        par = p[MPC_STAGE.par:]
        xr, q, rw, mode = p[MPC_STAGE.xref], p[MPC_STAGE.q], p[MPC_STAGE.r], p[MPC_STAGE.mode]
        xn = rk4(lambda xx, uu: cvdm_rhs_sym(xx, uu, par, hull, pset), x, u, self.Ts, steps)
        F = ca.Function("mpc_F", [x, u, p], [xn])
        tau_ref = mode * hold_thrust_sym(xr[3:6], par, hull, pset, psi=xr[2])
        a_vec = ca.vertcat(*pset.input_scale(par))
        res = ca.vertcat(q * (x - xr), rw * a_vec * (u - tau_ref))
        r = ca.Function("mpc_r", [x, u, p], [res])
        rN = ca.Function("mpc_rN", [x, p], [q * (x - xr)])
        return LsqOcp(nx=6, nu=3, N=self.N, n_p=MPC_STAGE.n + self.npar, dynamics=F, stage_residual=r,
                      terminal_residual=rN, x0_fixed=True, soft_idx=soft_idx, du_weight=du,
                      name="nmpc")

    # ------------------------------------------------------------------ API
    @property
    def soft_bounds(self) -> bool:
        """Whether the NMPC has softened state bounds (area, speed limits)."""
        return bool(self.solver.ocp.soft_idx)

    def shift_origin(self, delta: np.ndarray) -> None:
        """The body-frame origin (the CM) moved by ``delta`` (m): move the plan with it."""
        s = self.solver
        s.iterate()
        c, sn = np.cos(s.x[:, 2]), np.sin(s.x[:, 2])
        s.x[:, 0] += c * delta[0] - sn * delta[1]
        s.x[:, 1] += sn * delta[0] + c * delta[1]
        s.prepare()

    def set_reference(self, x_ref: np.ndarray, psi_now: float | None = None) -> None:
        """Set the reference over the horizon, shape (N+1, 6).

        ``psi_now`` (the current heading estimate, unwrapped) shifts the reference
        heading by whole turns so it lies on the estimate's branch.
        """
        xr = np.array(x_ref, dtype=float)
        if xr.shape != (self.N + 1, 6):
            raise ValueError(f"x_ref must have shape ({self.N + 1}, 6) (got {xr.shape})")
        if psi_now is not None:
            xr[:, 2] += 2 * np.pi * np.round((psi_now - xr[0, 2]) / (2 * np.pi))
        s = self.solver
        s.p[:, MPC_STAGE.xref] = xr
        s.p[:, MPC_STAGE.q] = self.q_run
        s.p[-1, MPC_STAGE.q] = self._qN
        s.p[:, MPC_STAGE.r] = self._r
        s.p[:, MPC_STAGE.mode] = self._mode
        s.p[:, MPC_STAGE.par:] = self.p_model

    def initialize(self, x0: np.ndarray, p: np.ndarray, x_ref: np.ndarray) -> None:
        """Cold start: the reference as state guess, the holding thrust as input guess."""
        s = self.solver
        s.discard_pending()
        self.p_model[:] = p
        self.set_reference(x_ref, psi_now=float(x0[2]))
        s.x[:] = s.p[:, MPC_STAGE.xref]
        s.x[0] = x0
        s.u[:] = 0.0
        s.u_prev = np.zeros(3)
        s.prepare()
        self._initialized = True

    def feedback(self, x_hat: np.ndarray, p_hat: np.ndarray) -> np.ndarray:
        """Solve one QP for the current state estimate; returns the first input tau_0.

        The QP was linearised with the parameters of the previous sample; ``p_hat`` is
        recorded for the next preparation."""
        s = self.solver
        self.p_model[:] = p_hat
        s.feedback(x0=x_hat)
        u0 = s.u[0]
        if not s.info.ok:  # the shifted previous plan: keep it inside the bounds
            u0[:] = rules.clip(u0.tolist(), s.lbu.tolist(), s.ubu.tolist(), FLOAT)
        return u0.copy()

    def prepare(self, x_ref_next: np.ndarray, u_applied: np.ndarray) -> None:
        """Shift to the next sample, set its whole reference (N+1, 6) and linearise."""
        s = self.solver
        s.u_prev = u_applied
        s.shift()
        self.set_reference(x_ref_next, psi_now=float(s.x[0, 2]))
        self._stages_for_next()
        s.prepare()

    def _stages_for_next(self) -> None:
        """Every stage linearised with the latest estimate, the reference headings on the
        plan's branch (:func:`~roboat.control.rules.heading_turns`)."""
        s = self.solver
        p, xr = s.p, MPC_STAGE.xref.start
        turns = rules.heading_turns(float(s.x[0, 2]), float(p[0, xr + 2]), FLOAT)
        params = self.p_model.tolist()
        for k in range(self.N + 1):
            p[k] = rules.mpc_stage(p[k].tolist(), params, turns)

    def advance(self, x_ref_last: np.ndarray, u_applied: np.ndarray) -> None:
        """Shift by one sample when the reference moves on by exactly one step: only the
        new last reference point is given (the others are shifted). Then linearise."""
        s = self.solver
        s.u_prev = u_applied
        s.shift()
        p, N = s.p, self.N
        p[N - 1], p[N] = rules.mpc_new_terminal(p[N - 1].tolist(), p[N].tolist(),
                                                [float(v) for v in x_ref_last], self.q_run.tolist(), FLOAT)
        self._stages_for_next()
        s.prepare()
