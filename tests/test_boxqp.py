"""The native kernel's box-constrained QP solver against DAQP (property test)."""

import ctypes

import daqp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from roboat.control.nmpc import NMPC

pytestmark = pytest.mark.requires_cc


@pytest.fixture(scope="module")
def boxqp():
    k = NMPC().solver.kernel
    fn = k.lib.roboat_boxqp
    fn.restype = ctypes.c_int
    fn.argtypes = [ctypes.c_longlong] + [ctypes.c_void_p] * 8 + [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int]
    return fn


def _solve(fn, H, f, lb, ub, act=None):
    n = f.shape[0]
    w = np.zeros(n)
    act = np.zeros(n, dtype=np.int32) if act is None else act.astype(np.int32)
    work = np.zeros(n * n + 4 * n)
    iwork = np.zeros(2 * n + 4, dtype=np.int32)
    H = np.ascontiguousarray(H)
    rc = fn(n, H.ctypes.data, f.ctypes.data, lb.ctypes.data, ub.ctypes.data, w.ctypes.data,
            act.ctypes.data, work.ctypes.data, iwork.ctypes.data, None, None, -1)
    return rc, w


@settings(max_examples=150, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 45), scale=st.sampled_from([1.0, 1e2, 1e4]),
       degenerate=st.booleans(), warm=st.booleans())
def test_box_qp_matches_daqp(boxqp, seed, n, scale, degenerate, warm):
    rng = np.random.default_rng(seed)
    M = rng.normal(size=(n + 3, n))
    H = scale * (M.T @ M / n + 0.05 * np.eye(n))
    lb = -rng.uniform(0.1, 2.0, n)
    ub = rng.uniform(0.1, 2.0, n)
    if degenerate:  # a bound active with (almost) zero multiplier, and a fixed variable
        x_star = np.clip(rng.normal(size=n), lb, ub)
        x_star[0] = ub[0]
        f = -H @ x_star
        if n > 1:
            lb[1] = ub[1] = 0.3 * ub[1]
    else:
        f = scale * rng.normal(size=n)
    act = rng.integers(-1, 2, n) if warm else None
    rc, w = _solve(boxqp, H, f, lb, ub, act)
    assert rc >= 1, rc
    assert np.all(w >= lb - 1e-12) and np.all(w <= ub + 1e-12)
    x, _, flag, _ = daqp.solve(H, f, np.zeros((0, n)), ub, lb, np.zeros(n, dtype=np.int32))
    assert flag == 1
    obj = lambda v: 0.5 * v @ H @ v + f @ v  # noqa: E731
    assert obj(w) <= obj(np.asarray(x)) + 1e-8 * scale * (1 + np.abs(x).sum())
