"""LB-NMPC (Algorithm 1): NMHE -> NMPC -> coordination, on one RTI engine.

``step(t, y)`` is ``feedback(t, y)`` (measurement -> thruster command: the only work on
the latency path) followed by ``prepare()`` (shift and linearise both problems for the
next sample). The common case of a whole sample runs as one native call
(:mod:`roboat.control.native_sample`); every other case, and every sample on a machine
without a C compiler, runs here in Python. Both execute the same rules
(:mod:`roboat.control.rules`) and update the same state, so a sample can stop natively
and continue in Python.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Sequence

import numpy as np

from ..model.dynamics import ParameterSet
from ..model.platform import Platform
from ..model.reference import Reference
from ..ocp.build import KernelUnavailable
from . import rules
from .allocation import Allocator, reachable_tau_box
from .clock import STAMP_TOLERANCE, is_planned_sample
from .command import Command
from .fdi import ThrusterMonitor
from .mhe import NMHE, PAPER_SIGMA
from .native_sample import DONE, PY_ESTIMATE, PY_START, SAMPLE_COUNTERS, NativeSample
from .nmpc import NMPC, Weights
from .rules import FLOAT

__all__ = ["LBNMPC", "DEFAULT_STILL_WATER", "DEFAULT_PROCESS_NOISE", "LEGACY_PROCESS_NOISE", "PRESETS", "oracle_parameters"]

_HAVE_SENT, _FAILURES, _NATIVE, _PYTHON, _SATURATED = (SAMPLE_COUNTERS.index(n) for n in (
    "have_sent", "solver_failures", "native_samples", "python_samples", "saturated_run"))
_VBOUND = rules.GateSettings._fields.index("velocity_bound")
_PLANNED, _REGRID, _NEW_PLAN = range(3)
_UNPLANNED_WARN = 3  # consecutive samples off the plan's clock before saying so
_CLOCK_GAIN = 0.05   # how fast the plan's clock follows the mean stamp offset (per sample)


def _auto_tau_max(platform: Platform) -> np.ndarray:
    """The paper's |tau| <= 40 for one hull, scaled per axis by the platform's capacity."""
    one = Platform.from_shape("single", hull=platform.hull)
    _, hi1 = reachable_tau_box(one.B, -one.f_max, one.f_max)
    _, hip = reachable_tau_box(platform.B, -platform.f_max, platform.f_max)
    return 40.0 * hip / hi1


def _scaled_bounds(pset: ParameterSet, n_hulls: int) -> ParameterSet:
    """Widen alpha-type upper bounds for platforms beyond the paper's: max(10, 2 n)."""
    if pset.name not in ("alpha", "alpha_trans_yaw") or n_hulls <= 5:
        return pset
    from dataclasses import replace

    up = tuple(max(u, 2.0 * n_hulls) for u in pset.upper[: pset.n_model]) + pset.upper[pset.n_model:]
    return replace(pset, upper=up)


DEFAULT_PROCESS_NOISE = (0.0, 0.0, 0.0, 0.001, 0.001, 0.001)
"""Per-sample sigma of the NMHE's process noise on (E, N, psi, u, v, r). The default
model (``learn="gains"``) is exact for any platform of identical hulls, so this only
covers what no model has (integration error, waves, thruster lag): measured over the
paper's shapes, unseen platforms, currents, waves up to 3 N per hull, 0.2 s thruster lag
and quadratic drag, 0.001 beats 0.002, 0.005 and 0.01 everywhere (issue 13). The alpha
model, which cannot be exact, needs more (:data:`LEGACY_PROCESS_NOISE`)."""
LEGACY_PROCESS_NOISE = (0.0, 0.0, 0.0, 0.02, 0.02, 0.02)
"""The process noise of the earlier one-alpha default (lets a model that one alpha
cannot make exact fit the data without biasing the state estimate)."""
DEFAULT_MHE_HORIZON = 10
"""The default NMHE window (intervals) with the carried-forward arrival cost (measured, 4
paper shapes + 10 unseen cases + 6 currents x 3 seeds: 10 vs 15 changes the mean error by
+1..3 %, the L3 recovery after an unlatch 6.0 -> 2.0 s)."""
DEFAULT_LEARN = "gains"
"""The default learned parameter set (exact for platforms of identical hulls)."""
DEFAULT_STILL_WATER = 0.3
"""Prior odds of still water against a current (:func:`roboat.control.rules.still_water`)."""
CURRENT_ARRIVAL_VAR = 2.5e-3
"""Initial variance of the learned current ((m/s)^2, sigma 0.05 m/s) with the propagated
arrival cost."""

PRESETS: dict[str, dict[str, object]] = {
    "default": {},
    "paper": {"learn": "alpha", "weights": "paper", "input_reference": "zero",
              "process_noise": None, "arrival": "fixed", "estimate_current": False,
              "mhe_horizon": None},
    "legacy": {"learn": "alpha", "weights": "tuned", "process_noise": LEGACY_PROCESS_NOISE,
               "arrival": "fixed", "estimate_current": False, "mhe_horizon": None},
}
"""Named configurations of :class:`LBNMPC` (:meth:`LBNMPC.preset`). ``default``: the
defaults. ``paper``: the formulation of Kayacan et al. as printed: one alpha, weights
(26), tau_ref = 0, the exact-model NMHE with the fixed arrival cost (eq. 22), no current.
``legacy``: the earlier default (one alpha, ``tuned`` weights, process noise 0.02,
fixed arrival cost)."""


def oracle_parameters(platform: Platform, learn: "str | ParameterSet" = DEFAULT_LEARN,
                      current: Sequence[float] | None = None) -> np.ndarray:
    """The truth plant's values of the learned parameters of ``platform`` (the oracle):
    for ``gains`` ``[1/k, 1/k_yaw_inertia, k_yaw_damping/k_yaw_inertia]``, for
    ``mass_damping`` ``[k, k_yaw_inertia, k_yaw_damping]`` with ``k = M_p11/m11`` (the hull
    count), ``k_yaw_inertia = M_p33/m33``, ``k_yaw_damping = D_p33/zeta_r``; followed by
    ``current`` ``[E, N]`` when given. The alpha sets cannot represent a platform exactly
    and have no such values (ValueError)."""
    from ..model.dynamics import parameter_set

    pset = parameter_set(learn)
    M, D, h = platform.mass_matrix, platform.damping_matrix, platform.hull
    k, kmy, kdy = M[0, 0] / h.m11, M[2, 2] / h.m33, D[2, 2] / h.zeta_r
    if pset.name == "gains":
        p = [1.0 / k, 1.0 / kmy, kdy / kmy]
    elif pset.name == "mass_damping":
        p = [k, kmy, kdy]
    else:
        raise ValueError(f"learn={pset.name!r} cannot represent a platform exactly: no oracle values "
                         "(use 'gains' or 'mass_damping')")
    if current is not None:
        p += [float(current[0]), float(current[1])]
    return np.asarray(p, dtype=float)


def _as_time(t: object) -> float:
    """A sample's time stamp as a finite float (else a clear error)."""
    if type(t) is float and math.isfinite(t):
        return t
    if isinstance(t, (bool, np.bool_)) or not isinstance(t, (int, float, np.integer, np.floating)) \
            or not math.isfinite(float(t)):
        raise ValueError(f"the sample time t must be a finite number of seconds (got {t!r:.40})")
    return float(t)


def _as_measurement(y: object) -> np.ndarray:
    """``y`` as a float vector of one of the two measurement forms (else a clear error)."""
    if type(y) is np.ndarray and y.dtype == np.float64 and y.ndim == 1 and y.shape[0] in (4, 7):
        return y
    try:
        arr = np.asarray(y, dtype=float)
    except (TypeError, ValueError):
        raise ValueError("measurement y must be numbers: [E, N, psi, r] or "
                         f"[E, N, psi, r, tau_u, tau_v, tau_r] (got {y!r:.80})") from None
    if arr.ndim != 1 or arr.shape[0] not in (4, 7):
        raise ValueError("measurement y must have 4 entries [E, N, psi, r] (no thrust echo: the "
                         "estimator uses the commanded tau) or 7 [E, N, psi, r, tau_u, tau_v, "
                         f"tau_r] (with the tau applied over the last sample); got shape {arr.shape}")
    return arr


class LBNMPC:
    """Learning-based NMPC of a latched platform.

    One controller is driven from one thread at a time: its native sample runs outside
    the GIL on buffers that :meth:`set_platform` and :meth:`fail_thruster` replace.

    Parameters
    ----------
    platform : Platform
        The platform (``B`` and thruster limits for coordination; the model sees only
        the single hull and the learned parameters).
    reference : Reference
        Time-parametrised path.
    dt : float
        Sample time (s), 0.2 in the paper.
    horizon : int
        N for both estimator and controller (15).
    learn : str
        Learned parameter set: ``"gains"`` (default: the translational and yaw input gains
        and the yaw damping ratio, exact for any platform of identical hulls and linear in
        the data), ``"mass_damping"`` (the same model by the hull-count factor and the yaw
        inertia and damping factors), ``"alpha"`` (the paper: A = diag(1/a, 1/a, 1/a^2)) or
        ``"alpha_trans_yaw"`` (one alpha for translation, one for yaw).
        ``Command.alpha`` holds the learned values in the order of :attr:`param_names`
        (with ``estimate_current`` the last two are the current's E and N components).
    alpha0 : float or sequence
        Initial parameter values (a single hull: 1).
    freeze_alpha : bool
        Keep the parameters at ``alpha0`` (the no-learning comparison).
    weights : str or Weights
        NMPC weights preset (``"default"``, ``"tuned"``, ``"paper"``) or explicit.
    input_reference : {"hold", "zero"}
        NMPC input reference (``"zero"`` is the paper's literal cost).
    sigma : sequence of 4 float
        NMHE measurement sigma (E, N, psi, r).
    process_noise : sequence of 6 float, "default" or None
        NMHE process-noise sigma per sample of (E, N, psi, u, v, r). ``"default"`` is
        :data:`DEFAULT_PROCESS_NOISE`; ``None`` is the paper's exact-model NMHE.
    tau_max : float, sequence of 3, or "auto"
        NMPC bound on |tau_i|. ``"auto"`` (default) scales the paper's 40 N / 40 N m for one
        hull by the platform's thrust capacity per axis (the reachable box of ``B`` over the
        thruster limits), so a single hull gets exactly 40 and a 16-hull platform can hold
        its speed; ``roboat paper`` passes 40 as the paper did.
    area, speed_limits : optional
        Soft state bounds of the NMPC (operating area X, speed set V); their QP is solved
        by DAQP, so samples with them run in Python (not natively).
    integrator_steps : int
        RK4 steps per sample interval in both models.
    alpha_arrival_var : float or sequence, optional
        NMHE arrival variance of the learned parameters (paper: 0.25); with the propagated
        arrival cost the initial variance (default: the parameter set's).
    mhe_horizon : int, "default" or None
        NMHE window length (intervals). ``"default"``: :data:`DEFAULT_MHE_HORIZON` (10 with
        the propagated arrival cost, which carries the older samples); None: ``horizon``
        (the paper; the ``paper`` and ``legacy`` presets).
    param_filter : float
        Time constant (s) of a first-order filter on the learned parameters before they
        reach the NMPC (0: none, the paper). The NMHE's own estimate is not changed. A
        filter runs every sample's feedback in Python (not natively).
    detect_failures : bool
        Watch the applied force in the input stream for a thruster that gives nothing
        (:mod:`roboat.control.fdi`) and allocate around it once found.
    estimate_current : bool
        Learn the water current [E, N] with the model parameters (offset-free tracking
        in a current; default); the NMPC predicts with it.
    current_arrival_var : float, optional
        NMHE arrival variance of the current ((m/s)^2): with the propagated arrival cost
        the initial one (default :data:`CURRENT_ARRIVAL_VAR`), with the fixed one the
        per-sample one (default 1e-4), how fast the estimate follows a change.
    current_walk : float, optional
        Per-sample random walk of the current (m/s) of the propagated arrival cost
        (default :data:`roboat.model.dynamics.CURRENT_WALK`).
    arrival : {"propagated", "fixed"}
        The NMHE's arrival cost (:class:`roboat.control.mhe.NMHE`): carried forward by the
        filtering update with a random walk on the parameters (default), or the paper's
        fixed weight (eq. 22).
    still_water : float or None
        Prior odds of still water (the current exactly zero) against a current, weighed
        each sample by the still-water test (:func:`roboat.control.rules.still_water`): the
        estimate the NMPC gets is the estimator's, conditioned on no current, with the
        probability of still water (the estimator itself keeps learning the current).
        Default :data:`DEFAULT_STILL_WATER`; None: off. Only with ``estimate_current``.
    estimator : {"nmhe", "ekf"}
        The state and parameter estimator: the NMHE (default) or its classical peer, an
        extended Kalman filter with the parameters as augmented states and the same noise
        model (:class:`roboat.control.ekf.EKF`; it runs in Python: no native sample).
    compiled : bool
        Native preparation kernels (generated C, compiled once and cached); False uses
        the CasADi virtual machine (same results, slower).
    native_sample : bool
        With ``compiled``: run the common case of a whole sample (feedback and
        preparation) as one native call each (:mod:`roboat.control.native_sample`); every other
        case, and ``False``, runs the same steps in Python (the same results to rounding,
        ~1e-14).
    """

    def __init__(self, platform: Platform, reference: Reference, *, dt: float = 0.2,
                 horizon: int = 15, learn: "str | ParameterSet" = DEFAULT_LEARN,
                 alpha0: float | Sequence[float] | None = None, freeze_alpha: bool = False,
                 weights: str | Weights = "default", input_reference: str = "hold",
                 sigma: Sequence[float] = PAPER_SIGMA,
                 process_noise: Sequence[float] | None | str = "default",
                 tau_max: float | Sequence[float] | str = "auto",
                 area: Sequence[float] | None = None,
                 speed_limits: Sequence[float] | None = None, integrator_steps: int = 1,
                 alpha_arrival_var: Sequence[float] | float | None = None,
                 compiled: bool = True, mhe_horizon: "int | str | None" = "default",
                 estimate_current: bool = True, current_arrival_var: float | None = None,
                 detect_failures: bool = True, param_filter: float = 0.0,
                 native_sample: bool = True, arrival: str = "propagated",
                 current_walk: float | None = None, estimator: str = "nmhe",
                 still_water: float | None | str = "default"):
        if not isinstance(platform, Platform):
            raise TypeError(f"platform must be a roboat Platform (got {type(platform).__name__})")
        if not hasattr(reference, "sample"):
            raise TypeError(f"reference must be a roboat Reference (got {type(reference).__name__})")
        if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not math.isfinite(dt) or dt <= 0:
            raise ValueError(f"dt must be a number of seconds > 0 (got {dt!r})")
        if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or horizon < 1:
            raise ValueError(f"horizon must be an integer >= 1 (got {horizon!r})")
        for name, flag in (("freeze_alpha", freeze_alpha), ("compiled", compiled),
                           ("estimate_current", estimate_current),
                           ("detect_failures", detect_failures), ("native_sample", native_sample)):
            if not isinstance(flag, (bool, np.bool_)):
                raise ValueError(f"{name} must be True or False (got {flag!r})")
        if (isinstance(integrator_steps, bool) or not isinstance(integrator_steps, (int, np.integer))
                or integrator_steps < 1):
            raise ValueError(f"integrator_steps must be an integer >= 1 (got {integrator_steps!r})")
        if isinstance(still_water, str):
            if still_water != "default":
                raise ValueError(f"still_water must be 'default', None or prior odds > 0 (got {still_water!r})")
            still_water = DEFAULT_STILL_WATER
        if still_water is not None and (isinstance(still_water, bool) or not isinstance(still_water, (int, float))
                                        or not math.isfinite(still_water) or still_water <= 0):
            raise ValueError(f"still_water must be prior odds > 0 (a number), or None (got {still_water!r})")
        if estimator not in ("nmhe", "ekf"):
            raise ValueError(f"estimator must be 'nmhe' or 'ekf' (got {estimator!r})")
        if arrival not in ("propagated", "fixed"):
            raise ValueError(f"arrival must be 'propagated' or 'fixed' (got {arrival!r})")
        if current_arrival_var is None:
            current_arrival_var = CURRENT_ARRIVAL_VAR if arrival == "propagated" else 1e-4
        if not (isinstance(current_arrival_var, (int, float)) and not isinstance(current_arrival_var, bool)
                and math.isfinite(current_arrival_var) and current_arrival_var > 0):
            raise ValueError(f"current_arrival_var must be a number > 0 ((m/s)^2) "
                             f"(got {current_arrival_var!r})")
        if current_walk is not None and (isinstance(current_walk, bool) or not isinstance(current_walk, (int, float))
                                         or not math.isfinite(current_walk) or current_walk < 0):
            raise ValueError(f"current_walk must be a number >= 0 (m/s per sample) (got {current_walk!r})")
        self.platform = platform
        self._reference = reference
        self.dt = float(dt)
        if isinstance(process_noise, str):
            if process_noise != "default":
                raise ValueError(f"process_noise must be 'default', None or 6 sigmas (got {process_noise!r})")
            process_noise = DEFAULT_PROCESS_NOISE
        from ..model.dynamics import parameter_set

        pset = _scaled_bounds(parameter_set(learn), platform.n_hulls)
        self._tau_auto = isinstance(tau_max, str)
        if isinstance(tau_max, str):
            if tau_max != "auto":
                raise ValueError(f"tau_max must be 'auto', a number or 3 numbers (got {tau_max!r})")
            tau_max = _auto_tau_max(platform)
        else:
            try:
                tm = np.asarray(tau_max, dtype=float)
            except (TypeError, ValueError):
                tm = np.zeros(0)
            if tm.shape not in ((), (3,)):
                raise ValueError(f"tau_max must be 'auto', a number or 3 numbers (got {tau_max!r})")
        arrival_var = None
        if alpha_arrival_var is not None:
            try:
                arrival_var = np.atleast_1d(np.asarray(alpha_arrival_var, dtype=float)).ravel()
            except (TypeError, ValueError):
                arrival_var = np.zeros(0)
            if arrival_var.size == 1:
                arrival_var = np.full(pset.n_model, arrival_var[0])
            if (arrival_var.size != pset.n_model or not np.all(arrival_var > 0)
                    or not np.all(np.isfinite(arrival_var))):
                raise ValueError(f"alpha_arrival_var must be a number or {pset.n_model} numbers > 0 "
                                 f"for {', '.join(pset.names[:pset.n_model])} (got {alpha_arrival_var!r})")
            if estimate_current:
                arrival_var = np.concatenate([arrival_var, [current_arrival_var, current_arrival_var]])
        if estimate_current:
            from ..model.dynamics import CURRENT_WALK

            pset = pset.with_current(arrival_var=current_arrival_var,
                                     walk=CURRENT_WALK if current_walk is None else float(current_walk))
        learn = pset  # type: ignore[assignment]
        p_init = None if alpha0 is None else np.atleast_1d(np.asarray(alpha0, dtype=float))
        if p_init is not None and estimate_current and p_init.size == pset.n_model:
            p_init = np.concatenate([p_init, [0.0, 0.0]])
        self.estimator = estimator
        if isinstance(mhe_horizon, str):
            if mhe_horizon != "default":
                raise ValueError(f"mhe_horizon must be 'default', None or an integer >= 1 (got {mhe_horizon!r})")
            mhe_horizon = DEFAULT_MHE_HORIZON if arrival == "propagated" else None
        if estimator == "ekf":
            from .ekf import EKF

            self.mhe = EKF(platform.hull, N=horizon if mhe_horizon is None else mhe_horizon, Ts=dt,
                           learn=learn, sigma=sigma, process_noise=process_noise, p_init=p_init,
                           fixed_params=freeze_alpha, integrator_steps=integrator_steps,
                           param_arrival_var=arrival_var)
        else:
            self.mhe = NMHE(platform.hull, N=horizon if mhe_horizon is None else mhe_horizon, Ts=dt,
                            learn=learn, sigma=sigma, process_noise=process_noise, p_init=p_init,
                            fixed_params=freeze_alpha, integrator_steps=integrator_steps,
                            param_arrival_var=arrival_var, compiled=compiled, arrival=arrival)
        self.mhe.set_still_water(still_water if estimate_current else None)
        self.mpc = NMPC(platform.hull, N=horizon, Ts=dt, learn=learn, weights=weights,
                        input_reference=input_reference, tau_max=tau_max, area=area,
                        speed_limits=speed_limits, integrator_steps=integrator_steps,
                        compiled=compiled)
        self._allocator = Allocator(platform.B, -platform.f_max, platform.f_max)
        self.detect_failures = bool(detect_failures)
        if not (math.isfinite(param_filter) and param_filter >= 0):
            raise ValueError(f"param_filter must be a time constant >= 0 s (got {param_filter!r})")
        self._filt_gain = 1.0 if param_filter == 0 else 1.0 - math.exp(-self.dt / param_filter)
        self._p_ctrl: np.ndarray | None = None
        self._monitor = ThrusterMonitor(platform.B)
        self._f_prev: np.ndarray | None = None
        self.detected_failures: list[int] = []
        """Thrusters (indices over the platform at the time) found failed by the monitor."""
        self._failed_names: set[str] = set()
        self.fault_log: list[dict] = []
        """One entry per thruster found failed: sample time ``t``, ``thruster`` index and its
        stable ``name`` (``h<id>_f<k>``)."""
        self.param_names = self.mhe.pset.names
        self._param_var0 = np.diag(self.mhe.initial_covariance)[6:].copy()
        self.mpc_restarts = 0
        """Cold restarts of the NMPC by the saturation watchdog
        (:data:`~roboat.control.rules.SATURATED_RESTART`)."""
        self.counters = np.zeros(len(SAMPLE_COUNTERS), dtype=np.int64)
        """This controller's counters (:data:`~roboat.control.native_sample.SAMPLE_COUNTERS`:
        a command was sent, solver failures, samples done natively, samples done in Python),
        the one place both executions of a sample update them."""
        self._tau_sent = np.zeros(3)  # the generalised force the last command achieved
        self._started = False
        # the plan's clock: sample k is at anchor + k dt (no drift over long runs)
        self._anchor = 0.0
        self._k = 0             # the next planned sample
        self._k_fed = 0         # the last sample fed back
        self._advance = False   # whether that sample was the planned one
        self._skipped = 0       # samples skipped before this one (on the plan's clock)
        self._restart_params: np.ndarray | None = None  # learned parameters kept over a restart
        self._restart_velocity: list[float] | None = None  # the velocity to restart with
        self._restart_param_var: np.ndarray | None = None  # and the parameters' variance
        self._prepared_next = False  # prepare() done since the last feedback
        self._reference_changed = False
        self._unplanned_run = 0
        self._warned_unplanned = False
        self._ref_cache: tuple[float, np.ndarray] | None = None
        self.last: Command | None = None
        self._prep_times = (0.0, 0.0, 0.0)  # mhe, nmpc, whole preparation before this sample
        self._fast: NativeSample | None = None
        if compiled and native_sample and estimator == "nmhe":
            ms, cs = self.mhe.solver, self.mpc.solver
            if hasattr(ms, "kernel") and hasattr(cs, "kernel") and not self.mpc.soft_bounds:
                try:
                    m = self.mhe
                    self._fast = NativeSample(
                        ms.kernel, cs.kernel, settings=m.settings_array, w_meas=m.w_meas,
                        gate_counters=m.counters, filter_state=m.filter_state, walk=m.walk_array,
                        walk_settings=m.walk_settings, arrival=m.arrival == "propagated",
                        newest_W=m.newest_W, still_settings=m.still_settings, carry=m.carry_function(),
                        q_run=self.mpc.q_run, p_model=self.mpc.p_model, tau_sent=self._tau_sent,
                        counters=self.counters, allocator=self._allocator)
                except KernelUnavailable as exc:  # the kernels stay native; the sample runs in Python
                    warnings.warn(f"roboat: the native LB-NMPC sample is unavailable ({exc}); samples "
                                  "run in Python on the compiled kernels (slower, same results)",
                                  RuntimeWarning, stacklevel=2)


    @classmethod
    def preset(cls, name: str, platform: Platform, reference: Reference, **overrides: object) -> "LBNMPC":
        """An LB-NMPC of a named configuration (:data:`PRESETS`: ``default``, ``paper``,
        ``legacy``), with ``overrides`` on top."""
        if name not in PRESETS:
            raise ValueError(f"preset must be one of {', '.join(PRESETS)} (got {name!r})")
        return cls(platform, reference, **{**PRESETS[name], **overrides})  # type: ignore[arg-type]

    # ------------------------------------------------------------------ state
    @property
    def reference(self) -> Reference:
        """The path being tracked (a new one takes effect at the next preparation)."""
        return self._reference

    @reference.setter
    def reference(self, ref: Reference) -> None:
        if not hasattr(ref, "sample"):
            raise TypeError(f"reference must be a roboat Reference (got {type(ref).__name__})")
        self._reference = ref
        self._ref_cache = None
        self._reference_changed = True

    @property
    def allocator(self) -> Allocator:
        """Thrust allocation over the platform's working thrusters."""
        return self._allocator

    @allocator.setter
    def allocator(self, alloc: Allocator) -> None:
        self._allocator = alloc
        if self._fast is not None:
            self._fast.set_allocator(alloc)

    @property
    def solver_failures(self) -> int:
        """Samples in which a QP failed or a command was not finite."""
        return int(self.counters[_FAILURES])

    @property
    def dropped_measurements(self) -> int:
        """Samples whose pose measurement was missing or rejected."""
        return self.mhe.dropped_measurements

    @property
    def rejected_measurements(self) -> int:
        """Measurements rejected as implausible by the NMHE's gates."""
        return self.mhe.rejected_measurements

    @property
    def tau_max(self) -> np.ndarray:
        """The NMPC's bound on |tau| per axis (N, N, N m): it follows the platform with
        ``tau_max="auto"``."""
        return np.array(self.mpc.tau_max, dtype=float)

    @property
    def param_bounds(self) -> dict[str, tuple[float, float]]:
        """The bounds of each learned parameter (as the estimator applies them now: the
        alpha-type upper bounds widen with the platform)."""
        lo, hi = self.mhe.parameter_bounds
        return {n: (float(a), float(b)) for n, a, b in zip(self.param_names, lo, hi)}

    @property
    def native(self) -> bool:
        """Whether the common case of a sample runs as one native call."""
        return self._fast is not None

    @property
    def sample_counts(self) -> dict[str, int]:
        """How many samples ran their feedback natively and how many in Python."""
        return {"native": int(self.counters[_NATIVE]), "python": int(self.counters[_PYTHON])}

    # ------------------------------------------------------------------ reconfiguration
    def set_platform(self, platform: Platform, parameters: Sequence[float] | None = None) -> None:
        """The platform changed (a hull latched or unlatched): new ``B`` and thruster
        limits for coordination. The model is not told the new alpha: the NMHE learns it,
        from ``parameters`` if given (e.g. the values before a change that was noticed only
        later: the estimator has been fitting the wrong platform since)."""
        delta = platform.cm - self.platform.cm  # the CM moves in the body frame
        self.platform = platform
        self.allocator = Allocator(platform.B, -platform.f_max, platform.f_max)
        if self._tau_auto:  # the thrust the NMPC may plan follows the platform's capacity
            tm = _auto_tau_max(platform)
            self.mpc.tau_max = tm
            self.mpc.solver.lbu, self.mpc.solver.ubu = -tm, tm
        pset = _scaled_bounds(self.mhe.pset, platform.n_hulls)  # and so does alpha's upper bound
        self.mhe.widen_upper_bounds(pset.upper[:pset.n_model])
        self._monitor = ThrusterMonitor(platform.B)
        self._f_prev = None
        self.counters[_HAVE_SENT] = 0
        names = platform.thruster_names  # a failed thruster stays failed on the new platform
        for name in sorted(self._failed_names & set(names)):
            self.allocator = self.allocator.without_thruster(names.index(name))
        if self._started and np.any(delta != 0.0):
            # the estimator's window and the plan describe the old CM: move them with it
            self.mhe.shift_origin(delta)
            self.mpc.shift_origin(delta)
        if self._started and not self.mhe.fixed_params and self.mhe.arrival != "fixed":
            # what was learned is about the old platform: the parameters' (and the current's,
            # whose evidence is shared with the old model) variance returns to at least the
            # initial one (the carried-forward arrival cost would hold the old values;
            # measured, L3 unlatching a hull at 30 s: recovery 6.6 -> 5.0 s)
            var = np.diag(self.mhe.arrival_covariance)[6:].copy()
            self.mhe.reset_parameter_prior(np.maximum(var, self._param_var0))
            if parameters is not None:  # (after the reset: its covariance is of the old values)
                self.mhe.set_parameters(parameters)
        elif parameters is not None and not self._started and not self.mhe.fixed_params:
            p = np.asarray(parameters, dtype=float).reshape(-1)  # the start begins from them
            if p.shape[0] != len(self.param_names) or not np.all(np.isfinite(p)):
                raise ValueError(f"parameters must be {len(self.param_names)} finite numbers for "
                                 f"{self.param_names} (got {parameters!r})")
            lo, hi = self.mhe.parameter_bounds
            self._restart_params = np.clip(p, lo, hi)

    def fail_thruster(self, index: int) -> None:
        """Thruster ``index`` (0-based over the platform) is known to have failed: it is
        removed from allocation and the others take its share (also after a later
        reconfiguration, while its hull is part of the platform)."""
        self.allocator = self.allocator.without_thruster(index)
        self._failed_names.add(self.platform.thruster_names[index])

    # ------------------------------------------------------------------ phases
    def step(self, t: float, y: np.ndarray) -> Command:
        """:meth:`feedback` then :meth:`prepare` (one controller sample).

        The command's ``timing`` then holds this sample's feedback and the preparation
        that followed it (``total`` = the whole sample's compute). Used separately,
        :meth:`feedback` reports the preparation done before it.
        """
        t0 = time.perf_counter()
        t, y = _as_time(t), _as_measurement(y)
        fast = self._fast
        kind, ts = self._classify(t)
        if fast is not None and kind == _PLANNED and self._filt_gain == 1.0 and not self._reference_changed:
            # the common case as one native call: feedback and the preparation after it
            fast.xref_last[:] = self._ref_end(self._plan_time(self._k + 1 + self.mpc.N))
            stage = fast.step(y)
            if stage == DONE:
                return self._native_step_command(ts, t0)
            cmd = self._feedback_from(stage, ts, y, t0)
        else:
            cmd = self._feedback(kind, ts, y, t0)
        self.prepare()
        m_pr, c_pr, pr = self._prep_times
        tm = cmd.timing
        tm["mhe_prepare"], tm["nmpc_prepare"], tm["prepare"] = m_pr, c_pr, pr
        tm["mhe"], tm["nmpc"] = tm["mhe_feedback"] + m_pr, tm["nmpc_feedback"] + c_pr
        tm["total"] = time.perf_counter() - t0
        return cmd

    def feedback(self, t: float, y: np.ndarray) -> Command:
        """Measurement -> thruster forces (the latency path).

        Parameters
        ----------
        t : float
            The measurement's time stamp (s), on the reference's time axis. A stamp within
            :data:`~roboat.control.clock.STAMP_TOLERANCE` ``* dt`` of the planned sample
            time is that sample (the estimator treats the offset as noise, and the plan's
            clock follows the mean offset slowly); a stamp on the plan's clock a whole number
            of samples later (samples were skipped) re-plans the horizon there; anything
            else (the first sample, a clock that jumped) starts a new plan at ``t``.
        y : array_like
            ``[E, N, psi, r]`` (no thrust echo: the estimator uses the commanded tau) or
            ``[E, N, psi, r, tau_u, tau_v, tau_r]`` with the generalised force applied over
            the previous sample (eq. 10c; a difference from the commanded one is a fault
            the estimator and the thruster monitor use). Heading wrapped or not; a missing
            channel is NaN (the estimator predicts through it: see
            :attr:`dropped_measurements`, :attr:`rejected_measurements`).
        """
        t0 = time.perf_counter()
        t, y = _as_time(t), _as_measurement(y)
        kind, ts = self._classify(t)
        return self._feedback(kind, ts, y, t0)

    def _feedback(self, kind: int, ts: float, y: np.ndarray, t0: float) -> Command:
        fast = self._fast
        if kind == _PLANNED and fast is not None and self._filt_gain == 1.0:
            stage = fast.feedback(y)
            if stage == DONE:
                return self._native_command(ts, t0)
            return self._feedback_from(stage, ts, y, t0)
        if kind == _REGRID:
            self._replan(ts)
        # the first sample (it starts the plan at ts), skipped samples or a new plan
        return self._feedback_from(PY_START, ts, y, t0, planned=kind == _PLANNED or not self._started)

    def _replan(self, ts: float) -> None:
        """A sample that is not the planned one: the estimator predicts through the samples
        that were skipped (the last command held), and the NMPC's horizon is moved to
        ``ts`` before its feedback."""
        for _ in range(min(self._skipped, self.mhe.N)):
            self.mhe.feedback(np.full(4, np.nan))
            self.mhe.prepare(self._tau_sent)
        self._skipped = 0
        self.mpc.set_reference(self.reference.sample(ts, self.mpc.N, self.dt),
                               psi_now=float(self.mpc.solver.x[0, 2]))
        self.mpc.solver.prepare()

    def _classify(self, t: float) -> tuple[int, float]:
        """Which sample a stamp ``t`` is, and the time the sample is computed for.

        ``_PLANNED``: within the tolerance of the planned sample (the plan's clock follows
        the stamps' mean offset slowly); ``_REGRID``: the planned sample stamped beyond
        the tolerance, or a later one on the same clock (samples were skipped): the horizon
        is re-planned at the stamp and the clock kept; ``_NEW_PLAN``: the first sample, a
        stamp before the plan or after more than a window of missing samples (the
        estimator and the plan restart from this measurement, the learned parameters
        kept)."""
        if not self._started:
            self._anchor, self._k, self._skipped = t, 0, 0
            return _NEW_PLAN, t
        dt = self.dt
        j = round((t - self._anchor) / dt)
        off = t - self._plan_time(j)
        # the plan's clock follows the stamps' mean offset (a running mean at first): 0 for
        # exact stamps
        gain = max(_CLOCK_GAIN, 1.0 / (self._k + 2))
        if j == self._k and is_planned_sample(t, self._plan_time(j), dt):
            self._unplanned_run = 0
            self._anchor += gain * off
            return _PLANNED, self._plan_time(j)
        self._unplanned_run += 1
        if self._unplanned_run >= _UNPLANNED_WARN and not self._warned_unplanned:
            self._warned_unplanned = True
            warnings.warn(f"LBNMPC: {self._unplanned_run} samples in a row were not on the plan's "
                          f"clock (dt = {self.dt:g} s, within {STAMP_TOLERANCE:g} dt); each re-plans in "
                          "Python (slower). Call step/feedback once per dt with the measurement's time "
                          "stamp in seconds.", RuntimeWarning, stacklevel=4)
        if self._k <= j <= self._k + self.mhe.N:
            self._skipped, self._k = j - self._k, j
            self._anchor += gain * off
            return _REGRID, t
        self._restart_params = self.mhe.p_hat  # a restart that keeps what was learned
        self._started = False
        self._anchor, self._k, self._skipped = t, 0, 0
        return _NEW_PLAN, t

    def reset(self, keep_learned: bool = True, velocity: Sequence[float] | None = None,
              parameter_variance: Sequence[float] | None = None) -> None:
        """Forget the estimator's window and the plan: the next sample starts afresh from
        its measurement (after an interruption of the data, say), with the learned
        parameters kept (or ``alpha0`` with ``keep_learned=False``), at rest or moving
        with the body ``velocity`` [u, v, r] when it is known, and with the parameters'
        prior ``parameter_variance`` (one per parameter, > 0; default: the initial one)
        when more is known about them (values a known layout implies, say)."""
        if velocity is not None:
            nu = np.asarray(velocity, dtype=float).reshape(-1)
            if nu.shape[0] != 3 or not np.all(np.isfinite(nu)):
                raise ValueError(f"velocity must be 3 finite numbers [u, v, r] (got {velocity!r})")
        self._restart_velocity = None if velocity is None else [float(v) for v in velocity]
        if parameter_variance is not None:
            pv = np.asarray(parameter_variance, dtype=float).reshape(-1)
            if pv.shape[0] != len(self.param_names) or not np.all(np.isfinite(pv)) or np.any(pv <= 0):
                raise ValueError(f"parameter_variance must be {len(self.param_names)} finite numbers > 0 "
                                 f"for {self.param_names} (got {parameter_variance!r})")
            self._restart_param_var = pv
        else:
            self._restart_param_var = None
        if self._started and keep_learned:
            self._restart_params = self.mhe.p_hat
        self._started = False
        self.counters[_HAVE_SENT] = 0
        self._f_prev = None

    def _feedback_from(self, stage: int, ts: float, y: np.ndarray, t0: float,
                       planned: bool = True) -> Command:
        """The feedback phase in Python, from where the native sample stopped (``ts``: the
        sample's time on the plan's clock; ``planned``: it is the sample the preparation
        was made for, so the next preparation advances the plan by one step)."""
        fast = self._fast
        self.counters[_PYTHON] += 1
        if stage == PY_START:
            x_hat, p_hat = self._estimate(ts, y)
            t1 = time.perf_counter()
            t_mhe = t1 - t0
        else:
            z = fast.z_hat  # type: ignore[union-attr]
            x_hat, p_hat = z[:6].copy(), z[6:].copy()
            t_mhe, t1 = float(fast.times[0]), time.perf_counter()  # type: ignore[union-attr]
        if stage <= PY_ESTIMATE:
            if not all(map(math.isfinite, x_hat.tolist() + p_hat.tolist())):
                x_hat, p_hat = self._recover_estimator(y)
            x_hat, p_hat = self._still_water(x_hat, p_hat)
            x_hat = np.array(rules.clip_velocity(x_hat.tolist(), float(self.mhe.settings_array[_VBOUND]), FLOAT))
            tau = self._control(x_hat, p_hat)
            t2 = time.perf_counter()
            t_mpc = t2 - t1
        else:  # the native feedback ran the controller
            tau = fast.tau.copy()  # type: ignore[union-attr]
            t_mpc, t2 = float(fast.times[1]), time.perf_counter()  # type: ignore[union-attr]
        restarted = not (math.isfinite(tau[0]) and math.isfinite(tau[1]) and math.isfinite(tau[2]))
        if restarted:
            self.counters[_FAILURES] += 1
            tau = np.zeros(3)
            self._restart_mpc(ts, x_hat, p_hat)
        res = self.allocator.allocate(tau)
        self._tau_sent[:] = res.tau
        self.counters[_HAVE_SENT] = 1
        self._f_prev = res.forces
        t3 = time.perf_counter()
        self._k_fed, self._advance = self._k, planned and not restarted
        self._prepared_next = False
        return self._command(res.forces, tau, p_hat, x_hat, res.saturated,
                             (t_mhe, t_mpc, t3 - t2), t0, time.perf_counter())

    def _command(self, forces: np.ndarray, tau: np.ndarray, p_hat: np.ndarray, x_hat: np.ndarray,
                 saturated: bool, fb: tuple[float, float, float], t0: float, t_end: float) -> Command:
        """The command with its timing (the one place the timing keys are made)."""
        m_pr, c_pr, pr = self._prep_times
        feedback = t_end - t0
        cmd = Command(forces=forces, tau=tau, alpha=p_hat, x_hat=x_hat, saturated=saturated, timing={
            "mhe_feedback": fb[0], "nmpc_feedback": fb[1], "allocation": fb[2], "feedback": feedback,
            "mhe_prepare": m_pr, "nmpc_prepare": c_pr, "prepare": pr,
            "mhe": fb[0] + m_pr, "nmpc": fb[1] + c_pr, "total": feedback + pr})
        self.last = cmd
        return cmd

    def _native_command(self, ts: float, t0: float) -> Command:
        fast = self._fast
        assert fast is not None
        z = fast.z_hat
        forces = fast.forces.copy()
        self._f_prev = forces
        self._k_fed, self._advance, self._prepared_next = self._k, True, False
        tm = fast.times
        return self._command(forces, fast.tau.copy(), z[6:].copy(), z[:6].copy(), False,
                             (float(tm[0]), float(tm[1]), float(tm[2])), t0, time.perf_counter())

    def _native_step_command(self, ts: float, t0: float) -> Command:
        fast = self._fast
        assert fast is not None
        if fast.prepare_code:
            raise RuntimeError(f"RTI kernel failed in preparation (code {fast.prepare_code})")
        t1 = time.perf_counter()
        m_fb, c_fb, al, m_pr, c_pr = fast.times.tolist()
        self._k_fed, self._advance, self._prepared_next = self._k, True, True
        self._k += 1
        self._prep_times = (m_pr, c_pr, m_pr + c_pr)
        z = fast.z_hat
        forces = fast.forces.copy()
        self._f_prev = forces
        fb = (t1 - t0) - (m_pr + c_pr)  # Python before the call + the native feedback
        cmd = Command(forces=forces, tau=fast.tau.copy(), alpha=z[6:].copy(), x_hat=z[:6].copy(),
                      saturated=False, timing={
                          "mhe_feedback": m_fb, "nmpc_feedback": c_fb, "allocation": al,
                          "feedback": fb, "mhe_prepare": m_pr, "nmpc_prepare": c_pr,
                          "mhe": m_fb + m_pr, "nmpc": c_fb + c_pr})
        self.last = cmd
        self._watchdog()
        self._ref_prefetch(self._plan_time(self._k + 1 + self.mpc.N))  # off the latency path
        t2 = time.perf_counter()
        cmd.timing["prepare"] = m_pr + c_pr + (t2 - t1)
        cmd.timing["total"] = t2 - t0
        return cmd

    def _estimate(self, t: float, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Input-stream check (fault detection) and the NMHE's feedback, in Python."""
        if not self._started:
            self._start(t, y)
        tau_measured = None
        if y.shape[0] >= 7 and self.counters[_HAVE_SENT]:
            as_sent, usable = rules.applied_as_sent(self._tau_sent.tolist(), y[4:7].tolist(), FLOAT)
            if not as_sent:
                tau_measured = y[4:7]
                if self.detect_failures and usable and self._f_prev is not None:
                    idx = self._monitor.update(self._f_prev, tau_measured,
                                               self.allocator.f_max > self.allocator.f_min)
                    if idx is not None:
                        self.fail_thruster(idx)
                        self.detected_failures.append(idx)
                        self.fault_log.append({"t": float(t), "thruster": int(idx),
                                               "name": self.platform.thruster_names[idx]})
        return self.mhe.feedback(y[:4], tau_measured=tau_measured)

    def _still_water(self, x_hat: np.ndarray, p_hat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The estimate handed on: conditioned on still water with its probability
        (:func:`~roboat.control.rules.still_water`), in Python."""
        m = self.mhe
        if not m.still_settings[0]:
            return x_hat, p_hat
        W, w_used, settings, lo, hi = m.still_water_inputs()
        z, pi0 = rules.still_water(x_hat.tolist() + p_hat.tolist(), W, w_used, settings, lo, hi, FLOAT)
        m.filter_state[1] = pi0
        return np.array(z[:6]), np.array(z[6:])

    @property
    def still_water_probability(self) -> float:
        """The probability of still water after the last sample (0 with the test off)."""
        return self.mhe.still_water_probability

    def _control(self, x_hat: np.ndarray, p_hat: np.ndarray) -> np.ndarray:
        """The NMPC's feedback, in Python."""
        fail_before = self.mpc.solver.n_failures
        if self._filt_gain < 1.0:
            if self._p_ctrl is None:
                self._p_ctrl = p_hat.copy()
            else:
                self._p_ctrl += self._filt_gain * (p_hat - self._p_ctrl)
            tau = self.mpc.feedback(x_hat, self._p_ctrl)
        else:
            tau = self.mpc.feedback(x_hat, p_hat)
        if rules.solver_failed(self.mhe.ok, self.mpc.solver.n_failures == fail_before, FLOAT):
            # a QP failed: the estimate, or the shifted previous plan's first input, is used
            self.counters[_FAILURES] += 1
        self.counters[_SATURATED] = rules.saturated_run(tau.tolist(), self.mpc.solver.ubu.tolist(),
                                                        int(self.counters[_SATURATED]), FLOAT)
        return tau

    def _watchdog(self) -> None:
        """After a sample: restart the NMPC cold when its first input has been at the bound
        on every axis for :data:`~roboat.control.rules.SATURATED_RESTART` samples."""
        if self.counters[_SATURATED] < rules.SATURATED_RESTART or self.last is None:
            return
        self.counters[_SATURATED] = 0
        self.mpc_restarts += 1
        xr = self.reference.sample(self.planned_time, self.mpc.N, self.dt)
        self.mpc.initialize(self.last.x_hat, self.mpc.p_model.copy(), xr)

    def prepare(self) -> None:
        """Shift both horizons and linearise them for the next sample (once per sample: a
        second call before the next feedback only takes in a new :attr:`reference`)."""
        t0 = time.perf_counter()
        if not self._started:
            return  # the first sample starts the plan itself
        if self._prepared_next:
            if self._reference_changed:
                self.mpc.set_reference(self.reference.sample(self.planned_time, self.mpc.N, self.dt),
                                       psi_now=float(self.mpc.solver.x[0, 2]))
                self.mpc.solver.prepare()
                self._reference_changed = False
            return
        self._prepared_next = True
        self._k = self._k_fed + 1
        t_next = self._plan_time(self._k)
        t_end = self._plan_time(self._k + self.mpc.N)
        advance = self._advance and not self._reference_changed
        fast = self._fast
        if advance and fast is not None and self._started:
            # the usual case: one sample later, only the new end of the horizon is new
            fast.xref_last[:] = self._ref_end(t_end)
            rc = fast.prepare()
            if rc:
                raise RuntimeError(f"RTI kernel failed in preparation (code {rc})")
            self._watchdog()
            self._prep_times = (float(fast.times[3]), float(fast.times[4]), time.perf_counter() - t0)
            return
        self.mhe.prepare(self._tau_sent)
        t1 = time.perf_counter()
        if advance:
            self.mpc.advance(self._ref_end(t_end), self._tau_sent)
        else:
            xr = self.reference.sample(t_next, self.mpc.N, self.dt)
            self.mpc.prepare(xr, self._tau_sent)
            self._reference_changed = False
        self._watchdog()
        t2 = time.perf_counter()
        self._prep_times = (t1 - t0, t2 - t1, t2 - t0)

    # ------------------------------------------------------------------ reference
    def _plan_time(self, k: int) -> float:
        """Time of sample ``k`` on the plan's clock."""
        return self._anchor + k * self.dt

    @property
    def planned_time(self) -> float:
        """When the next sample is planned (s): a measurement stamped within
        :data:`~roboat.control.clock.STAMP_TOLERANCE` ``* dt`` of it is that sample."""
        return self._plan_time(self._k)

    def _ref_prefetch(self, t: float) -> None:
        """Sample the next block of reference states now if ``t`` is not in the block."""
        c = self._ref_cache
        if c is not None:
            idx = round((t - c[0]) / self.dt)
            if 0 <= idx < c[1].shape[0] and abs(c[0] + idx * self.dt - t) <= 0.01 * self.dt:
                return
        self._ref_cache = (t, self.reference.sample(t, 63, self.dt))

    def _ref_end(self, t: float) -> np.ndarray:
        """The reference state at ``t`` (the new end of the NMPC horizon), from a block of
        states sampled ahead on the sample grid (one vectorised call per 64 samples)."""
        self._ref_prefetch(t)
        t0, block = self._ref_cache  # type: ignore[misc]
        return block[round((t - t0) / self.dt)]

    # ------------------------------------------------------------------ internals
    def _recover_estimator(self, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The NMHE iterate became non-finite: restart it from the last good estimate."""
        self.counters[_FAILURES] += 1
        last = self.last
        if last is not None and last.x_hat is not None and np.isfinite(last.x_hat).all():
            start = np.array(rules.measurement(last.x_hat))
            p = np.asarray(last.alpha, dtype=float)
        else:
            start = np.nan_to_num(np.asarray(y[:4], dtype=float))
            p = self.mhe.p_init
        self.mhe.initialize(start, p)
        return self.mhe.x_hat, self.mhe.p_hat

    def _restart_mpc(self, t: float, x_hat: np.ndarray, p_hat: np.ndarray) -> None:
        xr = self.reference.sample(t, self.mpc.N, self.dt)
        self.mpc.initialize(x_hat, p_hat, xr)

    def _start(self, t: float, y: np.ndarray) -> None:
        ym = y[:4].copy()
        if not np.all(np.isfinite(ym[:3])):
            ym[:3] = self.reference.state(t)[:3]
        if not np.isfinite(ym[3]):
            ym[3] = 0.0
        p0, self._restart_params = self._restart_params, None
        nu, self._restart_velocity = self._restart_velocity, None
        pv, self._restart_param_var = self._restart_param_var, None
        self.mhe.initialize(ym, p0, nu, parameter_variance=pv)
        xr = self.reference.sample(t, self.mpc.N, self.dt)
        x0 = np.array([ym[0], ym[1], ym[2], 0.0, 0.0, ym[3]] if nu is None else [ym[0], ym[1], ym[2], *nu])
        self.mpc.initialize(x0, self.mhe.p_init if p0 is None else p0, xr)
        self._anchor, self._k = float(t), 0
        self._reference_changed = False
        self._started = True
