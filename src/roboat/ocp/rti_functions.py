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

__all__ = ["stage_functions", "condensing_function", "arrival_function"]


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


def _chol(M: list[list]) -> tuple[list[list], list]:
    """Lower Cholesky factor of a symmetric matrix given as rows of scalars (symbolic), and
    its pivots (all > 0 exactly when the matrix is positive definite)."""
    n = len(M)
    L = [[0.0] * n for _ in range(n)]
    piv = []
    for j in range(n):
        d = M[j][j] - sum(L[j][k] * L[j][k] for k in range(j))
        piv.append(d)
        L[j][j] = ca.sqrt(ca.fmax(d, 1e-300))
        for i in range(j + 1, n):
            L[i][j] = (M[i][j] - sum(L[i][k] * L[j][k] for k in range(j))) / L[j][j]
    return L, piv


def _lsolve(L: list[list], b: list) -> list:
    """``L^-1 b`` for a lower triangular ``L`` (forward substitution)."""
    y: list = []
    for i in range(len(L)):
        y.append((b[i] - sum(L[i][k] * y[k] for k in range(i))) / L[i][i])
    return y


def _usolve(L: list[list], b: list) -> list:
    """``L^-T b`` (back substitution with the transpose of a lower triangular ``L``)."""
    n = len(L)
    y: list = [0.0] * n
    for i in reversed(range(n)):
        y[i] = (b[i] - sum(L[k][i] * y[k] for k in range(i + 1, n))) / L[i][i]
    return y


_ARRIVAL: dict[str, ca.Function] = {}


def arrival_function(ocp: LsqOcp) -> ca.Function:
    """The filtering (EKF-type) update of a moving-horizon estimator's arrival cost, as one
    function: what both backends run (the VM evaluates it, the native kernel is compiled
    with its generated C).

    When the first interval leaves the window, its state ``x_0`` and disturbance ``w_0`` are
    marginalised out of the problem linearised at the iterate (the arrival residual
    ``W (x_0 - m)`` and the stage-0 residual) through ``x_1 = F(x_0, w_0, p_0)``. With
    ``v = [dx_0, dw_0]``, the stacked residuals' Jacobian ``J`` and values ``rho``:
    ``Lam = J'J``, ``mu = -Lam^-1 J' rho``, ``T = [A, B]``, the new prior of ``x_1`` has mean
    ``m_1 = F + T mu`` and covariance ``P_1 = T Lam^-1 T' + diag(q_abs + (q_rel m_1)^2)`` (the
    random walk), and ``W_1 = chol(P_1)^-1``. Components held by their bounds (``held = 1``:
    ``lbx0 = ubx0``) are conditioned on, not estimated: they keep a unit weight,
    uncorrelated.

    ``f(x0, u0, p, p0, held) -> (m1, W1 (row-major, lower triangular), ok)``; ``ok`` is 0
    when a factor is not positive definite (then the prior is kept as it was). Built once
    per problem structure (the tracing takes a fraction of a second)."""
    key = "|".join(g.serialize() for g in (ocp.dynamics, ocp.stage_residual, ocp.initial_residual))
    if key not in _ARRIVAL:
        _ARRIVAL[key] = _arrival_function(ocp)
    return _ARRIVAL[key]


def _arrival_function(ocp: LsqOcp) -> ca.Function:
    nx, nu = ocp.nx, ocp.nu
    x, u, p = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("p", ocp.n_p)
    p0, held = ca.SX.sym("p0", ocp.n_p0), ca.SX.sym("held", nx)
    xn = ocp.dynamics(x, u, p)
    r, r0 = ocp.stage_residual(x, u, p), ocp.initial_residual(x, p0)
    A, B = ca.jacobian(xn, x), ca.jacobian(xn, u)
    Jx, Ju, J0 = ca.jacobian(r, x), ca.jacobian(r, u), ca.jacobian(r0, x)
    free = [1 - held[i] for i in range(nx)]
    nv = nx + nu
    rows = [[J0[i, c] * free[c] for c in range(nx)] + [0.0] * nu for i in range(r0.shape[0])]
    rows += [[Jx[i, c] * free[c] for c in range(nx)] + [Ju[i, c] for c in range(nu)]
             for i in range(r.shape[0])]
    rho = [r0[i] for i in range(r0.shape[0])] + [r[i] for i in range(r.shape[0])]
    lam = [[sum(rw[i] * rw[j] for rw in rows) + (held[i] if i == j and i < nx else 0.0)
            for j in range(nv)] for i in range(nv)]
    L, piv = _chol(lam)
    g = [-sum(rw[i] * rh for rw, rh in zip(rows, rho)) for i in range(nv)]
    mu = _usolve(L, _lsolve(L, g))
    T = [[A[i, c] * free[c] for c in range(nx)] + [B[i, c] for c in range(nu)] for i in range(nx)]
    m1 = [xn[i] + sum(T[i][c] * mu[c] for c in range(nv)) for i in range(nx)]
    Y = [_lsolve(L, T[i]) for i in range(nx)]  # row i: L^-1 T[i]'
    qa, qr = p0[nx + nx * nx: nx * (nx + 2)], p0[nx * (nx + 2):]
    P1 = [[0.0] * nx for _ in range(nx)]
    for i in range(nx):
        for j in range(i + 1):
            v = sum(Y[i][c] * Y[j][c] for c in range(nv))
            if i == j:
                v = v + qa[i] + (qr[i] * m1[i]) ** 2
                v = free[i] * v + held[i]
            else:
                v = free[i] * free[j] * v
            P1[i][j] = P1[j][i] = v
    S, piv2 = _chol(P1)
    W1 = [[0.0] * nx for _ in range(nx)]  # S^-1: column c solves S w = e_c
    for c in range(nx):
        col = _lsolve(S, [1.0 if i == c else 0.0 for i in range(nx)])
        for i in range(nx):
            W1[i][c] = col[i] if i >= c else 0.0
    ok = ca.logic_and(_all_positive(piv), _all_positive(piv2))
    return ca.Function("rb_arrival", [x, u, p, p0, held],
                       [ca.densify(ca.vertcat(*m1)), ca.densify(ca.vertcat(*[W1[i][j] for i in range(nx) for j in range(nx)])),
                        ca.densify(ca.vertcat(ok))], ["x0", "u0", "p", "p0", "held"], ["m1", "W1", "ok"])


def _all_positive(values: list) -> ca.SX:
    out = ca.SX(1)
    for v in values:
        out = ca.logic_and(out, v > 0)
    return out
