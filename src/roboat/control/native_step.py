"""One LB-NMPC sample in native code: the common case of :class:`roboat.control.lbnmpc.LBNMPC`.

``csrc/lbnmpc_step.c`` runs the feedback phase (input-stream check, NMHE gating and
feedback, NMPC feedback, allocation by the pseudo-inverse) and the preparation phase
(both horizons shifted and linearised) as one native call each, on the buffers of the two
compiled OCP kernels. Whatever it does not cover (the first sample, a missing, rejected
or implausible measurement, a force that was not applied as sent, a non-finite
estimate or command, saturated allocation, a reference that jumps) it hands back to
the Python implementation, which stays the reference: a feedback call returns how far
it got and Python continues from there. Results are the same to rounding (~1e-14:
numpy and C sum in different orders; tests).
"""

from __future__ import annotations

import ctypes
from typing import TYPE_CHECKING

import numpy as np

from ..ocp.codegen import KernelUnavailable, build_plain

if TYPE_CHECKING:
    from .lbnmpc import LBNMPC

__all__ = ["NativeStep", "DONE", "PY_START", "PY_ESTIMATE", "PY_TAU", "PY_ALLOC"]

DONE, PY_START, PY_ESTIMATE, PY_TAU, PY_ALLOC = range(5)
_MAXP, _MAXM = 16, 512

_d, _ll, _vp = ctypes.c_double, ctypes.c_longlong, ctypes.c_void_p


class _Lb(ctypes.Structure):
    """``rb_lb`` of ``csrc/lbnmpc_step.c``."""

    _fields_ = [
        ("mhe", _vp), ("mpc", _vp),
        ("mhe_prepare", _vp), ("mhe_feedback", _vp), ("mhe_shift", _vp),
        ("mpc_prepare", _vp), ("mpc_feedback", _vp), ("mpc_shift", _vp),
        ("w_meas", _d * 4), ("range", _d * 4), ("gates", _d * 3), ("Ts", _d),
        ("resync_after", _ll), ("ny_meas", _ll), ("c_tau", _ll),
        ("n_samples", _ll), ("rejected_run", _ll), ("missing_run", _ll),
        ("vmax", _d), ("q_run", _d * 6),
        ("m", _ll), ("full_rank", _ll),
        ("B_pinv", _vp), ("B", _vp), ("f_min", _vp), ("f_max", _vp), ("lo", _vp), ("hi", _vp),
        ("w_tau", _d * 3), ("tau_tol_rel", _d),
        ("y", _d * 7), ("ny", _ll), ("have_f_prev", _ll), ("tau_applied", _d * 3),
        ("x_hat", _d * 6), ("p_hat", _d * _MAXP), ("tau", _d * 3),
        ("forces", _vp), ("xref_last", _d * 6),
        ("solver_failures", _ll), ("mhe_failed", _ll), ("mpc_failed", _ll),
        ("t_mhe_fb", _d), ("t_mpc_fb", _d), ("t_alloc", _d), ("t_mhe_prep", _d),
        ("t_mpc_prep", _d),
    ]


_lib: ctypes.CDLL | None = None


def _library() -> ctypes.CDLL:
    global _lib
    if _lib is None:
        from pathlib import Path

        src = Path(__file__).with_name("csrc") / "lbnmpc_step.c"
        lib = ctypes.CDLL(str(build_plain(src, "lbstep")))
        for name in ("rb_lb_feedback", "rb_lb_prepare"):
            f = getattr(lib, name)
            f.restype = ctypes.c_int
            f.argtypes = [_vp]
        lib.rb_lb_step.restype = ctypes.c_int
        lib.rb_lb_step.argtypes = [_vp, _vp]
        _lib = lib
    return _lib


def _field(s: _Lb, name: str) -> np.ndarray:
    """A numpy view of a fixed-size array field of the structure."""
    return np.ctypeslib.as_array(getattr(s, name))


class NativeStep:
    """The native sample of one :class:`~roboat.control.lbnmpc.LBNMPC` (built by it).

    Raises :class:`~roboat.ocp.codegen.KernelUnavailable` when the configuration is not
    covered (then the controller runs in Python alone).
    """

    def __init__(self, ctrl: "LBNMPC"):
        from .mhe import _NY, _RANGE

        m, c = ctrl.mhe.solver, ctrl.mpc.solver
        if m._kernel is None or c._kernel is None:
            raise KernelUnavailable("the native sample needs both compiled kernels")
        if c._ns:
            raise KernelUnavailable("soft state bounds are solved in Python (DAQP)")
        if ctrl.mhe.nz != ctrl.mpc.nz or ctrl.mhe.nz - 6 > _MAXP or c.ocp.nu != 3:
            raise KernelUnavailable("the native sample does not cover this model")
        if ctrl.mhe.w_meas.shape[0] != _NY:
            raise KernelUnavailable("the native sample needs the 4 measured channels")
        self.lib = _library()
        s = _Lb()
        mk, ck = m._kernel, c._kernel
        s.mhe, s.mpc = mk.ctx_ptr, ck.ctx_ptr
        s.mhe_prepare, s.mhe_feedback, s.mhe_shift = (mk.fn_addr["prepare"], mk.fn_addr["feedback"],
                                                      mk.fn_addr["mhe_shift"])
        s.mpc_prepare, s.mpc_feedback, s.mpc_shift = (ck.fn_addr["prepare"], ck.fn_addr["feedback"],
                                                      ck.fn_addr["shift"])
        est = ctrl.mhe
        _field(s, "range")[:] = _RANGE
        s.ny_meas, s.c_tau = _NY, 2 * _NY
        s.vmax = 3.0
        self.s = s
        self.sync_settings(ctrl)
        self.ptr = ctypes.addressof(s)
        self.y = _field(s, "y")
        self.x_hat = _field(s, "x_hat")
        self.p_hat = _field(s, "p_hat")[: est.nz - 6]
        self.tau = _field(s, "tau")
        self.tau_applied = _field(s, "tau_applied")
        self.xref_last = _field(s, "xref_last")
        # x_hat (6), p_hat (16), tau (3) are adjacent: one copy returns all three
        off = _Lb.x_hat.offset
        assert _Lb.tau.offset == off + 8 * (6 + _MAXP)
        self._est_block = np.ctypeslib.as_array((ctypes.c_double * (9 + _MAXP)).from_address(
            ctypes.addressof(s) + off))
        self._npar = est.nz - 6
        self._t = (ctypes.c_double * 5).from_address(ctypes.addressof(s) + _Lb.t_mhe_fb.offset)
        self.times = np.ctypeslib.as_array(self._t)
        self._fb, self._prep = self.lib.rb_lb_feedback, self.lib.rb_lb_prepare
        self._step = self.lib.rb_lb_step
        self._prep_rc = ctypes.c_int(0)
        self._prep_rc_ptr = ctypes.addressof(self._prep_rc)
        self._ny = -1
        self.set_allocator(ctrl.allocator)

    def sync_settings(self, ctrl: "LBNMPC") -> None:
        """Copy the estimator's gating settings and the controller's weights (again)."""
        s, est = self.s, ctrl.mhe
        _field(s, "w_meas")[:] = est.w_meas
        _field(s, "gates")[:] = est.gates
        s.Ts, s.resync_after = est.Ts, est.resync_after
        _field(s, "q_run")[:] = ctrl.mpc._q
        self.settings_version = est._settings_version

    def set_allocator(self, alloc) -> None:  # noqa: ANN001 - an Allocator
        """Use this allocator's pseudo-inverse fast path (after a reconfiguration or a
        thruster failure)."""
        from .allocation import _TAU_TOL_REL

        mcount = alloc.f_max.shape[0]
        if mcount > _MAXM:
            raise KernelUnavailable(f"more than {_MAXM} thrusters")
        lo, hi = np.asarray(alloc._lo_list, float), np.asarray(alloc._hi_list, float)
        self._alloc_arrays = (np.ascontiguousarray(alloc.B_pinv, dtype=float),
                              np.ascontiguousarray(alloc.B, dtype=float),
                              np.ascontiguousarray(alloc.f_min, dtype=float),
                              np.ascontiguousarray(alloc.f_max, dtype=float),
                              np.ascontiguousarray(lo), np.ascontiguousarray(hi))
        self.forces = np.zeros(mcount)
        s = self.s
        s.B_pinv, s.B, s.f_min, s.f_max, s.lo, s.hi = (a.ctypes.data for a in self._alloc_arrays)
        s.forces = self.forces.ctypes.data
        s.m, s.full_rank = mcount, int(bool(alloc._full_rank))
        _field(s, "w_tau")[:] = alloc.tau_weights
        s.tau_tol_rel = _TAU_TOL_REL

    # ------------------------------------------------------------------ phases
    def _load(self, y: np.ndarray) -> None:
        """The measurement into the native buffer (4 to 7 entries used)."""
        n = y.shape[0]
        if n >= 7:
            self.y[:] = y[:7]
            n = 7
        else:
            self.y[:n] = y
        if n != self._ny:
            self.s.ny = self._ny = n

    def feedback(self, y: np.ndarray) -> int:
        """Run the native feedback on ``y``; returns how far it got (:data:`DONE` or where
        Python continues)."""
        self._load(y)
        return self._fb(self.ptr)

    def step(self, y: np.ndarray) -> int:
        """:meth:`feedback`, then, if it completed, :meth:`prepare` (its code in
        :attr:`prepare_code`), in one native call."""
        self._load(y)
        return self._step(self.ptr, self._prep_rc_ptr)

    @property
    def prepare_code(self) -> int:
        """Return code of the preparation run by the last :meth:`step` (0: done)."""
        return self._prep_rc.value

    def results(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Copies of ``(x_hat, p_hat, tau)`` of the last native feedback."""
        b = self._est_block.copy()
        return b[:6], b[6:6 + self._npar], b[6 + _MAXP:]

    def prepare(self) -> int:
        """Native preparation (the reference moved on by one step: :attr:`xref_last`)."""
        return self._prep(self.ptr)

    # ------------------------------------------------------------------ state exchange
    def counters_to(self, est) -> None:  # noqa: ANN001 - an NMHE
        """The estimator counters the native feedback updated, into the NMHE."""
        s = self.s
        est.n_samples, est._rejected_run, est._missing_run = (int(s.n_samples), int(s.rejected_run),
                                                              int(s.missing_run))

    def counters_from(self, est) -> None:  # noqa: ANN001 - an NMHE
        """The NMHE's counters after a Python sample, into the native state."""
        s = self.s
        s.n_samples, s.rejected_run, s.missing_run = est.n_samples, est._rejected_run, est._missing_run
