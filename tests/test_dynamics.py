"""Tests for roboat.model.dynamics: CVDM (eq. 2-6), the truth plant, RK4 and helpers.

The physics checks use independent facts: energy balance (d/dt 0.5 nu'M nu = -nu'D nu when
unforced), the closed-form steady state of a first-order surge model, the A(alpha) scaling
of eq. (6), RK4's fourth-order convergence and Galilean behaviour in a uniform current.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from _strategies import polyominoes
from hypothesis import given, settings
from hypothesis import strategies as st

from roboat.model.dynamics import (
    A_matrix,
    cvdm_rhs,
    cvdm_rhs_sym,
    hold_thrust,
    hold_thrust_sym,
    kinematics,
    kinetic_energy,
    rk4,
    truth_rhs,
    truth_rhs_sym,
)
from roboat.model.platform import Platform
from roboat.sim.plant import Plant

M11, M22, M33 = 21.67, 39.08, 14.56
ZU, ZV, ZR = 23.52, 22.32, 3.762
M_HULL = np.diag([M11, M22, M33])

SHAPE_CELLS = [
    [(0, 0)],
    [(0, 0), (0, 1)],
    [(0, 0), (1, 0)],
    [(0, 0), (1, 0), (0, 1)],
    [(0, 0), (1, 0), (1, 1), (2, 1)],
    [(0, 0), (0, 1), (0, 2), (1, 2), (2, 2)],
]


# --------------------------------------------------------------------------- numeric vs symbolic
@pytest.mark.parametrize("learn, n_p", [("alpha", 1), ("alpha_trans_yaw", 2), ("mass_damping", 3)])
@pytest.mark.parametrize("with_current", [False, True])
def test_cvdm_numeric_equals_symbolic(learn: str, n_p: int, with_current: bool) -> None:
    xs, ts, ps, cs = ca.SX.sym("x", 6), ca.SX.sym("tau", 3), ca.SX.sym("p", n_p), ca.SX.sym("c", 2)
    expr = cvdm_rhs_sym(xs, ts, ps, learn=learn, current=cs if with_current else None)
    fn = ca.Function("f", [xs, ts, ps, cs], [expr])
    rng = np.random.default_rng(1)
    for _ in range(25):
        x = rng.normal(size=6) * [3, 3, 4, 0.5, 0.5, 0.5]
        tau = rng.normal(size=3) * 20
        p = rng.uniform(0.25, 10, size=n_p)
        c = rng.normal(size=2) * 0.2
        num = cvdm_rhs(x, tau, p, learn=learn, current=c if with_current else None)
        sym = np.array(fn(x, tau, p, c)).reshape(-1)
        np.testing.assert_allclose(num, sym, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("cells", SHAPE_CELLS)
def test_truth_numeric_equals_symbolic(cells) -> None:
    plat = Platform.from_cells(cells)
    nf = plat.n_thrusters
    xs, fs = ca.SX.sym("x", 6), ca.SX.sym("f", nf)
    cs, es, qs = ca.SX.sym("c", 2), ca.SX.sym("e", 3), ca.SX.sym("q", 3)
    fn_full = ca.Function("f", [xs, fs, cs, es, qs],
                          [truth_rhs_sym(xs, fs, plat, current=cs, tau_ext=es, quadratic_drag=qs)])
    fn_bare = ca.Function("g", [xs, fs], [truth_rhs_sym(xs, fs, plat)])
    rng = np.random.default_rng(len(cells))
    for _ in range(20):
        x = rng.normal(size=6) * [3, 3, 4, 0.5, 0.5, 0.5]
        f = rng.uniform(-35, 35, size=nf)
        c = rng.normal(size=2) * 0.2
        e = rng.normal(size=3) * 3
        q = rng.uniform(0, 20, size=3)
        num = truth_rhs(x, f, plat, current=c, tau_ext=e, quadratic_drag=q)
        sym = np.array(fn_full(x, f, c, e, q)).reshape(-1)
        np.testing.assert_allclose(num, sym, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(truth_rhs(x, f, plat), np.array(fn_bare(x, f)).reshape(-1),
                                   rtol=1e-12, atol=1e-12)


def test_symbolic_accepts_float_parameter_like_numeric() -> None:
    xs, ts = ca.SX.sym("x", 6), ca.SX.sym("tau", 3)
    fn = ca.Function("f", [xs, ts], [cvdm_rhs_sym(xs, ts, 2.0)])
    x, tau = np.array([0, 0, 0.1, 0.2, 0.0, 0.1]), np.array([5.0, 1.0, 0.5])
    np.testing.assert_allclose(np.array(fn(x, tau)).reshape(-1), cvdm_rhs(x, tau, 2.0),
                               rtol=1e-12, atol=1e-12)


def test_hold_thrust_numeric_equals_symbolic() -> None:
    nus, ps = ca.SX.sym("nu", 3), ca.SX.sym("p", 1)
    fn = ca.Function("h", [nus, ps], [hold_thrust_sym(nus, ps)])
    rng = np.random.default_rng(2)
    for _ in range(20):
        nu, a = rng.normal(size=3), rng.uniform(0.25, 10)
        np.testing.assert_allclose(hold_thrust(nu, a), np.array(fn(nu, a)).reshape(-1),
                                   rtol=1e-12, atol=1e-12)


def test_rk4_symbolic_equals_numeric() -> None:
    xs, ts = ca.SX.sym("x", 6), ca.SX.sym("tau", 3)
    p = ca.DM([2.0])
    fn = ca.Function("F", [xs, ts], [rk4(lambda x, u: cvdm_rhs_sym(x, u, p), xs, ts, 0.2, 4)])
    x0, tau = np.array([1, 2, 0.3, 0.2, -0.1, 0.05]), np.array([5.0, -2.0, 1.0])
    num = rk4(lambda x, u: cvdm_rhs(x, u, 2.0), x0, tau, 0.2, 4)
    np.testing.assert_allclose(num, np.array(fn(x0, tau)).reshape(-1), rtol=1e-12, atol=1e-12)


# --------------------------------------------------------------------------- model structure
def test_kinematics_standard_rotation() -> None:
    # heading north (psi = pi/2): surge goes north, sway (to port) goes west
    x = np.array([0, 0, np.pi / 2, 1.0, 0.5, 0.2])
    np.testing.assert_allclose(kinematics(x), [-0.5, 1.0, 0.2], atol=1e-15)
    x = np.array([0, 0, 0.0, 1.0, 0.5, -0.1])
    np.testing.assert_allclose(kinematics(x), [1.0, 0.5, -0.1], atol=1e-15)


def test_single_hull_truth_equals_cvdm_alpha_one() -> None:
    plat = Platform.from_shape("single")
    rng = np.random.default_rng(3)
    for _ in range(30):
        x = rng.normal(size=6)
        f = rng.uniform(-35, 35, size=4)
        c = rng.normal(size=2) * 0.2
        tau = plat.B @ f
        np.testing.assert_allclose(truth_rhs(x, f, plat), cvdm_rhs(x, tau, 1.0),
                                   rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(truth_rhs(x, f, plat, current=c),
                                   cvdm_rhs(x, tau, 1.0, current=c), rtol=1e-12, atol=1e-12)


def test_cvdm_acceleration_by_hand() -> None:
    # eq. (2)/(4) by hand at u = 0.3, v = -0.1, r = 0.2, tau = (10, 4, 2), alpha = 1
    u, v, r = 0.3, -0.1, 0.2
    tau = np.array([10.0, 4.0, 2.0])
    du = (10 + M22 * v * r - ZU * u) / M11
    dv = (4 - M11 * u * r - ZV * v) / M22
    dr = (2 - (M22 * v * u - M11 * u * v) - ZR * r) / M33
    got = cvdm_rhs(np.array([0, 0, 0, u, v, r]), tau, 1.0)
    np.testing.assert_allclose(got[3:], [du, dv, dr], rtol=1e-12)


def test_coriolis_is_skew_symmetric() -> None:
    rng = np.random.default_rng(4)
    for cells in SHAPE_CELLS:
        plat = Platform.from_cells(cells)
        for _ in range(10):
            nu = rng.normal(size=3)
            C = plat.coriolis(nu)
            np.testing.assert_allclose(C, -C.T, atol=1e-13)
            assert abs(nu @ C @ nu) < 1e-12


def test_A_matrix_eq6() -> None:
    np.testing.assert_allclose(A_matrix(2.0), np.diag([0.5, 0.5, 0.25]))
    np.testing.assert_allclose(A_matrix(1.0), np.eye(3))


@pytest.mark.parametrize("alpha", [0.25, 0.7, 1.0, 3.0, 10.0])
def test_alpha_scaling_eq6(alpha: float) -> None:
    tau = np.array([7.0, -3.0, 1.5])
    x0 = np.zeros(6)
    a1 = cvdm_rhs(x0, tau, alpha)[3:]
    a2 = cvdm_rhs(x0, tau, 2 * alpha)[3:]
    # at nu = 0: nu' = A tau / m, so doubling alpha halves surge/sway, quarters yaw
    np.testing.assert_allclose(a2[:2], a1[:2] / 2, rtol=1e-12)
    np.testing.assert_allclose(a2[2], a1[2] / 4, rtol=1e-12)
    np.testing.assert_allclose(a1, tau / np.array([alpha, alpha, alpha**2]) / [M11, M22, M33],
                               rtol=1e-12)


@pytest.mark.parametrize("alpha", [0.5, 1.0, 2.5])
def test_surge_steady_state(alpha: float) -> None:
    tau = np.array([12.0, 0.0, 0.0])
    u_ss = 12.0 / (alpha * ZU)
    # first-order surge: time constant m11 / zeta_u ~ 0.92 s; 30 s settles to e^-32
    x = rk4(lambda x, u: cvdm_rhs(x, u, alpha), np.zeros(6), tau, 30.0, 1500)
    assert x[3] == pytest.approx(u_ss, rel=1e-9)
    assert abs(x[4]) < 1e-12 and abs(x[5]) < 1e-12
    assert x[1] == pytest.approx(0.0, abs=1e-12) and x[2] == pytest.approx(0.0, abs=1e-12)
    # and the analytic response at t = m11/zeta_u is 63.2 % of u_ss
    T = M11 / ZU
    x = rk4(lambda x, u: cvdm_rhs(x, u, alpha), np.zeros(6), tau, T, 200)
    assert x[3] == pytest.approx(u_ss * (1 - np.exp(-1)), rel=1e-8)


def test_hold_thrust_gives_zero_acceleration() -> None:
    rng = np.random.default_rng(5)
    for _ in range(30):
        nu = rng.normal(size=3) * [0.3, 0.1, 0.2]
        alpha = rng.uniform(0.25, 10)
        tau = hold_thrust(nu, alpha)
        x = np.r_[rng.normal(size=3), nu]
        np.testing.assert_allclose(cvdm_rhs(x, tau, alpha)[3:], 0.0, atol=1e-12)
    # straight-line hold by hand: tau_u = alpha zeta_u u
    np.testing.assert_allclose(hold_thrust([0.2, 0, 0], 2.0), [2 * ZU * 0.2, 0, 0], atol=1e-12)
    # turn at u = 0.2, r = -0.13 (alpha = 1): sway needs m11 u r, yaw needs zeta_r r
    np.testing.assert_allclose(hold_thrust([0.2, 0, -0.13], 1.0),
                               [ZU * 0.2, M11 * 0.2 * -0.13, ZR * -0.13], atol=1e-12)


# --------------------------------------------------------------------------- passivity
def _energies_along(rhs, x0, M, h=0.01, n=150):
    x = x0.copy()
    E = [kinetic_energy(x[3:], M)]
    for _ in range(n):
        x = rk4(rhs, x, None, h)
        E.append(kinetic_energy(x[3:], M))
    return np.array(E)


nu_strategy = st.tuples(*[st.floats(-1.0, 1.0) for _ in range(3)])


@settings(max_examples=12, deadline=None)
@given(polyominoes(), nu_strategy, st.floats(-3.0, 3.0))
def test_truth_passive(cells, nu0, psi0) -> None:
    plat = Platform.from_cells(cells)
    f0 = np.zeros(plat.n_thrusters)
    x0 = np.array([0.0, 0.0, psi0, *nu0])
    E = _energies_along(lambda x, _: truth_rhs(x, f0, plat), x0, plat.mass_matrix)
    assert np.all(np.diff(E) <= 1e-12 * (1 + E[:-1]))
    if E[0] > 1e-6:
        assert E[-1] < E[0]


@settings(max_examples=8, deadline=None)
@given(polyominoes(4), nu_strategy, st.floats(0.0, 30.0))
def test_truth_passive_with_quadratic_drag(cells, nu0, cq) -> None:
    plat = Platform.from_cells(cells)
    f0 = np.zeros(plat.n_thrusters)
    q = np.array([cq, 2 * cq, 0.5 * cq])
    x0 = np.array([0.0, 0.0, 0.0, *nu0])
    E = _energies_along(lambda x, _: truth_rhs(x, f0, plat, quadratic_drag=q), x0,
                        plat.mass_matrix, n=100)
    assert np.all(np.diff(E) <= 1e-12 * (1 + E[:-1]))


@settings(max_examples=20, deadline=None)
@given(nu_strategy, st.floats(0.25, 10.0), st.floats(-3.0, 3.0))
def test_cvdm_passive(nu0, alpha, psi0) -> None:
    x0 = np.array([0.0, 0.0, psi0, *nu0])
    E = _energies_along(lambda x, _: cvdm_rhs(x, np.zeros(3), alpha), x0, M_HULL)
    assert np.all(np.diff(E) <= 1e-12 * (1 + E[:-1]))


def test_energy_rate_equals_minus_damping_power() -> None:
    """d/dt 0.5 nu'M nu = nu' (B f - D nu) exactly (Coriolis does no work)."""
    rng = np.random.default_rng(6)
    for cells in SHAPE_CELLS:
        plat = Platform.from_cells(cells)
        for _ in range(5):
            x = rng.normal(size=6)
            f = rng.uniform(-35, 35, plat.n_thrusters)
            nu = x[3:]
            nudot = truth_rhs(x, f, plat)[3:]
            power = nu @ plat.mass_matrix @ nudot
            expect = nu @ (plat.B @ f) - nu @ plat.damping_matrix @ nu
            assert power == pytest.approx(expect, rel=1e-10, abs=1e-10)


# --------------------------------------------------------------------------- integration
def test_rk4_fourth_order_convergence() -> None:
    plat = Platform.from_shape("L3")
    f = np.array([20, 5, 10, -10, 15, 0, 30, 5, -5, 10, 0, 20], float)
    x0 = np.array([0.0, 0.0, 0.5, 0.3, -0.2, 0.8])
    rhs = lambda x, u: truth_rhs(x, u, plat, quadratic_drag=np.array([5.0, 8.0, 1.0]))  # noqa: E731
    T = 4.0
    exact = rk4(rhs, x0, f, T, 1024)
    errs = [np.linalg.norm(rk4(rhs, x0, f, T, n) - exact) for n in (16, 32, 64)]
    ratios = [errs[0] / errs[1], errs[1] / errs[2]]
    assert errs[0] > 1e-9  # genuinely nonlinear, not integrated exactly
    for r in ratios:
        assert 12.0 < r < 20.0, (errs, ratios)


def test_rk4_exact_on_linear_exponential() -> None:
    # x' = -x: one RK4 step multiplies by 1 - h + h^2/2 - h^3/6 + h^4/24
    h = 0.3
    got = rk4(lambda x, u: -x, np.array([1.0]), None, h)
    assert got[0] == pytest.approx(1 - h + h**2 / 2 - h**3 / 6 + h**4 / 24, rel=1e-15)


@pytest.mark.parametrize("cells", [[(0, 0)], [(0, 0), (1, 0), (0, 1)]])
def test_platform_drifts_with_current(cells) -> None:
    plat = Platform.from_cells(cells)
    current = np.array([0.1, 0.05])
    plant = Plant(plat, x0=np.array([0, 0, 0.7, 0, 0, 0]), dt=0.02, current=current)
    plant.advance(np.zeros(plat.n_thrusters), 60.0)
    x = plant.x
    ground = kinematics(x)[:2]
    np.testing.assert_allclose(ground, current, atol=1e-6)
    assert abs(x[5]) < 1e-6
    # at rest relative to the water: zero relative velocity -> rhs nu part is steady
    np.testing.assert_allclose(truth_rhs(x, np.zeros(plat.n_thrusters), plat, current=current)[3:],
                               0.0, atol=1e-6)


def test_body_fixed_in_current_equilibrium_and_cvdm_agrees() -> None:
    # a boat drifting with the water (nu = R' V_c, r = 0) is in equilibrium for both models
    V = np.array([0.1, 0.05])
    psi = 1.1
    c, s = np.cos(psi), np.sin(psi)
    nu_c = np.array([c * V[0] + s * V[1], -s * V[0] + c * V[1], 0.0])
    x = np.r_[2.0, -1.0, psi, nu_c]
    np.testing.assert_allclose(cvdm_rhs(x, np.zeros(3), 3.0, current=V)[3:], 0, atol=1e-14)
    np.testing.assert_allclose(cvdm_rhs(x, np.zeros(3), 3.0, current=V)[:2], V, atol=1e-14)
    plat = Platform.from_shape("L3")
    np.testing.assert_allclose(truth_rhs(x, np.zeros(12), plat, current=V)[3:], 0, atol=1e-14)


def test_kinetic_energy() -> None:
    assert kinetic_energy([1.0, 0, 0], M_HULL) == pytest.approx(0.5 * M11)
    assert kinetic_energy([1.0, 2.0, 3.0], M_HULL) == pytest.approx(
        0.5 * (M11 + 4 * M22 + 9 * M33))
