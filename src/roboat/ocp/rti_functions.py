"""Symbolic functions of a least-squares OCP for the RTI engine.

* :func:`stage_functions`: one shooting interval with its exact Jacobians, the terminal
  and the arrival residual: what the native kernel (``csrc/rti_kernel.c``) is built from.
* :func:`condensing_function`: the whole preparation phase (linearisation, condensing,
  dense QP data) as one CasADi function, evaluated by the CasADi virtual machine when no
  C compiler is available; the native kernel must agree with it.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from .problem import LsqOcp

__all__ = ["stage_functions", "condensing_function"]


def condensing_function(ocp: LsqOcp) -> tuple[ca.Function, list[tuple[str, int, int, tuple[int, int]]]]:
    """One function for the whole preparation phase: linearise every interval with exact
    Jacobians, eliminate the states (condensing) and form the dense QP data.

    Returns the function (one flat output) and the layout of its blocks.
    """
    nx, nu, N, n_p = ocp.nx, ocp.nu, ocp.N, ocp.n_p
    ncol = nx + N * nu
    nf = 0 if ocp.x0_fixed else nx
    X = ca.SX.sym("X", nx, N + 1)
    U = ca.SX.sym("U", nu, N)
    P = ca.SX.sym("P", n_p, N + 1)
    P0 = ca.SX.sym("P0", ocp.n_p0)
    UP = ca.SX.sym("UP", nu)
    G = ca.horzcat(ca.SX.eye(nx), ca.SX(nx, N * nu))
    g = ca.SX(nx, 1)
    Gs, gs = [G], [g]
    J_rows, r_rows = [], []
    for k in range(N):
        xk, uk, pk = X[:, k], U[:, k], P[:, k]
        xn = ocp.dynamics(xk, uk, pk)
        A = ca.jacobian(xn, xk)
        c = xn - X[:, k + 1]
        rk = ocp.stage_residual(xk, uk, pk)
        Jx = ca.jacobian(rk, xk)
        J = ca.mtimes(Jx, G)
        Gn = ca.mtimes(A, G)
        if nu:
            Bk = ca.jacobian(xn, uk)
            Ju = ca.jacobian(rk, uk)
            pre, post = nx + k * nu, (N - k - 1) * nu
            J = J + ca.horzcat(ca.SX(rk.shape[0], pre), Ju, ca.SX(rk.shape[0], post))
            Gn = Gn + ca.horzcat(ca.SX(nx, pre), Bk, ca.SX(nx, post))
        J_rows.append(J)
        r_rows.append(rk + ca.mtimes(Jx, g))
        g = ca.mtimes(A, g) + c
        G = Gn
        Gs.append(G)
        gs.append(g)
    rN = ocp.terminal_residual(X[:, N], P[:, N])
    JN = ca.mtimes(ca.jacobian(rN, X[:, N]), G)
    nrN = int(rN.shape[0])
    row_N0 = sum(int(j.shape[0]) for j in J_rows)
    J_rows.append(JN)
    r_rows.append(rN + ca.mtimes(ca.jacobian(rN, X[:, N]), g))
    if ocp.initial_residual is not None:
        r0 = ocp.initial_residual(X[:, 0], P0)
        J_rows.append(ca.horzcat(ca.jacobian(r0, X[:, 0]), ca.SX(r0.shape[0], N * nu)))
        r_rows.append(r0)
    if ocp.du_weight is not None and nu:
        W = np.asarray(ocp.du_weight, dtype=float)
        for k in range(N):
            row = ca.SX(nu, ncol)
            row[:, nx + k * nu: nx + (k + 1) * nu] = ca.diag(W)
            prev = UP if k == 0 else U[:, k - 1]
            if k > 0:
                row[:, nx + (k - 1) * nu: nx + k * nu] = -ca.diag(W)
            J_rows.append(row)
            r_rows.append(W * (U[:, k] - prev))
    J = ca.vertcat(*J_rows)
    rho = ca.vertcat(*r_rows)
    Jd = J[:, nx - nf:]
    blocks: list[tuple[str, ca.SX]] = [
        ("H", ca.mtimes(Jd.T, Jd)),
        ("g", ca.mtimes(Jd.T, rho)),
        ("JNT", Jd[row_N0: row_N0 + nrN, :].T),
        ("rN", rN),
        ("Gd", ca.vertcat(*[Gi[:, nx - nf:] for Gi in Gs])),
        ("g_all", ca.vertcat(*gs)),
    ]
    if ocp.x0_fixed:
        blocks.append(("Fx", ca.mtimes(Jd.T, J[:, :nx])))
        blocks.append(("Gx", ca.vertcat(*[Gi[:, :nx] for Gi in Gs])))
    if ocp.soft_idx:
        idx = list(ocp.soft_idx)
        blocks.append(("Gs", ca.vertcat(*[Gi[idx, nx - nf:] for Gi in Gs[1:]])))
        blocks.append(("gs", ca.vertcat(*[gi[idx] + X[idx, k + 1] for k, gi in enumerate(gs[1:])])))
        if ocp.x0_fixed:
            blocks.append(("Gsx", ca.vertcat(*[Gi[idx, :nx] for Gi in Gs[1:]])))
    layout, k0, outs = [], 0, []
    for name, expr in blocks:
        d = ca.densify(expr)
        shape = (int(d.shape[0]), int(d.shape[1]))
        layout.append((name, k0, k0 + shape[0] * shape[1], shape))
        k0 += shape[0] * shape[1]
        outs.append(ca.vec(d))
    f = ca.Function(f"{ocp.name}_qp", [X, U, P, P0, UP], [ca.vertcat(*outs)],
                    ["X", "U", "P", "P0", "UP"], ["qp"])
    return f, layout


def stage_functions(ocp: LsqOcp) -> tuple[ca.Function, ca.Function, ca.Function | None, tuple[int, ...]]:
    """Per-interval linearisation functions for the native kernel (dense outputs)."""
    x = ca.SX.sym("x", ocp.nx)
    u = ca.SX.sym("u", ocp.nu)
    p = ca.SX.sym("p", ocp.n_p)
    xn = ocp.dynamics(x, u, p)
    r = ocp.stage_residual(x, u, p)
    d = ca.densify
    stage = ca.Function("rb_stage", [x, u, p], [d(xn), d(ca.jacobian(xn, x)), d(ca.jacobian(xn, u)),
                                                d(r), d(ca.jacobian(r, x)), d(ca.jacobian(r, u))])
    rN = ocp.terminal_residual(x, p)
    term = ca.Function("rb_term", [x, p], [d(rN), d(ca.jacobian(rN, x))])
    init, nr0 = None, 0
    if ocp.initial_residual is not None:
        p0 = ca.SX.sym("p0", ocp.n_p0)
        r0 = ocp.initial_residual(x, p0)
        init = ca.Function("rb_init", [x, p0], [d(r0), d(ca.jacobian(r0, x))])
        nr0 = int(r0.shape[0])
    dims = (ocp.nx, ocp.nu, ocp.N, ocp.n_p, int(r.shape[0]), int(rN.shape[0]), nr0, ocp.n_p0)
    return stage, term, init, dims
