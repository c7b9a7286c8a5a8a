"""The rules of one LB-NMPC sample, each written once.

Every decision and every piece of arithmetic that a control sample applies between the
solver calls is a function here: the input-stream check, gating and heading unwrap of
the measurement, the estimator's stage data, the velocity clip, the pseudo-inverse
allocation, and the NMPC's new horizon end. Each is plain arithmetic on a sequence of
numbers with an ``ops`` namespace for the few non-arithmetic operations, and is executed
two ways from this one source:

* in Python, with :data:`FLOAT` (Python floats) or :data:`ARRAY` (numpy, vectorised over
  thrusters), by :class:`~roboat.control.lbnmpc.LBNMPC`, :class:`~roboat.control.mhe.NMHE`,
  :class:`~roboat.control.nmpc.NMPC` and :class:`~roboat.control.allocation.Allocator`
  (every case, on every machine, with or without a C compiler);
* natively, as the C that CasADi generates from the same function traced with :data:`SYM`
  (:func:`symbolic_rules`), called by the native sample (:mod:`roboat.control.native_sample`)
  for the common case.

The two agree to rounding (tests). The layouts of the estimator's and the controller's
stage parameters (:data:`MHE_STAGE`, :data:`MPC_STAGE`) are defined here too: the OCPs are
built from them and the rules fill them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from types import SimpleNamespace
from typing import Any, NamedTuple

import numpy as np

__all__ = ["FLOAT", "ARRAY", "SYM", "GateSettings", "GATE_COUNTERS", "MHE_STAGE", "MPC_STAGE",
           "measurement", "applied_as_sent", "gate", "mhe_measured_stage", "mhe_sent_stage",
           "mhe_new_stage", "clip", "clip_velocity", "allocate_pinv", "reproduces",
           "mpc_new_terminal", "solver_failed", "symbolic_rules", "c_constants", "innovation_level",
           "arrival_walk", "heading_turns", "mpc_stage", "still_water", "STILL_WATER_SETTINGS", "saturated_run", "SATURATED_RESTART", "VELOCITY_BOUND", "MEASUREMENT_RANGE",
           "APPLIED_TOLERANCE"]

_TWO_PI = 2.0 * math.pi
_HUGE = 1e150  # a difference beyond this is not a number we can square


# --------------------------------------------------------------------------- executions
class _FloatOps:
    """Python floats (the scalar rules on the Python path)."""

    @staticmethod
    def if_else(c: Any, a: Any, b: Any) -> Any:
        return a if c else b

    @staticmethod
    def fabs(a: float) -> float:
        return abs(a)

    @staticmethod
    def hypot(a: float, b: float) -> float:
        return math.hypot(a, b)

    @staticmethod
    def fmod(a: float, b: float) -> float:
        return math.fmod(a, b) if math.isfinite(a) else math.nan

    @staticmethod
    def floor(a: float) -> float:
        return a // 1.0 if math.isfinite(a) else math.nan

    @staticmethod
    def sqrt(a: float) -> float:
        return math.sqrt(a) if a >= 0.0 else math.nan

    @staticmethod
    def log(a: float) -> float:
        return math.log(a) if a > 0.0 else (-math.inf if a == 0.0 else math.nan)

    @staticmethod
    def exp(a: float) -> float:
        return math.exp(a) if a < 709.0 else math.inf

    @staticmethod
    def and_(*args: Any) -> bool:
        return all(args)

    @staticmethod
    def or_(*args: Any) -> bool:
        return any(args)

    @staticmethod
    def not_(a: Any) -> bool:
        return not a


class _ArrayOps(_FloatOps):
    """numpy arrays, element-wise (the per-thruster rules over all thrusters at once)."""

    if_else = staticmethod(np.where)
    fabs = staticmethod(np.abs)
    hypot = staticmethod(np.hypot)
    floor = staticmethod(np.floor)

    @staticmethod
    def sqrt(a: Any) -> Any:
        with np.errstate(invalid="ignore"):
            return np.sqrt(a)

    @staticmethod
    def log(a: Any) -> Any:
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.log(a)

    @staticmethod
    def exp(a: Any) -> Any:
        with np.errstate(over="ignore"):
            return np.exp(a)

    @staticmethod
    def fmod(a: Any, b: Any) -> Any:
        with np.errstate(invalid="ignore"):
            return np.fmod(a, b)

    @staticmethod
    def and_(*args: Any) -> Any:
        return _fold(np.logical_and, args)

    @staticmethod
    def or_(*args: Any) -> Any:
        return _fold(np.logical_or, args)

    not_ = staticmethod(np.logical_not)


class _SymOps:
    """CasADi SX (tracing a rule into a function that code generation compiles)."""

    def __getattr__(self, name: str) -> Any:
        import casadi as ca

        table = {"if_else": ca.if_else, "fabs": ca.fabs, "hypot": ca.hypot, "fmod": ca.fmod,
                 "floor": ca.floor, "not_": ca.logic_not, "sqrt": ca.sqrt, "log": ca.log, "exp": ca.exp,
                 "and_": lambda *a: _fold(ca.logic_and, a), "or_": lambda *a: _fold(ca.logic_or, a)}
        if name not in table:
            raise AttributeError(name)
        return table[name]


def _fold(fn: Any, args: Sequence[Any]) -> Any:
    out = args[0]
    for a in args[1:]:
        out = fn(out, a)
    return out


FLOAT = _FloatOps()
"""Rules on Python floats."""
ARRAY = _ArrayOps()
"""Rules on numpy arrays, element-wise."""
SYM = _SymOps()
"""Rules traced on CasADi SX symbols."""


# --------------------------------------------------------------------------- settings
VELOCITY_BOUND = 3.0
"""m/s and rad/s: an estimated velocity beyond this is implausible for a surface platform of
this kind (it bounds the estimator's states and never reaches the NMPC)."""
MEASUREMENT_RANGE = (1e5, 1e5, 1e4, 10.0)
"""|E|, |N| (m), |psi| (rad), |r| (rad/s) beyond which a measurement is not a measurement."""
APPLIED_TOLERANCE = 1e-12
"""Relative squared tolerance of the input-stream check (the force applied is the one sent)."""


class GateSettings(NamedTuple):
    """What the estimator accepts as a measurement (one settings vector for both executions).

    Attributes
    ----------
    position_gate, heading_gate, yaw_rate_gate : float
        Innovation gates (m, rad, rad/s) against the prediction.
    resync_after : float
        Consecutive rejections after which measurements are trusted again.
    Ts : float
        Sample time (s).
    drift_speed : float
        How fast (m/s) the position gate widens while no position arrives.
    range_E, range_N, range_psi, range_r : float
        :data:`MEASUREMENT_RANGE`.
    velocity_bound : float
        :data:`VELOCITY_BOUND`.
    """

    position_gate: Any = 0.5
    heading_gate: Any = 0.7
    yaw_rate_gate: Any = 0.5
    resync_after: Any = 5.0
    Ts: Any = 0.2
    drift_speed: Any = 0.5
    range_E: Any = MEASUREMENT_RANGE[0]
    range_N: Any = MEASUREMENT_RANGE[1]
    range_psi: Any = MEASUREMENT_RANGE[2]
    range_r: Any = MEASUREMENT_RANGE[3]
    velocity_bound: Any = VELOCITY_BOUND


GATE_COUNTERS = ("n_samples", "rejected_run", "missing_run", "dropped", "rejected", "tau_corrections")
"""The estimator's counters, in the order of its counter array."""
SAMPLES, REJECTED_RUN, MISSING_RUN, DROPPED, REJECTED, TAU_CORRECTIONS = range(len(GATE_COUNTERS))
"""Indices of :data:`GATE_COUNTERS`."""
TAU_RANGE = 1e4
"""N or N m: an echoed generalised force beyond this is not a measurement."""


MHE_STAGE = SimpleNamespace(n=11, y=slice(0, 4), w=slice(4, 8), tau=slice(8, 11))
"""NMHE stage data: the measurement (E, N, psi, r), its weights, the tau applied over the
interval that starts at this sample."""
MPC_STAGE = SimpleNamespace(n=16, xref=slice(0, 6), q=slice(6, 12), r=slice(12, 15), mode=15, par=16)
"""(The learned parameters follow from column ``par`` on: the stage has ``n + npar`` columns.)"""
"""NMPC stage data: the reference state, sqrt(Q), sqrt(R_base), the tau_ref switch, then
the learned parameters the stage is linearised with."""


# --------------------------------------------------------------------------- the rules
def measurement(z: Sequence[Any]) -> list[Any]:
    """``h(x)``: what the sensors measure of a state ``[E, N, psi, u, v, r, ...]``."""
    return [z[0], z[1], z[2], z[5]]


def applied_as_sent(sent: Sequence[Any], echo: Sequence[Any], ops: Any = FLOAT) -> tuple[Any, Any]:
    """The input-stream check: was the generalised force applied over an interval (``echo``,
    eq. 10c) the one assumed for it (``sent``)?

    Returns ``(as_sent, echo_usable)``; the second is False for a non-finite echo or one
    beyond :data:`TAU_RANGE` (then nothing can be learned from it)."""
    g2, n2 = 0.0, 1.0
    usable = 1
    for i in range(3):
        d = sent[i] - echo[i]
        g2 = g2 + ops.if_else(ops.fabs(d) < _HUGE, d * d, math.inf)
        n2 = n2 + sent[i] * sent[i]
        usable = ops.and_(usable, ops.fabs(echo[i]) < TAU_RANGE)
    return g2 <= APPLIED_TOLERANCE * n2, usable


def gate(y: Sequence[Any], pred: Sequence[Any], n_samples: Any, rejected_run: Any,
         missing_run: Any, s: GateSettings, ops: Any = FLOAT) -> tuple[list[Any], list[Any], Any, Any, Any]:
    """Which channels of the newest measurement ``y = [E, N, psi (wrapped), r]`` the
    estimator uses, against its prediction ``pred`` of the same quantities.

    A channel is used if it is a finite number within :data:`MEASUREMENT_RANGE` and, once
    the estimator has data (and fewer than ``resync_after`` samples in a row were
    rejected), within its gate of the prediction: the position within ``position_gate``
    metres (widened by ``drift_speed * Ts`` per sample without a position), the heading
    within ``heading_gate`` and the yaw rate within ``yaw_rate_gate``. The heading is
    unwrapped onto the prediction's branch.

    Returns ``(vals, ok, all_used, bad, rejected_run, missing_run)``: the values (heading
    unwrapped), one use flag per channel, whether every channel is used (then the data enter
    the prepared QP exactly; else the estimator's stage must be re-linearised), whether a
    gate rejected something, and the counters after this sample.
    """
    rng = (s.range_E, s.range_N, s.range_psi, s.range_r)
    ok = [ops.fabs(y[i]) <= rng[i] for i in range(4)]
    x = y[2] - pred[2] + math.pi
    m = ops.fmod(x, _TWO_PI)
    d = ops.if_else(m < 0, m + _TWO_PI, m) - math.pi  # Python's (x % 2 pi) - pi
    vals = [y[0], y[1], ops.if_else(ok[2], pred[2] + d, y[2]), y[3]]
    active = ops.and_(n_samples > 0, rejected_run < s.resync_after)
    gate_pos = s.position_gate + s.drift_speed * s.Ts * missing_run
    pos_bad = ops.and_(active, ok[0], ok[1], ops.hypot(vals[0] - pred[0], vals[1] - pred[1]) > gate_pos)
    head_bad = ops.and_(active, ok[2], ops.fabs(vals[2] - pred[2]) > s.heading_gate)
    rate_bad = ops.and_(active, ok[3], ops.fabs(vals[3] - pred[3]) > s.yaw_rate_gate)
    ok = [ops.and_(ok[0], ops.not_(pos_bad)), ops.and_(ok[1], ops.not_(pos_bad)),
          ops.and_(ok[2], ops.not_(head_bad)), ops.and_(ok[3], ops.not_(rate_bad))]
    bad = ops.or_(pos_bad, head_bad, rate_bad)
    rejected = ops.if_else(ops.and_(active, bad), rejected_run + 1, 0)
    missing = ops.if_else(ops.and_(ok[0], ok[1]), 0, missing_run + 1)
    return vals, ok, ops.and_(*ok), bad, rejected, missing


def solver_failed(estimator_ok: Any, controller_ok: Any, ops: Any = FLOAT) -> Any:
    """A sample counts as a solver failure when either QP failed (the estimate or the
    shifted previous plan was kept)."""
    return ops.not_(ops.and_(estimator_ok, controller_ok))


def mhe_measured_stage(p: Sequence[Any], vals: Sequence[Any], ok: Sequence[Any],
                       pred: Sequence[Any], w_meas: Sequence[Any], ops: Any = FLOAT) -> list[Any]:
    """The newest NMHE stage with the measurement in it: a used channel with its value and
    weight, an unused one at the prediction with weight 0."""
    out = list(p)
    y, w = MHE_STAGE.y.start, MHE_STAGE.w.start
    for i in range(4):
        out[y + i] = ops.if_else(ok[i], vals[i], pred[i])
        out[w + i] = ops.if_else(ok[i], w_meas[i], 0.0)
    return out


def mhe_sent_stage(p: Sequence[Any], tau_sent: Sequence[Any]) -> list[Any]:
    """The newest NMHE stage once a command was sent: the interval that starts now is
    driven by the force it achieved."""
    out = list(p)
    for i in range(3):
        out[MHE_STAGE.tau.start + i] = tau_sent[i]
    return out


def mhe_new_stage(z: Sequence[Any], w_meas: Sequence[Any]) -> list[Any]:
    """The NMHE stage of a sample not yet measured (after the shift): the prediction
    ``h(z)`` as a placeholder measurement with full weights, so that the QP can be prepared
    before the data arrive and the measurement enters it exactly at feedback; no force yet."""
    out: list[Any] = [0.0] * MHE_STAGE.n
    h = measurement(z)
    for i in range(4):
        out[MHE_STAGE.y.start + i] = h[i]
        out[MHE_STAGE.w.start + i] = w_meas[i]
    return out


def clip(v: Sequence[Any], lo: Sequence[Any], hi: Sequence[Any], ops: Any = FLOAT) -> list[Any]:
    """``v`` within ``[lo, hi]`` element by element (a NaN stays NaN)."""
    return [ops.if_else(v[i] > hi[i], hi[i], ops.if_else(v[i] < lo[i], lo[i], v[i])) for i in range(len(v))]


def clip_velocity(z: Sequence[Any], bound: Any, ops: Any = FLOAT) -> list[Any]:
    """An estimate whose velocities (u, v, r) beyond ``bound`` are clipped to it: an
    implausible velocity estimate never reaches the NMPC."""
    return list(z[:3]) + clip(list(z[3:6]), [-bound] * 3, [bound] * 3, ops) + list(z[6:])


def allocate_pinv(row: Sequence[Any], tau: Sequence[Any], lo: Any, hi: Any, f_min: Any, f_max: Any,
                  ops: Any = FLOAT) -> tuple[Any, Any]:
    """The minimum-energy force of one thruster, ``f = B_pinv[j] @ tau`` (eq. 16), clipped to
    its limits; ``ok`` if it was within the limits with tolerance (``lo``, ``hi``). With
    :data:`ARRAY` the arguments are columns over all thrusters (``row`` is ``B_pinv.T``)."""
    v = row[0] * tau[0] + row[1] * tau[1] + row[2] * tau[2]
    ok = ops.and_(v >= lo, v <= hi)
    f = ops.if_else(v < f_min, f_min, ops.if_else(v > f_max, f_max, v))
    return f, ok


def reproduces(achieved: Sequence[Any], tau: Sequence[Any], w: Sequence[Any], tol: Any,
               ops: Any = FLOAT) -> Any:
    """Whether ``achieved`` reproduces ``tau`` in the weighted norm
    ``||diag(w) (achieved - tau)|| <= tol * max(1, ||diag(w) tau||)``."""
    e2, w2 = 0.0, 0.0
    for i in range(3):
        ei, wi = w[i] * (achieved[i] - tau[i]), w[i] * tau[i]
        e2 = e2 + ei * ei
        w2 = w2 + wi * wi
    return e2 <= tol * tol * ops.if_else(w2 > 1.0, w2, 1.0)


def mpc_new_terminal(p_prev: Sequence[Any], p_last: Sequence[Any], xref_last: Sequence[Any],
                     q_run: Sequence[Any], ops: Any = FLOAT) -> tuple[list[Any], list[Any]]:
    """The NMPC's horizon moved on by one sample: the old terminal stage becomes a running
    stage (weights ``q_run``) and the new terminal stage gets the reference ``xref_last``,
    its heading shifted by whole turns onto the previous stage's branch."""
    prev, last = list(p_prev), list(p_last)
    q, xr = MPC_STAGE.q.start, MPC_STAGE.xref.start
    for i in range(6):
        prev[q + i] = q_run[i]
        last[xr + i] = xref_last[i]
    turns = ops.floor((prev[xr + 2] - xref_last[2]) / _TWO_PI + 0.5)
    last[xr + 2] = xref_last[2] + _TWO_PI * turns
    return prev, last


def innovation_level(vals: Sequence[Any], ok: Sequence[Any], pred: Sequence[Any],
                     w_meas: Sequence[Any], level: Any, n_samples: Any, window: Any,
                     ops: Any = FLOAT) -> Any:
    """The estimator's running mean of the normalised innovation (1 when the model fits):
    ``s = mean_i ((y_i - h_i) / sigma_i)^2`` over the channels used (at most 50) moves
    ``level`` by ``(s - level) / window``; unchanged before any data, without a used
    channel, or with ``window = 0`` (off)."""
    acc, n = 0.0, 0.0
    for i in range(4):
        d = (vals[i] - pred[i]) * w_meas[i]
        acc = acc + ops.if_else(ok[i], d * d, 0.0)
        n = n + ops.if_else(ok[i], 1.0, 0.0)
    s = acc / ops.if_else(n > 0, n, 1.0)
    s = ops.if_else(s > 50.0, 50.0, s)
    on = ops.and_(n_samples > 0, n > 0, window > 0)
    return ops.if_else(on, level + (s - level) / ops.if_else(window > 0, window, 1.0), level)


def arrival_walk(level: Any, threshold: Any, q_abs: Sequence[Any], q_rel: Sequence[Any],
                 g_abs: Sequence[Any], g_rel: Sequence[Any], ops: Any = FLOAT) -> tuple[list[Any], list[Any]]:
    """The random walk of the carried-forward arrival cost for the next shift, per
    component: the base walk (``q_abs`` a variance, ``q_rel`` a relative standard deviation),
    raised while the innovation level exceeds ``threshold``: ``q_abs + (g_abs ex)^2`` and
    ``sqrt(q_rel^2 + (g_rel ex)^2)`` with ``ex = max(0, level - threshold)``."""
    ex = ops.if_else(level > threshold, level - threshold, 0.0)
    qa = [q_abs[i] + (g_abs[i] * ex) ** 2 for i in range(len(q_abs))]
    qr = [(q_rel[i] * q_rel[i] + (g_rel[i] * ex) ** 2) ** 0.5 for i in range(len(q_rel))]
    return qa, qr


def heading_turns(psi_now: Any, psi_ref: Any, ops: Any = FLOAT) -> Any:
    """Whole turns to move the NMPC's reference headings by so that the horizon start's
    reference is within half a turn of the predicted heading (a platform that overshot by
    more than pi turns the short way and never unwinds); 0 otherwise."""
    d = psi_now - psi_ref
    return ops.if_else(ops.fabs(d) > math.pi, ops.floor(d / _TWO_PI + 0.5), 0.0)


def mpc_stage(p: Sequence[Any], params: Sequence[Any], turns: Any) -> list[Any]:
    """One NMPC stage for the next preparation: linearised with the learned parameters
    ``params`` (the latest estimate: one sample of delay for quantities that change
    slowly), its reference heading moved by ``turns`` whole turns."""
    out = list(p)
    out[MPC_STAGE.xref.start + 2] = p[MPC_STAGE.xref.start + 2] + _TWO_PI * turns
    for i in range(len(params)):
        out[MPC_STAGE.par + i] = params[i]
    return out


def saturated_run(tau: Sequence[Any], bound: Sequence[Any], run: Any, ops: Any = FLOAT) -> Any:
    """Consecutive samples with the NMPC's first input at its bound on every axis (the
    real-time iteration can lock into a saturated spin: after :data:`SATURATED_RESTART`
    such samples the NMPC restarts cold)."""
    at = ops.and_(*[ops.fabs(tau[i]) >= 0.999 * bound[i] for i in range(3)])
    return ops.if_else(at, run + 1, 0)


SATURATED_RESTART = 10
"""Samples with every axis of the NMPC's first input at its bound after which the NMPC is
restarted cold (the plan from the reference): measured once in 10 L3 starts without the
current estimate, an early gain estimate 20x too small spun the platform (4.1 m mean
error; with the restart 0.023 m)."""


STILL_WATER_SETTINGS = ("on", "log_odds")
"""The still-water test's settings, in the order of its settings array: ``on`` (0: off,
e.g. the current is held or not estimated) and ``log_odds``, the log of the prior odds of
still water against a current plus ``0.5 log det`` of the current's prior covariance (the
constant of the Savage-Dickey ratio, :func:`still_water`)."""


def still_water(z: Sequence[Any], W: Sequence[Any], w_used: Sequence[Any], settings: Sequence[Any],
                lo: Sequence[Any], hi: Sequence[Any], ops: Any = FLOAT) -> tuple[list[Any], Any]:
    """The estimate handed on under the two hypotheses about the water: still (the current is
    exactly zero) or a current (the estimator's own estimate).

    The estimator learns the current ``c`` (the last two entries of ``z = [x, p]``) with a
    Gaussian prior. Conditioning its estimate of the newest sample on ``c = 0`` gives the
    still-water estimate (exact for a linear-Gaussian model with a constant current):
    ``z0 = z - P[:, c] P_cc^-1 c``, with ``P`` the newest sample's covariance: the predicted
    one ``(W' W)^-1`` (``W`` row-major, ``nz x nz``) with the newest measurement's information
    added (``w_used``: the weights of E, N, psi, r that were used, 0 for a channel that was
    not). The probability of still water is the Savage-Dickey ratio of the two hypotheses,
    ``log B = -c' P_cc^-1 c / 2 - log det P_cc / 2 + log_odds`` (``settings``,
    :data:`STILL_WATER_SETTINGS`), ``pi0 = 1 / (1 + exp(-log B))``. Returns the mixture
    ``z - pi0 P[:, c] P_cc^-1 c`` within the estimator's bounds ``[lo, hi]`` (far from the
    linearisation, early in a run, the correction can leave them: a gain below its bound
    reached the NMPC and spun a platform) and ``pi0`` (0, and ``z`` unchanged, when off or
    when the covariance is not positive definite)."""
    nz = len(z)
    lam = [[0.0] * nz for _ in range(nz)]
    for i in range(nz):
        for j in range(i + 1):
            acc = 0.0
            for k in range(i, nz):  # W lower triangular: rows k >= i, j
                acc = acc + W[k * nz + i] * W[k * nz + j]
            lam[i][j] = acc
    for c, i in enumerate((0, 1, 2, 5)):  # the measured components: h(x) = [E, N, psi, r]
        lam[i][i] = lam[i][i] + w_used[c] * w_used[c]
    L = [[0.0] * nz for _ in range(nz)]
    good: Any = 1
    for j in range(nz):
        d = lam[j][j]
        for k in range(j):
            d = d - L[j][k] * L[j][k]
        good = ops.and_(good, d > 1e-300)
        L[j][j] = ops.sqrt(ops.if_else(d > 1e-300, d, 1.0))
        for i in range(j + 1, nz):
            v = lam[i][j]
            for k in range(j):
                v = v - L[i][k] * L[j][k]
            L[i][j] = v / L[j][j]
    cols = []
    for e in (nz - 2, nz - 1):  # P[:, c] = Lam^-1 e_c: forward and back substitution
        y: list[Any] = [0.0] * nz
        for i in range(e, nz):  # y_i = 0 for i < e
            v = 1.0 if i == e else 0.0
            for k in range(e, i):
                v = v - L[i][k] * y[k]
            y[i] = v / L[i][i]
        x: list[Any] = [0.0] * nz
        for i in reversed(range(nz)):
            v = y[i]
            for k in range(i + 1, nz):
                v = v - L[k][i] * x[k]
            x[i] = v / L[i][i]
        cols.append(x)
    a, b, d = cols[0][nz - 2], cols[1][nz - 2], cols[1][nz - 1]  # P_cc = [[a, b], [b, d]]
    det = a * d - b * b
    good = ops.and_(good, det > 1e-300)
    det = ops.if_else(det > 1e-300, det, 1.0)
    c0, c1 = z[nz - 2], z[nz - 1]
    k0, k1 = (d * c0 - b * c1) / det, (a * c1 - b * c0) / det  # P_cc^-1 c
    log_b = -0.5 * (c0 * k0 + c1 * k1) - 0.5 * ops.log(det) + settings[1]
    log_b = ops.if_else(log_b > 50.0, 50.0, ops.if_else(log_b < -50.0, -50.0, log_b))
    on = ops.and_(settings[0] != 0.0, good, ops.fabs(log_b) <= 50.0)
    pi0 = ops.if_else(on, 1.0 / (1.0 + ops.exp(-log_b)), 0.0)
    out = [z[i] - pi0 * (cols[0][i] * k0 + cols[1][i] * k1) for i in range(nz)]
    return clip(out, lo, hi, ops), pi0


# --------------------------------------------------------------------------- native form
def c_constants() -> str:
    """C definitions of the indices shared with the native sample (counters, settings),
    generated from their one declaration here."""
    lines = [f"#define RB_GATE_{n.upper()} {i}" for i, n in enumerate(GATE_COUNTERS)]
    lines += [f"#define RB_SET_{n.upper()} {i}" for i, n in enumerate(GateSettings._fields)]
    lines += [f"#define RB_STILL_{n.upper()} {i}" for i, n in enumerate(STILL_WATER_SETTINGS)]
    lines += [f"#define RB_MHE_W {MHE_STAGE.w.start}"]
    return "\n".join(lines) + "\n"


def symbolic_rules(nz: int) -> list[Any]:
    """The rules as CasADi functions (dense inputs and outputs) for an estimator state of
    ``nz`` entries: what the native sample is generated from. Names ``rb_r_<rule>``."""
    import casadi as ca

    def sym(name: str, n: int) -> Any:
        return ca.SX.sym(name, n)

    def vec(values: Sequence[Any]) -> Any:
        return ca.densify(ca.vertcat(*[ca.SX(v) if isinstance(v, (int, float)) else v for v in values]))

    def el(v: Any) -> list[Any]:
        return [v[i] for i in range(v.shape[0])]

    f: list[Any] = []
    sent, echo = sym("sent", 3), sym("echo", 3)
    a, u = applied_as_sent(el(sent), el(echo), SYM)
    f.append(ca.Function("rb_r_applied", [sent, echo], [vec([a, u])]))

    y, z, ctr, st = sym("y", 4), sym("z", nz), sym("ctr", 3), sym("settings", len(GateSettings._fields))
    vals, ok, all_used, bad, rej, miss = gate(el(y), measurement(el(z)), ctr[0], ctr[1], ctr[2],
                                              GateSettings(*el(st)), SYM)
    f.append(ca.Function("rb_r_gate", [y, z, ctr, st],
                         [vec(vals), vec(ok), vec([all_used, bad, rej, miss])]))
    oks = sym("oks", 2)
    f.append(ca.Function("rb_r_failed", [oks], [vec([solver_failed(oks[0], oks[1], SYM)])]))

    p, w = sym("p", MHE_STAGE.n), sym("w", 4)
    vals_s, ok_s = sym("vals", 4), sym("ok", 4)
    f.append(ca.Function("rb_r_mhe_measured", [p, vals_s, ok_s, z, w],
                         [vec(mhe_measured_stage(el(p), el(vals_s), el(ok_s), measurement(el(z)), el(w), SYM))]))
    tau = sym("tau", 3)
    f.append(ca.Function("rb_r_mhe_sent", [p, tau], [vec(mhe_sent_stage(el(p), el(tau)))]))
    f.append(ca.Function("rb_r_mhe_new", [z, w], [vec(mhe_new_stage(el(z), el(w)))]))

    f.append(ca.Function("rb_r_clip_velocity", [z, st],
                         [vec(clip_velocity(el(z), GateSettings(*el(st)).velocity_bound, SYM))]))
    lo, hi = sym("lo", 3), sym("hi", 3)
    f.append(ca.Function("rb_r_clip3", [tau, lo, hi], [vec(clip(el(tau), el(lo), el(hi), SYM))]))

    row, lim = sym("row", 3), sym("lim", 4)
    fj, okj = allocate_pinv(el(row), el(tau), lim[0], lim[1], lim[2], lim[3], SYM)
    f.append(ca.Function("rb_r_alloc", [row, tau, lim], [vec([fj, okj])]))
    ach, wt, tol = sym("achieved", 3), sym("w_tau", 3), sym("tol", 1)
    f.append(ca.Function("rb_r_reproduces", [ach, tau, wt, tol],
                         [vec([reproduces(el(ach), el(tau), el(wt), tol[0], SYM)])]))

    npar, n_mpc = nz - 6, MPC_STAGE.n + nz - 6
    pp, pl, xr, q = sym("p_prev", n_mpc), sym("p_last", n_mpc), sym("xref", 6), sym("q", 6)
    prev, last = mpc_new_terminal(el(pp), el(pl), el(xr), el(q), SYM)
    f.append(ca.Function("rb_r_mpc_terminal", [pp, pl, xr, q], [vec(prev), vec(last)]))
    par, turns = sym("params", npar), sym("turns", 1)
    f.append(ca.Function("rb_r_mpc_stage", [pp, par, turns], [vec(mpc_stage(el(pp), el(par), turns[0]))]))
    ps = sym("psi", 2)
    f.append(ca.Function("rb_r_turns", [ps], [vec([heading_turns(ps[0], ps[1], SYM)])]))
    lv = sym("level", 3)  # level, n_samples, window
    f.append(ca.Function("rb_r_innovation", [vals_s, ok_s, z, w, lv],
                         [vec([innovation_level(el(vals_s), el(ok_s), measurement(el(z)), el(w),
                                                lv[0], lv[1], lv[2], SYM)])]))
    walk, thr = sym("walk", 4 * nz), sym("threshold", 2)  # level, threshold
    qa, qr = arrival_walk(thr[0], thr[1], el(walk[:nz]), el(walk[nz:2 * nz]), el(walk[2 * nz:3 * nz]),
                          el(walk[3 * nz:]), SYM)
    f.append(ca.Function("rb_r_walk", [walk, thr], [vec(qa), vec(qr)]))
    Wn, wu, sw = sym("W", nz * nz), sym("w_used", 4), sym("still", len(STILL_WATER_SETTINGS))
    zlo, zhi = sym("lo", nz), sym("hi", nz)
    zo, pi0 = still_water(el(z), el(Wn), el(wu), el(sw), el(zlo), el(zhi), SYM)
    f.append(ca.Function("rb_r_still_water", [z, Wn, wu, sw, zlo, zhi], [vec(zo), vec([pi0])]))
    run = sym("run", 1)
    f.append(ca.Function("rb_r_saturated", [tau, hi, run], [vec([saturated_run(el(tau), el(hi), run[0], SYM)])]))
    return f
