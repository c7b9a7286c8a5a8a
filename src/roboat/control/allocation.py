"""Thrust allocation: map a generalised force request to thruster forces.

The platform's generalised force ``tau = [tau_u, tau_v, tau_r]`` (N, N, N m)
is produced by the signed thruster forces ``f`` (N, one per thruster) as
``tau = B @ f`` where ``B`` is a 3 x m matrix whose column for a thruster at
``(x, y)`` pushing along the unit direction ``(d_x, d_y)`` is
``[d_x, d_y, x * d_y - y * d_x]``.

:class:`Allocator` first tries the minimum-energy pseudo-inverse (eq. 16),
then a bounded quadratic program (daqp) and finally a scaled pseudo-inverse
fallback. Whatever happens, the returned forces are finite and within the
thruster limits.
"""

from __future__ import annotations

from dataclasses import dataclass
from math import isfinite
from operator import le

import daqp
import numpy as np
from numpy.typing import ArrayLike

from . import rules
from .rules import ARRAY, FLOAT

__all__ = ["AllocationResult", "Allocator", "characteristic_length",
           "pseudo_inverse", "reachable_tau_box"]

_EPS_REL = 1e-8  # relative Tikhonov weight of the "closest tau" QP
_F_TOL_REL = 1e-9  # tolerance on the force limits (relative to the limits)
_TAU_TOL_REL = 1e-6  # tolerance on reproducing tau (relative, weighted norm)
_PRIMAL_TOL = 1e-9  # daqp primal feasibility tolerance


def _check_B(B: ArrayLike) -> np.ndarray:
    """Return ``B`` as a C-contiguous float array, validating shape/values."""
    arr = np.array(B, dtype=np.float64, order="C")
    if arr.ndim != 2 or arr.shape[0] != 3 or arr.shape[1] < 1:
        raise ValueError(f"B must be a 3 x m matrix (m >= 1), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError("B must contain only finite values")
    return arr


def pseudo_inverse(B: ArrayLike) -> np.ndarray:
    """Minimum-energy right pseudo-inverse ``B^+ = B^T (B B^T)^-1`` (eq. 16).

    ``B^+ @ tau`` is the force vector of least ``sum(f_i**2)`` satisfying
    ``B @ f = tau`` (thruster limits are ignored).

    Parameters
    ----------
    B : array_like, shape (3, m)
        Thrust configuration matrix.

    Returns
    -------
    numpy.ndarray, shape (m, 3)
        The pseudo-inverse, with ``B @ B_pinv == I``.

    Raises
    ------
    ValueError
        If ``B`` is not a finite 3 x m matrix or lacks full row rank.
    """
    arr = _check_B(B)
    rank = int(np.linalg.matrix_rank(arr))
    if rank < 3:
        raise ValueError(
            f"B has rank {rank} < 3: the thrusters cannot produce every tau")
    # (B B^T) is symmetric, so B^T (B B^T)^-1 = solve(B B^T, B)^T.
    return np.ascontiguousarray(np.linalg.solve(arr @ arr.T, arr).T)


def characteristic_length(B: ArrayLike) -> float:
    """Characteristic arm length ``L`` of a platform, from its ``B`` matrix.

    ``L = sqrt(sum_i B[2, i]**2 / sum_i (B[0, i]**2 + B[1, i]**2))``; for unit
    thrust directions this is the RMS moment arm of the thrusters about the
    centre of mass. It is invariant to scaling the columns of ``B`` and scales
    with the length unit. Returns 1.0 if no thruster produces any moment.
    """
    arr = _check_B(B)
    force_sq = float(np.sum(arr[:2] ** 2))
    moment_sq = float(np.sum(arr[2] ** 2))
    if force_sq <= 0.0 or moment_sq <= 0.0:
        return 1.0
    return float(np.sqrt(moment_sq / force_sq))


def _check_limit(value: ArrayLike, name: str, m: int) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        arr = np.full(m, float(arr))
    elif arr.shape != (m,):
        raise ValueError(f"{name} must be a scalar or an array of shape ({m},) "
                         f"(one entry per thruster), got shape {arr.shape}")
    else:
        arr = arr.copy()
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must contain only finite values (N)")
    return arr


def reachable_tau_box(B: ArrayLike, f_min: ArrayLike = -35.0,
                      f_max: ArrayLike = 35.0) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned bounding box of the reachable set ``{B f : f_min <= f <= f_max}``.

    ``tau_hi[k]`` is the largest ``tau[k]`` achievable when the other two
    components are left free (similarly ``tau_lo[k]``); a tau outside this box
    is certainly unreachable, one inside it may or may not be.

    Parameters
    ----------
    B : array_like, shape (3, m)
        Thrust configuration matrix.
    f_min, f_max : float or array_like, shape (m,)
        Thruster force limits (N).

    Returns
    -------
    tau_lo, tau_hi : numpy.ndarray, shape (3,)
        Per-axis minimum and maximum achievable tau.
    """
    arr = _check_B(B)
    m = arr.shape[1]
    a, b = arr * _check_limit(f_min, "f_min", m), arr * _check_limit(f_max, "f_max", m)
    return np.minimum(a, b).sum(axis=1), np.maximum(a, b).sum(axis=1)


@dataclass(frozen=True)
class AllocationResult:
    """Outcome of one allocation.

    Attributes
    ----------
    forces : numpy.ndarray, shape (m,)
        Thruster forces (N), always finite and within the limits.
    tau : numpy.ndarray, shape (3,)
        Achieved generalised force ``B @ forces``.
    tau_requested : numpy.ndarray, shape (3,)
        The requested generalised force (a copy).
    saturated : bool
        True when the request could not be reproduced within the limits.
    method : str
        ``"pinv"``, ``"qp"`` or ``"fallback"``.
    """

    forces: np.ndarray
    tau: np.ndarray
    tau_requested: np.ndarray
    saturated: bool
    method: str


class Allocator:
    """Bounded thrust allocator for a platform.

    Parameters
    ----------
    B : array_like, shape (3, m)
        Thrust configuration matrix.
    f_min, f_max : float or array_like, shape (m,), default -35.0 / 35.0
        Per-thruster force limits (N), finite, ``f_min <= f_max``. A failed
        thruster has ``f_min == f_max == 0``.
    tau_weights : array_like, shape (3,), optional
        Positive weights ``w`` defining the distance between generalised
        forces, ``||diag(w) (tau_a - tau_b)||_2``. Default
        ``(1, 1, 1 / L)`` with ``L = characteristic_length(B)``, so that an
        error of ``L`` N m in yaw counts like 1 N in surge or sway (scale-free).

    Notes
    -----
    ``allocate(tau)`` proceeds as follows.

    1. ``f = B_pinv @ tau``; if within limits this is the minimum-energy
       allocation (method ``"pinv"``). ``B_pinv`` is eq. 16 over the *working*
       thrusters (``f_min < f_max``), zero rows for fixed ones. If those
       columns lose full row rank, ``numpy.linalg.pinv`` (minimum-norm
       least squares) is used instead and the fast path additionally checks
       that tau is reproduced.
    2. Minimum-energy QP ``min 0.5 ||f||^2 s.t. B f = tau, f_min <= f <= f_max``
       (method ``"qp"``, not saturated); skipped when tau lies outside
       :func:`reachable_tau_box`.
    3. If infeasible, the *closest* reachable tau:
       ``min 0.5 ||W (B f - tau)||^2 + 0.5 eps ||f||^2`` s.t. the bounds, with
       ``W = diag(tau_weights)`` and ``eps = 1e-8 * ||B^T W^2 B||_2`` (a tiny
       regulariser making ``f`` unique; among allocations achieving the
       closest tau it approximately prefers least energy). Method ``"qp"``,
       saturated. "Closest" thus means least ``||W (tau_achieved - tau)||_2``;
       with the default weights the yaw error is measured as the equivalent
       force ``tau_r / L`` at the characteristic arm ``L``.
    4. If daqp fails or returns non-finite values: the pseudo-inverse
       allocation scaled by the largest factor in (0, 1] that fits the limits,
       then clipped (pure clipping when no positive factor fits, e.g. when 0
       is outside a thruster's limits). Non-finite tau gives zero forces
       (clipped to the limits). Method ``"fallback"``, saturated.

    QP outputs are clipped to the limits to remove solver tolerance; the
    reported ``tau`` is always recomputed as ``B @ forces`` and ``saturated``
    means ``||W (tau - tau_requested)|| > 1e-6 max(1, ||W tau_requested||)``
    (always True for ``"fallback"``).
    """

    def __init__(self, B: ArrayLike, f_min: ArrayLike = -35.0, f_max: ArrayLike = 35.0,
                 tau_weights: ArrayLike | None = None) -> None:
        self._B = _check_B(B)
        m = self._B.shape[1]
        self._f_min = _check_limit(f_min, "f_min", m)
        self._f_max = _check_limit(f_max, "f_max", m)
        bad = np.flatnonzero(self._f_min > self._f_max)
        if bad.size:
            raise ValueError(f"f_min must be <= f_max for every thruster; "
                             f"violated at thruster(s) {bad.tolist()}")
        if tau_weights is None:
            w = np.array([1.0, 1.0, 1.0 / characteristic_length(self._B)])
        else:
            w = np.array(tau_weights, dtype=np.float64)
            if w.shape != (3,) or not np.all(np.isfinite(w)) or np.any(w <= 0):
                raise ValueError("tau_weights must be 3 finite, strictly positive "
                                 f"values (surge, sway, yaw), got {tau_weights!r}")
        self._w = w
        for arr in (self._B, self._f_min, self._f_max, self._w):
            arr.flags.writeable = False

        # Pseudo-inverse over the working thrusters.
        working = self._f_max > self._f_min
        Bw = self._B[:, working]
        self._full_rank = bool(working.any()) and np.linalg.matrix_rank(Bw) == 3
        pinv = np.zeros((m, 3))
        if self._full_rank:
            pinv[working] = pseudo_inverse(Bw)
        elif working.any():
            pinv[working] = np.linalg.pinv(Bw)
        self._B_pinv = pinv
        self._B_pinv.flags.writeable = False

        scale = max(1.0, float(np.max(np.abs(np.r_[self._f_min, self._f_max]))))
        tol = _F_TOL_REL * scale
        self._f_lo_tol, self._f_hi_tol = self._f_min - tol, self._f_max + tol
        self._B_pinv_T = np.ascontiguousarray(pinv.T)
        for arr in (self._f_lo_tol, self._f_hi_tol, self._B_pinv_T):
            arr.flags.writeable = False
        self._contains_zero = (self._f_min <= 0.0) & (self._f_max >= 0.0)

        # QP data (precomputed).
        self._H_eq = np.eye(m)
        self._B_qp = self._B.copy()  # daqp needs writeable buffers
        self._g0 = np.zeros(m)
        self._sense_eq = np.r_[np.zeros(m, np.int32), np.full(3, 5, np.int32)]
        self._BtW2 = np.ascontiguousarray(self._B.T * w**2)  # B^T W^2, (m, 3)
        Hc = self._BtW2 @ self._B
        eps = _EPS_REL * max(float(np.linalg.norm(Hc, 2)), 1e-300)
        self._H_closest = Hc + eps * np.eye(m)
        self._A_none = np.zeros((0, m))
        self._sense_box = np.zeros(m, np.int32)
        lo, hi = reachable_tau_box(self._B, self._f_min, self._f_max)
        self._box = ((lo - 1e-9 * (1.0 + abs(lo))).tolist(),
                     (hi + 1e-9 * (1.0 + abs(hi))).tolist())

    # -- properties ---------------------------------------------------------
    @property
    def B(self) -> np.ndarray:
        """Thrust configuration matrix, shape (3, m) (read-only)."""
        return self._B

    @property
    def B_pinv(self) -> np.ndarray:
        """Pseudo-inverse over the working thrusters, shape (m, 3) (read-only)."""
        return self._B_pinv

    @property
    def f_min(self) -> np.ndarray:
        """Lower force limits (N), shape (m,) (read-only)."""
        return self._f_min

    @property
    def f_max(self) -> np.ndarray:
        """Upper force limits (N), shape (m,) (read-only)."""
        return self._f_max

    @property
    def tau_weights(self) -> np.ndarray:
        """Weights ``w`` of the tau distance ``||diag(w) dtau||`` (read-only)."""
        return self._w

    @property
    def limits_with_tolerance(self) -> tuple[np.ndarray, np.ndarray]:
        """``(lo, hi)``: the force limits widened by the solver tolerance; a pseudo-inverse
        force within them is accepted (read-only)."""
        return self._f_lo_tol, self._f_hi_tol

    @property
    def full_rank(self) -> bool:
        """Whether the working thrusters can produce every tau (else the pseudo-inverse is
        the least-squares one and its result is checked)."""
        return self._full_rank

    tau_tolerance = _TAU_TOL_REL
    """Relative tolerance of reproducing tau (weighted norm)."""

    def without_thruster(self, index: int) -> "Allocator":
        """A new allocator with thruster ``index`` failed (limits 0, the others share its
        work)."""
        n = self._f_max.shape[0]
        if isinstance(index, bool) or not isinstance(index, (int, np.integer)) or not 0 <= index < n:
            raise ValueError(f"thruster index must be an integer in [0, {n - 1}] (got {index!r})")
        lo, hi = self._f_min.copy(), self._f_max.copy()
        lo[index] = hi[index] = 0.0
        return self.with_limits(lo, hi)

    # -- API ----------------------------------------------------------------
    def with_limits(self, f_min: ArrayLike | None = None,
                    f_max: ArrayLike | None = None) -> Allocator:
        """Return a new allocator with other limits (``None`` keeps the current).

        The tau weights are kept, so "closest" keeps the same meaning.
        """
        return Allocator(self._B, self._f_min if f_min is None else f_min,
                         self._f_max if f_max is None else f_max, tau_weights=self._w)

    def tau_distance(self, tau_a: ArrayLike, tau_b: ArrayLike) -> float:
        """Weighted distance ``||diag(tau_weights) (tau_a - tau_b)||_2``."""
        d = np.asarray(tau_a, dtype=np.float64) - np.asarray(tau_b, dtype=np.float64)
        return float(np.linalg.norm(self._w * d))

    def allocate(self, tau: ArrayLike) -> AllocationResult:
        """Allocate thruster forces for the requested generalised force.

        Parameters
        ----------
        tau : array_like, shape (3,)
            Requested ``[tau_u (N), tau_v (N), tau_r (N m)]``.

        Returns
        -------
        AllocationResult
            Forces always finite and within ``[f_min, f_max]``.

        Raises
        ------
        ValueError
            If ``tau`` does not have shape (3,).
        """
        tau_req = np.array(tau, dtype=np.float64)
        if tau_req.shape != (3,):
            raise ValueError(f"tau must have shape (3,), got {tau_req.shape}")
        if not isfinite(sum(tau_req.tolist())):  # cheap screen, exact check below
            if not np.all(np.isfinite(tau_req)):
                return self._fallback(tau_req, finite=False)
            return self._qp(tau_req)  # huge but finite
        tl = tau_req.tolist()
        f, ok = rules.allocate_pinv(self._B_pinv_T, tl, self._f_lo_tol, self._f_hi_tol,
                                    self._f_min, self._f_max, ARRAY)
        if ok.all():
            achieved = self._B.dot(f)
            if self._full_rank or self._close(achieved, tau_req):
                return AllocationResult(f, achieved, tau_req, False, "pinv")
        return self._qp(tau_req)

    # -- internals ----------------------------------------------------------
    def _close(self, achieved: np.ndarray, tau: np.ndarray) -> bool:
        """Whether ``achieved`` reproduces ``tau`` (relative weighted norm)."""
        return bool(rules.reproduces(achieved.tolist(), tau.tolist(), self._w.tolist(),
                                     _TAU_TOL_REL, FLOAT))

    def _result(self, x: np.ndarray, tau: np.ndarray, method: str) -> AllocationResult:
        f = np.minimum(np.maximum(x, self._f_min), self._f_max)
        achieved = self._B.dot(f)
        sat = not self._close(achieved, tau)
        return AllocationResult(f, achieved, tau, sat, method)

    def _solve(self, H: np.ndarray, g: np.ndarray, A: np.ndarray, bu: np.ndarray,
               bl: np.ndarray, sense: np.ndarray) -> np.ndarray | None:
        """Call daqp; return the solution, or None on failure/non-finite output."""
        x, _, flag, _ = daqp.solve(H, g, A, bu, bl, sense, primal_tol=_PRIMAL_TOL)
        x = np.asarray(x, dtype=np.float64)
        ok = flag >= 1 and x.shape == self._g0.shape and isfinite(x.sum())
        return x if ok else None

    def _qp(self, tau: np.ndarray) -> AllocationResult:
        """Minimum-energy exact QP, else closest-tau QP, else fallback."""
        tl, (lo, hi) = tau.tolist(), self._box
        try:
            if all(map(le, lo, tl)) and all(map(le, tl, hi)):  # maybe reachable
                x = self._solve(self._H_eq, self._g0, self._B_qp,
                                np.concatenate((self._f_max, tau)),
                                np.concatenate((self._f_min, tau)), self._sense_eq)
                if x is not None:
                    res = self._result(x, tau, "qp")
                    if not res.saturated:
                        return res
            x = self._solve(self._H_closest, -self._BtW2.dot(tau), self._A_none,
                            self._f_max.copy(), self._f_min.copy(), self._sense_box)
            if x is not None:
                return self._result(x, tau, "qp")
        except Exception:  # noqa: BLE001 - the allocator must never crash
            pass
        return self._fallback(tau, finite=True)

    def _fallback(self, tau: np.ndarray, finite: bool) -> AllocationResult:
        """Scaled pseudo-inverse (or zeros for non-finite tau), clipped."""
        f = np.zeros_like(self._f_min)
        if finite:
            with np.errstate(all="ignore"):
                f = self._B_pinv @ tau
                ratio = np.where(f > 0, self._f_max / f,
                                 np.where(f < 0, self._f_min / f, np.inf))
            ratio = ratio[self._contains_zero]
            s = min(1.0, float(ratio.min())) if ratio.size else 0.0
            if s > 0.0:
                f = f * s
            f[~np.isfinite(f)] = 0.0  # overflow guard (absurdly large tau)
        f = np.minimum(np.maximum(f, self._f_min), self._f_max)
        return AllocationResult(f, self._B @ f, tau, True, "fallback")
