"""The same least-squares OCP as :class:`roboat.ocp.rti.RtiSolver`, solved to convergence by
IPOPT through CasADi: the reference for the RTI agreement tests and the benchmarks.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from .rti import RtiSolver

__all__ = ["IpoptOcp"]


class IpoptOcp:
    """Full NLP of an :class:`RtiSolver`'s problem (same functions, bounds, parameters).

    Parameters
    ----------
    solver : RtiSolver
        The engine whose problem is transcribed; its current parameters, bounds and
        iterate are read at every :meth:`solve`.
    tol : float
        IPOPT tolerance.
    """

    def __init__(self, solver: RtiSolver, tol: float = 1e-10, max_iter: int = 500):
        self.rti = solver
        ocp = solver.ocp
        nx, nu, N, ns = ocp.nx, ocp.nu, ocp.N, len(ocp.soft_idx)
        X = ca.MX.sym("X", nx, N + 1)
        U = ca.MX.sym("U", nu, N)
        S = ca.MX.sym("S", ns)
        P = ca.MX.sym("P", ocp.n_p, N + 1)
        P0 = ca.MX.sym("P0", max(ocp.n_p0, 1))
        X0 = ca.MX.sym("X0", nx)
        UP = ca.MX.sym("UP", nu)
        J = 0
        g = []
        for k in range(N):
            J += 0.5 * ca.sumsqr(ocp.stage_residual(X[:, k], U[:, k], P[:, k]))
            g.append(ocp.dynamics(X[:, k], U[:, k], P[:, k]) - X[:, k + 1])
        J += 0.5 * ca.sumsqr(ocp.terminal_residual(X[:, N], P[:, N]))
        if ocp.initial_residual is not None:
            J += 0.5 * ca.sumsqr(ocp.initial_residual(X[:, 0], P0[: ocp.n_p0]))
        if ocp.x0_fixed:
            g.append(X[:, 0] - X0)
        if ocp.du_weight is not None and nu:
            W = np.asarray(ocp.du_weight, float)
            J += 0.5 * ca.sumsqr(W * (U[:, 0] - UP))
            for k in range(1, N):
                J += 0.5 * ca.sumsqr(W * (U[:, k] - U[:, k - 1]))
        self._n_eq = sum(int(e.shape[0]) for e in g)
        if ns:
            J += ocp.soft_weight[0] * ca.sum1(S) + 0.5 * ocp.soft_weight[1] * ca.sumsqr(S)
            LB = ca.MX.sym("LB", ns)
            UB = ca.MX.sym("UB", ns)
            for k in range(1, N + 1):
                xs = ca.vertcat(*[X[i, k] for i in ocp.soft_idx])
                g.append(xs + S - LB)  # >= 0
                g.append(UB + S - xs)  # >= 0
            extra = [LB, UB]
        else:
            extra = []
        w = ca.vertcat(ca.vec(X), ca.vec(U), S)
        p = ca.vertcat(ca.vec(P), P0, X0, UP, *extra)
        nlp = {"x": w, "f": J, "g": ca.vertcat(*g), "p": p}
        opts = {"expand": True, "ipopt.print_level": 0, "print_time": False, "ipopt.tol": tol,
                "ipopt.max_iter": max_iter, "ipopt.sb": "yes"}
        self.solver = ca.nlpsol(f"{ocp.name}_ipopt", "ipopt", nlp, opts)
        self._ng = int(ca.vertcat(*g).shape[0])
        self._shapes = (nx, nu, N, ns)

    def solve(self, x0: np.ndarray | None = None, warm: tuple[np.ndarray, np.ndarray] | None = None
              ) -> tuple[np.ndarray, np.ndarray, dict]:
        """Solve; returns ``(x (N+1, nx), u (N, nu), stats)``.

        The initial guess is the engine's current iterate unless ``warm`` is given.
        """
        r = self.rti
        nx, nu, N, ns = self._shapes
        xg, ug = r.iterate() if warm is None else warm
        # CasADi vec() of (nx, N+1) is column-major: stage by stage == row-major (N+1, nx)
        w0 = np.concatenate([xg.ravel(), ug.ravel(), np.zeros(ns)])
        p0 = r.p0 if r.p0.size else np.zeros(1)
        x0v = np.zeros(nx) if x0 is None else np.asarray(x0, float)
        parts = [r.p.ravel(), p0, x0v, r.u_prev if nu else np.zeros(0)]
        if ns:
            parts += [r.lbx, r.ubx]
        p = np.concatenate(parts)
        lbw = np.concatenate([r.lbx0 if not r.ocp.x0_fixed else np.full(nx, -np.inf),
                              np.full(N * nx, -np.inf), np.tile(r.lbu, N), np.zeros(ns)])
        ubw = np.concatenate([r.ubx0 if not r.ocp.x0_fixed else np.full(nx, np.inf),
                              np.full(N * nx, np.inf), np.tile(r.ubu, N), np.full(ns, np.inf)])
        lbw = np.where(np.abs(lbw) >= 1e19, -np.inf, lbw)
        ubw = np.where(np.abs(ubw) >= 1e19, np.inf, ubw)
        lbg = np.zeros(self._ng)
        ubg = np.concatenate([np.zeros(self._n_eq), np.full(self._ng - self._n_eq, np.inf)])
        sol = self.solver(x0=w0, p=p, lbx=lbw, ubx=ubw, lbg=lbg, ubg=ubg)
        w = np.asarray(sol["x"]).ravel()
        X = w[: (N + 1) * nx].reshape(N + 1, nx)
        U = w[(N + 1) * nx: (N + 1) * nx + N * nu].reshape(N, nu)
        stats = dict(self.solver.stats())
        stats["f"] = float(sol["f"])
        return X, U, stats
