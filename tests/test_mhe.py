"""NMHE: learns alpha from CVDM data, filters noise, unwraps heading, predicts through gaps."""

import numpy as np
import pytest

from roboat.model.dynamics import cvdm_rhs, parameter_set, rk4
from roboat.control.mhe import NMHE


def _rich_tau(k):
    return np.array([15 * np.sin(0.31 * k) + 12, 8 * np.cos(0.17 * k), 4 * np.sin(0.23 * k + 1)])


def _simulate(mhe, alpha, n, rng=None, psi0=0.3, sigma=(0.05, 0.05, 0.07, 0.01), hook=None):
    x = np.array([0.0, 0.0, psi0, 0.0, 0.0, 0.0])
    y0 = np.array([x[0], x[1], x[2], x[5]])
    mhe.initialize(y0)
    truth, est, meas = [], [], []
    for k in range(n):
        y = np.array([x[0], x[1], x[2], x[5]])
        if rng is not None:
            y = y + rng.normal(0, sigma)
        y[2] = np.pi - np.mod(np.pi - y[2], 2 * np.pi)  # sensors give wrapped heading
        if hook is not None:
            y = hook(k, y)
        xh, ph = mhe.feedback(y)
        truth.append(x.copy()), est.append(np.concatenate([xh, ph])), meas.append(y)
        tau = _rich_tau(k)
        mhe.prepare(tau)
        x = rk4(lambda a, b: cvdm_rhs(a, b, alpha), x, tau, 0.2, 10)
    return np.array(truth), np.array(est), np.array(meas)


@pytest.mark.parametrize("alpha", [0.5, 1.0, 2.0, 3.0, 5.0])
def test_alpha_converges_within_2_percent_on_noise_free_data(alpha):
    """The paper's NMHE (fixed arrival cost) forgets the start and becomes exact."""
    mhe = NMHE(arrival="fixed")
    truth, est, _ = _simulate(mhe, alpha, 120)
    assert abs(est[-1, 6] - alpha) / alpha < 0.02
    # and the state estimate is then exact too
    np.testing.assert_allclose(est[-1, :6], truth[-1], atol=1e-3)


def test_noisy_estimates_stay_in_bounds_and_beat_the_raw_position():
    rng = np.random.default_rng(42)
    mhe = NMHE()
    truth, est, meas = _simulate(mhe, 2.0, 300, rng=rng)
    assert np.all(est[:, 6] >= 0.25 - 1e-9) and np.all(est[:, 6] <= 10 + 1e-9)
    settle = slice(50, None)
    err_est = np.hypot(*(est[settle, :2] - truth[settle, :2]).T).mean()
    err_raw = np.hypot(*(meas[settle, :2] - truth[settle, :2]).T).mean()
    assert err_est < 0.8 * err_raw, (err_est, err_raw)
    # alpha is learned from noisy data too (paper: noisy but around the value)
    assert abs(np.mean(est[-100:, 6]) - 2.0) < 0.4


def test_heading_is_unwrapped_through_pi():
    mhe = NMHE()
    # start just below +pi and turn left: the wrapped measurement jumps to -pi
    truth, est, meas = _simulate(mhe, 1.0, 80, psi0=np.pi - 0.2)
    assert np.ptp(meas[:, 2]) > 5.0  # the sensor wrapped
    assert np.all(np.abs(np.diff(est[:, 2])) < 0.5)  # the estimate did not
    np.testing.assert_allclose(est[:, 2], truth[:, 2], atol=1e-2)


def test_missing_measurements_are_predicted_through():
    def dropout(k, y):
        return np.full(4, np.nan) if 60 <= k < 70 else y

    mhe = NMHE()
    truth, est, _ = _simulate(mhe, 2.0, 90, hook=dropout)
    assert mhe.dropped_measurements == 10
    assert np.all(np.isfinite(est))
    # a 2 s gap on an exact model: the prediction stays on the truth
    assert np.hypot(*(est[69, :2] - truth[69, :2])) < 0.02


def test_window_grows_from_the_first_sample():
    mhe = NMHE(N=15)
    truth, est, _ = _simulate(mhe, 1.0, 5)
    # with only 5 samples the estimate already follows the data (no 15-sample wait) ...
    np.testing.assert_allclose(est[-1, :3], truth[-1, :3], atol=1e-3)
    # ... through the model: the unmeasured surge and sway speeds are estimated too (an
    # estimator that copied the measurement would leave them at 0)
    assert abs(truth[-1, 3]) > 0.1
    np.testing.assert_allclose(est[-1, 3:5], truth[-1, 3:5], atol=0.02 * abs(truth[-1, 3]))


def test_frozen_parameters_stay_fixed():
    mhe = NMHE(fixed_params=True, p_init=[1.0])
    _, est, _ = _simulate(mhe, 3.0, 40)
    np.testing.assert_allclose(est[:, 6], 1.0)


def test_bad_options_are_rejected_with_the_field_name():
    with pytest.raises(ValueError, match="sigma"):
        NMHE(sigma=(0.05, 0.05, 0.07))
    with pytest.raises(ValueError, match="alpha0"):
        NMHE(p_init=[20.0])
    with pytest.raises(ValueError, match="learn"):
        NMHE(learn="beta")
    with pytest.raises(ValueError, match="horizon N"):
        NMHE(N=0)


def _simulate_model(mhe, rhs, n, psi0=0.3):
    x = np.array([0.0, 0.0, psi0, 0.0, 0.0, 0.0])
    mhe.initialize(np.array([x[0], x[1], x[2], x[5]]))
    est = None
    for k in range(n):
        y = np.array([x[0], x[1], x[2], x[5]])
        y[2] = np.pi - np.mod(np.pi - y[2], 2 * np.pi)
        xh, ph = mhe.feedback(y)
        est = np.concatenate([xh, ph])
        tau = _rich_tau(k)
        mhe.prepare(tau)
        x = rk4(rhs, x, tau, 0.2, 10)
    return est


@pytest.mark.parametrize("a_t, a_psi", [(2.0, 3.0), (3.0, 1.5), (0.6, 4.0)])
def test_alpha_trans_yaw_recovers_both_within_5_percent(a_t, a_psi):
    """Data from a plant whose translation and yaw scale differently (A = diag(1/a_t,
    1/a_t, 1/a_psi^2))."""
    from roboat.model.dynamics import cvdm_rhs as f

    mhe = NMHE(learn="alpha_trans_yaw", arrival="fixed")
    est = _simulate_model(mhe, lambda a, b: f(a, b, [a_t, a_psi], learn="alpha_trans_yaw"), 150)
    assert abs(est[6] - a_t) / a_t < 0.05
    assert abs(est[7] - a_psi) / a_psi < 0.05


def test_mass_damping_is_exact_for_a_platform_truth_plant():
    """The 3-parameter set reproduces an L3 truth plant (inertia and damping of yaw scale
    differently); the estimator recovers the truth factors."""
    from roboat import Platform
    from roboat.model.dynamics import truth_rhs

    pf = Platform.from_shape("L3")
    Binv = np.linalg.pinv(pf.B)
    M, D, h = pf.mass_matrix, pf.damping_matrix, pf.hull
    k_true = np.array([M[0, 0] / h.m11, M[2, 2] / h.m33, D[2, 2] / h.zeta_r])
    mhe = NMHE(learn="mass_damping", arrival="fixed")
    est = _simulate_model(mhe, lambda a, b: truth_rhs(a, Binv @ b, pf), 200)
    np.testing.assert_allclose(est[6:9], k_true, rtol=0.05)


@pytest.mark.parametrize("shape", ["single", "L3", "sq3x3", "line4"])
def test_default_gains_are_learned_exactly_from_a_platform_truth_plant(shape):
    """The default estimator (gains, propagated arrival cost) on noise-free truth-plant data
    of any platform of identical hulls: the truth values within 3 % (translation 0.1 %)
    after 40 s of rich inputs."""
    from roboat import Platform
    from roboat.model.dynamics import truth_rhs
    from roboat.control.lbnmpc import oracle_parameters

    cells = {"sq3x3": [(i, j) for i in range(3) for j in range(3)],
             "line4": [(0, 0), (1, 0), (2, 0), (3, 0)]}
    pf = Platform.from_cells(cells[shape]) if shape in cells else Platform.from_shape(shape)
    Binv = np.linalg.pinv(pf.B)
    mhe = NMHE(learn="gains", process_noise=(0, 0, 0, 0.001, 0.001, 0.001))
    assert mhe.arrival == "propagated"
    scale = np.array([1.0, 1.0, 1.0 / mhe.pset.default[1]]) * np.array(
        [pf.n_hulls, pf.n_hulls, 1.0 / oracle_parameters(pf, "gains")[1]]) ** 0.5  # a heavier platform gets more thrust
    x = np.array([0.0, 0.0, 0.3, 0.0, 0.0, 0.0])
    mhe.initialize(np.array([x[0], x[1], x[2], x[5]]))
    for k in range(200):
        y = np.array([x[0], x[1], np.pi - np.mod(np.pi - x[2], 2 * np.pi), x[5]])
        _, p = mhe.feedback(y)
        tau = scale * _rich_tau(k)
        mhe.prepare(tau)
        x = rk4(lambda a, b: truth_rhs(a, Binv @ b, pf), x, tau, 0.2, 10)
    truth = oracle_parameters(pf, "gains")
    np.testing.assert_allclose(p[0], truth[0], rtol=1e-3)
    np.testing.assert_allclose(p[1:], truth[1:], rtol=0.03)


def test_propagated_arrival_equals_an_extended_kalman_filter():
    """On noisy data the NMHE with the propagated arrival cost and the EKF of the same noise
    model give the same state and translational gain (the window changes little: both
    carry every past sample), and the same parameter covariance."""
    from roboat.model.dynamics import cvdm_rhs as f
    from roboat.control.ekf import EKF

    pn = (0, 0, 0, 0.002, 0.002, 0.002)
    truth = [0.5, 0.4, 1.3]
    m = NMHE(learn="gains", process_noise=pn, adaptive_walk=None)
    e = EKF(learn="gains", process_noise=pn, param_arrival_var=parameter_set("gains").arrival_var)  # the NMHE's prior
    rng = np.random.default_rng(0)
    x = np.zeros(6)
    m.initialize(np.zeros(4))
    e.initialize(np.zeros(4))
    for _ in range(m.N):  # the EKF's equivalent of the NMHE's window before the first sample
        e.prepare(np.zeros(3))
    err_m, err_e = [], []
    for k in range(300):
        tau = np.array([5 + 3 * np.sin(k / 5), np.cos(k / 3), 0.3 * np.sin(k / 7)])
        y = np.array([x[0], x[1], x[2], x[5]]) + rng.standard_normal(4) * [0.05, 0.05, 0.07, 0.01]
        xm, pm = m.feedback(y)
        xe, pe = e.feedback(y)
        if k >= 50:
            err_m.append(np.hypot(*(xm[:2] - x[:2])))
            err_e.append(np.hypot(*(xe[:2] - x[:2])))
            assert abs(pm[0] - pe[0]) < 0.01
        m.prepare(tau)
        e.prepare(tau)
        x = rk4(lambda a, b: f(a, b, truth, learn="gains"), x, tau, 0.2, 10)
    assert np.mean(err_m) == pytest.approx(np.mean(err_e), rel=0.02)
    assert np.mean(err_m) < 0.2 * 0.0627  # a fifth of the raw sensor's mean error
    sd_m = np.sqrt(np.diag(m.arrival_covariance))[6:]
    sd_e = np.sqrt(np.diag(e.P))[6:]
    np.testing.assert_allclose(sd_m, sd_e, rtol=0.1)


def test_parameter_prior_reset_reopens_learning():
    """After convergence the parameters hardly move; resetting their prior (what LB-NMPC
    does when the platform changes) lets the NMHE learn new values quickly."""
    from roboat.model.dynamics import cvdm_rhs as f

    mhe = NMHE(learn="gains", process_noise=(0, 0, 0, 0.001, 0.001, 0.001), adaptive_walk=None)
    est = _simulate_model(mhe, lambda a, b: f(a, b, [0.5, 0.3, 1.4], learn="gains"), 150)
    np.testing.assert_allclose(est[6:9], [0.5, 0.3, 1.4], rtol=0.01)
    assert np.sqrt(mhe.arrival_covariance[6, 6]) < 0.01
    mhe.reset_parameter_prior()
    assert mhe.arrival_covariance[6, 6] == pytest.approx(1.0)


def test_constant_current_is_recovered_within_1cm_per_s():
    from roboat.model.dynamics import cvdm_rhs as f, parameter_set

    current = np.array([0.07, -0.04])
    mhe = NMHE(learn=parameter_set("alpha").with_current(arrival_var=1e-3))
    est = _simulate_model(mhe, lambda a, b: f(a, b, 2.0, current=current), 200)
    assert abs(est[6] - 2.0) / 2.0 < 0.02
    assert np.hypot(*(est[7:9] - current)) < 0.01


@pytest.mark.parametrize("compiled", [True, False])
def test_the_newest_measurement_moves_the_estimate_at_once(compiled):
    """Feedback fuses the measurement that just arrived (not one sample later)."""
    outs = []
    for shift in (0.0, 0.3):
        mhe = NMHE(compiled=compiled)
        x = np.array([0.0, 0.0, 0.2, 0.0, 0.0, 0.0])
        mhe.initialize(np.array([0.0, 0.0, 0.2, 0.0]))
        for k in range(30):
            y = np.array([x[0], x[1], x[2], x[5]])
            if k == 29:
                y[0] += shift
            xh, _ = mhe.feedback(y)
            tau = _rich_tau(k)
            if k < 29:
                mhe.prepare(tau)
                x = rk4(lambda a, b: cvdm_rhs(a, b, 1.0), x, tau, 0.2, 10)
        outs.append(xh[0])
    assert 0.02 < outs[1] - outs[0] < 0.3  # part of the 0.3 m jump, at once
