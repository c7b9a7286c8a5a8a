"""RTI engine: Gauss-Newton iterated to convergence equals IPOPT on the same OCP
(random NMPC and NMHE instances), and the RTI split behaves as documented."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from roboat import Racetrack
from roboat.model.dynamics import cvdm_rhs, rk4
from roboat.control.mhe import NMHE
from roboat.ocp.nlp import IpoptOcp
from roboat.control.nmpc import NMPC

REF = Racetrack()


def _nmpc_instance(seed, **kw):
    rng = np.random.default_rng(seed)
    mpc = NMPC(**kw)
    t = rng.uniform(0, REF.end_time)
    xr = REF.sample(t, mpc.N, mpc.Ts)
    x0 = xr[0] + np.concatenate([rng.normal(0, 0.3, 2), rng.normal(0, 0.2, 1), rng.normal(0, 0.05, 3)])
    alpha = rng.uniform(0.5, 4.0)
    mpc.initialize(x0, np.array([alpha]), xr)
    return mpc, x0  # the parameters are stage data of the NMPC


@settings(max_examples=6, deadline=None)
@given(seed=st.integers(0, 10_000), preset=st.sampled_from(["paper", "tuned", "default"]),
       input_reference=st.sampled_from(["hold", "zero"]))
def test_nmpc_rti_converges_to_ipopt(seed, preset, input_reference):
    mpc, z0 = _nmpc_instance(seed, weights=preset, input_reference=input_reference)
    ip = IpoptOcp(mpc.solver)
    X_ip, U_ip, stats = ip.solve(x0=z0)
    assert stats["success"], stats["return_status"]
    mpc.solver.solve(x0=z0, max_iter=200, tol=1e-11)
    np.testing.assert_allclose(mpc.solver.u, U_ip, atol=1e-5 * max(1.0, np.abs(U_ip).max()))
    np.testing.assert_allclose(mpc.solver.x, X_ip, atol=1e-6)


def test_nmpc_with_active_input_bounds_and_soft_area_matches_ipopt():
    # far from the reference: the thrust bounds are active; a tight area is softened
    mpc = NMPC(weights="tuned", area=(-1.0, 7.0, -3.5, 0.6), speed_limits=(0.5, 0.3, 0.5))
    xr = REF.sample(10.0, mpc.N, mpc.Ts)
    x0 = xr[0] + np.array([-1.5, 0.8, 0.4, 0.0, 0.0, 0.0])
    z0 = x0
    mpc.initialize(x0, np.array([2.0]), xr)
    ip = IpoptOcp(mpc.solver)
    X_ip, U_ip, stats = ip.solve(x0=z0)
    assert stats["success"]
    assert np.isclose(np.abs(U_ip).max(), 40.0, atol=1e-4)  # bounds active
    mpc.solver.solve(x0=z0, max_iter=300, tol=1e-11)
    np.testing.assert_allclose(mpc.solver.u, U_ip, atol=1e-4)
    np.testing.assert_allclose(mpc.solver.x, X_ip, atol=1e-5)


def _mhe_instance(seed, process_noise=None):
    rng = np.random.default_rng(seed)
    alpha = rng.uniform(0.5, 5.0)
    mhe = NMHE(process_noise=process_noise)
    x = np.array([rng.normal(), rng.normal(), rng.uniform(-3, 3), 0.1, 0.0, 0.0])
    mhe.initialize(np.array([x[0], x[1], x[2], x[5]]))
    for k in range(20):
        y = np.array([x[0], x[1], x[2], x[5]]) + rng.normal(0, [0.05, 0.05, 0.07, 0.01])
        mhe.feedback(y)
        tau = rng.uniform(-15, 25, 3) * np.array([1, 0.5, 0.3])
        mhe.prepare(tau)
        x = rk4(lambda a, b: cvdm_rhs(a, b, alpha), x, tau, 0.2, 10)
    # the window now holds real data; its newest sample has not arrived yet
    y = np.array([x[0], x[1], x[2], x[5]]) + rng.normal(0, [0.05, 0.05, 0.07, 0.01])
    return mhe, y


@pytest.mark.parametrize("seed", [1, 2, 3])
@pytest.mark.parametrize("process_noise", [None, (0.005, 0.005, 0.005, 0.02, 0.02, 0.02)])
def test_mhe_rti_converges_to_ipopt(seed, process_noise):
    mhe, y = _mhe_instance(seed, process_noise)
    mhe.feedback(y)  # inserts the measurement (one RTI step)
    s = mhe.solver
    ip = IpoptOcp(s)
    X_ip, U_ip, stats = ip.solve()
    assert stats["success"], stats["return_status"]
    s.solve(max_iter=200, tol=1e-11)
    np.testing.assert_allclose(s.x, X_ip, atol=1e-6)
    if s.ocp.nu:
        np.testing.assert_allclose(s.u, U_ip, atol=1e-6)


def test_single_rti_step_logs_phases_and_converged_cost_equals_ipopt():
    mpc, z0 = _nmpc_instance(5, weights="paper")
    s = mpc.solver
    s.feedback(x0=z0)
    assert s.info.ok and s.info.status == 1
    assert s.info.prepare_time > 0 and s.info.feedback_time > 0
    assert s.info.iterations >= 1
    X_ip, U_ip, stats = IpoptOcp(s).solve(x0=z0)
    s.solve(x0=z0, tol=1e-12)
    assert s.cost() == pytest.approx(stats["f"], rel=1e-8)
    # the converged iterate is dynamically consistent
    for k in range(s.ocp.N):
        xn = np.asarray(s.ocp.dynamics(s.x[k], s.u[k], s.p[k])).ravel()
        np.testing.assert_allclose(xn, s.x[k + 1], atol=1e-9)


def test_feedback_on_new_initial_state_is_first_order_exact():
    """A perturbed x0 at feedback time equals re-linearising there, to first order."""
    mpc, z0 = _nmpc_instance(7)
    s = mpc.solver
    s.solve(x0=z0, tol=1e-12)
    u_star = s.u.copy()
    dz = np.zeros_like(z0)
    dz[:2] = 1e-3
    s.prepare()
    s.feedback(x0=z0 + dz)
    u_rti = s.iterate()[1].copy()  # the whole plan (feedback itself only finalises u[0])
    s.solve(x0=z0 + dz, tol=1e-12)
    # RTI error is second order in the perturbation, the change itself first order
    assert np.abs(u_rti - s.u).max() < 0.05 * np.abs(s.u - u_star).max()


@pytest.mark.parametrize("kw", [dict(weights="tuned"), dict(weights="paper"),
                                dict(weights="tuned", area=(3.3, 7.0, -3.5, 0.2), speed_limits=(0.1, 0.1, 0.5))])
def test_converged_cost_has_every_term_of_ipopts_objective(kw):
    """cost() at the converged iterate equals IPOPT's objective: stages, terminal, the
    input-rate term of the tuned weights and the soft-bound penalty."""
    mpc, z0 = _nmpc_instance(11, **kw)
    s = mpc.solver
    s.u_prev = np.array([3.0, -1.0, 0.5])  # the rate term of the first input counts too
    X_ip, U_ip, stats = IpoptOcp(s).solve(x0=z0)
    assert stats["success"]
    res = s.solve(x0=z0, max_iter=300, tol=1e-12)
    assert res.converged and res.iterations >= 2
    assert s.cost() == pytest.approx(stats["f"], rel=1e-7)
    if s.ocp.soft_idx:  # the soft bounds are violated at the optimum: the penalty counts
        xs = s.x[1:, list(s.ocp.soft_idx)]
        assert np.maximum(s.lbx - xs, xs - s.ubx).max() > 1e-3


def test_solve_reports_when_it_did_not_converge():
    mpc, z0 = _nmpc_instance(3)
    with pytest.warns(RuntimeWarning, match="did not converge in 2 iterations"):
        res = mpc.solver.solve(x0=z0, max_iter=2, tol=1e-14)
    assert not res.converged and res.iterations == 2 and res.step > 1e-14


@pytest.mark.parametrize("fixed", [False, True])
def test_native_arrival_update_equals_numpy(fixed):
    """The filtering update of the arrival cost, generated C in the kernel and the same
    CasADi function on the VM, gives the same prior, with held parameters too."""
    from roboat.model.dynamics import parameter_set

    pset = parameter_set("gains").with_current()
    priors = []
    for compiled in (True, False):
        mhe = NMHE(learn=pset, process_noise=(0, 0, 0, 0.002, 0.002, 0.002), compiled=compiled,
                   fixed_params=fixed, adaptive_walk=None)
        rng = np.random.default_rng(4)
        x = np.array([0.5, -0.2, 0.3, 0.1, 0.0, 0.0])
        mhe.initialize(np.array([x[0], x[1], x[2], x[5]]))
        for k in range(25):
            y = np.array([x[0], x[1], x[2], x[5]]) + rng.normal(0, [0.05, 0.05, 0.07, 0.01])
            mhe.feedback(y)
            tau = np.array([8 + 4 * np.sin(k / 3), 2 * np.cos(k / 4), np.sin(k / 5)])
            mhe.prepare(tau)
            x = rk4(lambda a, b: cvdm_rhs(a, b, [0.6, 0.5, 1.2], learn="gains"), x, tau, 0.2, 10)
        priors.append((mhe.solver.p0.copy(), mhe.arrival_covariance))
    np.testing.assert_allclose(priors[0][0], priors[1][0], rtol=1e-11, atol=1e-11)
    cov = priors[0][1]
    assert np.all(np.linalg.eigvalsh(cov) > 0)
    if fixed:  # held parameters are conditioned on: unit weight, uncorrelated
        np.testing.assert_allclose(cov[6:, :6], 0.0, atol=1e-12)
