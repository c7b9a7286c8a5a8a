"""The still-water hypothesis: the estimate the NMPC gets is the estimator's, conditioned on
no current with the probability of still water (roboat.control.rules.still_water), with the
newest sample's covariance carried forward by the estimator's arrival function."""

import casadi as ca
import numpy as np
import pytest

from roboat import Platform, Racetrack
from roboat.control import rules
from roboat.control.lbnmpc import LBNMPC
from roboat.control.mhe import NMHE
from roboat.model.dynamics import parameter_set
from roboat.sim import Plant, Sensors, run_closed_loop

NZ = 11


def _case(seed: int = 1):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(NZ, NZ))
    P = A @ A.T + 0.1 * np.eye(NZ)
    W = np.tril(np.linalg.inv(np.linalg.cholesky(P)))
    z = rng.normal(size=NZ) * 0.1
    w_used = np.array([20.0, 0.0, 14.0, 100.0])  # the north position was not used
    return z, W, w_used


def _reference(z, W, w_used, log_odds):
    lam = W.T @ W
    for c, i in enumerate((0, 1, 2, 5)):
        lam[i, i] += w_used[c] ** 2
    P = np.linalg.inv(lam)
    c, Pcc = z[-2:], P[-2:, -2:]
    log_b = -0.5 * c @ np.linalg.solve(Pcc, c) - 0.5 * np.log(np.linalg.det(Pcc)) + log_odds
    pi0 = 1.0 / (1.0 + np.exp(-log_b))
    return z - pi0 * P[:, -2:] @ np.linalg.solve(Pcc, c), pi0


def test_the_rule_is_gaussian_conditioning_weighed_by_the_savage_dickey_ratio():
    z, W, w_used = _case()
    lo, hi = [-1e20] * NZ, [1e20] * NZ
    for log_odds in (-3.0, 0.3, 4.0):
        out, pi0 = rules.still_water(z.tolist(), W.ravel().tolist(), w_used.tolist(), [1.0, log_odds], lo, hi)
        ref, ref_pi0 = _reference(z, W, w_used, log_odds)
        assert 0.0 < pi0 < 1.0
        assert pi0 == pytest.approx(ref_pi0, rel=1e-12)
        np.testing.assert_allclose(out, ref, rtol=0, atol=1e-12)
    # with certainty of still water the current handed on is exactly zero
    out, pi0 = rules.still_water(z.tolist(), W.ravel().tolist(), w_used.tolist(), [1.0, 60.0], lo, hi)
    assert pi0 == pytest.approx(1.0, abs=1e-15)
    assert max(abs(out[-2]), abs(out[-1])) < 1e-15


def test_the_rule_off_keeps_the_estimate_and_bounds_hold():
    z, W, w_used = _case()
    lo, hi = [-1e20] * NZ, [1e20] * NZ
    out, pi0 = rules.still_water(z.tolist(), W.ravel().tolist(), w_used.tolist(), [0.0, 0.3], lo, hi)
    assert pi0 == 0.0 and out == pytest.approx(z.tolist(), abs=0)
    ref, _ = _reference(z, W, w_used, 30.0)
    lo[6] = ref[6] + 0.01  # a correction that would leave the estimator's bounds is clipped
    out, _ = rules.still_water(z.tolist(), W.ravel().tolist(), w_used.tolist(), [1.0, 30.0], lo, hi)
    assert out[6] == lo[6]
    # a covariance that is not positive definite: off
    bad = np.zeros(NZ * NZ)
    out, pi0 = rules.still_water(z.tolist(), bad.tolist(), w_used.tolist(), [1.0, 0.3], lo, hi)
    assert pi0 == 0.0


def test_the_generated_rule_equals_the_python_one():
    z, W, w_used = _case(3)
    f = next(g for g in rules.symbolic_rules(NZ) if g.name() == "rb_r_still_water")
    lo, hi = np.full(NZ, -1e20), np.full(NZ, 1e20)
    out, pi0 = rules.still_water(z.tolist(), W.ravel().tolist(), w_used.tolist(), [1.0, 1.5], lo.tolist(), hi.tolist())
    o = f(z, W.ravel(), w_used, [1.0, 1.5], lo, hi)
    np.testing.assert_allclose(np.asarray(o[0]).ravel(), out, rtol=0, atol=1e-13)
    assert float(o[1]) == pytest.approx(pi0, abs=1e-14)


def test_the_newest_covariance_is_carried_as_a_kalman_prediction():
    """Over an interval without data the carry is ``A P A' + B Q_w B' + walk``."""
    pset = parameter_set("gains").with_current(arrival_var=2.5e-3)
    m = NMHE(N=10, learn=pset, process_noise=(0, 0, 0, 1e-3, 2e-3, 1e-3), compiled=False)
    m.set_still_water(0.3)
    m.initialize(np.array([1.0, 2.0, 0.3, 0.01]))
    s = m.solver
    k = 4
    s.x[k] = [1.0, 2.0, 0.3, 0.2, 0.01, -0.05, 0.5, 0.3, 1.2, 0.03, -0.02]
    s.p[k, rules.MHE_STAGE.tau] = [10.0, -2.0, 1.0]
    s.p[k, rules.MHE_STAGE.w] = 0.0
    _, W, _ = _case(5)
    P = np.linalg.inv(W.T @ W)
    m.newest_W[:] = W.ravel()
    m._carry_newest(k)  # noqa: SLF001 - the unit under test
    Wn = m.newest_W.reshape(NZ, NZ)
    z, w, p = ca.SX.sym("z", NZ), ca.SX.sym("w", 3), ca.SX.sym("p", rules.MHE_STAGE.n)
    F = s.ocp.dynamics
    J = ca.Function("J", [z, w, p], [ca.jacobian(F(z, w, p), z), ca.jacobian(F(z, w, p), w), F(z, w, p)])
    A, B, zn = (np.asarray(v) for v in J(s.x[k], np.zeros(3), s.p[k]))
    qa, qr = s.p0[NZ * (NZ + 1):NZ * (NZ + 2)], s.p0[NZ * (NZ + 2):]
    Q = B @ np.diag(np.array([1e-3, 2e-3, 1e-3]) ** 2) @ B.T + np.diag(qa + (qr * zn.ravel()) ** 2)
    np.testing.assert_allclose(np.linalg.inv(Wn.T @ Wn), A @ P @ A.T + Q, rtol=1e-8, atol=1e-12)


def _loop(shape, current, seed, T, **kw):
    ref, pf = Racetrack(), Platform.from_shape(shape)
    ctrl = LBNMPC(pf, ref, tau_max=40.0, **kw)
    plant = Plant(pf, x0=np.array([*ref.start_pose, 0.0, 0.0, 0.0]), current=current)
    return run_closed_loop(plant, Sensors(seed=seed), ctrl, ref, T), ctrl


@pytest.mark.requires_cc
def test_still_water_is_recognised_and_a_current_is_not():
    res, ctrl = _loop("L3", (0.0, 0.0), 1, 60.0)
    assert ctrl.still_water_probability > 0.99
    assert np.abs(res.alpha[-1, 3:]).max() < 1e-4  # the NMPC's current (the estimator's is not zero)
    assert np.abs(ctrl.mhe.p_hat[3:]).max() > 1e-4
    res, ctrl = _loop("L3", (0.05, 0.0), 1, 60.0)
    assert ctrl.still_water_probability < 1e-6
    np.testing.assert_allclose(res.alpha[-1], ctrl.mhe.p_hat, rtol=0, atol=1e-9)
    assert res.alpha[-1, 3] == pytest.approx(0.05, abs=2e-3)


@pytest.mark.requires_cc
@pytest.mark.slow
def test_still_water_makes_the_default_more_accurate():
    """Paper racetrack, paper noise, one lap: measured 0.89-0.93 of the error without the
    hypothesis (single and L3, seeds 0 and 1)."""
    on = [_loop(s, (0.0, 0.0), seed, 108.3)[0].metrics()["mean_error_m"] for s in ("single", "L3") for seed in (0, 1)]
    off = [_loop(s, (0.0, 0.0), seed, 108.3, still_water=None)[0].metrics()["mean_error_m"]
           for s in ("single", "L3") for seed in (0, 1)]
    assert np.mean(on) < 0.93 * np.mean(off)
    assert max(a / b for a, b in zip(on, off)) < 0.95
