"""LB-NMPC (Algorithm 1): NMHE -> NMPC -> coordination, on one RTI engine.

``step(t, y)`` is ``feedback(t, y)`` (measurement -> thruster command: the only work on
the latency path) followed by ``prepare()`` (shift and linearise both problems for the
next sample).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence

import numpy as np

from .allocation import Allocator
from .command import Command
from ..ocp.codegen import KernelUnavailable, warn_fallback
from ..model.dynamics import ParameterSet
from .fdi import ThrusterMonitor
from .mhe import NMHE, PAPER_SIGMA
from .native_step import DONE, PY_ESTIMATE, PY_START, PY_TAU, NativeStep
from .nmpc import NMPC, Weights
from ..model.platform import Platform
from ..model.reference import Reference

__all__ = ["LBNMPC", "DEFAULT_PROCESS_NOISE"]

_VMAX = 3.0  # m/s and rad/s: beyond any surface platform of this kind


def _auto_tau_max(platform: Platform) -> np.ndarray:
    """The paper's |tau| <= 40 for one hull, scaled per axis by the platform's capacity."""
    from .allocation import reachable_tau_box
    from ..model.platform import Platform as _P

    one = _P.from_shape("single", hull=platform.hull)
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

DEFAULT_PROCESS_NOISE = (0.0, 0.0, 0.0, 0.02, 0.02, 0.02)
"""Per-sample sigma of the NMHE's process noise on (E, N, psi, u, v, r): lets a model that
one alpha cannot make exact (multi-hull platforms) fit the data without biasing the state
estimate. Measured (4 shapes x 2 seeds, one lap): noise on the velocities alone gives the
same accuracy as adding 0.005 on the pose (0.0341 vs 0.0340 m) with a 3x smaller NMHE QP."""


def _as_measurement(y: np.ndarray) -> np.ndarray:
    if type(y) is not np.ndarray or y.dtype != np.float64 or y.ndim != 1:
        try:
            y = np.asarray(y, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            raise ValueError("measurement y must be numbers [E, N, psi, r, tau_u, tau_v, tau_r] "
                             f"(got {y!r:.80})") from None
    if y.shape[0] < 4:
        raise ValueError(f"measurement y must have at least 4 entries [E, N, psi, r] (got {y.shape[0]})")
    return y


class LBNMPC:
    """Learning-based NMPC of a latched platform.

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
        Learned parameter set: ``"alpha"`` (the paper: A = diag(1/a, 1/a, 1/a^2)),
        ``"alpha_trans_yaw"`` (one alpha for translation, one for yaw) or
        ``"mass_damping"`` (hull-count factor plus separate yaw inertia and damping factors).
        ``Command.alpha`` holds the learned values in the order of :attr:`param_names`
        (with ``estimate_current`` the last two are the current's E and N components).
    alpha0 : float or sequence
        Initial parameter values (a single hull: 1).
    freeze_alpha : bool
        Keep the parameters at ``alpha0`` (the no-learning comparison).
    weights : str or Weights
        NMPC weights preset (``"tuned"``, ``"paper"``) or explicit.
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
        Soft state bounds of the NMPC (operating area X, speed set V).
    integrator_steps : int
        RK4 steps per sample interval in both models.
    alpha_arrival_var : float or sequence, optional
        NMHE arrival variance of the learned parameters (paper: 0.25).
    mhe_horizon : int, optional
        NMHE window length if different from ``horizon``.
    param_filter : float
        Time constant (s) of a first-order filter on the learned parameters before they
        reach the NMPC (0: none, the paper). The NMHE's own estimate is not changed.
    detect_failures : bool
        Watch the applied force in the input stream for a thruster that gives nothing
        (:mod:`roboat.control.fdi`) and allocate around it once found.
    estimate_current : bool
        Learn the water current [E, N] with the model parameters (offset-free tracking
        in a current); the NMPC predicts with it.
    current_arrival_var : float
        NMHE arrival variance of the current per sample ((m/s)^2): how fast the estimate
        follows a change.
    compiled : bool
        Native preparation kernels (generated C, compiled once and cached); False uses
        the CasADi virtual machine (same results, slower).
    native_sample : bool
        With ``compiled``: run the common case of a whole sample (feedback and
        preparation) as one native call each (:mod:`roboat.control.native_step`); every other
        case, and ``False``, runs the same steps in Python (the same results to rounding,
        ~1e-14).
    """

    def __init__(self, platform: Platform, reference: Reference, *, dt: float = 0.2,
                 horizon: int = 15, learn: "str | ParameterSet" = "alpha",
                 alpha0: float | Sequence[float] | None = None, freeze_alpha: bool = False,
                 weights: str | Weights = "tuned", input_reference: str = "hold",
                 sigma: Sequence[float] = PAPER_SIGMA,
                 process_noise: Sequence[float] | None | str = "default",
                 tau_max: float | Sequence[float] | str = "auto",
                 area: Sequence[float] | None = None,
                 speed_limits: Sequence[float] | None = None, integrator_steps: int = 1,
                 alpha_arrival_var: Sequence[float] | float | None = None,
                 compiled: bool = True, mhe_horizon: int | None = None,
                 estimate_current: bool = False, current_arrival_var: float = 1e-4,
                 detect_failures: bool = True, param_filter: float = 0.0,
                 native_sample: bool = True):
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
        if not (isinstance(current_arrival_var, (int, float)) and not isinstance(current_arrival_var, bool)
                and math.isfinite(current_arrival_var) and current_arrival_var > 0):
            raise ValueError(f"current_arrival_var must be a number > 0 ((m/s)^2 per sample) "
                             f"(got {current_arrival_var!r})")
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
        arrival = None
        if alpha_arrival_var is not None:
            try:
                arrival = np.atleast_1d(np.asarray(alpha_arrival_var, dtype=float)).ravel()
            except (TypeError, ValueError):
                arrival = np.zeros(0)
            if arrival.size == 1:
                arrival = np.full(pset.n_model, arrival[0])
            if arrival.size != pset.n_model or not np.all(arrival > 0) or not np.all(np.isfinite(arrival)):
                raise ValueError(f"alpha_arrival_var must be a number or {pset.n_model} numbers > 0 "
                                 f"for {', '.join(pset.names[:pset.n_model])} (got {alpha_arrival_var!r})")
            if estimate_current:
                arrival = np.concatenate([arrival, [current_arrival_var, current_arrival_var]])
        if estimate_current:
            pset = pset.with_current(arrival_var=current_arrival_var)
        learn = pset  # type: ignore[assignment]
        p_init = None if alpha0 is None else np.atleast_1d(np.asarray(alpha0, dtype=float))
        if p_init is not None and estimate_current and p_init.size == pset.n_model:
            p_init = np.concatenate([p_init, [0.0, 0.0]])
        self.mhe = NMHE(platform.hull, N=horizon if mhe_horizon is None else mhe_horizon, Ts=dt, learn=learn, sigma=sigma,
                        process_noise=process_noise, p_init=p_init, fixed_params=freeze_alpha,
                        integrator_steps=integrator_steps,
                        param_arrival_var=arrival,
                        compiled=compiled)
        self.mpc = NMPC(platform.hull, N=horizon, Ts=dt, learn=learn, weights=weights,
                        input_reference=input_reference, tau_max=tau_max, area=area,
                        speed_limits=speed_limits, integrator_steps=integrator_steps,
                        compiled=compiled)
        self.allocator = Allocator(platform.B, -platform.f_max, platform.f_max)
        self.detect_failures = bool(detect_failures)
        if not (math.isfinite(param_filter) and param_filter >= 0):
            raise ValueError(f"param_filter must be a time constant >= 0 s (got {param_filter!r})")
        self._filt_gain = 1.0 if param_filter == 0 else 1.0 - math.exp(-self.dt / param_filter)
        self._p_ctrl: np.ndarray | None = None
        self._monitor = ThrusterMonitor(platform.B)
        self._f_prev: np.ndarray | None = None
        self.detected_failures: list[int] = []
        self.param_names = self.mhe.pset.names
        self._started = False
        self._t_next = 0.0
        self._t_planned: float | None = None
        self._tau_applied_py = np.zeros(3)
        self._ref_cache: tuple[float, np.ndarray] | None = None
        self._solver_failures = 0
        self.last: Command | None = None
        self._prep_times = {"mhe_prepare": 0.0, "nmpc_prepare": 0.0, "prepare": 0.0}
        self._fast: NativeStep | None = None
        if compiled and native_sample:
            try:
                self._fast = NativeStep(self)
            except KernelUnavailable as exc:
                if self.mhe.solver.backend == "compiled" and self.mpc.solver.backend == "compiled" \
                        and not self.mpc.solver._ns:
                    warn_fallback(f"native LB-NMPC sample unavailable ({exc})")

    @property
    def dropped_measurements(self) -> int:
        """Samples whose pose measurement was missing or rejected."""
        return self.mhe.dropped_measurements

    # ------------------------------------------------------------------ reconfiguration
    def set_platform(self, platform: Platform) -> None:
        """The platform changed (a hull latched or unlatched): new ``B`` and thruster
        limits for coordination. The model is not told the new alpha: the NMHE learns it."""
        delta = platform.cm - self.platform.cm  # the CM moves in the body frame
        self.platform = platform
        self.allocator = Allocator(platform.B, -platform.f_max, platform.f_max)
        if self._tau_auto:  # the thrust the NMPC may plan follows the platform's capacity
            tm = _auto_tau_max(platform)
            self.mpc.tau_max = tm
            self.mpc.solver.lbu, self.mpc.solver.ubu = -tm, tm
        if not self.mhe.fixed_params:  # and so does alpha's upper bound
            pset = _scaled_bounds(self.mhe.pset, platform.n_hulls)
            nm = pset.n_model
            self.mhe.solver.ubx0[6:6 + nm] = np.maximum(self.mhe.solver.ubx0[6:6 + nm], pset.upper[:nm])
        self._monitor = ThrusterMonitor(platform.B)
        self._f_prev = None
        if self._fast is not None:
            self._fast.s.have_f_prev = 0
        if self._started and np.any(delta != 0.0):
            # the estimator's window and the plan describe the old CM: move them with it
            for s in (self.mhe.solver, self.mpc.solver):
                s.iterate()
                psi = s.x[:, 2]
                s.x[:, 0] += np.cos(psi) * delta[0] - np.sin(psi) * delta[1]
                s.x[:, 1] += np.sin(psi) * delta[0] + np.cos(psi) * delta[1]
            m = self.mhe.solver
            psi = m.x[:, 2]
            m.p[:, 0] += np.cos(psi) * delta[0] - np.sin(psi) * delta[1]
            m.p[:, 1] += np.sin(psi) * delta[0] + np.cos(psi) * delta[1]
            m.p0[:6] = m.x[0, :6] if m.p0.size >= 6 else m.p0[:6]
            m.prepare()
            self.mpc.solver.prepare()

    @property
    def rejected_measurements(self) -> int:
        """Measurements rejected as implausible by the NMHE's gates."""
        return self.mhe.rejected_measurements

    def fail_thruster(self, index: int) -> None:
        """Thruster ``index`` (0-based over the platform) is known to have failed: it is
        removed from allocation and the others take its share."""
        from .baseline import _fail

        _fail(self, index)

    # ------------------------------------------------------------------ phases
    def feedback(self, t: float, y: np.ndarray) -> Command:
        """Measurement ``y = [E, N, psi, r, tau_u, tau_v, tau_r]`` -> thruster forces."""
        t0 = time.perf_counter()
        y = _as_measurement(y)
        fast = self._fast
        stage = PY_START
        if fast is not None and self._started and self._fast_ready():
            stage = fast.feedback(y)
            if stage == DONE:
                return self._fast_command(t, t0)
            self._fast_pull(stage)
        return self._feedback_from(stage, t, y, t0)

    def _feedback_from(self, stage: int, t: float, y: np.ndarray, t0: float) -> Command:
        """The feedback phase in Python, from where the native sample stopped."""
        fast = self._fast
        tm = fast.times if stage > PY_START else None  # type: ignore[union-attr]
        if stage == PY_START:
            x_hat, p_hat = self._estimate(t, y)
            t1 = time.perf_counter()
            t_mhe = t1 - t0
        else:
            x_hat, p_hat = fast.x_hat.copy(), fast.p_hat.copy()  # type: ignore[union-attr]
            t_mhe, t1 = float(tm[0]), time.perf_counter()  # type: ignore[index]
        if stage <= PY_ESTIMATE:
            if not all(map(math.isfinite, x_hat.tolist() + p_hat.tolist())):
                x_hat, p_hat = self._recover_estimator(t, y)
            if abs(x_hat[3]) > _VMAX or abs(x_hat[4]) > _VMAX or abs(x_hat[5]) > _VMAX:
                x_hat = x_hat.copy()  # an implausible velocity estimate never reaches the NMPC
                np.clip(x_hat[3:], -_VMAX, _VMAX, out=x_hat[3:])
            tau = self._control(x_hat, p_hat)
            t2 = time.perf_counter()
            t_mpc = t2 - t1
        else:  # (the native feedback clipped the velocity estimate)
            tau = fast.tau.copy()  # type: ignore[union-attr]
            t_mpc, t2 = float(tm[1]), time.perf_counter()  # type: ignore[index]
        if not (math.isfinite(tau[0]) and math.isfinite(tau[1]) and math.isfinite(tau[2])):
            self._solver_failures += 1
            tau = np.zeros(3)
            self._restart_mpc(t, x_hat, p_hat)
        res = self.allocator.allocate(tau)
        self._set_applied(res.tau, res.forces)
        t3 = time.perf_counter()
        timing = {
            "mhe_feedback": t_mhe, "nmpc_feedback": t_mpc, "allocation": t3 - t2,
            "feedback": t3 - t0, **self._prep_times,
        }
        self._t_next = t + self.dt
        cmd = Command(forces=res.forces, tau=tau, alpha=p_hat, x_hat=x_hat, timing=timing,
                      saturated=res.saturated)
        self.last = cmd
        return self._finish_timing(cmd, t0)

    def _estimate(self, t: float, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Input-stream check (fault detection) and the NMHE's feedback, in Python."""
        if not self._started:
            self._start(t, y)
        tau_measured = None
        if y.shape[0] >= 7 and self._f_prev is not None:
            # the input stream: was the force we sent the force applied? (Python floats:
            # cheaper than numpy for three numbers, and inf/nan simply fail the test)
            ta, tm = self._tau_applied.tolist(), y[4:7].tolist()
            g2 = 0.0
            for a_, m_ in zip(ta, tm):
                d_ = a_ - m_
                g2 += d_ * d_ if abs(d_) < 1e150 else math.inf
            if not g2 <= 1e-12 * (1.0 + ta[0] * ta[0] + ta[1] * ta[1] + ta[2] * ta[2]):
                tau_measured = y[4:7]
                if self.detect_failures and math.isfinite(g2):
                    idx = self._monitor.update(self._f_prev, tau_measured,
                                               self.allocator.f_max > self.allocator.f_min)
                    if idx is not None:
                        self.fail_thruster(idx)
                        self.detected_failures.append(idx)
        x_hat, p_hat = self.mhe.feedback(y[:4], tau_measured=tau_measured)
        if self._fast is not None:
            self._fast.counters_from(self.mhe)
        return x_hat, p_hat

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
        if self.mpc.solver.n_failures != fail_before or self.mhe.solver.info.ok is False:
            # the QP failed: the shifted previous plan's first input is used
            self._solver_failures += 1
        return tau

    def _finish_timing(self, cmd: Command, t0: float) -> Command:
        tm = cmd.timing
        tm["mhe"] = tm["mhe_feedback"] + tm["mhe_prepare"]
        tm["nmpc"] = tm["nmpc_feedback"] + tm["nmpc_prepare"]
        tm["feedback"] = time.perf_counter() - t0
        tm["total"] = tm["feedback"] + tm["prepare"]
        return cmd

    # ------------------------------------------------------------------ native sample
    @property
    def reference(self) -> Reference:
        """The path being tracked (assigning a new one takes effect at the next sample)."""
        return self._reference

    @reference.setter
    def reference(self, ref: Reference) -> None:
        self._reference = ref
        self._ref_cache = None

    @property
    def solver_failures(self) -> int:
        """Samples in which a QP failed or a command was not finite."""
        fast = self._fast
        return self._solver_failures + (int(fast.s.solver_failures) if fast is not None else 0)

    @property
    def allocator(self) -> Allocator:
        """Thrust allocation over the platform's working thrusters."""
        return self._allocator

    @allocator.setter
    def allocator(self, alloc: Allocator) -> None:
        self._allocator = alloc
        if getattr(self, "_fast", None) is not None:
            try:
                self._fast.set_allocator(alloc)
            except KernelUnavailable:  # beyond what the native sample covers: Python only
                self._disable_fast()

    def _disable_fast(self) -> None:
        """Stop using the native sample; Python carries on from the same state."""
        fast = self._fast
        if fast is None:
            return
        self._tau_applied_py = fast.tau_applied.copy()
        self._solver_failures += int(fast.s.solver_failures)
        self._fast = None

    @property
    def _tau_applied(self) -> np.ndarray:
        """The generalised force achieved by the last command."""
        fast = self._fast
        return fast.tau_applied.copy() if fast is not None else self._tau_applied_py

    def _set_applied(self, tau: np.ndarray, forces: np.ndarray) -> None:
        self._tau_applied_py = tau
        self._f_prev = forces
        if self._fast is not None:
            self._fast.tau_applied[:] = tau
            self._fast.s.have_f_prev = 1

    def _fast_ready(self) -> bool:
        m, c = self.mhe.solver, self.mpc.solver
        if self.mhe._settings_version != self._fast.settings_version:  # type: ignore[union-attr]
            self._fast.sync_settings(self)  # type: ignore[union-attr]
        return (m._prepared and c._prepared and m._pending is None and c._pending is None
                and self._filt_gain == 1.0)

    def _fast_pull(self, stage: int) -> None:
        """The native feedback stopped after some stages: bring Python's state level."""
        fast = self._fast
        assert fast is not None
        if stage >= PY_ESTIMATE:
            fast.counters_to(self.mhe)
            self.mhe.solver._mark_fed_back(float(fast.times[0]))
        if stage >= PY_TAU:
            self.mpc.solver._mark_fed_back(float(fast.times[1]))

    def _fast_command(self, t: float, t0: float) -> Command:
        fast = self._fast
        assert fast is not None
        tm = fast.times
        m, c = self.mhe.solver, self.mpc.solver
        m._mark_fed_back(float(tm[0]))
        c._mark_fed_back(float(tm[1]))
        self.mhe.n_samples += 1
        self.mhe._rejected_run = self.mhe._missing_run = 0
        forces = fast.forces.copy()
        self._f_prev = forces
        self._t_next = t + self.dt
        timing = {"mhe_feedback": float(tm[0]), "nmpc_feedback": float(tm[1]),
                  "allocation": float(tm[2]), "feedback": 0.0, **self._prep_times}
        cmd = Command(forces=forces, tau=fast.tau.copy(), alpha=fast.p_hat.copy(),
                      x_hat=fast.x_hat.copy(), timing=timing, saturated=False)
        self.last = cmd
        return self._finish_timing(cmd, t0)

    def prepare(self) -> None:
        """Shift both horizons and linearise them for the next sample."""
        t0 = time.perf_counter()
        advance = self._t_planned is not None and abs(self._t_next - self._t_planned - self.dt) < 1e-9
        fast = self._fast
        if advance and fast is not None and self._fast_ready_prepare():
            # the usual case: one sample later, only the new end of the horizon is new
            fast.xref_last[:] = self._ref_end(self._t_next + self.mpc.N * self.dt)
            rc = fast.prepare()
            if rc:
                raise RuntimeError(f"RTI kernel failed in preparation (code {rc})")
            tm = fast.times
            self.mhe.solver._mark_prepared(float(tm[3]))
            self.mpc.solver._mark_prepared(float(tm[4]))
            self._t_planned = self._t_next
            self._prep_times = {"mhe_prepare": float(tm[3]), "nmpc_prepare": float(tm[4]),
                                "prepare": time.perf_counter() - t0}
            return
        self.mhe.prepare(self._tau_applied)
        t1 = time.perf_counter()
        if advance:
            self.mpc.advance(self._ref_end(self._t_next + self.mpc.N * self.dt), self._tau_applied)
        else:
            xr = self.reference.sample(self._t_next, self.mpc.N, self.dt)
            self.mpc.prepare(xr, self._tau_applied)
        self._t_planned = self._t_next
        t2 = time.perf_counter()
        self._prep_times = {"mhe_prepare": t1 - t0, "nmpc_prepare": t2 - t1, "prepare": t2 - t0}

    def _fast_ready_prepare(self) -> bool:
        m, c = self.mhe.solver, self.mpc.solver
        return m._pending is None and c._pending is None and self._started

    def step(self, t: float, y: np.ndarray) -> Command:
        """:meth:`feedback` then :meth:`prepare` (one controller sample).

        The command's ``timing`` then holds this sample's feedback and the preparation
        that followed it (``total`` = the whole sample's compute). Used separately,
        :meth:`feedback` reports the preparation done before it.
        """
        t0 = time.perf_counter()
        fast = self._fast
        t_next = t + self.dt
        if (fast is not None and self._started and self._t_planned is not None
                and abs(t_next - self._t_planned - self.dt) < 1e-9 and self._fast_ready()):
            # the common case as one native call: feedback and the preparation after it
            y = _as_measurement(y)
            fast.xref_last[:] = self._ref_end(t_next + self.mpc.N * self.dt)
            stage = fast.step(y)
            if stage == DONE:
                return self._fast_step_command(t, t0)
            self._fast_pull(stage)
            cmd = self._feedback_from(stage, t, y, t0)
        else:
            cmd = self.feedback(t, y)
        self.prepare()
        tm = cmd.timing
        tm.update(self._prep_times)
        tm["mhe"] = tm["mhe_feedback"] + tm["mhe_prepare"]
        tm["nmpc"] = tm["nmpc_feedback"] + tm["nmpc_prepare"]
        tm["total"] = time.perf_counter() - t0
        return cmd

    def _fast_step_command(self, t: float, t0: float) -> Command:
        fast = self._fast
        assert fast is not None
        t1 = time.perf_counter()
        if fast.prepare_code:
            raise RuntimeError(f"RTI kernel failed in preparation (code {fast.prepare_code})")
        m_fb, c_fb, al, m_pr, c_pr = fast.times.tolist()
        est = self.mhe
        est.solver._mark_sample(m_fb, m_pr)
        self.mpc.solver._mark_sample(c_fb, c_pr)
        est.n_samples += 1
        est._rejected_run = est._missing_run = 0
        forces = fast.forces.copy()
        x_hat, p_hat, tau = fast.results()
        self._f_prev = forces
        self._t_next = self._t_planned = t + self.dt
        fb = (t1 - t0) - (m_pr + c_pr)  # Python before the call + the native feedback
        self._prep_times = {"mhe_prepare": m_pr, "nmpc_prepare": c_pr, "prepare": m_pr + c_pr}
        cmd = Command(forces=forces, tau=tau, alpha=p_hat, x_hat=x_hat, saturated=False, timing={
            "mhe_feedback": m_fb, "nmpc_feedback": c_fb, "allocation": al, "feedback": fb,
            "mhe_prepare": m_pr, "nmpc_prepare": c_pr, "mhe": m_fb + m_pr, "nmpc": c_fb + c_pr})
        self.last = cmd
        self._ref_prefetch(self._t_next + self.dt + self.mpc.N * self.dt)  # off the latency path
        t2 = time.perf_counter()
        cmd.timing["prepare"] = m_pr + c_pr + (t2 - t1)
        cmd.timing["total"] = t2 - t0
        return cmd

    def _ref_prefetch(self, t: float) -> None:
        """Sample the next block of reference states now if ``t`` is not in the block."""
        c = self._ref_cache
        if c is not None:
            idx = round((t - c[0]) / self.dt)
            if 0 <= idx < c[1].shape[0] and abs(c[0] + idx * self.dt - t) <= 1e-9:
                return
        self._ref_cache = (t, self.reference.sample(t, 63, self.dt))

    def _ref_end(self, t: float) -> np.ndarray:
        """The reference state at ``t`` (the new end of the NMPC horizon), from a block of
        states sampled ahead on the sample grid (one vectorised call per 64 samples)."""
        self._ref_prefetch(t)
        t0, block = self._ref_cache  # type: ignore[misc]
        return block[round((t - t0) / self.dt)]

    # ------------------------------------------------------------------ internals
    def _recover_estimator(self, t: float, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The NMHE iterate became non-finite: restart it from the last good estimate."""
        self._solver_failures += 1
        last = self.last
        if last is not None and last.x_hat is not None and np.isfinite(last.x_hat).all():
            start = np.array([last.x_hat[0], last.x_hat[1], last.x_hat[2], last.x_hat[5]])
            p = np.asarray(last.alpha, dtype=float)
        else:
            start = np.nan_to_num(np.asarray(y[:4], dtype=float))
            p = self.mhe.p_init
        self.mhe.initialize(start, p)
        if self._fast is not None:
            self._fast.counters_from(self.mhe)
        return self.mhe.x_hat, self.mhe.p_hat

    def _restart_mpc(self, t: float, x_hat: np.ndarray, p_hat: np.ndarray) -> None:
        xr = self.reference.sample(t, self.mpc.N, self.dt)
        self.mpc.initialize(x_hat, p_hat, xr)
        self._t_planned = t - self.dt


    def _start(self, t: float, y: np.ndarray) -> None:
        ym = y[:4].copy()
        if not np.all(np.isfinite(ym[:3])):
            ym[:3] = self.reference.state(t)[:3]
        if not np.isfinite(ym[3]):
            ym[3] = 0.0
        self.mhe.initialize(ym)
        xr = self.reference.sample(t, self.mpc.N, self.dt)
        x0 = np.array([ym[0], ym[1], ym[2], 0.0, 0.0, ym[3]])
        self.mpc.initialize(x0, self.mhe.p_init, xr)
        self._t_planned = t
        self._started = True
