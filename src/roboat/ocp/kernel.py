"""The compiled RTI kernel of one OCP structure, bound through ctypes.

CasADi generates the stage functions of an OCP (one shooting interval with its exact
Jacobians, the terminal and the arrival residual) as C; they are compiled together with
``csrc/rti_*.c`` (forward sensitivities, condensing, the box-constrained active-set QP, the
Riccati recursion, the one-pointer phases) into one cached library per OCP structure
(:mod:`roboat.ocp.build`). The kernel's buffers are numpy arrays owned here, gathered in
one context structure (:data:`OCP_CONTEXT`, declared once: the C header is generated from
it and the library's layout is checked against it at load). The phase state (a pending
update, prepared or not, the last QP status, failures, phase times) lives in that context
only, so whoever calls a phase, Python or the native sample, leaves it consistent.
"""

from __future__ import annotations

import ctypes
from pathlib import Path

import casadi as ca
import numpy as np

from .build import KernelUnavailable, load_cached
from .cstruct import CStruct

__all__ = ["NativeKernel", "OCP_CONTEXT", "CSRC", "ocp_header"]

CSRC = Path(__file__).with_name("csrc")
_KERNEL_PARTS = ("rti_kernel.c", "rti_qp.c", "rti_riccati.c", "rti_phases.c")  # one unit

_BUFFERS = ("X", "U", "P", "P0", "UP", "Wdu", "H", "g", "JNG", "rN", "G", "gx", "work", "Hd",
            "gd", "Fx", "JNTd", "lbx0", "ubx0", "lbu", "ubu", "lb", "ub", "act", "Lpre", "frpre",
            "nfpre", "x0", "dx0", "dw", "dxN", "fwork", "iwork", "xlast", "zero_u", "rwork")
_INT_BUFFERS = ("act", "frpre", "nfpre", "iwork")

OCP_CONTEXT = CStruct("rb_ocp", [
    *((n, "long long") for n in ("nx", "nu", "N", "np", "nfree", "nw")),
    ("dims", "const long long*"),
    *((n, "int*" if n in _INT_BUFFERS else ("const double*" if n == "Wdu" else "double*"))
      for n in _BUFFERS),
    # phase state: an update of the iterate deferred to the next shift; the last QP status
    # (>= 1 iterations, < 0 failure); failed QPs so far; how the QP was prepared (0
    # condensed, 1 Riccati); whether it is prepared; the last phase times (s)
    *((n, "long long") for n in ("pending", "status", "n_failures", "method", "prepared")),
    ("t_prepare", "double"), ("t_feedback", "double"),
])
"""The buffers and phase state of one compiled OCP: ``rb_ocp`` of ``rb_ocp.h``."""


def ocp_header() -> str:
    """``rb_ocp.h``: the context structure and the signature every phase has."""
    return ("#ifndef RB_OCP_H\n#define RB_OCP_H\n#include <stddef.h>\n" + OCP_CONTEXT.c_definition()
            + "/* every phase has this signature (unused ints are ignored) */\n"
              "typedef int (*rb_ocp_fn)(rb_ocp* o, int a, int b);\n#endif\n")


def _build(functions: list[ca.Function], has_init: bool, tag: str, dims: tuple[int, ...],
           has_arrival: bool = False) -> ctypes.CDLL:
    kernel_src = "\n".join((CSRC / f).read_text() for f in _KERNEL_PARTS).replace(
        "/* RB_OCP_H_TEXT */", ocp_header())
    defines = "".join(f"#define RB_D{i} {int(v)}\n" for i, v in enumerate(dims))

    def write(tmp: Path) -> Path:
        cg = ca.CodeGenerator(f"rb_{tag}.c", {"with_header": False})
        for f in functions:
            cg.add(f)
        src = Path(cg.generate(str(tmp) + "/"))
        with open(src, "a") as fh:
            fh.write("\n#define RB_HAS_INIT 1\n" if has_init else "\n")
            fh.write("#define RB_HAS_ARRIVAL 1\n" if has_arrival else "")
            fh.write(defines)
            fh.write(kernel_src)
            fh.write(OCP_CONTEXT.c_layout_function())
        return src

    key_text = ("".join(f.serialize() for f in functions) + kernel_src + defines + ca.__version__
                + ("arrival" if has_arrival else ""))
    return load_cached(tag, key_text, write, (OCP_CONTEXT,))


def _check(a: np.ndarray, shape: tuple[int, ...], what: str) -> np.ndarray:
    """``a`` as a C-contiguous float64 array of exactly ``shape`` (checked before its
    pointer goes to C)."""
    arr = np.ascontiguousarray(a, dtype=np.float64)
    if arr.shape != shape:
        raise ValueError(f"{what} must have shape {shape} (got {np.shape(a)})")
    return arr


class NativeKernel:
    """The compiled preparation and feedback phases of one OCP structure.

    The kernel owns the iterate and parameter buffers (:attr:`X`, :attr:`U`, :attr:`P`,
    :attr:`P0`, :attr:`UP`, bounds) so their addresses are fixed and each phase is one
    native call with the context pointer :attr:`ctx_ptr`; :attr:`fn_addr` holds the
    phases' addresses for native callers (which must keep this object alive while they
    use them).

    Parameters
    ----------
    stage, term : casadi.Function
        ``rb_stage(x, u, p) -> (x_next, A, B, r, Jx, Ju)`` and ``rb_term(x, p) -> (rN, JN)``.
    init : casadi.Function, optional
        ``rb_init(x0, p0) -> (r0, J0)``.
    dims : tuple of int
        ``(nx, nu, N, n_p, nr, nrN, nr0, n_p0, nfree)``.
    du_weight : ndarray (nu,), optional
        Input-rate weights (residual ``W (u_k - u_{k-1})``).
    tag : str
        Name used for the cached library.
    riccati : bool
        Allow the Riccati path (QPs with box bounds only).
    arrival : casadi.Function, optional
        ``rb_arrival``: the filtering update of an estimator's arrival cost
        (:func:`~roboat.ocp.rti_functions.arrival_function`), run by :meth:`mhe_shift`.

    Raises
    ------
    KernelUnavailable
        The library cannot be built or loaded, or its layout is not this one.
    """

    def __init__(self, stage: ca.Function, term: ca.Function, init: ca.Function | None,
                 dims: tuple[int, ...], du_weight: np.ndarray | None, tag: str,
                 riccati: bool = True, arrival: ca.Function | None = None):
        funcs = [stage, term] + ([init] if init is not None else []) + ([arrival] if arrival is not None else [])
        lib = _build(funcs, init is not None, tag, tuple(int(v) for v in dims), arrival is not None)
        self.path = Path(lib._name)
        self.lib = lib
        """The loaded library (its entry points are documented in ``csrc/``)."""
        self._dims = np.asarray(dims, dtype=np.int64)
        nx, nu, N, n_p, nr, nrN, nr0, n_p0, nfree = (int(v) for v in dims)
        self.nx, self.nu, self.N, self.n_p, self.n_p0 = nx, nu, N, n_p, n_p0
        ncol = nx + N * nu
        nw = ncol - (nx - nfree)
        self.nw = nw
        vp = ctypes.c_void_p
        try:
            lib.roboat_work_size.restype = ctypes.c_longlong
            lib.roboat_work_size.argtypes = [vp]
            lib.roboat_nxp.restype = ctypes.c_longlong
            lib.roboat_riccati_size.restype = ctypes.c_longlong
            for name, nargs in (("roboat_dyn", 6), ("roboat_term", 5)):
                f = getattr(lib, name)
                f.restype = ctypes.c_int
                f.argtypes = [vp] * nargs
            phases = {name: getattr(lib, f"roboat_ocp_{name}")
                      for name in ("prepare", "feedback", "shift", "mhe_shift", "condense")}
        except AttributeError as exc:
            raise KernelUnavailable(f"{self.path.name} lacks a kernel entry point ({exc})") from exc
        nwork = int(lib.roboat_work_size(self._dims.ctypes.data))
        self._work = np.zeros(nwork + 16)
        self._scratch = np.zeros(nwork + 16)  # for dynamics()/terminal(): never the QP's work
        self._fwork = np.zeros(nw * nw + 4 * nw + nrN + nwork + 16)
        self._iwork = np.zeros(2 * nw + 4, dtype=np.int32)
        # problem data owned here (fixed addresses)
        self.X = np.zeros((N + 1, nx))
        self._U = np.zeros((N, max(nu, 1)))
        self.U = self._U[:, :nu] if nu else self._U[:, :0]
        self.P = np.zeros((N + 1, n_p))
        self.P0 = np.zeros(max(n_p0, 1))
        self.UP = np.zeros(max(nu, 1))
        self.lb = np.zeros(nw)
        self.ub = np.zeros(nw)
        self.x0 = np.zeros(nx)
        """The initial state of a fixed-x0 problem (feedback computes ``dx0 = x0 - X[0]``)."""
        self.dx0 = np.zeros(nx)
        # outputs
        self.H = np.zeros((ncol, ncol))
        self.g = np.zeros(ncol)
        self.JNG = np.zeros((nrN, ncol))
        self.rN = np.zeros(nrN)
        nxp = int(lib.roboat_nxp())
        # sensitivities by columns, zero-padded (the kernel's layout); GT is the (N+1, nx,
        # ncol) view: GT[k] = d x_k / d [x_0, u_0..u_{N-1}]
        self.G = np.zeros((N + 1, ncol, nxp))
        self.GT = self.G[:, :, :nx].transpose(0, 2, 1)
        self.gx = np.zeros((N + 1, nx))
        self.Hd = np.zeros((nw, nw))
        self.gd = np.zeros(nw)
        self.Fx = np.zeros((nw, nx))
        self.JNTd = np.zeros((nw, nrN))
        self.dw = np.zeros(nw)
        self.dxN = np.zeros(nx)
        self.act = np.zeros(nw, dtype=np.int32)
        self._Lpre = np.zeros(nw * nw + 1)
        self._frpre = np.zeros(nw + 1, dtype=np.int32)
        self._nfpre = np.full(1, -1, dtype=np.int32)
        self._wdu = None if du_weight is None else _check(du_weight, (nu,), "du_weight")
        self._xn = np.zeros(nx)
        self._rterm = np.zeros(nrN)
        self._zero_u = np.zeros(max(nu, 1))
        self.lbx0 = np.zeros(nx)
        self.ubx0 = np.zeros(nx)
        self.lbu = np.zeros(max(nu, 1))
        self.ubu = np.zeros(max(nu, 1))
        self._xlast = np.zeros(nx)
        self._rwork = np.zeros(int(lib.roboat_riccati_size()) + 8) if riccati else None
        c = OCP_CONTEXT.ctype()
        c.nx, c.nu, c.N, c.np, c.nfree, c.nw = nx, nu, N, n_p, nfree, nw
        arrays = {"dims": self._dims, "X": self.X, "U": self._U, "P": self.P, "P0": self.P0,
                  "UP": self.UP, "Wdu": self._wdu, "H": self.H, "g": self.g, "JNG": self.JNG,
                  "rN": self.rN, "G": self.G, "gx": self.gx, "work": self._work, "Hd": self.Hd,
                  "gd": self.gd, "Fx": self.Fx, "JNTd": self.JNTd, "lbx0": self.lbx0,
                  "ubx0": self.ubx0, "lbu": self.lbu, "ubu": self.ubu, "lb": self.lb,
                  "ub": self.ub, "act": self.act, "Lpre": self._Lpre, "frpre": self._frpre,
                  "nfpre": self._nfpre, "x0": self.x0, "dx0": self.dx0, "dw": self.dw, "dxN": self.dxN,
                  "fwork": self._fwork, "iwork": self._iwork, "xlast": self._xlast,
                  "zero_u": self._zero_u, "rwork": self._rwork}
        for name, arr in arrays.items():
            setattr(c, name, None if arr is None else arr.ctypes.data)
        self.ctx = c
        self.ctx_ptr = ctypes.addressof(c)
        self.fn_addr: dict[str, int] = {}
        for name, f in phases.items():
            f.restype = ctypes.c_int
            f.argtypes = [vp, ctypes.c_int, ctypes.c_int]
            self.fn_addr[name] = ctypes.cast(f, vp).value or 0
        self._phase = phases
        self._dyn, self._term = lib.roboat_dyn, lib.roboat_term
        self._dims_ptr, self._X_ptr, self._U_ptr, self._P_ptr = (
            self._dims.ctypes.data, self.X.ctypes.data, self._U.ctypes.data, self.P.ctypes.data)
        self._zero_u_ptr = self._zero_u.ctypes.data
        self._scratch_ptr = self._scratch.ctypes.data
        self._xn_ptr = self._xn.ctypes.data
        self._row_x, self._row_p, self._row_u = self.X.strides[0], self.P.strides[0], self._U.strides[0]

    # ------------------------------------------------------------------ phases
    def prepare(self) -> None:
        """Linearise and factor the QP for the next feedback: by the Riccati recursion when
        no bound is active in the warm start (and the problem allows it), else condensed
        (:meth:`prepare_full`). One native call."""
        rc = self._phase["prepare"](self.ctx_ptr, 0, 0)
        if rc != 0:
            raise RuntimeError(f"RTI kernel failed in preparation (code {rc})")

    def prepare_full(self) -> None:
        """Linearise, condense, form the decision-space QP, its bounds and the factor of
        its warm-start free block: one native call."""
        rc = self._phase["condense"](self.ctx_ptr, 0, 0)
        if rc != 0:
            raise RuntimeError(f"RTI kernel failed in preparation (code {rc})")

    @property
    def condensed(self) -> bool:
        """Whether the QP data (H, G, ...) describe the prepared QP (else it was factored
        by the Riccati recursion)."""
        return self.ctx.method == 0

    def feedback(self, fixed_x0: bool, use_term: bool) -> int:
        """Feedback on the prepared QP (from the initial state :attr:`x0` when ``fixed_x0``; ``use_term``:
        the terminal residual re-evaluated with the newest data): ``u_0`` and ``x_N`` of
        the iterate are updated, the rest waits for the next shift. Returns the QP status
        (>= 1 iterations, < 0 failure; a failure is counted in :attr:`ctx`)."""
        return int(self._phase["feedback"](self.ctx_ptr, int(fixed_x0), int(use_term)))

    def apply_and_shift(self, fixed_x0: bool, shift: bool, x_last: np.ndarray | None = None) -> None:
        """Apply the deferred update of the last feedback (if any) and, with ``shift``, move
        the horizon one interval on (the last state is ``x_last`` or the model's
        prediction)."""
        if x_last is not None:
            self._xlast[:] = _check(x_last, (self.nx,), "x_last")
        mode = 0 if not shift else (2 if x_last is not None else 1)
        if self._phase["shift"](self.ctx_ptr, int(fixed_x0), mode):
            raise RuntimeError("RTI kernel: shift failed")

    def mhe_shift(self, clear_from: int, arrival: bool = False) -> None:
        """Estimator shift: pending update, the arrival prior (``P0[:nx] = X[1]``, or with
        ``arrival`` the filtering update of ``(m, W)``), prediction past the window, shift,
        and zero the new last stage's parameters from ``clear_from``."""
        if self._phase["mhe_shift"](self.ctx_ptr, int(clear_from), int(bool(arrival))):
            raise RuntimeError("RTI kernel: estimator shift failed")

    def discard(self) -> None:
        """Forget a pending update and the warm-start active set (before a cold start)."""
        self.ctx.pending = 0
        self.ctx.prepared = 0
        self.act[:] = 0

    # ------------------------------------------------------------------ evaluations
    def dynamics_row(self, kx: int, ku: int | None, kp: int) -> np.ndarray:
        """``F(X[kx], U[ku] (zeros if None), P[kp])``."""
        N = self.N
        if not (0 <= kx <= N and 0 <= kp <= N and (ku is None or 0 <= ku < N)):
            raise IndexError(f"stage index out of range (kx={kx}, ku={ku}, kp={kp}, N={N})")
        xp = self._X_ptr + kx * self._row_x
        up = self._zero_u_ptr if ku is None else self._U_ptr + ku * self._row_u
        pp = self._P_ptr + kp * self._row_p
        if self._dyn(self._dims_ptr, xp, up, pp, self._xn_ptr, self._scratch_ptr):
            raise RuntimeError("RTI kernel: dynamics evaluation failed")
        return self._xn.copy()

    def dynamics(self, x: np.ndarray, u: np.ndarray, p: np.ndarray) -> np.ndarray:
        """One shooting interval ``F(x, u, p)`` (shapes checked before the call)."""
        x = _check(x, (self.nx,), "x")
        p = _check(p, (self.n_p,), "p")
        u = self._zero_u if self.nu == 0 else _check(u, (self.nu,), "u")
        if self._dyn(self._dims_ptr, x.ctypes.data, u.ctypes.data, p.ctypes.data,
                     self._xn_ptr, self._scratch_ptr):
            raise RuntimeError("RTI kernel: dynamics evaluation failed")
        return self._xn.copy()

    def terminal(self, x: np.ndarray, p: np.ndarray) -> np.ndarray:
        """The terminal residual ``rN(x, p)`` (shapes checked before the call)."""
        x = _check(x, (self.nx,), "x")
        p = _check(p, (self.n_p,), "p")
        if self._term(self._dims_ptr, x.ctypes.data, p.ctypes.data, self._rterm.ctypes.data,
                      self._scratch_ptr):
            raise RuntimeError("RTI kernel: residual evaluation failed")
        return self._rterm.copy()
