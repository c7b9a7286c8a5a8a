"""Tests for roboat.control.allocation (thrust allocation)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from _strategies import polyominoes
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from scipy.optimize import lsq_linear

import roboat.control.allocation as alloc
from roboat.control.allocation import (
    AllocationResult,
    Allocator,
    characteristic_length,
    pseudo_inverse,
    reachable_tau_box,
)

# Single-hull thrusters: (position, unit direction).
HULL = [((0.0, 0.225), (1.0, 0.0)), ((0.0, -0.225), (1.0, 0.0)),
        ((0.45, 0.0), (0.0, 1.0)), ((-0.45, 0.0), (0.0, 1.0))]
METHODS = {"pinv", "qp", "fallback"}
SETTINGS = settings(max_examples=60, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])


def make_B(cells: list[tuple[int, int]], length_scale: float = 1.0) -> np.ndarray:
    """B for hulls at grid cells (i, j) with centres (0.90 i, 0.45 j)."""
    centres = np.array([(0.90 * i, 0.45 * j) for i, j in cells]) * length_scale
    cm = centres.mean(axis=0)
    cols = []
    for c in centres:
        for (ox, oy), (dx, dy) in HULL:
            x = c[0] - cm[0] + ox * length_scale
            y = c[1] - cm[1] + oy * length_scale
            cols.append([dx, dy, x * dy - y * dx])
    return np.array(cols).T


seeds = st.integers(0, 2**32 - 1)


def wdist(a: Allocator, t1: np.ndarray, t2: np.ndarray) -> float:
    return float(np.linalg.norm(a.tau_weights * (np.asarray(t1) - np.asarray(t2))))


def assert_safe(a: Allocator, r: AllocationResult) -> None:
    assert r.forces.shape == a.f_min.shape and r.tau.shape == (3,)
    assert np.all(np.isfinite(r.forces))
    assert np.all(r.forces >= a.f_min) and np.all(r.forces <= a.f_max)
    np.testing.assert_allclose(r.tau, a.B @ r.forces, atol=1e-12)
    assert r.method in METHODS


def scaled_pinv_tau(a: Allocator, tau: np.ndarray) -> np.ndarray:
    """Achieved tau of the scaled pseudo-inverse (symmetric limits)."""
    f = a.B_pinv @ tau
    s = min(1.0, float(np.min(a.f_max / np.maximum(np.abs(f), 1e-300))))
    return a.B @ (s * f)


def support_vertex(a: Allocator, c: np.ndarray) -> np.ndarray:
    """Feasible f maximising c . (B f): each thruster at the helpful limit."""
    return np.where(a.B.T @ c > 0, a.f_max, a.f_min)


# --------------------------------------------------------------------------- B
def test_single_hull_B_hand_check():
    B = make_B([(0, 0)])
    expected = np.array([[1, 0, -0.225], [1, 0, 0.225], [0, 1, 0.45], [0, 1, -0.45]]).T
    np.testing.assert_allclose(B, expected, atol=1e-15)
    lo, hi = reachable_tau_box(B)
    np.testing.assert_allclose(hi, [70, 70, 47.25])
    np.testing.assert_allclose(lo, [-70, -70, -47.25])
    # RMS moment arm: sqrt((2 * 0.225^2 + 2 * 0.45^2) / 4)
    assert characteristic_length(B) == pytest.approx(np.sqrt(0.50625 / 4))


@SETTINGS
@given(polyominoes(), seeds)
def test_pinv_right_inverse_and_min_norm(cells, seed):
    rng = np.random.default_rng(seed)
    B = make_B(cells)
    P = pseudo_inverse(B)
    np.testing.assert_allclose(B @ P, np.eye(3), atol=1e-10)
    tau = rng.uniform(-100, 100, 3)
    f = P @ tau
    np.testing.assert_allclose(f, np.linalg.lstsq(B, tau, rcond=None)[0], atol=1e-9)
    # any other solution = f + null-space vector has a larger norm
    null = rng.normal(size=B.shape[1])
    null -= P @ (B @ null)
    np.testing.assert_allclose(B @ (f + null), tau, atol=1e-9)
    assert np.linalg.norm(f + null) >= np.linalg.norm(f) - 1e-12
    if np.linalg.norm(null) > 1e-6:
        assert np.linalg.norm(f + null) > np.linalg.norm(f)


def test_pseudo_inverse_errors():
    with pytest.raises(ValueError, match="3 x m"):
        pseudo_inverse(np.ones((2, 4)))
    with pytest.raises(ValueError, match="finite"):
        pseudo_inverse(np.full((3, 4), np.nan))
    with pytest.raises(ValueError, match="B has rank 2 < 3"):
        pseudo_inverse(make_B([(0, 0)])[:, [0, 1, 0]])  # surge thrusters only
    with pytest.raises(ValueError, match="B has rank 1 < 3"):
        pseudo_inverse(make_B([(0, 0)])[:, [2, 2, 2, 2]])


# ------------------------------------------------------------------ allocation
@SETTINGS
@given(polyominoes(), seeds)
def test_small_tau_uses_pinv_exactly(cells, seed):
    rng = np.random.default_rng(seed)
    a = Allocator(make_B(cells))
    radius = 35.0 / np.max(np.linalg.norm(a.B_pinv, axis=1))
    d = rng.normal(size=3)
    tau = d / np.linalg.norm(d) * radius * rng.uniform(0, 0.999)
    r = a.allocate(tau)
    assert r.method == "pinv" and not r.saturated
    np.testing.assert_allclose(r.tau, tau, atol=1e-6)
    np.testing.assert_allclose(r.forces, a.B_pinv @ tau, atol=1e-12)
    np.testing.assert_array_equal(r.tau_requested, tau)
    assert_safe(a, r)


@SETTINGS
@given(polyominoes(), seeds, st.sampled_from(["sym", "asym", "failed"]))
def test_large_tau_always_within_limits(cells, seed, kind):
    rng = np.random.default_rng(seed)
    B = make_B(cells)
    m = B.shape[1]
    f_min, f_max = np.full(m, -35.0), np.full(m, 35.0)
    if kind == "asym":
        f_min = -rng.uniform(0, 35, m)
        f_max = rng.uniform(5, 35, m)
    elif kind == "failed":
        dead = rng.choice(m, size=rng.integers(1, m + 1), replace=False)
        f_min[dead] = f_max[dead] = 0.0
    a = Allocator(B, f_min, f_max)
    for _ in range(5):
        tau = rng.uniform(-200, 200, 3)
        r = a.allocate(tau)
        assert_safe(a, r)
        if not r.saturated:
            np.testing.assert_allclose(r.tau, tau, atol=1e-5)
    if kind == "failed":
        assert np.all(r.forces[dead] == 0.0)


def test_single_hull_reachable_but_pinv_saturates():
    a = Allocator(make_B([(0, 0)]))
    tau = np.array([0.0, 0.0, 42.0])
    assert np.max(np.abs(a.B_pinv @ tau)) > 35.0  # pinv would saturate
    r = a.allocate(tau)
    assert r.method == "qp" and not r.saturated
    np.testing.assert_allclose(r.tau, tau, atol=1e-6)
    # minimum energy: lateral thrusters at the limit, the rest from surge pair
    s = (42.0 - 0.9 * 35.0) / 0.45
    np.testing.assert_allclose(r.forces, [-s, s, 35.0, -35.0], atol=1e-6)
    # (0, 0, 39) is still within pinv reach (max |f| = 0.889 * 39 < 35)
    assert a.allocate([0.0, 0.0, 39.0]).method == "pinv"


@SETTINGS
@given(polyominoes(), seeds)
def test_reachable_tau_qp_exact_and_min_energy(cells, seed):
    rng = np.random.default_rng(seed)
    a = Allocator(make_B(cells))
    f_ref = 0.98 * support_vertex(a, rng.normal(size=3))
    tau = a.B @ f_ref
    assume(np.max(np.abs(a.B_pinv @ tau)) > 35.0 + 1e-6)
    r = a.allocate(tau)
    assert r.method == "qp" and not r.saturated
    np.testing.assert_allclose(r.tau, tau, atol=1e-6)
    assert np.linalg.norm(r.forces) <= np.linalg.norm(f_ref) + 1e-6
    assert_safe(a, r)


@SETTINGS
@given(polyominoes(), seeds, st.floats(1.05, 5.0))
def test_unreachable_tau_is_closest(cells, seed, factor):
    rng = np.random.default_rng(seed)
    a = Allocator(make_B(cells))
    c = rng.normal(size=3)
    tau = factor * (a.B @ support_vertex(a, c))
    assume(c @ tau > 1e-3)
    r = a.allocate(tau)
    assert_safe(a, r)
    assert r.method == "qp" and r.saturated
    d = wdist(a, r.tau, tau)
    tol = 1e-6 * max(1.0, float(np.linalg.norm(a.tau_weights * tau)))
    assert d <= wdist(a, scaled_pinv_tau(a, tau), tau) + tol
    samples = rng.uniform(a.f_min, a.f_max, (200, a.B.shape[1]))
    vertices = np.where(rng.random((200, a.B.shape[1])) < 0.5, a.f_min, a.f_max)
    for f in np.vstack([samples, vertices, support_vertex(a, a.tau_weights**2 * tau)]):
        assert d <= wdist(a, a.B @ f, tau) + tol
    # independent oracle: bounded least squares in the weighted norm
    W = np.diag(a.tau_weights)
    ref = lsq_linear(W @ a.B, W @ tau, bounds=(a.f_min, a.f_max), tol=1e-12)
    assert d == pytest.approx(wdist(a, a.B @ ref.x, tau), rel=1e-6, abs=tol)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_nonfinite_tau_gives_zero_forces(bad):
    a = Allocator(make_B([(0, 0), (1, 0)]))
    r = a.allocate([1.0, bad, 2.0])
    assert r.method == "fallback" and r.saturated
    np.testing.assert_array_equal(r.forces, 0.0)
    np.testing.assert_array_equal(r.tau, 0.0)


def test_asymmetric_limits_respected():
    B = make_B([(0, 0), (0, 1)])
    m = B.shape[1]
    a = Allocator(B, f_min=-10.0, f_max=35.0)  # weak reverse thrust
    rng = np.random.default_rng(0)
    for tau in rng.uniform(-150, 150, (50, 3)):
        r = a.allocate(tau)
        assert_safe(a, r)
    r = a.allocate([-30.0, 0.0, 0.0])  # pinv: -7.5 N per surge thruster
    assert r.method == "pinv" and not r.saturated
    r = a.allocate([-50.0, 0.0, 0.0])  # beyond 4 x 10 N of reverse thrust
    assert r.method == "qp" and r.saturated
    np.testing.assert_allclose(r.tau, [-40.0, 0.0, 0.0], atol=1e-6)
    tau = 0.95 * a.B @ support_vertex(a, np.array([0.0, 0.0, 1.0]))  # max yaw
    assert np.min(a.B_pinv @ tau) < -10.0  # reachable, but not by pinv
    r = a.allocate(tau)
    assert r.method == "qp" and not r.saturated
    np.testing.assert_allclose(r.tau, tau, atol=1e-6)
    # zero outside the range: thrusters must push at least 5 N forward
    b = Allocator(B, f_min=np.full(m, 5.0), f_max=np.full(m, 35.0))
    for tau in [[0, 0, 0], [100, -20, 5], [-50, 0, 0]]:
        assert_safe(b, b.allocate(tau))


def test_failed_thrusters():
    a = Allocator(make_B([(0, 0)]))
    one = a.with_limits(f_min=[-35, -35, 0, -35], f_max=[35, 35, 0, 35])
    np.testing.assert_array_equal(one.B_pinv[2], 0.0)
    r = one.allocate([10.0, 5.0, 1.0])
    assert r.method == "pinv" and not r.saturated and r.forces[2] == 0.0
    np.testing.assert_allclose(r.tau, [10.0, 5.0, 1.0], atol=1e-9)
    # both lateral thrusters failed: rank 2, sway impossible; never crash
    two = a.with_limits(f_min=[-35, -35, 0, 0], f_max=[35, 35, 0, 0])
    with pytest.raises(ValueError, match="rank 2"):
        pseudo_inverse(two.B[:, :2])
    r = two.allocate([10.0, 0.0, 2.0])
    assert r.method == "pinv" and not r.saturated
    np.testing.assert_allclose(r.tau, [10.0, 0.0, 2.0], atol=1e-9)
    r = two.allocate([10.0, 10.0, 0.0])
    assert r.saturated and r.method == "qp"
    np.testing.assert_allclose(r.tau, [10.0, 0.0, 0.0], atol=1e-6)
    np.testing.assert_array_equal(r.forces[2:], 0.0)
    dead = a.with_limits(0.0, 0.0)
    r = dead.allocate([1.0, 2.0, 3.0])
    assert_safe(dead, r) and r.saturated
    np.testing.assert_array_equal(r.forces, 0.0)


@pytest.mark.parametrize("failure", ["exitflag", "nan", "raise"])
def test_daqp_failure_falls_back_to_scaled_pinv(monkeypatch, failure):
    def broken(H, f, *args, **kwargs):
        if failure == "raise":
            raise RuntimeError("solver exploded")
        x = np.full(len(f), np.nan if failure == "nan" else 0.0)
        return x, 0.0, -4 if failure == "exitflag" else 1, {}

    monkeypatch.setattr(alloc.daqp, "solve", broken)
    a = Allocator(make_B([(0, 0)]))
    r = a.allocate([0.0, 0.0, 100.0])
    assert r.method == "fallback" and r.saturated
    assert_safe(a, r)
    np.testing.assert_allclose(r.forces, [-17.5, 17.5, 35.0, -35.0])
    np.testing.assert_allclose(r.tau, [0.0, 0.0, 39.375])
    assert a.allocate([1.0, 2.0, 3.0]).method == "pinv"  # fast path unaffected


def test_default_weights_scale_free():
    cells = [(0, 0), (1, 0), (1, 1)]
    a, b = Allocator(make_B(cells)), Allocator(make_B(cells, length_scale=3.0))
    for tau in ([300.0, -50.0, 80.0], [0.0, 0.0, 500.0], [20.0, 30.0, 10.0]):
        ra, rb = a.allocate(tau), b.allocate([tau[0], tau[1], 3.0 * tau[2]])
        np.testing.assert_allclose(ra.forces, rb.forces, atol=1e-5)


def test_invalid_inputs_name_the_field():
    B = make_B([(0, 0)])
    cases = [
        (dict(B=np.ones((2, 4))), "B must be a 3 x m"),
        (dict(B=np.ones(4)), "B must be a 3 x m"),
        (dict(B=B * np.nan), "B must contain only finite"),
        (dict(B=B, f_min=np.zeros(3)), r"f_min must be a scalar or an array of shape \(4,\)"),
        (dict(B=B, f_max=[35, 35, np.inf, 35]), "f_max must contain only finite"),
        (dict(B=B, f_min=10.0, f_max=5.0), r"f_min must be <= f_max.*\[0, 1, 2, 3\]"),
        (dict(B=B, tau_weights=[1, 1]), "tau_weights"),
        (dict(B=B, tau_weights=[1, 0, 1]), "tau_weights"),
    ]
    for kwargs, msg in cases:
        with pytest.raises(ValueError, match=msg):
            Allocator(**kwargs)
    a = Allocator(B)
    with pytest.raises(ValueError, match=r"tau must have shape \(3,\)"):
        a.allocate([1.0, 2.0])
    with pytest.raises(ValueError, match="f_max"):
        a.with_limits(f_max=np.ones(5))


def test_with_limits_and_result_immutability():
    a = Allocator(make_B([(0, 0), (1, 0)]), tau_weights=[1.0, 2.0, 3.0])
    b = a.with_limits(f_min=-20.0)
    assert b is not a and np.all(b.f_min == -20.0) and np.all(b.f_max == 35.0)
    np.testing.assert_array_equal(a.f_min, -35.0)
    np.testing.assert_array_equal(b.tau_weights, [1.0, 2.0, 3.0])
    with pytest.raises(ValueError):
        a.f_min[0] = 0.0  # read-only view
    r = a.allocate([1.0, 2.0, 3.0])
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.method = "qp"  # type: ignore[misc]
