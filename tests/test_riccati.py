"""The native kernel's Riccati path solves the same QP as the condensed active-set path.

Problems without soft state bounds (the NMHE; the NMPC, its input-rate term carried by the
previous input as extra state) are prepared by a backward Riccati recursion when no bound
is active in the warm start; a
minimiser that violates a bound falls back to the condensed QP. Both must give the same
step, and the same iterate after the deferred update.
"""

import numpy as np
import pytest

from roboat.control.mhe import NMHE
from roboat.control.nmpc import NMPC
from roboat.control.rules import MPC_STAGE
from roboat.model.dynamics import parameter_set

pytestmark = pytest.mark.requires_cc

NOISE = (0.0, 0.0, 0.0, 0.02, 0.02, 0.02)

CASES = {
    "mhe_noise": lambda: NMHE(process_noise=NOISE),
    "mhe_exact_model": lambda: NMHE(),
    "mhe_frozen_alpha": lambda: NMHE(process_noise=NOISE, fixed_params=True),
    "mhe_trans_yaw": lambda: NMHE(process_noise=NOISE, learn="alpha_trans_yaw"),
    "nmpc_paper": lambda: NMPC(weights="paper", input_reference="zero"),
    "nmpc_tuned_rate_penalty": lambda: NMPC(weights="tuned"),
    "nmpc_default": lambda: NMPC(learn="gains"),
    "nmpc_mass_damping": lambda: NMPC(learn="mass_damping"),
    "mhe_gains_current": lambda: NMHE(process_noise=NOISE, learn=parameter_set("gains").with_current()),
}


def _random_problem(est, seed: int, wide: bool = False) -> None:
    s = est.solver
    rng = np.random.default_rng(seed)
    s.discard_pending()
    if wide:  # no bound binds: the Riccati step itself is compared, not its fallback
        if s.u.size:
            s.lbu, s.ubu = np.full(s.lbu.shape, -1e6), np.full(s.ubu.shape, 1e6)
        s.lbx0, s.ubx0 = np.full(s.lbx0.shape, -1e6), np.full(s.ubx0.shape, 1e6)
    s.x = rng.normal(scale=0.3, size=s.x.shape)
    s.x[:, 6:] = rng.uniform(0.8, 2.5)  # the NMHE's parameters (states of its window)
    if s.u.size:
        s.u = rng.normal(scale=0.01 if isinstance(est, NMHE) else 5.0, size=s.u.shape)
    p = np.abs(rng.normal(size=s.p.shape))
    if isinstance(est, NMHE):
        p[:, 4:8] = est.w_meas  # every sample measured
    else:
        p[:, MPC_STAGE.par:] = rng.uniform(0.8, 2.5)  # the NMPC's parameters (stage data)
    s.p = p
    if s.p0.size:  # arrival [m, W (a full lower-triangular factor), q_abs, q_rel]
        nz = s.x.shape[1]
        W = np.tril(rng.normal(scale=0.2, size=(nz, nz)), -1) + np.diag(np.abs(rng.normal(size=nz)) + 0.1)
        s.p0 = np.concatenate([s.x[0] + rng.normal(scale=0.1, size=nz), W.ravel(), np.zeros(2 * nz)])


def _step(est, seed: int, method: str, x0=None, wide: bool = False):
    _random_problem(est, seed, wide)
    s = est.solver
    k = s.kernel
    if method == "riccati":
        s.prepare()
    else:
        k.prepare_full()
    used = "riccati" if not k.condensed else "condensed"
    pl = s.p[-1].copy()
    pl[:4] += 0.05  # the newest measurement arrives
    s.feedback(x0=x0, p_last=pl if x0 is None else None)
    assert s.info.ok
    x, u = s.iterate()
    return used, x.copy(), u.copy(), k.condensed


@pytest.mark.parametrize("name", list(CASES))
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_riccati_step_equals_condensed(name, seed):
    a, b = CASES[name](), CASES[name]()
    x0 = None
    if isinstance(a, NMPC):
        x0 = np.random.default_rng(seed + 10).normal(scale=0.3, size=6)
    used, xa, ua, cond_after = _step(a, seed, "riccati", x0, wide=True)
    assert used == "riccati" and not cond_after  # prepared and solved by the Riccati recursion
    _, xb, ub, _ = _step(b, seed, "condensed", x0, wide=True)
    scale = max(1.0, np.abs(xb).max())
    np.testing.assert_allclose(xa, xb, rtol=0, atol=1e-9 * scale)
    np.testing.assert_allclose(ua, ub, rtol=0, atol=1e-9 * max(1.0, np.abs(ub).max(initial=0.0)))


def test_violated_bound_falls_back_to_the_condensed_qp():
    """Tight disturbance bounds: the Riccati minimiser violates them, the condensed
    active-set QP takes over at feedback and gives the bounded step."""
    a, b = NMHE(process_noise=NOISE), NMHE(process_noise=NOISE)
    for est in (a, b):
        est.solver.lbu = -1e-4 * np.ones(3)
        est.solver.ubu = 1e-4 * np.ones(3)
    used, xa, ua, cond_after = _step(a, 3, "riccati")
    assert used == "riccati" and cond_after  # prepared by Riccati, solved condensed
    _, xb, ub, _ = _step(b, 3, "condensed")
    assert np.abs(ua).max() <= 1e-4 + 1e-12
    assert np.abs(ua).max() >= 1e-4 - 1e-12  # a bound is active
    np.testing.assert_allclose(xa, xb, rtol=0, atol=1e-9 * max(1.0, np.abs(xb).max()))
    np.testing.assert_allclose(ua, ub, rtol=0, atol=1e-12)


def test_active_warm_start_prepares_condensed():
    est = NMHE(process_noise=NOISE)
    _random_problem(est, 4)
    k = est.solver.kernel
    k.act[10] = 1  # the last QP ended with a bound active
    est.solver.prepare()
    assert k.condensed


def test_model_evaluations_between_prepare_and_feedback_leave_the_qp_alone():
    a, b = NMHE(process_noise=NOISE), NMHE(process_noise=NOISE)
    for est in (a, b):
        _random_problem(est, 5)
        est.solver.prepare()
    s = a.solver
    s.dynamics(s.x[3], np.zeros(3), s.p[3])  # public evaluations use their own scratch
    s.terminal_residual(s.x[-1], s.p[-1])
    for est in (a, b):
        pl = est.solver.p[-1].copy()
        pl[:4] += 0.05
        est.solver.feedback(p_last=pl)
    np.testing.assert_array_equal(a.solver.iterate()[0], b.solver.iterate()[0])


def test_soft_bounds_without_rate_penalty_match_the_vm():
    """Soft state bounds are solved by DAQP on the condensed QP (never by Riccati)."""
    from roboat import Platform, Racetrack
    from roboat.control.lbnmpc import LBNMPC
    from roboat.sim import Plant, Sensors, run_closed_loop

    ref, pf = Racetrack(), Platform.from_shape("single")
    runs = []
    for compiled in (True, False):
        plant = Plant(pf, x0=np.array([*ref.start_pose, 0, 0, 0]))
        ctrl = LBNMPC(pf, ref, compiled=compiled, weights="paper", speed_limits=(0.12, 0.05, 0.05))
        assert ctrl.mhe.arrival == "propagated"  # the arrival update too: native vs VM
        runs.append(run_closed_loop(plant, Sensors(seed=3), ctrl, ref, 10.0))
    np.testing.assert_allclose(runs[0].forces, runs[1].forces, atol=1e-7)


def test_violated_input_bound_with_rate_penalty_falls_back():
    """The NMPC (input-rate term as augmented state): a tight thrust bound is violated
    by the Riccati minimiser; the condensed QP gives the bounded step."""
    a, b = NMPC(tau_max=0.5, weights="tuned"), NMPC(tau_max=0.5, weights="tuned")
    x0 = np.random.default_rng(7).normal(scale=0.3, size=6)
    used, xa, ua, cond_after = _step(a, 7, "riccati", x0)
    assert used == "riccati" and cond_after
    _, xb, ub, _ = _step(b, 7, "condensed", x0)
    assert np.abs(ua).max() <= 0.5 + 1e-12
    np.testing.assert_allclose(ua, ub, rtol=0, atol=1e-9)
    np.testing.assert_allclose(xa, xb, rtol=0, atol=1e-9 * max(1.0, np.abs(xb).max()))
