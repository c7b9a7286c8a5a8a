"""Extended Kalman filter of the state and the learned parameters: the classical peer of
the NMHE (``LBNMPC(estimator="ekf")``).

The augmented state ``z = [x, p]`` (the vessel's six states and the parameters of the
:class:`~roboat.model.dynamics.ParameterSet`) is predicted through the same discrete model
as the NMHE and the NMPC (RK4 of CVDM over one sample with the applied ``tau``) and
corrected with the same measurement ``h(x) = [E, N, psi, r]``. Its noise model is the
NMHE's: additive process noise on the states (per-sample sigma), a random walk on the
parameters (``walk_rel``/``walk_abs`` of the parameter set), the measurement sigma, the
initial (arrival) variances. The measurement goes through the same gate and heading
unwrap (:func:`roboat.control.rules.gate`), and the same input-stream check. Parameters
are kept inside their bounds (projection).

Own implementation (numpy + CasADi-generated Jacobians), not ``filterpy``: the model and
its Jacobian come from the same CasADi expression as the NMHE's and NMPC's, so the filter
and the moving-horizon estimator differ only in the estimator, and there is no extra
dependency. It runs in Python (about 0.1 ms per sample): the peer, not the default.
"""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca
import numpy as np

from ..model.dynamics import ParameterSet, cvdm_rhs_sym, parameter_set, rk4
from ..model.vessel import ROBOAT_HULL, Hull
from . import rules
from .gating import GatedEstimator
from .mhe import PAPER_ARRIVAL_VAR, PAPER_SIGMA
from .rules import FLOAT, MISSING_RUN, REJECTED_RUN, SAMPLES, TAU_CORRECTIONS

__all__ = ["EKF", "EKF_PARAM_PRIOR_SCALE"]

_NY = 4


EKF_PARAM_PRIOR_SCALE = 0.1
"""The EKF's default prior variance of the model parameters, as a fraction of the parameter
set's (the NMHE's). With no window to average over, the EKF turned the first samples'
position noise into the gains: with the set's prior (sigma 1 for g_trans) g_trans fell to its
bound within 0.6 s and the run diverged on some seeds (L3 paper seed 0: 0.10 m; side_by_side at
0.1 m/s: 2.4 m max). Measured, 4 seeds each of L3 and single on the paper racetrack,
side_by_side on waypoints at 0.1 m/s, an L of 8 at 0.1 m/s, a 3x3 from alpha0 = 1 (mean error,
worst max): scale 1: 0.037 / 0.014 / 0.058 / 0.060 / 0.023 m, 2.44 m; 0.3: 0.015 / 0.014 /
0.010 / 0.010 / 0.050 m, 2.16 m (the 3x3 diverges); 0.1: 0.015 / 0.014 / 0.010 / 0.012 /
0.019 m, 0.25 m; 0.03: 0.017 / 0.014 / 0.010 / 0.020 / 0.031 m, 0.28 m."""

class EKF(GatedEstimator):
    """Extended Kalman filter of ``x`` and the learned parameters ``p``.

    The estimator interface of :class:`roboat.control.mhe.NMHE` (``initialize``,
    ``feedback``, ``prepare``, ``x_hat``, ``p_hat``, the gate settings and counters) with
    the same parameters where they apply.

    Parameters
    ----------
    hull : Hull
        Single-hull parameters of the model CVDM.
    Ts : float
        Sample time (s).
    learn : str or ParameterSet
        The learned parameters.
    sigma : sequence of 4 float
        Measurement sigma of E, N, psi, r.
    arrival_var : sequence of 6 float
        Initial variances of the state.
    process_noise : sequence of 6 float, optional
        Per-sample sigma of the process noise on (E, N, psi, u, v, r); None: none.
    p_init : sequence of float, optional
        Initial parameters (default: the set's default, a single hull).
    fixed_params : bool
        Keep the parameters at ``p_init``.
    integrator_steps : int
        RK4 steps per sample.
    N : int
        Samples at rest assumed before the first measurement (the prior of the NMHE's
        first window of N + 1 samples).
    param_arrival_var : sequence of float, optional
        Initial variances of the parameters (default: the set's ``arrival_var``).
    outlier_gate, heading_gate, yaw_rate_gate, resync_after
        As :class:`roboat.control.mhe.NMHE`.
    """

    arrival = "ekf"

    def __init__(self, hull: Hull = ROBOAT_HULL, Ts: float = 0.2,
                 learn: str | ParameterSet = "gains", sigma: Sequence[float] = PAPER_SIGMA,
                 arrival_var: Sequence[float] = PAPER_ARRIVAL_VAR,
                 process_noise: Sequence[float] | None = None,
                 p_init: Sequence[float] | None = None, fixed_params: bool = False,
                 integrator_steps: int = 1, param_arrival_var: Sequence[float] | None = None,
                 outlier_gate: float = 0.5, heading_gate: float = 0.7,
                 yaw_rate_gate: float = 0.5, resync_after: int = 5, N: int = 15,
                 **_nmhe_only: object):
        if not Ts > 0:
            raise ValueError(f"EKF Ts must be > 0 s (got {Ts!r})")
        self.pset = parameter_set(learn)
        self.hull, self.Ts, self.N = hull, float(Ts), int(N)
        npar = self.pset.n
        self.nz = nz = 6 + npar
        sig = np.asarray(sigma, dtype=float)
        if sig.shape != (_NY,) or np.any(sig <= 0):
            raise ValueError(f"EKF sigma must be 4 positive numbers for E, N, psi, r (got {sig})")
        self.w_meas = 1.0 / sig
        self._R = np.diag(sig ** 2)
        if param_arrival_var is None:  # the set's prior, narrowed for the model's parameters
            pvar = np.asarray(self.pset.arrival_var, float).copy()
            pvar[:self.pset.n_model] *= EKF_PARAM_PRIOR_SCALE
        else:
            pvar = np.asarray(param_arrival_var, float)
        if pvar.shape != (npar,) or np.any(~(pvar > 0)):
            raise ValueError(f"param_arrival_var must be {npar} numbers > 0 for {self.pset.names} (got {pvar})")
        self.initial_covariance = np.diag(np.concatenate([np.asarray(arrival_var, float), pvar]))
        self.p_init = np.asarray(self.pset.default if p_init is None else p_init, dtype=float)
        if self.p_init.shape != (npar,):
            raise ValueError(f"alpha0 must have {npar} entries (got {self.p_init})")
        self.lower, self.upper = np.asarray(self.pset.lower, float), np.asarray(self.pset.upper, float)
        self.fixed_params = bool(fixed_params)
        pn = np.zeros(6) if process_noise is None else np.asarray(process_noise, float)
        if pn.shape != (6,) or np.any(~np.isfinite(pn)) or np.any(pn < 0):
            raise ValueError(f"process_noise must be 6 finite sigmas >= 0 (got {process_noise!r})")
        self.process_noise = None if process_noise is None else pn
        self._Qx = np.diag(pn ** 2)
        self._walk_rel, self._walk_abs = self.pset.walk
        z = ca.SX.sym("z", nz)
        tau = ca.SX.sym("tau", 3)
        x, par = z[:6], z[6:]
        xn = rk4(lambda xx, uu: cvdm_rhs_sym(xx, uu, par, hull, self.pset), x, tau, self.Ts,
                 int(integrator_steps))
        zn = ca.vertcat(xn, par)
        self._F = ca.Function("ekf_F", [z, tau], [zn, ca.jacobian(zn, z)])
        h = ca.vertcat(*rules.measurement(z))
        self._H = np.asarray(ca.Function("ekf_H", [z], [ca.jacobian(h, z)])(np.zeros(nz)))
        self._init_gate(self.Ts, (outlier_gate, heading_gate, yaw_rate_gate), resync_after)
        self.z = np.zeros(nz)
        self.P = self.initial_covariance.copy()
        self._z_prev = np.zeros(nz)
        self._P_prev = self.P.copy()
        self._tau_prev = np.zeros(3)
        self.ok = True
        """An EKF has no QP that can fail."""
        self.filter_state = np.array([1.0, 0.0])
        """(unused, the probability of still water) as the NMHE's."""
        self.still_settings = np.zeros(len(rules.STILL_WATER_SETTINGS))
        self._still_W = np.eye(nz).ravel()
        self._still_w = [0.0] * _NY

    @property
    def x_hat(self) -> np.ndarray:
        """Current state estimate (6,)."""
        return self.z[:6].copy()

    @property
    def p_hat(self) -> np.ndarray:
        """Current parameter estimate."""
        return self.z[6:].copy()

    @property
    def parameter_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The learned parameters' bounds as applied now."""
        if self.fixed_params:
            return self.p_init.copy(), self.p_init.copy()
        return self.lower.copy(), self.upper.copy()

    def widen_upper_bounds(self, upper: Sequence[float]) -> None:
        """Raise the upper bounds of the first ``len(upper)`` parameters to at least ``upper``."""
        u = np.asarray(upper, dtype=float)
        self.upper[:u.size] = np.maximum(self.upper[:u.size], u)

    def shift_origin(self, delta: np.ndarray) -> None:
        """The body-frame origin (the CM) moved by ``delta`` (m): move the estimate with it."""
        c, s = np.cos(self.z[2]), np.sin(self.z[2])
        self.z[0] += c * delta[0] - s * delta[1]
        self.z[1] += s * delta[0] + c * delta[1]

    def _hold_fixed(self) -> None:
        if self.fixed_params:
            self.z[6:] = self.p_init
            self.P[6:, :] = 0.0
            self.P[:, 6:] = 0.0

    def initialize(self, y: np.ndarray, p: Sequence[float] | None = None,
                   nu: Sequence[float] | None = None,
                   parameter_variance: Sequence[float] | None = None) -> None:
        """Start from one measurement ``y = [E, N, psi, r]`` at rest (or moving with the
        body velocity ``nu = [u, v, r]`` when it is known), the parameters at ``p`` with
        the prior variance ``parameter_variance`` (default: the initial one)."""
        y = np.asarray(y, dtype=float)
        pp = self.p_init if p is None else np.asarray(p, float)
        vel = [0.0, 0.0, 0.0] if nu is None else [float(v) for v in nu]
        self.z = np.concatenate([[y[0], y[1], y[2], *vel], pp])
        self.P = self.initial_covariance.copy()
        if parameter_variance is not None:
            idx = np.arange(6, self.nz)
            self.P[idx, idx] = np.asarray(parameter_variance, dtype=float)
        self._hold_fixed()
        # the prior of the NMHE's first window: its N earlier samples at rest (tau = 0) with
        # the initial variances at the window start (the velocity variance decays with the
        # damping; without this the first estimates of the gains are erratic)
        z0 = self.z.copy()
        for _ in range(self.N):
            self._predict(np.zeros(3))
        self.z = z0  # (only the covariance is of the earlier samples; the state is y's)
        self.counters[[SAMPLES, REJECTED_RUN, MISSING_RUN]] = 0

    def feedback(self, y: np.ndarray, tau_measured: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Correct the prediction with ``y = [E, N, psi (wrapped), r]``; returns
        ``(x_hat, p_hat)``. ``tau_measured`` (the force actually applied over the last
        interval, when it differs from the one sent) re-predicts from the last estimate."""
        c = self.counters
        if tau_measured is not None and c[SAMPLES]:
            t_m = [float(v) for v in tau_measured[:3]]
            as_sent, usable = rules.applied_as_sent(self._tau_prev.tolist(), t_m, FLOAT)
            if usable and not as_sent:
                self.z, self.P = self._z_prev.copy(), self._P_prev.copy()
                self._predict(np.asarray(t_m))
                c[TAU_CORRECTIONS] += 1
        pred = rules.measurement(self.z.tolist())
        vals, ok, _ = self._gate(y, pred)
        idx = [i for i in range(_NY) if ok[i]]
        if self.still_settings[0]:  # the predicted covariance for the still-water test
            try:
                S = np.linalg.cholesky(self.P)
                self._still_W = np.tril(np.linalg.solve(S, np.eye(self.nz))).ravel()
            except np.linalg.LinAlgError:
                self._still_W = np.zeros(self.nz * self.nz)  # not positive definite: the test is off
            self._still_w = [float(self.w_meas[i]) if ok[i] else 0.0 for i in range(_NY)]
        if idx:
            H = self._H[idx]
            nu_ = np.asarray(vals)[idx] - np.asarray(pred)[idx]
            S = H @ self.P @ H.T + self._R[np.ix_(idx, idx)]
            K = np.linalg.solve(S, H @ self.P).T
            self.z = self.z + K @ nu_
            IKH = np.eye(self.nz) - K @ H
            self.P = IKH @ self.P @ IKH.T + K @ self._R[np.ix_(idx, idx)] @ K.T  # Joseph form
        np.clip(self.z[6:], self.lower, self.upper, out=self.z[6:])
        self._hold_fixed()
        c[SAMPLES] += 1
        return self.x_hat, self.p_hat

    def _predict(self, tau: np.ndarray) -> None:
        zn, A = self._F(self.z, tau)
        A = np.asarray(A)
        self.z = np.asarray(zn).ravel()
        Q = np.zeros((self.nz, self.nz))
        Q[:6, :6] = self._Qx
        p = self.z[6:]
        Q[6:, 6:] = np.diag(self._walk_abs ** 2 + (self._walk_rel * p) ** 2)
        self.P = A @ self.P @ A.T + Q
        self.P = 0.5 * (self.P + self.P.T)
        self._hold_fixed()

    def prepare(self, tau_applied: np.ndarray) -> None:
        """Predict one sample ahead with the force just sent."""
        self._z_prev, self._P_prev = self.z.copy(), self.P.copy()
        self._tau_prev = np.asarray(tau_applied, dtype=float).copy()
        self._predict(self._tau_prev)

    def set_still_water(self, odds: float | None) -> None:
        """As :meth:`roboat.control.mhe.NMHE.set_still_water` (with the filter's covariance)."""
        nz = self.nz
        if not odds or not self.pset.current or self.fixed_params:
            self.still_settings[:] = 0.0
            self.filter_state[1] = 0.0
            return
        if not (np.isfinite(odds) and odds > 0):
            raise ValueError(f"still_water must be prior odds > 0, or None (got {odds!r})")
        var = np.diag(self.initial_covariance)[nz - 2:]
        self.still_settings[:] = (1.0, float(np.log(odds) + 0.5 * np.sum(np.log(var))))

    def still_water_inputs(self) -> tuple[list[float], list[float], list[float], list[float], list[float]]:
        """``(W, w_used, settings, lo, hi)`` of :func:`~roboat.control.rules.still_water`
        for the newest sample (the predicted covariance before the last correction)."""
        big = [1e20] * 6
        return (self._still_W.tolist(), list(self._still_w), self.still_settings.tolist(),
                [-v for v in big] + self.lower.tolist(), big + self.upper.tolist())

    @property
    def arrival_covariance(self) -> np.ndarray:
        """The filter's covariance (the counterpart of the NMHE's arrival covariance)."""
        return self.P.copy()

    def set_parameters(self, p: Sequence[float]) -> None:
        """Continue from the parameter values ``p`` (as :meth:`roboat.control.mhe.NMHE.set_parameters`:
        the estimate's mean; the covariance is kept). Takes effect at once."""
        pp = np.asarray(p, dtype=float).reshape(-1)
        if pp.shape[0] != self.nz - 6 or not np.all(np.isfinite(pp)):
            raise ValueError(f"parameters must be {self.nz - 6} finite numbers (got {p!r})")
        lo, hi = self.parameter_bounds
        self.z[6:] = np.clip(pp, lo, hi)
        self._hold_fixed()

    def reset_parameter_prior(self, variance: Sequence[float] | None = None) -> None:
        """Forget what was learned about the parameters (the platform changed)."""
        var = np.diag(self.initial_covariance)[6:] if variance is None else np.asarray(variance, float)
        self.P[6:, :] = 0.0
        self.P[:, 6:] = 0.0
        self.P[6:, 6:] = np.diag(var)
        self._hold_fixed()
