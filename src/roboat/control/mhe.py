"""Nonlinear moving-horizon estimation of the state and the learned parameters
(Sec. III-B, eq. 19-23), solved by the RTI engine.

The window holds N+1 samples. The decision variables are the augmented state at the
window start ``z_0 = [x_0, p]`` (the parameters are constant inside the window) and,
with process noise enabled, one disturbance per interval. The applied ``tau`` are
known inputs. The arrival cost weights ``z_0`` against the previous estimate with
``H_N`` (eq. 22, read as the weight itself); the stage cost weights
``y_m - h(x)`` with ``H_k = diag(sigma)^-2`` (eq. 21). The ``tau`` rows of ``h``
are constant (tau is known), so only the pose and yaw-rate rows are kept.
Before N+1 samples exist the missing samples carry zero weight: the window grows from
what is there.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import casadi as ca
import numpy as np

from ..model.dynamics import ParameterSet, cvdm_rhs_sym, parameter_set, rk4
from ..model.vessel import ROBOAT_HULL, Hull
from ..ocp.problem import LsqOcp
from ..ocp.rti import RtiSolver
from . import rules
from .rules import (DROPPED, FLOAT, MHE_STAGE, MISSING_RUN, REJECTED, REJECTED_RUN, SAMPLES,
                    TAU_CORRECTIONS, GateSettings)

__all__ = ["NMHE", "PAPER_ARRIVAL_VAR", "PAPER_SIGMA"]

PAPER_SIGMA = (0.05, 0.05, 0.07, 0.01)
"""Measurement sigma of E, N, psi, r (eq. 21, in SI units)."""
PAPER_ARRIVAL_VAR = (10.0, 10.0, 6.28, 1.0, 1.0, 10.0)
"""Eq. (22): arrival-cost variances of E, N, psi, u, v, r (alpha's 0.25 is in the
parameter set)."""

_NY = 4  # measured rows: E, N, psi, r
_SET = GateSettings._fields


class NMHE:
    """Moving-horizon estimator of ``x`` and the learned parameters ``p``.

    Parameters
    ----------
    hull : Hull
        Single-hull parameters of the model CVDM.
    N : int
        Window length in intervals (N+1 samples); paper: 15.
    Ts : float
        Sample time (s).
    learn : str or ParameterSet
        Which parameters are learned (``"alpha"`` = the paper).
    sigma : sequence of 4 float
        Measurement sigma of E, N, psi, r.
    arrival_var : sequence of 6 float
        Arrival variances of the state (eq. 22).
    process_noise : sequence of 6 float, optional
        Per-sample sigma of an additive disturbance on each state (E, N, psi, u, v, r);
        a zero gives that state no disturbance variable. None = exact model (paper).
    p_init : sequence of float, optional
        Initial parameters (default: the parameter set's default, a single hull).
    fixed_params : bool
        Keep the parameters at ``p_init`` (frozen-alpha comparison).
    integrator_steps : int
        RK4 steps per interval.
    param_arrival_var : sequence of float, optional
        Arrival variances of the parameters (default: the parameter set's, 0.25 for
        alpha as in eq. 22). Smaller values give a smoother, slower estimate.
    compiled : bool
        Use the native (generated C) preparation kernel; False: CasADi VM.
    outlier_gate, heading_gate, yaw_rate_gate : float
        Innovation gates (m, rad, rad/s) beyond which a measurement is rejected as
        implausible (10, 10 and 50 sigma of the paper's sensors).
    resync_after : int
        Consecutive rejections after which measurements are trusted again.
    """

    def __init__(self, hull: Hull = ROBOAT_HULL, N: int = 15, Ts: float = 0.2,
                 learn: str | ParameterSet = "alpha", sigma: Sequence[float] = PAPER_SIGMA,
                 arrival_var: Sequence[float] = PAPER_ARRIVAL_VAR,
                 process_noise: Sequence[float] | None = None,
                 p_init: Sequence[float] | None = None, fixed_params: bool = False,
                 integrator_steps: int = 1, param_arrival_var: Sequence[float] | None = None,
                 compiled: bool = True, outlier_gate: float = 0.5, heading_gate: float = 0.7,
                 yaw_rate_gate: float = 0.5, resync_after: int = 5):
        if int(N) != N or N < 1:
            raise ValueError(f"NMHE horizon N must be an integer >= 1 (got {N!r})")
        if not Ts > 0:
            raise ValueError(f"NMHE Ts must be > 0 s (got {Ts!r})")
        self.pset = parameter_set(learn)
        self.hull, self.N, self.Ts = hull, int(N), float(Ts)
        npar = self.pset.n
        self.nz = 6 + npar
        sigma = np.asarray(sigma, dtype=float)
        if sigma.shape != (_NY,) or np.any(sigma <= 0):
            raise ValueError(f"NMHE sigma must be 4 positive numbers for E, N, psi, r (got {sigma})")
        self.w_meas = 1.0 / sigma
        pvar = np.asarray(self.pset.arrival_var if param_arrival_var is None else param_arrival_var, float)
        if pvar.shape != (npar,) or np.any(~(pvar > 0)):
            raise ValueError(f"param_arrival_var must be {npar} numbers > 0 for {self.pset.names} (got {pvar})")
        arr = np.concatenate([np.asarray(arrival_var, float), pvar])
        self.w_arrival = np.sqrt(1.0 / arr)
        self.p_init = np.asarray(self.pset.default if p_init is None else p_init, dtype=float)
        if self.p_init.shape != (npar,):
            raise ValueError(f"alpha0 (initial {', '.join(self.pset.names)}) must have {npar} "
                             f"entries (got {self.p_init})")
        lo, hi = np.asarray(self.pset.lower), np.asarray(self.pset.upper)
        if np.any(~(self.p_init >= lo)) or np.any(~(self.p_init <= hi)):
            within = ", ".join(f"{n} in [{a:g}, {b:g}]" for n, a, b in zip(self.pset.names, lo, hi))
            raise ValueError(f"alpha0 (initial {', '.join(self.pset.names)}) must lie within: "
                             f"{within} (got {self.p_init.tolist()})")
        self.fixed_params = bool(fixed_params)
        if process_noise is None:
            self.process_noise, self._w_idx = None, np.zeros(0, dtype=int)
        else:
            pn = np.asarray(process_noise, dtype=float)
            if pn.shape != (6,) or np.any(~np.isfinite(pn)) or np.any(pn < 0):
                raise ValueError("process_noise must be 6 finite sigmas >= 0 for (E, N, psi, u, v, r) "
                                 f"(got {process_noise!r}); 0 means no disturbance on that state")
            self._w_idx = np.flatnonzero(pn > 0)
            self.process_noise = pn if self._w_idx.size else None
        self.solver = RtiSolver(self._build(int(integrator_steps)), compiled=compiled)
        s = self.solver
        vmax = np.full(3, rules.VELOCITY_BOUND)
        s.lbx0 = np.concatenate([np.full(3, -1e20), -vmax, lo])
        s.ubx0 = np.concatenate([np.full(3, 1e20), vmax, hi])
        if self.fixed_params:
            s.lbx0[6:] = self.p_init
            s.ubx0[6:] = self.p_init
        if self.process_noise is not None:
            s.lbu = -10 * self.process_noise[self._w_idx]
            s.ubu = 10 * self.process_noise[self._w_idx]
        self.counters = np.zeros(len(rules.GATE_COUNTERS), dtype=np.int64)
        """The estimator's counters (:data:`~roboat.control.rules.GATE_COUNTERS`), in the one
        place both executions of a sample update them."""
        self.settings_array = np.array(GateSettings(Ts=self.Ts), dtype=float)
        """The gating settings (:class:`~roboat.control.rules.GateSettings` order), read by
        both executions of a sample; change them through :attr:`gates` and
        :attr:`resync_after`."""
        self.gates = (outlier_gate, heading_gate, yaw_rate_gate)
        self.resync_after = resync_after

    # ------------------------------------------------------------------ gating settings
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

    # ------------------------------------------------------------------ counters
    def _counter(i: int, doc: str):  # type: ignore[misc]
        return property(lambda self: int(self.counters[i]), doc=doc)

    n_samples = _counter(SAMPLES, "Samples fused so far.")
    dropped_measurements = _counter(DROPPED, "Samples whose pose measurement was missing or rejected.")
    rejected_measurements = _counter(REJECTED, "Measurements rejected as implausible by the gates.")
    tau_corrections = _counter(TAU_CORRECTIONS, "Intervals re-linearised with a measured force that "
                                                "differed from the one sent.")
    del _counter

    # ------------------------------------------------------------------ model
    def _build(self, steps: int) -> LsqOcp:
        nz, npar, hull, pset = self.nz, self.pset.n, self.hull, self.pset
        nw = int(self._w_idx.size)
        z = ca.SX.sym("z", nz)
        w = ca.SX.sym("w", nw)
        p = ca.SX.sym("p", MHE_STAGE.n)
        y, wt, tau = p[MHE_STAGE.y], p[MHE_STAGE.w], p[MHE_STAGE.tau]
        x, par = z[:6], z[6:]
        xn = rk4(lambda xx, uu: cvdm_rhs_sym(xx, uu, par, hull, pset), x, tau, self.Ts, steps)
        if nw:
            sel = np.zeros((6, nw))
            sel[self._w_idx, np.arange(nw)] = 1.0
            xn = xn + ca.mtimes(ca.DM(sel), w)
        F = ca.Function("mhe_F", [z, w, p], [ca.vertcat(xn, par)])
        h = ca.vertcat(*rules.measurement(x))
        res = wt * (y - h)
        if nw:
            res_stage = ca.vertcat(res, w / self.process_noise[self._w_idx])
        else:
            res_stage = res
        r = ca.Function("mhe_r", [z, w, p], [res_stage])
        rN = ca.Function("mhe_rN", [z, p], [res])
        p0 = ca.SX.sym("p0", 2 * nz)
        r0 = ca.Function("mhe_r0", [z, p0], [p0[nz:] * (z - p0[:nz])])
        return LsqOcp(nx=nz, nu=nw, N=self.N, n_p=MHE_STAGE.n, dynamics=F, stage_residual=r,
                      terminal_residual=rN, initial_residual=r0, n_p0=2 * nz,
                      x0_fixed=False, name="mhe")

    # ------------------------------------------------------------------ API
    @property
    def x_hat(self) -> np.ndarray:
        """Current state estimate at the newest sample (6,)."""
        return self.solver.x[-1, :6].copy()

    @property
    def p_hat(self) -> np.ndarray:
        """Current parameter estimate."""
        return self.solver.x[-1, 6:].copy()

    def initialize(self, y: np.ndarray, p: Sequence[float] | None = None) -> None:
        """Start the window from one measurement ``y = [E, N, psi, r]`` at rest."""
        y = np.asarray(y, dtype=float)
        s = self.solver
        s.discard_pending()
        pp = self.p_init if p is None else np.asarray(p, float)
        z0 = np.concatenate([[y[0], y[1], y[2], 0.0, 0.0, 0.0], pp])
        s.x[:] = z0
        s.u[:] = 0.0
        s.p[:] = 0.0
        s.p[:, MHE_STAGE.y] = rules.measurement(z0)
        s.p[-1, MHE_STAGE.w] = self.w_meas  # the newest sample is linearised as measured
        s.p0 = np.concatenate([z0, self.w_arrival])
        self.counters[[SAMPLES, REJECTED_RUN, MISSING_RUN]] = 0
        s.prepare()

    def feedback(self, y: np.ndarray, tau_measured: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Fuse the newest measurement ``y = [E, N, psi (wrapped), r]``.

        Missing or non-finite entries get zero weight, and so do implausible ones: a
        position more than ``outlier_gate`` metres, a heading more than
        ``heading_gate`` rad, or a yaw rate more than ``yaw_rate_gate`` rad/s from the
        prediction (the estimator predicts through them). After ``resync_after``
        consecutive rejections the measurements are accepted again (the prediction, not
        the sensor, was wrong). Returns ``(x_hat, p_hat)``.

        ``tau_measured`` is the generalised force actually applied over the last
        interval (the input stream of eq. 10c). When it differs from the one assumed at
        preparation (a thruster that failed unannounced, saturation in the plant), the
        last interval is re-linearised with it before the QP.
        """
        s = self.solver
        c = self.counters
        if tau_measured is not None and c[SAMPLES]:
            self._use_measured_tau(tau_measured)
        pred = rules.measurement(s.x[-1].tolist())
        vals, ok, all_used, bad, c[REJECTED_RUN], c[MISSING_RUN] = rules.gate(
            [float(v) for v in y[:_NY]], pred, int(c[SAMPLES]), int(c[REJECTED_RUN]),
            int(c[MISSING_RUN]), self.settings, FLOAT)
        if bad:
            c[REJECTED] += 1
        if not (ok[0] and ok[1] and ok[2]):
            c[DROPPED] += 1
        pl = s.p[-1]  # the newest stage's data, written in place
        pl[:] = rules.mhe_measured_stage(pl.tolist(), vals, ok, pred, self.w_meas.tolist(), FLOAT)
        # The QP was prepared with every channel of the newest sample weighted: the
        # residual is then affine in the data and feedback is exact. A channel that did
        # not arrive (or was rejected) has its weight removed: re-linearise (rare path).
        if not all_used:
            s.prepare()
        s.feedback(p_last=pl)
        c[SAMPLES] += 1
        return self.x_hat, self.p_hat

    def _use_measured_tau(self, tau_measured: np.ndarray) -> None:
        s = self.solver
        N = self.N
        t_m = [float(v) for v in tau_measured[:3]]
        as_assumed, usable = rules.applied_as_sent(s.p[N - 1, MHE_STAGE.tau].tolist(), t_m, FLOAT)
        if as_assumed or not usable:
            return
        s.iterate()
        s.p[N - 1, MHE_STAGE.tau] = t_m
        z_pred = s.dynamics(s.x[N - 1], np.zeros(s.ocp.nu), s.p[N - 1])
        s.x[N] = z_pred
        s.p[N] = rules.mhe_new_stage(z_pred.tolist(), self.w_meas.tolist())
        s.prepare()
        self.counters[TAU_CORRECTIONS] += 1

    def prepare(self, tau_applied: np.ndarray) -> None:
        """Shift the window after ``tau_applied`` was sent, and linearise.

        The newest sample is linearised as if all its channels will arrive, with the
        model's prediction as the placeholder measurement, so that its data enter the QP
        at feedback time exactly.
        """
        s = self.solver
        s.p[-1] = rules.mhe_sent_stage(s.p[-1].tolist(), [float(v) for v in tau_applied])
        # arrival prior = estimate of the new window start; predict past the window
        s.shift_estimator(clear_from=MHE_STAGE.n)
        s.p[-1] = rules.mhe_new_stage(s.x[-1].tolist(), self.w_meas.tolist())
        s.prepare()
