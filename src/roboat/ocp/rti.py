"""One real-time-iteration engine for nonlinear least-squares OCPs (Sec. III-D).

Problem (multiple shooting, N intervals)::

    min   1/2 ||r0(x_0, p0)||^2 + 1/2 sum_k ||r(x_k, u_k, p_k)||^2 + 1/2 ||rN(x_N, p_N)||^2
          + 1/2 sum_k ||W_du (u_k - u_{k-1})||^2 + soft-constraint penalties
    s.t.  x_{k+1} = F(x_k, u_k, p_k)            (RK4 of the continuous model)
          lbu <= u_k <= ubu,  lbx0 <= x_0 <= ubx0 (free x_0),
          lbx - s <= x_k[i] <= ubx + s, s >= 0  (softened state bounds, k = 1..N)
          x_0 = x0  (fixed-initial-state problems: the NMPC)

Each sample: :meth:`RtiSolver.prepare` linearises around the (shifted) iterate with exact
Jacobians (CasADi AD), condenses the states out, builds the dense QP and factors it for the
warm-start active set; :meth:`RtiSolver.feedback` only inserts the newest data (the initial
state, or the newest measurement residual) and solves one QP; the first input and the
newest state are final at once, the rest of the iterate is updated at the next
:meth:`shift`. :meth:`RtiSolver.solve` iterates the same Gauss-Newton step to convergence
(what the tests compare against IPOPT).

Two backends give the same results: the native kernel (:mod:`roboat.ocp.codegen`, generated
stage functions + ``csrc/rti_*.c``: a Riccati recursion, or condensing and a
box-constrained active-set QP when a bound is active), and, without
a C compiler, the CasADi virtual machine with DAQP. Softened state bounds always use DAQP.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import casadi as ca
import daqp
import numpy as np

from .problem import LsqOcp

__all__ = ["LsqOcp", "RtiSolver", "QpInfo"]

_INF = 1e20


@dataclass
class QpInfo:
    """Per-sample log of the engine: phase times (s), QP status and iterations."""

    prepare_time: float = 0.0
    feedback_time: float = 0.0
    status: int = 0
    iterations: int = 0
    ok: bool = True
    history: list = field(default_factory=list)


class RtiSolver:
    """Gauss-Newton real-time iteration with condensing and a dense DAQP QP.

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
    info : QpInfo
        Timings and QP status of the last sample.
    backend : str
        ``"compiled"`` (generated C) or ``"casadi-vm"``.

    Parameters
    ----------
    ocp : LsqOcp
        The problem.
    compiled : bool
        Generate and compile C for the preparation phase (cached); False uses the
        CasADi virtual machine.
    """

    def __init__(self, ocp: LsqOcp, compiled: bool = True):
        from .codegen import KernelUnavailable, NativeKernel, warn_fallback
        from .rti_functions import condensing_function, stage_functions

        self.ocp = ocp
        nx, nu, N = ocp.nx, ocp.nu, ocp.N
        self._nfree = 0 if ocp.x0_fixed else nx
        self._nw = self._nfree + N * nu
        self._ns = len(ocp.soft_idx)
        self._kernel: NativeKernel | None = None
        self._qp_fun: ca.Function | None = None
        if compiled:
            try:
                stage, term, init, dims = stage_functions(ocp)
                du = None if ocp.du_weight is None or not nu else np.asarray(ocp.du_weight, float)
                # the Riccati path solves QPs with box bounds only (soft state bounds: DAQP)
                self._kernel = NativeKernel(stage, term, init, (*dims, self._nfree), du, ocp.name,
                                            riccati=not ocp.soft_idx)
            except KernelUnavailable as exc:
                warn_fallback(str(exc))
        if self._kernel is None:
            self._qp_fun, self._layout = condensing_function(ocp)
        self.backend = "compiled" if self._kernel is not None else "casadi-vm"
        self._F = ocp.dynamics
        k = self._kernel
        self._x = k.X if k else np.zeros((N + 1, nx))
        self._u = k.U if k else np.zeros((N, nu))
        self._p = k.P if k else np.zeros((N + 1, ocp.n_p))
        self._p0 = k.P0[: ocp.n_p0] if k else np.zeros(ocp.n_p0)
        self._u_prev = k.UP[:nu] if k else np.zeros(nu)
        self._lb = k.lb if k else np.zeros(self._nw)
        self._ub = k.ub if k else np.zeros(self._nw)
        self._lbu = k.lbu[:nu] if k else np.zeros(nu)
        self._ubu = k.ubu[:nu] if k else np.zeros(nu)
        self._lbx0 = k.lbx0 if k else np.zeros(nx)
        self._ubx0 = k.ubx0 if k else np.zeros(nx)
        self._lbu[:], self._ubu[:] = -_INF, _INF
        self._lbx0[:], self._ubx0[:] = -_INF, _INF
        self.lbx = np.full(self._ns, -_INF)
        self.ubx = np.full(self._ns, _INF)
        self._info = QpInfo()
        self._info_native: tuple[float, float] | None = None
        self._prepared = False
        self._pending: tuple[np.ndarray, np.ndarray | None] | None = None
        self._n_failures_py = 0
        self._q_data: dict[str, np.ndarray] = {}
        self._q_native: dict[str, np.ndarray] | None = None
        self._sense = np.zeros(self._nw, dtype=np.int32)
        self._A0 = np.zeros((0, self._nw))

    @property
    def _q(self) -> dict[str, np.ndarray]:
        """The prepared QP's data (condensed: a problem prepared by the native Riccati
        recursion is condensed now, which gives the same QP)."""
        k = self._kernel
        if k is not None and self._prepared and not k.condensed:
            k.prepare_full()
        return self._q_data

    @_q.setter
    def _q(self, value: dict[str, np.ndarray]) -> None:
        self._q_data = value

    @property
    def _native_pending(self) -> bool:
        """The native feedback's update of the iterate is still to be applied (kept in the
        kernel's context, where the native sample orchestrator also sees it)."""
        k = self._kernel
        return bool(k.ctx.pending) if k is not None else False

    @_native_pending.setter
    def _native_pending(self, value: bool) -> None:
        if self._kernel is not None:
            self._kernel.ctx.pending = int(value)

    @property
    def n_failures(self) -> int:
        """Failed QPs so far (the shifted previous iterate was kept)."""
        k = self._kernel
        return self._n_failures_py + (int(k.ctx.n_failures) if k is not None else 0)

    @property
    def info(self) -> QpInfo:
        """Timings and QP status of the last sample."""
        if self._info_native is not None:  # the native sample ran: read its status now
            fb, pr = self._info_native
            self._info_native = None
            st = int(self._kernel.ctx.status)  # type: ignore[union-attr]
            info = self._info
            info.status, info.iterations, info.ok = st, max(st, 0), st >= 1
            info.feedback_time, info.prepare_time = fb, pr
        return self._info

    def _mark_sample(self, feedback_time: float, prepare_time: float) -> None:
        """The native orchestrator ran this problem's feedback and preparation (its QP
        status is read from the kernel when :attr:`info` is next asked for)."""
        self._info_native = (feedback_time, prepare_time)

    def _mark_prepared(self, prepare_time: float) -> None:
        """The native orchestrator prepared this problem (roboat.control.native_step)."""
        if self._q_native is None:
            self._q_native = self._qp_views()
        self._q = self._q_native
        self._prepared = True
        self.info.prepare_time = prepare_time

    def _mark_fed_back(self, feedback_time: float) -> None:
        """The native orchestrator ran this problem's feedback (not yet the preparation)."""
        self._mark_sample(feedback_time, self.info.prepare_time)
        self._prepared = False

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

    # ------------------------------------------------------------------ phases
    def prepare(self) -> None:
        """Linearise at the current iterate and condense (before the data arrives)."""
        t0 = time.perf_counter()
        self._apply_pending()
        if self._kernel is not None:
            if self._q_native is None:
                self._q_native = self._qp_views()
            self._kernel.prepare()
            self._q = self._q_native
            if self._ns:  # fancy-indexed blocks are copies: refresh them
                self._q.update(self._qp_views())
            self._prepared = True
            self.info.prepare_time = time.perf_counter() - t0
            return
        self._q = self._qp_vm()
        nf, nu = self._nfree, self.ocp.nu
        lb, ub = self._lb, self._ub
        if nf:
            np.subtract(self.lbx0, self._x[0], out=lb[:nf])
            np.subtract(self.ubx0, self._x[0], out=ub[:nf])
        if nu:
            np.subtract(self.lbu, self._u, out=lb[nf:].reshape(-1, nu))
            np.subtract(self.ubu, self._u, out=ub[nf:].reshape(-1, nu))
        self._prepared = True
        self.info.prepare_time = time.perf_counter() - t0

    def _qp_vm(self) -> dict[str, np.ndarray]:
        assert self._qp_fun is not None
        flat = np.asarray(self._qp_fun(self.x.T, self.u.T, self.p.T, self.p0, self.u_prev)).ravel()
        q = {name: flat[a:b].reshape(shape, order="F") for name, a, b, shape in self._layout}
        for key in ("g", "rN", "g_all", "gs"):
            if key in q:
                q[key] = q[key].ravel()
        nx, N = self.ocp.nx, self.ocp.N
        q["Gd3"] = q["Gd"].reshape(N + 1, nx, -1)
        if "Gx" in q:
            q["Gx3"] = q["Gx"].reshape(N + 1, nx, nx)
        return q

    def shift_estimator(self, clear_from: int) -> None:
        """Estimator warm start (native fast path of :meth:`shift` for moving-horizon
        estimation): arrival prior ``p0[:nx] = x_1``, the window moves on one interval with
        the last state predicted by the model (zero disturbance), and the new last stage's
        parameters from column ``clear_from`` on are zeroed (no data yet)."""
        if not 0 <= clear_from <= self.ocp.n_p:
            raise ValueError(f"clear_from must be in [0, {self.ocp.n_p}] (got {clear_from})")
        if self._kernel is not None:
            if self._pending is not None:
                self._apply_pending()
            self._kernel.mhe_shift(self._native_pending, clear_from)
            self._native_pending = False
            self._prepared = False
            return
        self._apply_pending()
        self._p0[: self.ocp.nx] = self._x[1]
        x_last = self.dynamics_last()
        self.shift(x_last=x_last, u_last=np.zeros(self.ocp.nu) if self.ocp.nu else None)
        self._p[-1, clear_from:] = 0.0

    def _qp_views(self) -> dict[str, np.ndarray]:
        """Views of the kernel's output buffers (fixed addresses: built once)."""
        k = self._kernel
        assert k is not None
        ocp = self.ocp
        nx, N = ocp.nx, ocp.N
        off = nx - self._nfree
        nw = self._nw
        q = {"H": k.Hd, "g": k.gd, "JNT": k.JNTd, "rN": k.rN,
             "Gd3": k.GT[:, :, off:], "g_all": k.gx.reshape(-1)}
        if ocp.x0_fixed:
            q["Fx"] = k.Fx
            q["Gx3"] = k.GT[:, :, :nx]
        if self._ns:
            idx = list(ocp.soft_idx)
            q["Gs"] = k.GT[1:, idx, off:].reshape(N * self._ns, nw)
            q["gs"] = (k.gx[1:, idx] + self._x[1:, idx]).ravel()
            if ocp.x0_fixed:
                q["Gsx"] = k.GT[1:, idx, :nx].reshape(N * self._ns, nx)
        return q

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
        if not self._prepared:
            self.prepare()
        if self._kernel is not None and not self._ns:
            return self._feedback_native(x0, p_last, t0)
        ocp, q = self.ocp, self._q
        nx, nu, N = ocp.nx, ocp.nu, ocp.N
        gvec = q["g"]
        dx0 = None
        if ocp.x0_fixed:
            if x0 is None:
                raise ValueError(f"{ocp.name}: feedback needs x0 (the initial state)")
            dx0 = np.asarray(x0, dtype=float) - self.x[0]
            gvec = gvec + q["Fx"] @ dx0
        if p_last is not None:
            self.p[N] = p_last
            rN_new = self.terminal_residual(self.x[N], self.p[N])
            gvec = gvec + q["JNT"] @ (rN_new - q["rN"])
        dw = self._solve_qp(q["H"], gvec, dx0)
        self._prepared = False
        if dw is None:
            self._pending = None
            self.info.feedback_time = time.perf_counter() - t0
            return self.info
        self._pending = (dw, dx0)
        nf = self._nfree
        if nu:
            self.u[0] += dw[nf:nf + nu]
        # newest state (what an estimator reports)
        dxN = q["Gd3"][N] @ dw + q["g_all"][N * nx:]
        if dx0 is not None:
            dxN += q["Gx3"][N] @ dx0
        self.x[N] += dxN
        self.info.feedback_time = time.perf_counter() - t0
        return self.info

    def _feedback_native(self, x0: np.ndarray | None, p_last: np.ndarray | None, t0: float) -> QpInfo:
        k = self._kernel
        assert k is not None
        ocp = self.ocp
        N = ocp.N
        if ocp.x0_fixed:
            if x0 is None:
                raise ValueError(f"{ocp.name}: feedback needs x0 (the initial state)")
            np.subtract(x0, self._x[0], out=k.dx0)
        if p_last is not None and p_last is not self._p[N] and not np.shares_memory(p_last, self._p):
            self._p[N] = p_last
        # solve; u_0 and x_N updated at once, the rest pending until the next shift; a
        # failure keeps the iterate, forgets the warm start and is counted (in C)
        rc = k.feedback(ocp.x0_fixed, p_last is not None)
        self._prepared = False
        info = self.info
        info.status, info.iterations, info.ok = int(rc), max(int(rc), 0), rc >= 1
        info.feedback_time = time.perf_counter() - t0
        return self.info

    def _apply_pending(self) -> None:
        """Finish the iterate update of the last feedback (deferred off the latency path)."""
        if self._native_pending:
            assert self._kernel is not None
            self._kernel.apply_and_shift(True, self.ocp.x0_fixed, False)
            self._native_pending = False
            return
        if self._pending is None:
            return
        dw, dx0 = self._pending
        self._pending = None
        q, ocp = self._q, self.ocp
        nx, nu, N = ocp.nx, ocp.nu, ocp.N
        dx = np.matmul(q["Gd3"][:N], dw) + q["g_all"].reshape(N + 1, nx)[:N]
        if dx0 is not None:
            dx += np.matmul(q["Gx3"][:N], dx0)
        self._x[:N] += dx  # x[N] was updated in feedback
        if nu:
            du = dw[self._nfree:].reshape(N, nu)
            self.u[1:] += du[1:]  # u[0] was updated in feedback

    def discard_pending(self) -> None:
        """Forget the not yet applied update of the last feedback (before overwriting the
        iterate, e.g. a cold start), and the QP's warm-start active set."""
        self._pending = None
        self._native_pending = False
        self._prepared = False
        if self._kernel is not None:
            self._kernel.act[:] = 0

    def iterate(self) -> tuple[np.ndarray, np.ndarray]:
        """The fully updated iterate ``(x, u)`` (applies a deferred update)."""
        self._apply_pending()
        return self.x, self.u

    def _solve_qp(self, H: np.ndarray, gvec: np.ndarray, dx0: np.ndarray | None) -> np.ndarray | None:
        ocp, q = self.ocp, self._q
        N, nw, ns = ocp.N, self._nw, self._ns
        lb, ub = self._lb, self._ub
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
        self.info.status = int(flag)
        self.info.iterations = int(info.get("iterations", 0)) if isinstance(info, dict) else 0
        ok = flag == 1 and x is not None and bool(np.all(np.isfinite(x)))
        self.info.ok = ok
        if not ok:
            self._n_failures_py += 1
            return None
        return x

    # ------------------------------------------------------------------ utilities
    def shift(self, x_last: np.ndarray | None = None, u_last: np.ndarray | None = None) -> None:
        """Warm start for the next sample: drop the first interval, extend the last.

        The new last state is ``F(x_N, u_last, p_N)`` (u_last defaults to the last control).
        Stage parameters are shifted too; set the new last stage's parameters afterwards.
        """
        N, nu = self.ocp.N, self.ocp.nu
        if self._kernel is not None:
            if self._pending is not None:  # a DAQP (soft-bound) step: numpy update first
                self._apply_pending()
            predict = x_last is None
            if predict and nu and u_last is not None:
                x_last = self._x[N]  # placeholder; predicted below with the new last input
            self._kernel.apply_and_shift(self._native_pending, self.ocp.x0_fixed, True,
                                         None if x_last is None else np.asarray(x_last, float))
            self._native_pending = False
            if nu and u_last is not None:
                self._u[-1] = u_last
                if predict:
                    self._x[-1] = self._kernel.dynamics_row(N - 1, N - 1, N - 1)
            self._prepared = False
            return
        self._apply_pending()
        self.x[:-1] = self.x[1:]
        if nu:
            self.u[:-1] = self.u[1:]
            if u_last is not None:
                self.u[-1] = u_last
        self.p[:-1] = self.p[1:]
        if x_last is not None:
            self.x[-1] = x_last
        else:
            if self._kernel is not None:
                self._x[-1] = self._kernel.dynamics_row(N - 1, N - 1 if nu else None, N - 1)
            else:
                uN = self.u[-1] if nu else np.zeros(0)
                self.x[-1] = self.dynamics(self.x[-2], uN, self.p[-2])
        self._prepared = False

    def dynamics_last(self) -> np.ndarray:
        """``F(x_N, 0, p_N)``: the prediction one interval past the window (native fast path)."""
        N = self.ocp.N
        if self._kernel is not None:
            return self._kernel.dynamics_row(N, None, N)
        return self.dynamics(self._x[N], np.zeros(self.ocp.nu), self._p[N])

    def dynamics(self, x: np.ndarray, u: np.ndarray, p: np.ndarray) -> np.ndarray:
        """One shooting interval ``F(x, u, p)`` (native when available)."""
        if self._kernel is not None:
            return self._kernel.dynamics(np.ascontiguousarray(x, dtype=float),
                                         np.ascontiguousarray(u, dtype=float),
                                         np.ascontiguousarray(p, dtype=float))
        return np.asarray(self._F(x, u, p)).ravel()

    def terminal_residual(self, x: np.ndarray, p: np.ndarray) -> np.ndarray:
        """The terminal residual ``rN(x, p)`` (native when available)."""
        if self._kernel is not None:
            return self._kernel.terminal(np.ascontiguousarray(x, dtype=float),
                                         np.ascontiguousarray(p, dtype=float))
        return np.asarray(self.ocp.terminal_residual(x, p)).ravel()

    def cost(self, x0: np.ndarray | None = None) -> float:
        """Objective of the current iterate (least-squares part, no slack penalty)."""
        self._apply_pending()
        ocp = self.ocp
        tot = 0.0
        for k in range(ocp.N):
            uk = self.u[k] if ocp.nu else np.zeros(0)
            tot += float(np.sum(np.asarray(ocp.stage_residual(self.x[k], uk, self.p[k])) ** 2))
        tot += float(np.sum(np.asarray(ocp.terminal_residual(self.x[ocp.N], self.p[ocp.N])) ** 2))
        if ocp.initial_residual is not None:
            tot += float(np.sum(np.asarray(ocp.initial_residual(self.x[0], self.p0)) ** 2))
        return 0.5 * tot

    def solve(self, x0: np.ndarray | None = None, max_iter: int = 100, tol: float = 1e-10) -> int:
        """Iterate the Gauss-Newton step to convergence; returns the iterations used."""
        for it in range(1, max_iter + 1):
            x_old, u_old = self.x.copy(), self.u.copy()
            self.prepare()
            self.feedback(x0=x0)
            if not self.info.ok:
                raise RuntimeError(f"{self.ocp.name}: QP failed (status {self.info.status})")
            self._apply_pending()
            step = max(np.abs(self.x - x_old).max(), np.abs(self.u - u_old).max() if self.u.size else 0.0)
            if step < tol:
                return it
        return max_iter
