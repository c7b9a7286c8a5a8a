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
from .gating import GatedEstimator
from .rules import FLOAT, MHE_STAGE, MISSING_RUN, REJECTED_RUN, SAMPLES, TAU_CORRECTIONS

__all__ = ["NMHE", "PAPER_ARRIVAL_VAR", "PAPER_SIGMA", "DEFAULT_ADAPTIVE_WALK"]

DEFAULT_ADAPTIVE_WALK = (1.6, 10.0, 0.05, 0.005)
"""``(threshold, samples, rel_gain, abs_gain)`` of the innovation-driven random walk (see
:class:`NMHE`): the parameters' walk grows when the mean normalised innovation (1 when the
model fits) averaged over ``samples`` exceeds ``threshold``, by ``rel_gain`` (relative, model
parameters) and ``abs_gain`` (m/s, the current) per unit of excess. Measured (L3, events
at 30 s): recovery (error < 0.1 m for 5 s) after an unlatch 11.6 -> 6.4 s, after a current
change of 0.036 m/s 14.2 -> 7.0 s; no change in steady runs (the statistic stays ~1.1)."""

PAPER_SIGMA = (0.05, 0.05, 0.07, 0.01)
"""Measurement sigma of E, N, psi, r (eq. 21, in SI units)."""
PAPER_ARRIVAL_VAR = (10.0, 10.0, 6.28, 1.0, 1.0, 10.0)
"""Eq. (22): arrival-cost variances of E, N, psi, u, v, r (alpha's 0.25 is in the
parameter set)."""

_NY = 4  # measured rows: E, N, psi, r


class NMHE(GatedEstimator):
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
    arrival : {"propagated", "fixed"}
        ``"propagated"`` (default): the arrival cost is carried forward each sample by the
        filtering (EKF-type) update (:func:`roboat.ocp.rti_functions.arrival_function`):
        the interval leaving the window is marginalised out, so the information of every
        past sample is kept (a full covariance of state and parameters), and the
        parameters follow a random walk (the parameter set's ``walk_rel``/``walk_abs``);
        the arrival variances are then the initial ones. ``"fixed"``: the paper's (eq. 22):
        the smoothed estimate of the new window start with the constant diagonal weight.
    adaptive_walk : (threshold, samples, rel_gain, abs_gain) or None
        With the propagated arrival cost: the parameters' random walk chosen from the data.
        Each sample the newest measurement's normalised innovation (over the channels used,
        at most 50) updates a running mean over ``samples`` (:attr:`innovation`); while it
        exceeds ``threshold`` the walk of each model parameter gets ``(rel_gain * excess)^2``
        more relative variance and the current's ``(abs_gain * excess)^2`` more absolute
        variance per sample: the estimate follows a change the model cannot explain (a
        payload, a current that changes) and stays put while the model fits
        (:func:`~roboat.control.rules.innovation_level`, :func:`~roboat.control.rules.arrival_walk`).
        Default :data:`DEFAULT_ADAPTIVE_WALK`; None: the fixed walk.
    """

    def __init__(self, hull: Hull = ROBOAT_HULL, N: int = 15, Ts: float = 0.2,
                 learn: str | ParameterSet = "alpha", sigma: Sequence[float] = PAPER_SIGMA,
                 arrival_var: Sequence[float] = PAPER_ARRIVAL_VAR,
                 process_noise: Sequence[float] | None = None,
                 p_init: Sequence[float] | None = None, fixed_params: bool = False,
                 integrator_steps: int = 1, param_arrival_var: Sequence[float] | None = None,
                 compiled: bool = True, outlier_gate: float = 0.5, heading_gate: float = 0.7,
                 yaw_rate_gate: float = 0.5, resync_after: int = 5, arrival: str = "propagated",
                 adaptive_walk: Sequence[float] | None = DEFAULT_ADAPTIVE_WALK):
        if int(N) != N or N < 1:
            raise ValueError(f"NMHE horizon N must be an integer >= 1 (got {N!r})")
        if not Ts > 0:
            raise ValueError(f"NMHE Ts must be > 0 s (got {Ts!r})")
        if arrival not in ("propagated", "fixed"):
            raise ValueError(f"arrival must be 'propagated' or 'fixed' (got {arrival!r})")
        self.arrival = arrival
        if adaptive_walk is not None:
            try:
                aw = tuple(float(v) for v in adaptive_walk)
            except (TypeError, ValueError):
                aw = ()
            if len(aw) != 4 or not all(math.isfinite(v) and v >= 0 for v in aw) or aw[1] < 1:
                raise ValueError("adaptive_walk must be (threshold, samples >= 1, rel_gain, abs_gain), "
                                 f"finite numbers >= 0 (got {adaptive_walk!r})")
            adaptive_walk = aw
        self.adaptive_walk = adaptive_walk if arrival == "propagated" else None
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
        self._init_gate(self.Ts, (outlier_gate, heading_gate, yaw_rate_gate), resync_after)
        self.filter_state = np.array([1.0, 0.0])
        """The running innovation level (:attr:`innovation`) and the probability of still
        water (:attr:`still_water_probability`), updated by both executions."""
        qa, qr = self._walk_variances()
        ga, gr = self._adaptive_gains()
        self.walk_array = np.concatenate([qa, qr, ga, gr])
        """The base random walk (variances, relative sigmas) and the adaptive gains per
        component, read by both executions (:func:`~roboat.control.rules.arrival_walk`)."""
        aw = self.adaptive_walk
        self.walk_settings = np.array([0.0 if aw is None else aw[0], 0.0 if aw is None else aw[1]])
        """``(threshold, samples)`` of the adaptive walk (samples 0: off)."""
        self.newest_W = np.diag(self.w_arrival).ravel()
        """The inverse Cholesky factor (row-major, lower triangular) of the predicted
        covariance of the newest sample, carried forward one interval per sample by the
        arrival function (:attr:`carry_function`); read by the still-water test
        (:func:`~roboat.control.rules.still_water`) and written by both executions."""
        self.still_settings = np.zeros(len(rules.STILL_WATER_SETTINGS))
        """:data:`~roboat.control.rules.STILL_WATER_SETTINGS` (``on`` 0: off); see
        :meth:`set_still_water`."""
        self._carry: ca.Function | None = None

    # ------------------------------------------------------------------ model
    def _build(self, steps: int) -> LsqOcp:
        nz, hull, pset = self.nz, self.hull, self.pset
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
        # arrival residual W (z - m), p0 = [m, W (row-major), q_abs, q_rel]: W is diagonal
        # (fixed) or the inverse factor of the carried-forward covariance (lower triangular)
        n_p0 = nz * (nz + 3)
        p0 = ca.SX.sym("p0", n_p0)
        Wm = ca.reshape(p0[nz:nz + nz * nz], nz, nz).T
        r0 = ca.Function("mhe_r0", [z, p0], [ca.mtimes(Wm, z - p0[:nz])])
        return LsqOcp(nx=nz, nu=nw, N=self.N, n_p=MHE_STAGE.n, dynamics=F, stage_residual=r,
                      terminal_residual=rN, initial_residual=r0, n_p0=n_p0,
                      arrival=self.arrival == "propagated",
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

    def initialize(self, y: np.ndarray, p: Sequence[float] | None = None,
                   nu: Sequence[float] | None = None,
                   parameter_variance: Sequence[float] | None = None) -> None:
        """Start the window from one measurement ``y = [E, N, psi, r]`` at rest (or moving
        with the body velocity ``nu = [u, v, r]`` when it is known), the parameters at
        ``p`` with the prior variance ``parameter_variance`` (default: the initial one)."""
        y = np.asarray(y, dtype=float)
        s = self.solver
        s.discard_pending()
        pp = self.p_init if p is None else np.asarray(p, float)
        vel = [0.0, 0.0, 0.0] if nu is None else [float(v) for v in nu]
        z0 = np.concatenate([[y[0], y[1], y[2], *vel], pp])
        s.x[:] = z0
        s.u[:] = 0.0
        s.p[:] = 0.0
        s.p[:, MHE_STAGE.y] = rules.measurement(z0)
        s.p[-1, MHE_STAGE.w] = self.w_meas  # the newest sample is linearised as measured
        w0 = self.w_arrival.copy()
        if parameter_variance is not None:
            w0[6:] = 1.0 / np.sqrt(np.asarray(parameter_variance, dtype=float))
        W0 = np.diag(w0).ravel()
        s.p0 = np.concatenate([z0, W0, *self._walk_variances()])
        self.counters[[SAMPLES, REJECTED_RUN, MISSING_RUN]] = 0
        self.filter_state[:] = (1.0, 0.0)
        # the newest sample's predicted covariance: the initial one through the window's
        # intervals before the first measurement (no data in them)
        self.newest_W[:] = W0
        if self._carry is not None:
            for k in range(self.N):
                self._carry_newest(k)
        s.prepare()

    def _walk_variances(self) -> tuple[np.ndarray, np.ndarray]:
        """``(q_abs, q_rel)`` of the carried-forward arrival cost: per-sample variance added
        (``q_abs + (q_rel * value)^2``), the parameters' random walk; the states have their
        process noise in the window."""
        rel, ab = self.pset.walk
        q_abs, q_rel = np.zeros(self.nz), np.zeros(self.nz)
        q_abs[6:], q_rel[6:] = ab ** 2, rel
        return q_abs, q_rel

    def _adaptive_gains(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-component gains ``(g_abs, g_rel)`` of the innovation-driven walk (zero for the
        states; ``rel_gain`` for the model parameters, ``abs_gain`` for the current)."""
        ga, gr = np.zeros(self.nz), np.zeros(self.nz)
        if self.adaptive_walk is not None:
            nm = self.pset.n_model
            gr[6:6 + nm] = self.adaptive_walk[2]
            ga[6 + nm:] = self.adaptive_walk[3]
        return ga, gr

    @property
    def initial_covariance(self) -> np.ndarray:
        """The arrival covariance before any data (diagonal: eq. 22's state variances and
        the parameters' initial ones)."""
        return np.diag(1.0 / self.w_arrival ** 2)

    @property
    def ok(self) -> bool:
        """Whether the last feedback's QP succeeded."""
        return bool(self.solver.info.ok)

    @property
    def parameter_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The learned parameters' bounds as applied now."""
        s = self.solver
        return s.lbx0[6:].copy(), s.ubx0[6:].copy()

    def widen_upper_bounds(self, upper: Sequence[float]) -> None:
        """Raise the upper bounds of the first ``len(upper)`` parameters to at least ``upper``
        (a bigger platform); held parameters keep their bounds."""
        if self.fixed_params:
            return
        u = np.asarray(upper, dtype=float)
        s = self.solver
        s.ubx0[6:6 + u.size] = np.maximum(s.ubx0[6:6 + u.size], u)

    def shift_origin(self, delta: np.ndarray) -> None:
        """The body-frame origin (the CM) moved by ``delta`` (m): move the window, its data
        and its arrival prior with it."""
        s = self.solver
        s.iterate()
        c, sn = np.cos(s.x[:, 2]), np.sin(s.x[:, 2])
        dE, dN = c * delta[0] - sn * delta[1], sn * delta[0] + c * delta[1]
        s.x[:, 0] += dE
        s.x[:, 1] += dN
        s.p[:, MHE_STAGE.y.start] += dE
        s.p[:, MHE_STAGE.y.start + 1] += dN
        s.p0[:6] = s.x[0, :6]
        s.prepare()

    @property
    def innovation(self) -> float:
        """The running mean of the normalised innovation (about 1 while the model fits)."""
        return float(self.filter_state[0])

    def set_still_water(self, odds: float | None) -> None:
        """Weigh the hypothesis that the water is still (the learned current exactly zero)
        against a current, with prior odds ``odds`` (None or 0: off). Only with a learned,
        free current and the carried-forward arrival cost (the test needs the covariance);
        see :func:`~roboat.control.rules.still_water`."""
        nz = self.nz
        if not odds or not self.pset.current or self.fixed_params or self.arrival != "propagated":
            self.still_settings[:] = 0.0
            self.filter_state[1] = 0.0
            return
        if not (math.isfinite(odds) and odds > 0):
            raise ValueError(f"still_water must be prior odds > 0, or None (got {odds!r})")
        var = 1.0 / self.w_arrival[nz - 2:] ** 2  # the current's prior variances
        self.still_settings[:] = (1.0, math.log(odds) + 0.5 * float(np.sum(np.log(var))))
        if self._carry is None:
            self._carry = self.carry_function()

    def carry_function(self) -> ca.Function:
        """``rb_r_carry(x, w, p, p0, held) -> (W1, ok)``: the filtering update of the arrival
        function (:func:`~roboat.ocp.rti_functions.arrival_function`, the same function that
        carries the window's arrival cost) applied to the newest interval: the newest
        sample's predicted covariance one interval on (``p0 = [x, W, q_abs, q_rel]``)."""
        from ..ocp.rti_functions import arrival_function

        ocp = self.solver.ocp
        af = arrival_function(ocp)
        x, u, p = ca.SX.sym("x", ocp.nx), ca.SX.sym("u", ocp.nu), ca.SX.sym("p", ocp.n_p)
        p0, held = ca.SX.sym("p0", ocp.n_p0), ca.SX.sym("held", ocp.nx)
        _, W1, ok = af(x, u, p, p0, held)
        return ca.Function("rb_r_carry", [x, u, p, p0, held], [ca.densify(W1), ca.densify(ok)])

    def _carry_newest(self, k: int) -> None:
        """The newest sample's covariance carried over interval ``k`` (Python execution)."""
        s, nz = self.solver, self.nz
        held = (s.lbx0 == s.ubx0).astype(float)
        p0 = np.concatenate([s.x[k], self.newest_W, s.p0[nz * (nz + 1):]])
        W1, ok = self._carry(s.x[k], s.u[k] if s.ocp.nu else np.zeros(0), s.p[k], p0, held)
        if float(ok) != 0.0:
            self.newest_W[:] = np.asarray(W1).ravel()

    def still_water_inputs(self) -> tuple[list[float], list[float], list[float], list[float], list[float]]:
        """``(W, w_used, settings, lo, hi)`` of :func:`~roboat.control.rules.still_water`
        for the newest sample."""
        s = self.solver
        return (self.newest_W.tolist(), s.p[-1, MHE_STAGE.w].tolist(), self.still_settings.tolist(),
                s.lbx0.tolist(), s.ubx0.tolist())

    @property
    def arrival_covariance(self) -> np.ndarray:
        """The covariance of the arrival prior at the window start, ``(W' W)^-1``."""
        nz = self.nz
        W = self.solver.p0[nz:nz + nz * nz].reshape(nz, nz)
        return np.linalg.inv(W.T @ W)

    def set_parameters(self, p: Sequence[float]) -> None:
        """Continue from the parameter values ``p`` (over the whole window and as the
        arrival prior's mean), e.g. the values before an unnoticed change of the platform
        that fitting the wrong model since has spoilt. Takes effect at once."""
        s = self.solver
        s.iterate()
        nz = self.nz
        pp = np.asarray(p, dtype=float).reshape(-1)
        if pp.shape[0] != nz - 6 or not np.all(np.isfinite(pp)):
            raise ValueError(f"parameters must be {nz - 6} finite numbers (got {p!r})")
        lo, hi = self.parameter_bounds
        pp = np.clip(pp, lo, hi)
        s.x[:, 6:nz] = pp
        s.p0[6:nz] = pp
        s.prepare()

    def reset_parameter_prior(self, variance: Sequence[float] | None = None) -> None:
        """Forget what was learned about the parameters (the platform changed): their
        arrival variance returns to ``variance`` (default: the initial one) and their
        correlation with the state is dropped. Takes effect at once (re-linearised)."""
        s = self.solver
        s.iterate()
        nz = self.nz
        var = (1.0 / self.w_arrival[6:] ** 2) if variance is None else np.asarray(variance, float)
        s.p0[nz:nz + nz * nz] = _forget_parameters(s.p0[nz:nz + nz * nz], var)
        self.newest_W[:] = _forget_parameters(self.newest_W, var)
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
        vals, ok, all_used = self._gate(y, pred)
        ws = self.walk_settings
        self.filter_state[0] = rules.innovation_level(vals, ok, pred, self.w_meas.tolist(),
                                                      float(self.filter_state[0]), int(c[SAMPLES]),
                                                      float(ws[1]), FLOAT)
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
        # the arrival prior of the new window start (with the walk of this sample); predict
        # past the window
        propagated = self.arrival == "propagated"
        if propagated:
            nz, w = self.nz, self.walk_array.tolist()
            qa, qr = rules.arrival_walk(float(self.filter_state[0]), float(self.walk_settings[0]),
                                        w[:nz], w[nz:2 * nz], w[2 * nz:3 * nz], w[3 * nz:], FLOAT)
            s.p0[nz * (nz + 1):] = qa + qr
        s.shift_estimator(clear_from=MHE_STAGE.n, arrival=propagated)
        if self.still_settings[0]:  # the newest sample's covariance, one interval on
            self._carry_newest(self.N - 1)
        s.p[-1] = rules.mhe_new_stage(s.x[-1].tolist(), self.w_meas.tolist())
        s.prepare()


def _forget_parameters(W: np.ndarray, variance: np.ndarray) -> np.ndarray:
    """The inverse Cholesky factor (row-major) of the covariance ``(W' W)^-1`` with the
    parameters' block replaced by ``diag(variance)`` and their correlations dropped."""
    nz = int(round(math.sqrt(W.size)))
    Wm = W.reshape(nz, nz)
    P = np.linalg.inv(Wm.T @ Wm)
    P[6:, :] = 0.0
    P[:, 6:] = 0.0
    P[6:, 6:] = np.diag(variance)
    S = np.linalg.cholesky(P)
    return np.tril(np.linalg.solve(S, np.eye(nz))).ravel()
