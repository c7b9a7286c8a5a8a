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
from ..ocp.problem import LsqOcp
from ..ocp.rti import RtiSolver
from ..model.vessel import ROBOAT_HULL, Hull

__all__ = ["NMHE", "PAPER_ARRIVAL_VAR", "PAPER_SIGMA"]

PAPER_SIGMA = (0.05, 0.05, 0.07, 0.01)
"""Measurement sigma of E, N, psi, r (eq. 21, in SI units)."""
PAPER_ARRIVAL_VAR = (10.0, 10.0, 6.28, 1.0, 1.0, 10.0)
"""Eq. (22): arrival-cost variances of E, N, psi, u, v, r (alpha's 0.25 is in the
parameter set)."""

_NY = 4  # measured rows: E, N, psi, r
_RANGE = (1e5, 1e5, 1e4, 10.0)  # a measurement beyond these is not a measurement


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
        vmax = np.array([3.0, 3.0, 3.0])
        s.lbx0 = np.concatenate([np.full(3, -1e20), -vmax, lo])
        s.ubx0 = np.concatenate([np.full(3, 1e20), vmax, hi])
        if self.fixed_params:
            s.lbx0[6:] = self.p_init
            s.ubx0[6:] = self.p_init
        if self.process_noise is not None:
            s.lbu = -10 * self.process_noise[self._w_idx]
            s.ubu = 10 * self.process_noise[self._w_idx]
        self.n_samples = 0
        self.dropped_measurements = 0
        self.rejected_measurements = 0
        self.tau_corrections = 0
        self._rejected_run = 0
        self._missing_run = 0
        self._settings_version = 0
        self.gates = (float(outlier_gate), float(heading_gate), float(yaw_rate_gate))
        self.resync_after = resync_after

    # ------------------------------------------------------------------ gating settings
    @property
    def gates(self) -> tuple[float, float, float]:
        """Innovation gates (position m, heading rad, yaw rate rad/s)."""
        return self._gates

    @gates.setter
    def gates(self, value: Sequence[float]) -> None:
        g = tuple(float(v) for v in value)
        if len(g) != 3 or not all(v > 0 for v in g):
            raise ValueError(f"outlier_gate, heading_gate and yaw_rate_gate must be 3 numbers > 0 (got {value!r})")
        self._gates = g  # type: ignore[assignment]
        self._settings_version += 1

    @property
    def resync_after(self) -> int:
        """Consecutive rejections after which measurements are trusted again."""
        return self._resync_after

    @resync_after.setter
    def resync_after(self, value: int) -> None:
        if isinstance(value, bool) or int(value) != value or value < 1:
            raise ValueError(f"resync_after must be an integer >= 1 (got {value!r})")
        self._resync_after = int(value)
        self._settings_version += 1

    # ------------------------------------------------------------------ model
    def _build(self, steps: int) -> LsqOcp:
        nz, npar, hull, pset = self.nz, self.pset.n, self.hull, self.pset
        nw = int(self._w_idx.size)
        z = ca.SX.sym("z", nz)
        w = ca.SX.sym("w", nw)
        p = ca.SX.sym("p", _NY + _NY + 3)  # y, weights, tau
        y, wt, tau = p[:_NY], p[_NY:2 * _NY], p[2 * _NY:]
        x, par = z[:6], z[6:]
        xn = rk4(lambda xx, uu: cvdm_rhs_sym(xx, uu, par, hull, pset), x, tau, self.Ts, steps)
        if nw:
            sel = np.zeros((6, nw))
            sel[self._w_idx, np.arange(nw)] = 1.0
            xn = xn + ca.mtimes(ca.DM(sel), w)
        F = ca.Function("mhe_F", [z, w, p], [ca.vertcat(xn, par)])
        h = ca.vertcat(x[0], x[1], x[2], x[5])
        res = wt * (y - h)
        if nw:
            res_stage = ca.vertcat(res, w / self.process_noise[self._w_idx])
        else:
            res_stage = res
        r = ca.Function("mhe_r", [z, w, p], [res_stage])
        rN = ca.Function("mhe_rN", [z, p], [res])
        p0 = ca.SX.sym("p0", 2 * nz)
        r0 = ca.Function("mhe_r0", [z, p0], [p0[nz:] * (z - p0[:nz])])
        return LsqOcp(nx=nz, nu=nw, N=self.N, n_p=2 * _NY + 3, dynamics=F, stage_residual=r,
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
        s.p[:, :_NY] = z0[[0, 1, 2, 5]]
        s.p[-1, _NY:2 * _NY] = self.w_meas  # the newest sample is linearised as measured
        s.p0 = np.concatenate([z0, self.w_arrival])
        self.n_samples = 0
        self._rejected_run = 0
        self._missing_run = 0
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
        if tau_measured is not None and self.n_samples:
            self._use_measured_tau(tau_measured)
        xN = s.x[-1]
        pred = (float(xN[0]), float(xN[1]), float(xN[2]), float(xN[5]))
        vals = [float(v) for v in y[:_NY]]
        # finite and physically possible (positions within 100 km, yaw rate below 10 rad/s)
        ok = [math.isfinite(v) and abs(v) <= lim for v, lim in zip(vals, _RANGE)]
        if ok[2]:  # unwrap the sensor's heading against the prediction
            d = (vals[2] - pred[2] + math.pi) % (2 * math.pi) - math.pi
            vals[2] = pred[2] + d
        if self.n_samples and self._rejected_run < self.resync_after:
            g = self.gates
            bad = False
            # the position gate widens while no position arrives (0.5 m/s of drift)
            gate_pos = g[0] + 0.5 * self.Ts * self._missing_run
            if ok[0] and ok[1] and math.hypot(vals[0] - pred[0], vals[1] - pred[1]) > gate_pos:
                ok[0] = ok[1] = False
                bad = True
            if ok[2] and abs(vals[2] - pred[2]) > g[1]:
                ok[2], bad = False, True
            if ok[3] and abs(vals[3] - pred[3]) > g[2]:
                ok[3], bad = False, True
            if bad:
                self.rejected_measurements += 1
            self._rejected_run = self._rejected_run + 1 if bad else 0
        else:
            self._rejected_run = 0
        if not (ok[0] and ok[1] and ok[2]):
            self.dropped_measurements += 1
        self._missing_run = 0 if (ok[0] and ok[1]) else self._missing_run + 1
        pl = s.p[-1]  # the newest stage's data, written in place
        # The QP was prepared with every channel of the newest sample weighted: the
        # residual is then affine in the data and feedback is exact. A channel that did
        # not arrive (or was rejected) needs its weight removed: re-linearise (rare path).
        if not (ok[0] and ok[1] and ok[2] and ok[3]):
            wm = self.w_meas
            for i in range(_NY):
                pl[i] = vals[i] if ok[i] else pred[i]
                pl[_NY + i] = wm[i] if ok[i] else 0.0
            s.prepare()
        else:
            pl[0], pl[1], pl[2], pl[3] = vals
        s.feedback(p_last=pl)
        self.n_samples += 1
        return self.x_hat, self.p_hat

    def _use_measured_tau(self, tau_measured: np.ndarray) -> None:
        s = self.solver
        N = self.N
        t_m = [float(v) for v in tau_measured[:3]]
        if not all(math.isfinite(v) and abs(v) < 1e4 for v in t_m):
            return
        assumed = s.p[N - 1, 2 * _NY:]
        if max(abs(t_m[i] - assumed[i]) for i in range(3)) <= 1e-6 * (1.0 + max(abs(v) for v in t_m)):
            return
        s.iterate()
        s.p[N - 1, 2 * _NY:] = t_m
        z_pred = s.dynamics(s.x[N - 1], np.zeros(s.ocp.nu), s.p[N - 1])
        s.x[N] = z_pred
        pl = s.p[N]
        pl[:_NY] = z_pred[[0, 1, 2, 5]]
        pl[_NY:2 * _NY] = self.w_meas
        s.prepare()
        self.tau_corrections += 1

    def prepare(self, tau_applied: np.ndarray) -> None:
        """Shift the window after ``tau_applied`` was sent, and linearise.

        The newest sample is linearised as if all its channels will arrive, with the
        model's prediction as the placeholder measurement, so that its data enter the QP
        at feedback time exactly.
        """
        s = self.solver
        # the interval that starts now is driven by the force just sent
        s.p[-1, 2 * _NY:] = tau_applied
        # arrival prior = estimate of the new window start; predict past the window
        s.shift_estimator(clear_from=2 * _NY)
        xN = s.x[-1]
        pl = s.p[-1]
        pl[0], pl[1], pl[2], pl[3] = xN[0], xN[1], xN[2], xN[5]
        pl[_NY:2 * _NY] = self.w_meas
        s.prepare()
