"""One real-time-iteration engine for nonlinear least-squares OCPs (Sec. III-D).

Problem (multiple shooting, N intervals)::

    min   1/2 ||r0(x_0, p0)||^2 + 1/2 sum_k ||r(x_k, u_k, p_k)||^2 + 1/2 ||rN(x_N, p_N)||^2
          + 1/2 sum_k ||W_du (u_k - u_{k-1})||^2 + soft-constraint penalties
    s.t.  x_{k+1} = F(x_k, u_k, p_k)            (RK4 of the continuous model)
          lbu <= u_k <= ubu,  lbx0 <= x_0 <= ubx0 (free x_0),
          lbx - s <= x_k[i] <= ubx + s, s >= 0  (softened state bounds, k = 1..N)
          x_0 = x0  (fixed-initial-state problems: the NMPC)

Each sample: :meth:`RtiSolver.prepare` linearises around the (shifted) iterate with exact
Jacobians (CasADi AD, one call for the whole horizon), condenses the states out and
builds a dense QP; :meth:`RtiSolver.feedback` only inserts the newest data (the initial
state, or the newest measurement residual), solves one QP with DAQP and updates the
iterate. :meth:`RtiSolver.solve` iterates the same Gauss-Newton step to convergence (what
the tests compare against IPOPT).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import casadi as ca
import daqp
import numpy as np

__all__ = ["LsqOcp", "RtiSolver", "QpInfo"]

_INF = 1e20


@dataclass
class LsqOcp:
    """A nonlinear least-squares OCP on the engine.

    Parameters
    ----------
    nx, nu, N, n_p, n_p0 : int
        State, control, interval counts; stage-parameter and initial-parameter sizes.
    dynamics : casadi.Function
        ``F(x, u, p) -> x_next`` (one shooting interval).
    stage_residual : casadi.Function
        ``r(x, u, p) -> r`` for k = 0..N-1.
    terminal_residual : casadi.Function
        ``rN(x, p) -> r`` at k = N (uses stage parameters p_N).
    initial_residual : casadi.Function, optional
        ``r0(x, p0) -> r`` on x_0 (arrival cost); needs ``x0_fixed=False``.
    x0_fixed : bool
        True for NMPC-type problems where x_0 is given at feedback time.
    soft_idx : sequence of int
        State components with (softened) bounds on k = 1..N.
    soft_weight : tuple of float
        (linear, quadratic) penalty on each slack.
    du_weight : ndarray (nu,), optional
        Weights of the input-rate residual ``W_du (u_k - u_{k-1})``; u_{-1} is ``u_prev``.
    name : str
        For messages and code generation.
    """

    nx: int
    nu: int
    N: int
    n_p: int
    dynamics: ca.Function
    stage_residual: ca.Function
    terminal_residual: ca.Function
    initial_residual: ca.Function | None = None
    n_p0: int = 0
    x0_fixed: bool = True
    soft_idx: tuple[int, ...] = ()
    soft_weight: tuple[float, float] = (1e3, 1e4)
    du_weight: np.ndarray | None = None
    name: str = "ocp"


@dataclass
class QpInfo:
    """Per-sample log of the engine: phase times (s), QP status and iterations."""

    prepare_time: float = 0.0
    feedback_time: float = 0.0
    status: int = 0
    iterations: int = 0
    ok: bool = True
    history: list = field(default_factory=list)


def _linearisation_function(ocp: LsqOcp) -> ca.Function:
    """One CasADi function: the whole horizon's defects, residuals and Jacobians."""
    nx, nu, N, n_p = ocp.nx, ocp.nu, ocp.N, ocp.n_p
    X = ca.SX.sym("X", nx, N + 1)
    U = ca.SX.sym("U", nu, N)
    P = ca.SX.sym("P", n_p, N + 1)
    outs_A, outs_B, outs_c, outs_r, outs_Jx, outs_Ju = [], [], [], [], [], []
    for k in range(N):
        xk, uk, pk = X[:, k], U[:, k], P[:, k]
        xn = ocp.dynamics(xk, uk, pk)
        outs_c.append(xn - X[:, k + 1])
        outs_A.append(ca.jacobian(xn, xk))
        outs_B.append(ca.jacobian(xn, uk) if nu else ca.SX(nx, 0))
        rk = ocp.stage_residual(xk, uk, pk)
        outs_r.append(rk)
        outs_Jx.append(ca.jacobian(rk, xk))
        outs_Ju.append(ca.jacobian(rk, uk) if nu else ca.SX(rk.shape[0], 0))
    rN = ocp.terminal_residual(X[:, N], P[:, N])
    ins = [X, U, P]
    names = ["X", "U", "P"]
    outs = [ca.horzcat(*outs_A), ca.horzcat(*outs_B), ca.horzcat(*outs_c),
            ca.horzcat(*outs_r), ca.horzcat(*outs_Jx), ca.horzcat(*outs_Ju),
            rN, ca.jacobian(rN, X[:, N])]
    onames = ["A", "B", "c", "r", "Jx", "Ju", "rN", "JN"]
    if ocp.initial_residual is not None:
        P0 = ca.SX.sym("P0", ocp.n_p0)
        r0 = ocp.initial_residual(X[:, 0], P0)
        ins.append(P0)
        names.append("P0")
        outs += [r0, ca.jacobian(r0, X[:, 0])]
        onames += ["r0", "J0"]
    flat = ca.vertcat(*[ca.vec(o) for o in outs])
    return ca.Function(f"{ocp.name}_lin", ins, [flat], names, ["all"])


def _output_layout(ocp: LsqOcp, nr: int, nrN: int, nr0: int) -> list[tuple[int, int, tuple[int, int]]]:
    """(start, stop, (rows, cols)) of each block in the flat linearisation output."""
    nx, nu, N = ocp.nx, ocp.nu, ocp.N
    shapes = [(nx, nx * N), (nx, nu * N), (nx, N), (nr, N), (nr, nx * N), (nr, nu * N), (nrN, 1), (nrN, nx)]
    if ocp.initial_residual is not None:
        shapes += [(nr0, 1), (nr0, nx)]
    out, k = [], 0
    for r, c in shapes:
        out.append((k, k + r * c, (r, c)))
        k += r * c
    return out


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
    info : QpInfo
        Timings and QP status of the last sample.
    """

    def __init__(self, ocp: LsqOcp, compiled: bool = True):
        from .codegen import compile_function

        self.ocp = ocp
        nx, nu, N = ocp.nx, ocp.nu, ocp.N
        self._lin, self.backend = compile_function(_linearisation_function(ocp), enabled=compiled)
        z, u = ca.SX.sym("z", nx), ca.SX.sym("u", nu)
        pp = ca.SX.sym("p", ocp.n_p)
        nr = int(ocp.stage_residual(z, u, pp).shape[0])
        nrN = int(ocp.terminal_residual(z, pp).shape[0])
        nr0 = int(ocp.initial_residual(z, ca.SX.sym("p0", ocp.n_p0)).shape[0]) if ocp.initial_residual else 0
        self._layout = _output_layout(ocp, nr, nrN, nr0)
        self._F = ocp.dynamics
        self.x = np.zeros((N + 1, nx))
        self.u = np.zeros((N, nu))
        self.p = np.zeros((N + 1, ocp.n_p))
        self.p0 = np.zeros(ocp.n_p0)
        self.lbu = np.full(nu, -_INF)
        self.ubu = np.full(nu, _INF)
        self.lbx0 = np.full(nx, -_INF)
        self.ubx0 = np.full(nx, _INF)
        ns = len(ocp.soft_idx)
        self.lbx = np.full(ns, -_INF)
        self.ubx = np.full(ns, _INF)
        self.u_prev = np.zeros(nu)
        self.info = QpInfo()
        self._nfree = 0 if ocp.x0_fixed else nx
        self._nw = self._nfree + N * nu
        self._ns = ns
        self._prepared = False
        self._dual: np.ndarray | None = None
        self.n_failures = 0
        # input-rate residual W (u_k - u_{k-1}): a constant block of the stacked Jacobian
        self._D_du = self._W_du = None
        if ocp.du_weight is not None and nu:
            W = np.asarray(ocp.du_weight, dtype=float)
            D = np.zeros((N * nu, nx + N * nu))
            for k in range(N):
                D[k * nu:(k + 1) * nu, nx + k * nu: nx + (k + 1) * nu] = np.diag(W)
                if k > 0:
                    D[k * nu:(k + 1) * nu, nx + (k - 1) * nu: nx + k * nu] = -np.diag(W)
            self._D_du, self._W_du = D, W
        # preallocated condensing storage
        self._G = np.zeros((N + 1, nx, nx + N * nu))
        self._g = np.zeros((N + 1, nx))

    # ------------------------------------------------------------------ phases
    def prepare(self) -> None:
        """Linearise at the current iterate and condense (before the data arrives)."""
        t0 = time.perf_counter()
        ocp = self.ocp
        nx, nu, N = ocp.nx, ocp.nu, ocp.N
        args = [self.x.T, self.u.T, self.p.T]
        if ocp.initial_residual is not None:
            args.append(self.p0)
        flat = np.asarray(self._lin(*args)).ravel()
        out = [flat[a:b].reshape(shape, order="F") for a, b, shape in self._layout]
        A = out[0].T.reshape(N, nx, nx).transpose(0, 2, 1)
        Bm = out[1].T.reshape(N, nu, nx).transpose(0, 2, 1)
        c = out[2].T  # (N, nx)
        r = out[3].T  # (N, nr)
        nr = r.shape[1]
        Jx = out[4].T.reshape(N, nx, nr).transpose(0, 2, 1)
        Ju = out[5].T.reshape(N, nu, nr).transpose(0, 2, 1)
        rN = out[6].ravel()
        JN = out[7]
        # condensing: dx_k = G_k [dx0; du] + g_k
        G, g = self._G, self._g
        G.fill(0.0)
        g.fill(0.0)
        G[0, :, :nx] = np.eye(nx)
        for k in range(N):
            G[k + 1] = A[k] @ G[k]
            G[k + 1, :, nx + k * nu: nx + (k + 1) * nu] += Bm[k]
            g[k + 1] = A[k] @ g[k] + c[k]
        # stacked residual Jacobian over [dx0; du]
        ncol = nx + N * nu
        Js = np.einsum("kij,kjl->kil", Jx, G[:N])  # (N, nr, ncol)
        for k in range(N):
            Js[k, :, nx + k * nu: nx + (k + 1) * nu] += Ju[k]
        rs = r + np.einsum("kij,kj->ki", Jx, g[:N])
        blocks_J = [Js.reshape(N * nr, ncol), JN @ G[N]]
        blocks_r = [rs.ravel(), rN + JN @ g[N]]
        self._row_N = slice(N * nr, N * nr + rN.shape[0])
        if ocp.initial_residual is not None:
            r0 = out[8].ravel()
            J0 = out[9]
            blocks_J.append(J0 @ G[0])
            blocks_r.append(r0)
        if self._D_du is not None:
            W = self._W_du
            dr = np.empty(N * nu)
            dr[:nu] = W * (self.u[0] - self.u_prev)
            dr[nu:] = (W * (self.u[1:] - self.u[:-1])).ravel()
            blocks_J.append(self._D_du)
            blocks_r.append(dr)
        J = np.vstack(blocks_J)
        rho = np.concatenate(blocks_r)
        self._J, self._rho = J, rho
        nf = self._nfree
        dec = slice(nx - nf, ncol)  # decision columns
        Jd = J[:, dec]
        self._H = Jd.T @ Jd
        self._gvec = Jd.T @ rho
        self._JN_T = Jd[self._row_N].T.copy()
        if ocp.x0_fixed:
            self._F_x0 = Jd.T @ J[:, :nx]
            self._G_x0 = G[1:, list(ocp.soft_idx), :nx] if self._ns else None
        self._Gsoft = G[1:, list(ocp.soft_idx), dec] if self._ns else None
        self._gsoft = (g[1:, list(ocp.soft_idx)] + self.x[1:, list(ocp.soft_idx)]) if self._ns else None
        self._rN_old = rN
        self._G_dec = G[:, :, dec]
        self._G_x0_all = G[:, :, :nx]
        self._g_all = g.copy()
        self._prepared = True
        self.info.prepare_time = time.perf_counter() - t0

    def feedback(self, x0: np.ndarray | None = None, p_last: np.ndarray | None = None) -> QpInfo:
        """Insert the newest data, solve one QP and update the iterate.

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
        ocp = self.ocp
        nx, nu, N = ocp.nx, ocp.nu, ocp.N
        gvec = self._gvec.copy()
        dx0 = None
        if ocp.x0_fixed:
            if x0 is None:
                raise ValueError(f"{ocp.name}: feedback needs x0 (the initial state)")
            dx0 = np.asarray(x0, dtype=float) - self.x[0]
            gvec += self._F_x0 @ dx0
        if p_last is not None:
            self.p[N] = p_last
            rN_new = np.asarray(ocp.terminal_residual(self.x[N], p_last)).ravel()
            gvec += self._JN_T @ (rN_new - self._rN_old)
        dw = self._solve_qp(self._H, gvec, dx0)
        if dw is None:
            self.info.feedback_time = time.perf_counter() - t0
            return self.info
        # update the iterate with the condensed expansion
        dx = np.einsum("kij,j->ki", self._G_dec, dw) + self._g_all
        if dx0 is not None:
            dx += self._G_x0_all @ dx0
        self.x += dx
        if nu:
            self.u += dw[self._nfree:].reshape(N, nu)
        self._prepared = False
        self.info.feedback_time = time.perf_counter() - t0
        return self.info

    def _solve_qp(self, H: np.ndarray, gvec: np.ndarray, dx0: np.ndarray | None) -> np.ndarray | None:
        ocp = self.ocp
        nx, nu, N = ocp.nx, ocp.nu, ocp.N
        nf, ns = self._nfree, self._ns
        nw = self._nw
        lb = np.empty(nw)
        ub = np.empty(nw)
        if nf:
            lb[:nf] = self.lbx0 - self.x[0]
            ub[:nf] = self.ubx0 - self.x[0]
        if nu:
            lb[nf:] = (self.lbu[None, :] - self.u).ravel()
            ub[nf:] = (self.ubu[None, :] - self.u).ravel()
        if ns:
            # general rows: lbx - s <= gsoft + Gsoft dw (+ G_x0 dx0) <= ubx + s, s >= 0
            K = N * ns
            base = self._gsoft.copy()
            if dx0 is not None:
                base += np.einsum("kij,j->ki", self._G_x0, dx0)
            Grows = self._Gsoft.reshape(K, nw)
            S = np.tile(np.eye(ns), (N, 1))
            Hq = np.zeros((nw + ns, nw + ns))
            Hq[:nw, :nw] = H
            Hq[nw:, nw:] = np.eye(ns) * ocp.soft_weight[1]
            fq = np.concatenate([gvec, np.full(ns, ocp.soft_weight[0])])
            Aup = np.hstack([Grows, -S])
            Alo = np.hstack([Grows, S])
            A = np.vstack([Aup, Alo])
            bu = np.concatenate([np.tile(self.ubx, N) - base.ravel(), np.full(K, _INF)])
            bl = np.concatenate([np.full(K, -_INF), np.tile(self.lbx, N) - base.ravel()])
            lbv = np.concatenate([lb, np.zeros(ns)])
            ubv = np.concatenate([ub, np.full(ns, _INF)])
            bupper = np.concatenate([ubv, bu])
            blower = np.concatenate([lbv, bl])
            sense = np.zeros(bupper.shape[0], dtype=np.int32)
            x, _, flag, info = daqp.solve(Hq, fq, A, bupper, blower, sense)
            x = None if x is None else np.asarray(x)[:nw]
        else:
            Aempty = np.zeros((0, nw))
            sense = np.zeros(nw, dtype=np.int32)
            x, _, flag, info = daqp.solve(H, gvec, Aempty, ub, lb, sense)
            x = None if x is None else np.asarray(x)
        self.info.status = int(flag)
        self.info.iterations = int(info.get("iterations", 0)) if isinstance(info, dict) else 0
        ok = flag == 1 and x is not None and bool(np.all(np.isfinite(x)))
        self.info.ok = ok
        if not ok:
            self.n_failures += 1
            return None
        return x

    # ------------------------------------------------------------------ utilities
    def shift(self, x_last: np.ndarray | None = None, u_last: np.ndarray | None = None) -> None:
        """Warm start for the next sample: drop the first interval, extend the last.

        The new last state is ``F(x_N, u_last, p_N)`` (u_last defaults to the last control).
        Stage parameters are shifted too; set the new last stage's parameters afterwards.
        """
        N, nu = self.ocp.N, self.ocp.nu
        self.x[:-1] = self.x[1:]
        if nu:
            self.u[:-1] = self.u[1:]
            if u_last is not None:
                self.u[-1] = u_last
        self.p[:-1] = self.p[1:]
        if x_last is not None:
            self.x[-1] = x_last
        else:
            uN = self.u[-1] if nu else np.zeros(0)
            self.x[-1] = np.asarray(self._F(self.x[-2], uN, self.p[-2])).ravel()
        self._prepared = False

    def cost(self, x0: np.ndarray | None = None) -> float:
        """Objective of the current iterate (least-squares part, no slack penalty)."""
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
            step = max(np.abs(self.x - x_old).max(), np.abs(self.u - u_old).max() if self.u.size else 0.0)
            if step < tol:
                return it
        return max_iter
