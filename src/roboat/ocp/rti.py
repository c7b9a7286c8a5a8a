"""One real-time-iteration engine for nonlinear least-squares OCPs (Sec. III-D).

Problem (multiple shooting, N intervals)::

    min   1/2 ||r0(x_0, p0)||^2 + 1/2 sum_k ||r(x_k, u_k, p_k)||^2 + 1/2 ||rN(x_N, p_N)||^2
          + 1/2 sum_k ||W_du (u_k - u_{k-1})||^2 + soft-constraint penalties
    s.t.  x_{k+1} = F(x_k, u_k, p_k)            (RK4 of the continuous model)
          lbu <= u_k <= ubu,  lbx0 <= x_0 <= ubx0 (free x_0),
          lbx - s <= x_k[i] <= ubx + s, s >= 0  (softened state bounds, k = 1..N)
          x_0 = x0  (fixed-initial-state problems: the NMPC)

Each sample: :meth:`RtiSolver.prepare` linearises around the (shifted) iterate with exact
Jacobians (CasADi AD) and factors the QP for the warm-start active set;
:meth:`RtiSolver.feedback` only inserts the newest data (the initial state, or the newest
measurement residual) and solves one QP; the first input and the newest state are final at
once, the rest of the iterate is updated at the next :meth:`~RtiSolver.shift`.
:meth:`RtiSolver.solve` iterates the same Gauss-Newton step to convergence (what the tests
compare against IPOPT).

One class per backend, the same results: :class:`NativeRtiSolver` (the compiled kernel of
:mod:`roboat.ocp.kernel`: a Riccati recursion, or condensing and a box-constrained
active-set QP when a bound is active) and :class:`VmRtiSolver` (the CasADi virtual machine
and DAQP, without a C compiler). ``RtiSolver(ocp)`` gives the native one when it can be
built and the VM one otherwise. Softened state bounds are solved by DAQP on both (the
native kernel prepares them).
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass

import casadi as ca
import daqp
import numpy as np

from .problem import LsqOcp

__all__ = ["LsqOcp", "RtiSolver", "NativeRtiSolver", "VmRtiSolver", "QpInfo", "SolveResult"]

_INF = 1e20


@dataclass
class QpInfo:
    """Per-sample log of the engine: phase times (s), QP status and iterations."""

    prepare_time: float = 0.0
    feedback_time: float = 0.0
    status: int = 0
    iterations: int = 0
    ok: bool = True


@dataclass(frozen=True)
class SolveResult:
    """What :meth:`RtiSolver.solve` did: Gauss-Newton iterations, whether the last step was
    below the tolerance, and that step (largest change of any state or input)."""

    iterations: int
    converged: bool
    step: float


class RtiSolver:
    """Gauss-Newton real-time iteration (the common interface of both backends).

    Attributes
    ----------
    x : ndarray (N+1, nx)
        Current state iterate.
    u : ndarray (N, nu)
        Current control iterate.
    p : ndarray (N+1, n_p)
        Stage parameters (references, weights, measurements): change them freely
        before :meth:`prepare`.
    p0 : ndarray (n_p0,)
        Initial-residual parameters (arrival cost).
    lbu, ubu : ndarray (nu,)
        Control bounds; ``lbx0, ubx0`` (nx,) bound a free x_0; ``lbx, ubx``
        (len(soft_idx),) are the softened state bounds.
    u_prev : ndarray (nu,)
        The input applied before u_0 (for the input-rate penalty).
    backend : str
        ``"compiled"`` (generated C) or ``"casadi-vm"``.

    Parameters
    ----------
    ocp : LsqOcp
        The problem.
    compiled : bool
        Build (or load from the cache) the native kernel; False, or when that is not
        possible (one warning), the CasADi virtual machine.
    """

    backend = "abstract"

    def __new__(cls, ocp: LsqOcp, compiled: bool = True):  # noqa: D102 - see the class
        if cls is not RtiSolver:
            return super().__new__(cls)
        if compiled:
            from .build import KernelUnavailable, warn_fallback

            try:
                return NativeRtiSolver(ocp)
            except KernelUnavailable as exc:
                warn_fallback(str(exc))
        return VmRtiSolver(ocp)

    def __init__(self, ocp: LsqOcp, compiled: bool = True):
        if getattr(self, "ocp", None) is ocp:
            return  # built by RtiSolver.__new__ already
        self.ocp = ocp
        nx, nu = ocp.nx, ocp.nu
        self._nfree = 0 if ocp.x0_fixed else nx
        self._nw = self._nfree + ocp.N * nu
        self._ns = len(ocp.soft_idx)
        self.lbx = np.full(self._ns, -_INF)
        self.ubx = np.full(self._ns, _INF)
        self._info = QpInfo()
        self._dense_pending: tuple[np.ndarray, np.ndarray | None] | None = None
        self._n_failures_dense = 0
        self._sense = np.zeros(self._nw, dtype=np.int32)
        self._A0 = np.zeros((0, self._nw))
        self._setup()
        self._lbu[:], self._ubu[:] = -_INF, _INF
        self._lbx0[:], self._ubx0[:] = -_INF, _INF

    # ------------------------------------------------------------------ backend hooks
    def _setup(self) -> None:
        raise NotImplementedError

    @property
    def prepared(self) -> bool:
        """Whether the QP is prepared for the next :meth:`feedback`."""
        raise NotImplementedError

    @property
    def n_failures(self) -> int:
        """Failed QPs so far (the shifted previous iterate was kept)."""
        raise NotImplementedError

    @property
    def info(self) -> QpInfo:
        """Timings and QP status of the last sample."""
        return self._info

    # ------------------------------------------------------------------ data (fixed buffers)
    def _setter(name: str, doc: str):  # type: ignore[misc]
        def get(self: "RtiSolver") -> np.ndarray:
            return getattr(self, name)

        def set_(self: "RtiSolver", value: np.ndarray) -> None:
            buf = getattr(self, name)
            v = np.asarray(value, dtype=float)
            if v.shape != buf.shape:
                raise ValueError(f"{self.ocp.name}: {name[1:]} must have shape {buf.shape} (got {v.shape})")
            buf[...] = v

        return property(get, set_, doc=doc)

    x = _setter("_x", "State iterate (N+1, nx); assigning copies into the fixed buffer.")
    u = _setter("_u", "Control iterate (N, nu).")
    p = _setter("_p", "Stage parameters (N+1, n_p).")
    p0 = _setter("_p0", "Initial-residual parameters (n_p0,).")
    u_prev = _setter("_u_prev", "Input applied before u_0 (nu,), for the input-rate penalty.")
    lbu = _setter("_lbu", "Lower control bound (nu,).")
    ubu = _setter("_ubu", "Upper control bound (nu,).")
    lbx0 = _setter("_lbx0", "Lower bound of a free x_0 (nx,).")
    ubx0 = _setter("_ubx0", "Upper bound of a free x_0 (nx,).")
    del _setter

    # ------------------------------------------------------------------ the dense QP step
    # (the VM backend always; the native one with softened state bounds)
    def _feedback_dense(self, q: dict[str, np.ndarray], x0: np.ndarray | None,
                        p_last: np.ndarray | None) -> bool:
        """Solve the condensed QP ``q`` with the newest data; update ``u_0`` and ``x_N`` and
        keep the rest of the step pending. Returns whether the QP succeeded."""
        ocp = self.ocp
        nx, nu, N = ocp.nx, ocp.nu, ocp.N
        gvec = q["g"]
        dx0 = None
        # (garbage in -- a huge or non-finite x0 -- overflows here; the QP below then fails
        # and the caller falls back: no numpy warnings for the user)
        with np.errstate(over="ignore", invalid="ignore"):
            if ocp.x0_fixed:
                if x0 is None:
                    raise ValueError(f"{ocp.name}: feedback needs x0 (the initial state)")
                dx0 = np.asarray(x0, dtype=float) - self._x[0]
                gvec = gvec + q["Fx"] @ dx0
            if p_last is not None:
                self.p[N] = p_last
                rN_new = self.terminal_residual(self._x[N], self._p[N])
                gvec = gvec + q["JNT"] @ (rN_new - q["rN"])
        dw = self._solve_dense(q, gvec, dx0)
        if dw is None:
            self._dense_pending = None
            return False
        self._dense_pending = (dw, dx0)
        nf = self._nfree
        if nu:
            self._u[0] += dw[nf:nf + nu]
        dxN = q["Gd3"][N] @ dw + q["g_all"][N * nx:]
        if dx0 is not None:
            dxN += q["Gx3"][N] @ dx0
        self._x[N] += dxN
        return True

    def _apply_dense_pending(self, q: dict[str, np.ndarray]) -> None:
        if self._dense_pending is None:
            return
        dw, dx0 = self._dense_pending
        self._dense_pending = None
        ocp = self.ocp
        nx, nu, N = ocp.nx, ocp.nu, ocp.N
        dx = np.matmul(q["Gd3"][:N], dw) + q["g_all"].reshape(N + 1, nx)[:N]
        if dx0 is not None:
            dx += np.matmul(q["Gx3"][:N], dx0)
        self._x[:N] += dx  # x[N] was updated in feedback
        if nu:
            self._u[1:] += dw[self._nfree:].reshape(N, nu)[1:]  # u[0] likewise

    def _solve_dense(self, q: dict[str, np.ndarray], gvec: np.ndarray,
                     dx0: np.ndarray | None) -> np.ndarray | None:
        ocp = self.ocp
        N, nw, ns = ocp.N, self._nw, self._ns
        lb, ub = self._lb, self._ub
        H = q["H"]
        if ns:
            # general rows: lbx - s <= gs + Gs dw (+ Gsx dx0) <= ubx + s, s >= 0
            K = N * ns
            base = q["gs"].ravel()
            if dx0 is not None:
                base = base + q["Gsx"] @ dx0
            Grows = q["Gs"]
            S = np.tile(np.eye(ns), (N, 1))
            Hq = np.zeros((nw + ns, nw + ns))
            Hq[:nw, :nw] = H
            Hq[nw:, nw:] = np.eye(ns) * ocp.soft_weight[1]
            fq = np.concatenate([gvec, np.full(ns, ocp.soft_weight[0])])
            A = np.vstack([np.hstack([Grows, -S]), np.hstack([Grows, S])])
            bu = np.concatenate([np.tile(self.ubx, N) - base, np.full(K, _INF)])
            bl = np.concatenate([np.full(K, -_INF), np.tile(self.lbx, N) - base])
            bupper = np.concatenate([ub, np.full(ns, _INF), bu])
            blower = np.concatenate([lb, np.zeros(ns), bl])
            sense = np.zeros(bupper.shape[0], dtype=np.int32)
            x, _, flag, info = daqp.solve(Hq, fq, A, bupper, blower, sense)
            x = None if x is None else np.asarray(x)[:nw]
        else:
            x, _, flag, info = daqp.solve(H, gvec, self._A0, ub, lb, self._sense)
        self._info.status = int(flag)
        self._info.iterations = int(info.get("iterations", 0)) if isinstance(info, dict) else 0
        ok = flag == 1 and x is not None and bool(np.all(np.isfinite(x)))
        self._info.ok = ok
        if not ok:
            self._n_failures_dense += 1
            return None
        return x

    # ------------------------------------------------------------------ utilities
    def iterate(self) -> tuple[np.ndarray, np.ndarray]:
        """The fully updated iterate ``(x, u)`` (applies a deferred update)."""
        self._apply_pending()
        return self._x, self._u

    def _apply_pending(self) -> None:
        raise NotImplementedError

    def cost(self) -> float:
        """Objective of the current iterate: every least-squares term (stages, terminal,
        arrival, input rate) and the penalty of the smallest slacks that make it feasible
        for the softened state bounds."""
        self._apply_pending()
        ocp = self.ocp
        N, nu = ocp.N, ocp.nu
        tot = 0.0
        for k in range(N):
            uk = self._u[k] if nu else np.zeros(0)
            tot += float(np.sum(np.asarray(ocp.stage_residual(self._x[k], uk, self._p[k])) ** 2))
        tot += float(np.sum(np.asarray(ocp.terminal_residual(self._x[N], self._p[N])) ** 2))
        if ocp.initial_residual is not None:
            tot += float(np.sum(np.asarray(ocp.initial_residual(self._x[0], self._p0)) ** 2))
        if ocp.du_weight is not None and nu:
            w = np.asarray(ocp.du_weight, dtype=float)
            du = np.diff(np.vstack([self._u_prev[None, :], self._u]), axis=0)
            tot += float(np.sum((w * du) ** 2))
        total = 0.5 * tot
        if self._ns:
            xs = self._x[1:, list(ocp.soft_idx)]
            s = np.maximum(0.0, np.maximum(self.lbx - xs, xs - self.ubx)).max(axis=0)
            total += ocp.soft_weight[0] * float(s.sum()) + 0.5 * ocp.soft_weight[1] * float(s @ s)
        return total

    def solve(self, x0: np.ndarray | None = None, max_iter: int = 100, tol: float = 1e-10) -> SolveResult:
        """Iterate the Gauss-Newton step until no state or input changes by more than
        ``tol`` (or ``max_iter`` steps: then ``converged`` is False and a
        :class:`RuntimeWarning` says so).

        Raises
        ------
        RuntimeError
            A QP failed.
        """
        step = math.inf
        for it in range(1, max_iter + 1):
            x_old, u_old = self._x.copy(), self._u.copy()
            self.prepare()
            self.feedback(x0=x0)
            if not self.info.ok:
                raise RuntimeError(f"{self.ocp.name}: QP failed (status {self.info.status})")
            self._apply_pending()
            step = float(max(np.abs(self._x - x_old).max(),
                             np.abs(self._u - u_old).max() if self._u.size else 0.0))
            if step < tol:
                return SolveResult(it, True, step)
        warnings.warn(f"{self.ocp.name}: Gauss-Newton did not converge in {max_iter} iterations "
                      f"(last step {step:.3g} > tol {tol:g})", RuntimeWarning, stacklevel=2)
        return SolveResult(max_iter, False, step)

    def _check_arrival(self, arrival: bool) -> None:
        if arrival and not self.ocp.arrival:
            raise ValueError(f"{self.ocp.name}: the arrival update needs an OCP built with arrival=True")

    def dynamics(self, x: np.ndarray, u: np.ndarray, p: np.ndarray) -> np.ndarray:
        """One shooting interval ``F(x, u, p)``."""
        return np.asarray(self.ocp.dynamics(x, u, p)).ravel()

    def terminal_residual(self, x: np.ndarray, p: np.ndarray) -> np.ndarray:
        """The terminal residual ``rN(x, p)``."""
        return np.asarray(self.ocp.terminal_residual(x, p)).ravel()

    def dynamics_last(self) -> np.ndarray:
        """``F(x_N, 0, p_N)``: the prediction one interval past the window."""
        return self.dynamics(self._x[self.ocp.N], np.zeros(self.ocp.nu), self._p[self.ocp.N])


class VmRtiSolver(RtiSolver):
    """The RTI engine on the CasADi virtual machine: the whole preparation (linearisation,
    condensing, dense QP data) is one CasADi function; DAQP solves the QP."""

    backend = "casadi-vm"

    def _setup(self) -> None:
        from .rti_functions import condensing_function

        ocp = self.ocp
        nx, nu, N = ocp.nx, ocp.nu, ocp.N
        self._qp_fun, self._layout = condensing_function(ocp)
        self._x = np.zeros((N + 1, nx))
        self._u = np.zeros((N, nu))
        self._p = np.zeros((N + 1, ocp.n_p))
        self._p0 = np.zeros(ocp.n_p0)
        self._u_prev = np.zeros(nu)
        self._lb, self._ub = np.zeros(self._nw), np.zeros(self._nw)
        self._lbu, self._ubu = np.zeros(nu), np.zeros(nu)
        self._lbx0, self._ubx0 = np.zeros(nx), np.zeros(nx)
        self._q: dict[str, np.ndarray] = {}
        self._prepared = False
        self._arrival_fun: ca.Function | None = None

    @property
    def prepared(self) -> bool:
        return self._prepared

    @property
    def n_failures(self) -> int:
        return self._n_failures_dense

    @property
    def qp_data(self) -> dict[str, np.ndarray]:
        """The prepared QP's data (condensed): H, g, JNT, rN, Gd3, g_all, ..."""
        return self._q

    def prepare(self) -> None:
        """Linearise at the current iterate and condense (before the data arrives)."""
        t0 = time.perf_counter()
        self._apply_pending()
        flat = np.asarray(self._qp_fun(self._x.T, self._u.T, self._p.T, self._p0, self._u_prev)).ravel()
        q = {name: flat[a:b].reshape(shape, order="F") for name, a, b, shape in self._layout}
        for key in ("g", "rN", "g_all", "gs"):
            if key in q:
                q[key] = q[key].ravel()
        nx, N = self.ocp.nx, self.ocp.N
        q["Gd3"] = q["Gd"].reshape(N + 1, nx, -1)
        if "Gx" in q:
            q["Gx3"] = q["Gx"].reshape(N + 1, nx, nx)
        self._q = q
        nf, nu = self._nfree, self.ocp.nu
        lb, ub = self._lb, self._ub
        if nf:
            np.subtract(self._lbx0, self._x[0], out=lb[:nf])
            np.subtract(self._ubx0, self._x[0], out=ub[:nf])
        if nu:
            np.subtract(self._lbu, self._u, out=lb[nf:].reshape(-1, nu))
            np.subtract(self._ubu, self._u, out=ub[nf:].reshape(-1, nu))
        self._prepared = True
        self._info.prepare_time = time.perf_counter() - t0

    def feedback(self, x0: np.ndarray | None = None, p_last: np.ndarray | None = None) -> QpInfo:
        """Insert the newest data and solve one QP (see :meth:`NativeRtiSolver.feedback`)."""
        t0 = time.perf_counter()
        if not self._prepared:
            self.prepare()
        self._feedback_dense(self._q, x0, p_last)
        self._prepared = False
        self._info.feedback_time = time.perf_counter() - t0
        return self._info

    def _apply_pending(self) -> None:
        self._apply_dense_pending(self._q)

    def discard_pending(self) -> None:
        """Forget the not yet applied update of the last feedback (before overwriting the
        iterate, e.g. a cold start)."""
        self._dense_pending = None
        self._prepared = False

    def shift(self, x_last: np.ndarray | None = None, u_last: np.ndarray | None = None) -> None:
        """Warm start for the next sample: drop the first interval, extend the last.

        The new last state is ``x_last``, else ``F(x_N, u_last, p_N)`` (u_last defaults to
        the last control). Stage parameters are shifted too; set the new last stage's
        parameters afterwards.
        """
        self._apply_pending()
        nu = self.ocp.nu
        self._x[:-1] = self._x[1:]
        if nu:
            self._u[:-1] = self._u[1:]
            if u_last is not None:
                self._u[-1] = u_last
        self._p[:-1] = self._p[1:]
        if x_last is not None:
            self._x[-1] = x_last
        else:
            uN = self._u[-1] if nu else np.zeros(0)
            self._x[-1] = self.dynamics(self._x[-2], uN, self._p[-2])
        self._prepared = False

    def shift_estimator(self, clear_from: int, arrival: bool = False) -> None:
        """Estimator warm start: the arrival prior, the window moves on one interval with
        the last state predicted by the model (zero disturbance), and the new last stage's
        parameters from column ``clear_from`` on are zeroed (no data yet).

        The arrival prior is ``p0[:nx] = x_1`` (the smoothed estimate, the weight kept), or
        with ``arrival`` (an OCP with ``arrival=True``) the filtering update of ``(m, W)``
        (:func:`~roboat.ocp.rti_functions.arrival_function`; where it is not defined, the
        smoothed estimate)."""
        if not 0 <= clear_from <= self.ocp.n_p:
            raise ValueError(f"clear_from must be in [0, {self.ocp.n_p}] (got {clear_from})")
        self._check_arrival(arrival)
        self._apply_pending()
        nx = self.ocp.nx
        updated = False
        if arrival:
            if self._arrival_fun is None:
                from .rti_functions import arrival_function

                self._arrival_fun = arrival_function(self.ocp)
            held = (self._lbx0 == self._ubx0).astype(float)
            m1, W1, ok = self._arrival_fun(self._x[0], self._u[0], self._p[0], self._p0, held)
            if float(ok) != 0.0:
                self._p0[:nx] = np.asarray(m1).ravel()
                self._p0[nx:nx + nx * nx] = np.asarray(W1).ravel()
                updated = True
        if not updated:
            self._p0[:nx] = self._x[1]
        x_last = self.dynamics_last()
        self.shift(x_last=x_last, u_last=np.zeros(self.ocp.nu) if self.ocp.nu else None)
        self._p[-1, clear_from:] = 0.0


class NativeRtiSolver(RtiSolver):
    """The RTI engine on the compiled kernel (:class:`~roboat.ocp.kernel.NativeKernel`).

    Raises
    ------
    KernelUnavailable
        The kernel cannot be built or loaded here.
    """

    backend = "compiled"

    def _setup(self) -> None:
        from .kernel import NativeKernel
        from .rti_functions import arrival_function, stage_functions

        ocp = self.ocp
        stage, term, init, dims = stage_functions(ocp)
        du = None if ocp.du_weight is None or not ocp.nu else np.asarray(ocp.du_weight, float)
        # the Riccati path solves QPs with box bounds only (soft state bounds: DAQP)
        k = NativeKernel(stage, term, init, (*dims, self._nfree), du, ocp.name, riccati=not ocp.soft_idx,
                         arrival=arrival_function(ocp) if ocp.arrival else None)
        self.kernel = k
        nu = ocp.nu
        self._x, self._u, self._p = k.X, k.U, k.P
        self._p0, self._u_prev = k.P0[: ocp.n_p0], k.UP[:nu]
        self._lb, self._ub = k.lb, k.ub
        self._lbu, self._ubu = k.lbu[:nu], k.ubu[:nu]
        self._lbx0, self._ubx0 = k.lbx0, k.ubx0
        self._views: dict[str, np.ndarray] | None = None

    @property
    def prepared(self) -> bool:
        return bool(self.kernel.ctx.prepared)

    @property
    def n_failures(self) -> int:
        return self._n_failures_dense + int(self.kernel.ctx.n_failures)

    @property
    def info(self) -> QpInfo:
        """Timings and QP status of the last sample (read from the kernel's context)."""
        info, c = self._info, self.kernel.ctx
        if not self._ns:
            st = int(c.status)
            info.status, info.iterations, info.ok = st, max(st, 0), st >= 1
        info.prepare_time, info.feedback_time = float(c.t_prepare), float(c.t_feedback)
        return info

    @property
    def qp_data(self) -> dict[str, np.ndarray]:
        """The prepared QP's data (condensed; a problem prepared by the Riccati recursion
        is condensed now, which gives the same QP)."""
        k = self.kernel
        if k.ctx.prepared and not k.condensed:
            k.prepare_full()
        return self._qp_views()

    def _qp_views(self) -> dict[str, np.ndarray]:
        """Views of the kernel's output buffers (fancy-indexed soft-bound blocks are copies,
        taken now)."""
        k = self.kernel
        ocp = self.ocp
        nx, N, nw = ocp.nx, ocp.N, self._nw
        off = nx - self._nfree
        if self._views is None:
            q = {"H": k.Hd, "g": k.gd, "JNT": k.JNTd, "rN": k.rN,
                 "Gd3": k.GT[:, :, off:], "g_all": k.gx.reshape(-1)}
            if ocp.x0_fixed:
                q["Fx"] = k.Fx
                q["Gx3"] = k.GT[:, :, :nx]
            self._views = q
        q = dict(self._views)
        if self._ns:
            idx = list(ocp.soft_idx)
            q["Gs"] = k.GT[1:, idx, off:].reshape(N * self._ns, nw)
            q["gs"] = (k.gx[1:, idx] + self._x[1:, idx]).ravel()
            if ocp.x0_fixed:
                q["Gsx"] = k.GT[1:, idx, :nx].reshape(N * self._ns, nx)
        return q

    def prepare(self) -> None:
        """Linearise at the current iterate and factor the QP (one native call)."""
        self._apply_pending()
        self.kernel.prepare()
        if self._ns:
            self._soft_q = self._qp_views()

    def feedback(self, x0: np.ndarray | None = None, p_last: np.ndarray | None = None) -> QpInfo:
        """Insert the newest data and solve one QP.

        The first control ``u[0]`` and the newest state ``x[-1]`` are updated at once;
        the rest of the iterate is updated at the start of the next :meth:`prepare`
        (off the latency path).

        Parameters
        ----------
        x0 : ndarray (nx,), optional
            The initial state (fixed-x_0 problems).
        p_last : ndarray (n_p,), optional
            New parameters of the last stage (e.g. the newest measurement). The terminal
            residual is re-evaluated at the linearisation point and its Jacobian kept
            (exact when the residual is affine in these parameters).
        """
        t0 = time.perf_counter()
        k = self.kernel
        if not k.ctx.prepared:
            self.prepare()
        ocp = self.ocp
        if self._ns:
            self._feedback_dense(self._soft_q, x0, p_last)
            k.ctx.prepared = 0
            k.ctx.t_feedback = time.perf_counter() - t0
            return self.info
        if ocp.x0_fixed:
            if x0 is None:
                raise ValueError(f"{ocp.name}: feedback needs x0 (the initial state)")
            x0 = np.asarray(x0, dtype=float)
            if x0.shape != (ocp.nx,):
                raise ValueError(f"{ocp.name}: x0 must have shape ({ocp.nx},) (got {x0.shape})")
            k.x0[:] = x0
        if p_last is not None and not np.shares_memory(p_last, self._p):
            self.p[ocp.N] = p_last
        # u_0 and x_N updated at once, the rest pending until the next shift; a failure
        # keeps the iterate, forgets the warm start and is counted (in C)
        k.feedback(ocp.x0_fixed, p_last is not None)
        return self.info

    def _apply_pending(self) -> None:
        if self._dense_pending is not None:
            self._apply_dense_pending(self._soft_q)
        if self.kernel.ctx.pending:
            self.kernel.apply_and_shift(self.ocp.x0_fixed, False)

    def discard_pending(self) -> None:
        """Forget the not yet applied update of the last feedback (before overwriting the
        iterate, e.g. a cold start), and the QP's warm-start active set."""
        self._dense_pending = None
        self.kernel.discard()

    def shift(self, x_last: np.ndarray | None = None, u_last: np.ndarray | None = None) -> None:
        """Warm start for the next sample (see :meth:`VmRtiSolver.shift`)."""
        N, nu = self.ocp.N, self.ocp.nu
        if self._dense_pending is not None:
            self._apply_dense_pending(self._soft_q)
        predict = x_last is None
        if predict and nu and u_last is not None:
            x_last = self._x[N]  # placeholder; predicted below with the new last input
        self.kernel.apply_and_shift(self.ocp.x0_fixed, True,
                                    None if x_last is None else np.asarray(x_last, float))
        if nu and u_last is not None:
            self._u[-1] = u_last
            if predict:
                self._x[-1] = self.kernel.dynamics_row(N - 1, N - 1, N - 1)

    def shift_estimator(self, clear_from: int, arrival: bool = False) -> None:
        """Estimator warm start (see :meth:`VmRtiSolver.shift_estimator`), one native call."""
        if not 0 <= clear_from <= self.ocp.n_p:
            raise ValueError(f"clear_from must be in [0, {self.ocp.n_p}] (got {clear_from})")
        self._check_arrival(arrival)
        if self._dense_pending is not None:
            self._apply_dense_pending(self._soft_q)
        self.kernel.mhe_shift(clear_from, arrival)

    def dynamics(self, x: np.ndarray, u: np.ndarray, p: np.ndarray) -> np.ndarray:
        """One shooting interval ``F(x, u, p)`` (native)."""
        return self.kernel.dynamics(x, u, p)

    def terminal_residual(self, x: np.ndarray, p: np.ndarray) -> np.ndarray:
        """The terminal residual ``rN(x, p)`` (native)."""
        return self.kernel.terminal(x, p)

    def dynamics_last(self) -> np.ndarray:
        """``F(x_N, 0, p_N)`` (native)."""
        N = self.ocp.N
        return self.kernel.dynamics_row(N, None, N)
