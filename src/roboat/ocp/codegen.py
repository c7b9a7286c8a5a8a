"""Native code for the RTI preparation phase, compiled once and cached by content hash.

The stage functions of an OCP (one shooting interval with its exact Jacobians, the
terminal and the arrival residual) are generated as C by CasADi and compiled together
with the kernel ``csrc/rti_*.c`` (states eliminated by forward sensitivities, the dense QP
formed by an O(N^2) backward recursion) into one shared library in the user's cache
directory (``$XDG_CACHE_HOME/roboat`` or ``~/.cache/roboat``; nothing needs setting).
It is called through ctypes with preallocated numpy buffers: one native call per
preparation. Without a working C compiler the caller falls back to the CasADi virtual
machine with a one-line warning.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import casadi as ca
import numpy as np

__all__ = ["cache_dir", "NativeKernel", "KernelUnavailable"]

_FLAGS = ("-O3", "-funroll-loops", "-fopenmp-simd", "-fPIC", "-shared")  # measured fastest here
_NATIVE = ("-march=native",)  # FMA/AVX where the CPU has them: prepare 48 -> 36 us measured
_CSRC = Path(__file__).with_name("csrc")
_KERNEL_PARTS = ("rti_kernel.c", "rti_qp.c", "rti_riccati.c", "rti_phases.c")  # one unit
_HEADER = _CSRC / "rb_ocp.h"
_warned = False
builds = 0
"""Native libraries compiled by this process (cache misses)."""


class KernelUnavailable(RuntimeError):
    """The native kernel could not be built (no compiler, or it failed)."""


def cache_dir() -> Path:
    """Where compiled kernels are kept."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "roboat"


def _compiler() -> str | None:
    for cc in (os.environ.get("CC"), "gcc", "cc", "clang"):
        if cc and shutil.which(cc):
            return cc
    return None


def warn_fallback(reason: str) -> None:
    """Print the one-line fallback warning once per process."""
    global _warned
    if not _warned:
        print(f"roboat: warning: {reason}; using the CasADi virtual machine (slower, same results)",
              file=sys.stderr)
        _warned = True


def _machine_signature() -> str:
    """What a ``-march=native`` library is specific to (the cache may be shared)."""
    sig = [platform.machine(), platform.processor(), sys.platform]
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith(("flags", "model name", "Features", "CPU part")):
                    sig.append(line.strip())
                    if len(sig) > 6:
                        break
    except OSError:
        pass
    return "|".join(sig)


_CC_VERSION: dict[str, str] = {}


def _compiler_version(cc: str) -> str:
    """``cc --version`` (first line), once per process: part of the cache key."""
    if cc not in _CC_VERSION:
        try:
            out = subprocess.run([cc, "--version"], capture_output=True, text=True, timeout=60)
            _CC_VERSION[cc] = (out.stdout or out.stderr).splitlines()[0] if (out.stdout or out.stderr) else ""
        except (OSError, subprocess.SubprocessError):
            _CC_VERSION[cc] = ""
    return _CC_VERSION[cc]


def _compile_cached(tag: str, key_text: str, write_source, timeout: float) -> Path:  # noqa: ANN001
    """The cached library for ``key_text``, compiled from ``write_source(tmpdir) -> path``
    if missing: first for this CPU (``-march=native``), then portable if that fails."""
    cc = _compiler()
    if cc is None:
        raise KernelUnavailable("no C compiler found")
    blob = key_text + "|".join(_FLAGS + _NATIVE) + cc + _compiler_version(cc) + _machine_signature()
    key = hashlib.sha256(blob.encode()).hexdigest()[:20]
    d = cache_dir()
    so = d / f"roboat_{tag}_{key}.so"
    if so.exists():
        return so
    errors = []
    for flags in (_FLAGS + _NATIVE, _FLAGS):
        try:
            d.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryDirectory(dir=d) as tmp:
                src = write_source(Path(tmp))
                out = Path(tmp) / so.name
                subprocess.run([cc, *flags, str(src), "-o", str(out), "-lm"], check=True,
                               capture_output=True, timeout=timeout)
                os.replace(out, so)  # atomic: concurrent builders never see half a file
                global builds
                builds += 1
                return so
        except (OSError, subprocess.SubprocessError) as exc:
            err = getattr(exc, "stderr", b"") or b""
            errors.append(f"{exc} {err.decode(errors='replace')[:300]}")
    raise KernelUnavailable(f"compiling the {tag} kernel failed: {errors[-1]}")


def _build(functions: list[ca.Function], has_init: bool, tag: str,
           dims: tuple[int, ...]) -> Path:
    kernel_src = "\n".join((_CSRC / f).read_text() for f in _KERNEL_PARTS).replace(
        "/* RB_OCP_H_TEXT */", _HEADER.read_text())
    defines = "".join(f"#define RB_D{i} {int(v)}\n" for i, v in enumerate(dims))

    def write(tmp: Path) -> Path:
        cg = ca.CodeGenerator(f"rb_{tag}.c", {"with_header": False})
        for f in functions:
            cg.add(f)
        src = Path(cg.generate(str(tmp) + os.sep))
        with open(src, "a") as fh:
            fh.write("\n#define RB_HAS_INIT 1\n" if has_init else "\n")
            fh.write(defines)
            fh.write(kernel_src)
        return src

    key_text = "".join(f.serialize() for f in functions) + kernel_src + defines + ca.__version__
    return _compile_cached(tag, key_text, write, timeout=900)


def build_plain(source: Path, tag: str) -> Path:
    """Compile one hand-written C file of ``csrc/`` (with ``rb_ocp.h``) into a cached
    shared library; raises :class:`KernelUnavailable` when that is not possible."""
    src_text = source.read_text().replace('#include "rb_ocp.h"', _HEADER.read_text())

    def write(tmp: Path) -> Path:
        src = tmp / source.name
        src.write_text(src_text)
        return src

    return _compile_cached(tag, src_text, write, timeout=300)


class OcpContext(ctypes.Structure):
    """``rb_ocp`` of ``csrc/rb_ocp.h``: the buffers of one compiled OCP, one pointer."""

    _fields_ = ([(n, ctypes.c_longlong) for n in ("nx", "nu", "N", "np", "nfree", "nw")]
                + [(n, ctypes.c_void_p) for n in (
                    "dims", "X", "U", "P", "P0", "UP", "Wdu", "H", "g", "JNG", "rN", "G", "gx",
                    "work", "Hd", "gd", "Fx", "JNTd", "lbx0", "ubx0", "lbu", "ubu", "lb", "ub",
                    "act", "Lpre", "frpre", "nfpre", "dx0", "dw", "dxN", "fwork", "iwork",
                    "xlast", "zero_u", "rwork")]
                + [(n, ctypes.c_longlong) for n in ("pending", "status", "n_failures", "method")])


class NativeKernel:
    """The compiled preparation and feedback phases of one OCP structure.

    The kernel owns the iterate and parameter buffers (:attr:`X`, :attr:`U`, :attr:`P`,
    :attr:`P0`, :attr:`UP`, bounds :attr:`lb`, :attr:`ub`) so their addresses are fixed and
    each phase is a single native call with precomputed pointers.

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
    """

    def __init__(self, stage: ca.Function, term: ca.Function, init: ca.Function | None,
                 dims: tuple[int, ...], du_weight: np.ndarray | None, tag: str,
                 riccati: bool = True):
        funcs = [stage, term] + ([init] if init is not None else [])
        self.path = _build(funcs, init is not None, tag, tuple(int(v) for v in dims))
        try:
            lib = ctypes.CDLL(str(self.path))
        except OSError as exc:
            raise KernelUnavailable(f"cannot load the compiled RTI kernel {self.path}: {exc}") from exc
        self._lib = lib
        self._dims = np.asarray(dims, dtype=np.int64)
        nx, nu, N, n_p, nr, nrN, nr0, n_p0, nfree = (int(v) for v in dims)
        ncol = nx + N * nu
        nw = ncol - (nx - nfree)
        self.nw = nw
        vp = ctypes.c_void_p
        lib.roboat_work_size.restype = ctypes.c_longlong
        lib.roboat_work_size.argtypes = [vp]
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
        self.dx0 = np.zeros(nx)
        # outputs
        self.H = np.zeros((ncol, ncol))
        self.g = np.zeros(ncol)
        self.JNG = np.zeros((nrN, ncol))
        self.rN = np.zeros(nrN)
        lib.roboat_nxp.restype = ctypes.c_longlong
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
        self._wdu = None if du_weight is None else np.ascontiguousarray(du_weight, dtype=float)
        self._xn = np.zeros(nx)
        self._rterm = np.zeros(nrN)
        self._zero_u = np.zeros(max(nu, 1))
        ptr = lambda a: a.ctypes.data  # noqa: E731
        self.lbx0 = np.zeros(nx)
        self.ubx0 = np.zeros(nx)
        self.lbu = np.zeros(max(nu, 1))
        self.ubu = np.zeros(max(nu, 1))
        self._xlast = np.zeros(nx)
        self._dims_ptr, self._X_ptr, self._U_ptr, self._P_ptr = (
            ptr(self._dims), ptr(self.X), ptr(self._U), ptr(self.P))
        for name, nargs in (("roboat_dyn", 6), ("roboat_term", 5)):
            f = getattr(lib, name)
            f.restype = ctypes.c_int
            f.argtypes = [vp] * nargs
        self._dyn, self._term = lib.roboat_dyn, lib.roboat_term
        self._zero_u_ptr = ptr(self._zero_u)
        self._scratch_ptr = ptr(self._scratch)
        self._xn_ptr = ptr(self._xn)
        self._row_x = self.X.strides[0]
        self._row_p = self.P.strides[0]
        self._row_u = self._U.strides[0]
        # the one-pointer phases (rb_ocp.h); QPs with box bounds only can be solved by
        # the Riccati recursion (rwork)
        lib.roboat_riccati_size.restype = ctypes.c_longlong
        self._rwork = np.zeros(int(lib.roboat_riccati_size()) + 8) if riccati else None
        c = OcpContext()
        c.nx, c.nu, c.N, c.np, c.nfree, c.nw = nx, nu, N, n_p, nfree, nw
        for name, arr in (("dims", self._dims), ("X", self.X), ("U", self._U), ("P", self.P),
                          ("P0", self.P0), ("UP", self.UP), ("Wdu", self._wdu), ("H", self.H),
                          ("g", self.g), ("JNG", self.JNG), ("rN", self.rN), ("G", self.G),
                          ("gx", self.gx), ("work", self._work), ("Hd", self.Hd), ("gd", self.gd),
                          ("Fx", self.Fx), ("JNTd", self.JNTd), ("lbx0", self.lbx0),
                          ("ubx0", self.ubx0), ("lbu", self.lbu), ("ubu", self.ubu),
                          ("lb", self.lb), ("ub", self.ub), ("act", self.act),
                          ("Lpre", self._Lpre), ("frpre", self._frpre), ("nfpre", self._nfpre),
                          ("dx0", self.dx0), ("dw", self.dw), ("dxN", self.dxN),
                          ("fwork", self._fwork), ("iwork", self._iwork), ("xlast", self._xlast),
                          ("zero_u", self._zero_u), ("rwork", self._rwork)):
            setattr(c, name, None if arr is None else ptr(arr))
        self.ctx = c
        self.ctx_ptr = ctypes.addressof(c)
        self.fn_addr: dict[str, int] = {}
        for name in ("prepare", "feedback", "shift", "mhe_shift", "condense"):
            f = getattr(lib, f"roboat_ocp_{name}")
            f.restype = ctypes.c_int
            f.argtypes = [vp, ctypes.c_int, ctypes.c_int]
            self.fn_addr[name] = ctypes.cast(f, vp).value or 0
        self._ocp_feedback = lib.roboat_ocp_feedback
        self._ocp_prepare = lib.roboat_ocp_prepare
        self._ocp_condense = lib.roboat_ocp_condense
        self._ocp_shift = lib.roboat_ocp_shift
        self._ocp_mhe_shift = lib.roboat_ocp_mhe_shift

    def apply_and_shift(self, pending: bool, fixed_x0: bool, shift: bool,
                        x_last: np.ndarray | None = None) -> None:
        """Apply the deferred update of the last feedback (``pending``, either QP method)
        and, with ``shift``, move the horizon one interval on (the last state is
        ``x_last`` or the model's prediction)."""
        self.ctx.pending = int(pending)
        if x_last is not None:
            self._xlast[:] = x_last
        mode = 0 if not shift else (2 if x_last is not None else 1)
        if self._ocp_shift(self.ctx_ptr, int(fixed_x0), mode):
            raise RuntimeError("RTI kernel: shift failed")

    def prepare(self) -> None:
        """Linearise and factor the QP for the next feedback: by the Riccati recursion when
        no bound is active in the warm start (and no soft bounds exist), else
        condensed (:meth:`prepare_full`). One native call."""
        rc = self._ocp_prepare(self.ctx_ptr, 0, 0)
        if rc != 0:
            raise RuntimeError(f"RTI kernel failed in preparation (code {rc})")

    def prepare_full(self) -> None:
        """Linearise, condense, form the decision-space QP, its bounds and the factor of
        its warm-start free block: one native call."""
        rc = self._ocp_condense(self.ctx_ptr, 0, 0)
        if rc != 0:
            raise RuntimeError(f"RTI kernel failed in preparation (code {rc})")

    @property
    def condensed(self) -> bool:
        """Whether the QP data (H, G, ...) describe the prepared QP (else it was factored
        by the Riccati recursion)."""
        return self.ctx.method == 0

    def mhe_shift(self, pending: bool, clear_from: int) -> None:
        """Estimator shift: pending update, arrival prior ``P0[:nx] = X[1]``, prediction past
        the window, shift, and zero the new last stage's parameters from ``clear_from``."""
        self.ctx.pending = int(pending)
        if self._ocp_mhe_shift(self.ctx_ptr, int(clear_from), 0):
            raise RuntimeError("RTI kernel: estimator shift failed")

    def feedback(self, fixed_x0: bool, use_term: bool) -> int:
        """Feedback on the prepared QP (with :attr:`dx0` when ``fixed_x0``; ``use_term``:
        the terminal residual re-evaluated with the newest data): ``u_0`` and ``x_N`` of
        the iterate are updated, the rest waits for the next shift. Returns the QP status
        (>= 1 iterations, < 0 failure; a failure is counted in :attr:`ctx`)."""
        return int(self._ocp_feedback(self.ctx_ptr, int(fixed_x0), int(use_term)))

    def dynamics_row(self, kx: int, ku: int | None, kp: int) -> np.ndarray:
        """``F(X[kx], U[ku] (zeros if None), P[kp])``."""
        xp = self._X_ptr + kx * self._row_x
        up = self._zero_u_ptr if ku is None else self._U_ptr + ku * self._row_u
        pp = self._P_ptr + kp * self._row_p
        if self._dyn(self._dims_ptr, xp, up, pp, self._xn_ptr, self._scratch_ptr):
            raise RuntimeError("RTI kernel: dynamics evaluation failed")
        return self._xn.copy()

    def dynamics(self, x: np.ndarray, u: np.ndarray, p: np.ndarray) -> np.ndarray:
        """One shooting interval ``F(x, u, p)`` for arbitrary contiguous arrays."""
        up = u if u.size else self._zero_u
        if self._dyn(self._dims_ptr, x.ctypes.data, up.ctypes.data, p.ctypes.data,
                     self._xn.ctypes.data, self._scratch_ptr):
            raise RuntimeError("RTI kernel: dynamics evaluation failed")
        return self._xn.copy()

    def terminal(self, x: np.ndarray, p: np.ndarray) -> np.ndarray:
        """The terminal residual ``rN(x, p)``."""
        if self._term(self._dims_ptr, x.ctypes.data, p.ctypes.data, self._rterm.ctypes.data,
                      self._scratch_ptr):
            raise RuntimeError("RTI kernel: residual evaluation failed")
        return self._rterm.copy()
