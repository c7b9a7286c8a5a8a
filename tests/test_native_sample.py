"""The native LB-NMPC sample (roboat.control.native_sample) equals the Python implementation.

Each case runs the same closed loop twice, with ``native_sample`` on and off, and
compares every command, estimate and counter. The cases make the native sample hand
back to Python at each of its exits (first sample, rejected and missing measurements,
a force not applied as sent, saturated allocation, a reconfiguration). Both run the same
rules (roboat.control.rules) and agree to ~1e-13 here; the tolerances are 1e-11.
"""

import numpy as np
import pytest

from roboat import Platform, Racetrack
from roboat.control.lbnmpc import LBNMPC
from roboat.sim import Plant, Sensors, run_closed_loop
from roboat.sim.events import (Latch, NanMeasurement, Outlier, SensorDropout,
                               ThrusterFailure, Unlatch)

pytestmark = pytest.mark.requires_cc

CASES = {
    "nominal_L3": dict(shape="L3", T=24.0),
    "faults": dict(shape="side_by_side", T=30.0, events=(
        Outlier(t=4.0, size=2.0), SensorDropout(t=7.0, duration=1.0), NanMeasurement(t=10.0),
        ThrusterFailure(t=12.0, hull=0, thruster="f3", known=False))),
    "latch_unlatch": dict(shape="side_by_side", T=26.0, events=(
        Latch(t=6.0, cell=(1, 0)), Unlatch(t=16.0, hull=1))),
    "thruster_lag": dict(shape="single", T=12.0, plant=dict(thruster_lag=0.2)),
    "saturated_allocation": dict(shape="single", T=12.0, tau_max=200.0, offset=(4.0, -3.0, 2.0)),
    "trans_yaw_current": dict(shape="line3", T=16.0, learn="alpha_trans_yaw",
                              estimate_current=True, plant=dict(current=(0.05, -0.05))),
}


def _run(case: dict, native: bool):
    ref = Racetrack()
    pf = Platform.from_shape(case["shape"])
    x0 = np.array([*ref.start_pose, 0.0, 0.0, 0.0])
    x0[:3] += case.get("offset", (0.0, 0.0, 0.0))
    plant = Plant(pf, x0=x0, **case.get("plant", {}))
    opts = {k: case[k] for k in ("learn", "estimate_current", "tau_max") if k in case}
    ctrl = LBNMPC(pf, ref, native_sample=native, **opts)
    assert ctrl.native == native
    res = run_closed_loop(plant, Sensors(seed=5), ctrl, ref, case["T"], events=case.get("events", ()))
    return res, ctrl


@pytest.mark.parametrize("name", list(CASES))
def test_native_sample_equals_python(name):
    (a, ca), (b, cb) = _run(CASES[name], True), _run(CASES[name], False)
    assert a.meta.get("completed", True) and b.meta.get("completed", True)
    np.testing.assert_allclose(a.forces, b.forces, rtol=0, atol=1e-11)
    np.testing.assert_allclose(a.x_hat, b.x_hat, rtol=0, atol=1e-11)
    np.testing.assert_allclose(a.alpha, b.alpha, rtol=0, atol=1e-11)
    for key in ("solver_failures", "dropped_measurements", "rejected_measurements"):
        assert getattr(ca, key) == getattr(cb, key), key
    assert ca.detected_failures == cb.detected_failures
    assert ca.mhe.n_samples == cb.mhe.n_samples


def test_native_sample_does_the_common_case():
    """On a nominal run the native sample completes (almost) every sample itself."""
    ref = Racetrack()
    pf = Platform.from_shape("L3")
    ctrl = LBNMPC(pf, ref)
    plant = Plant(pf, x0=np.array([*ref.start_pose, 0.0, 0.0, 0.0]))
    run_closed_loop(plant, Sensors(seed=1), ctrl, ref, 20.0)
    counts = ctrl.sample_counts
    assert counts["native"] >= 99 and counts["python"] <= 2, counts


@pytest.mark.parametrize("where", ["estimate", "command"])
def test_native_sample_hands_non_finite_values_to_python(where):
    """A non-finite estimate (or plan) leaves the native sample at the right stage and
    Python recovers exactly as it does alone."""
    ref = Racetrack()
    pf = Platform.from_shape("L3")
    out = []
    for native in (True, False):
        ctrl = LBNMPC(pf, ref, native_sample=native)
        plant = Plant(pf, x0=np.array([*ref.start_pose, 0.0, 0.0, 0.0]))
        sens = Sensors(seed=2)
        tau_prev = np.zeros(3)
        forces = []
        for k in range(40):
            if k == 15:
                if where == "estimate":
                    ctrl.mhe.solver.x[-1, 3] = np.nan
                    ctrl.mhe.solver.prepare()
                else:
                    ctrl.mpc.solver.u[0, 0] = np.nan
                    ctrl.mpc.solver.prepare()
            cmd = ctrl.step(k * 0.2, np.concatenate([sens.measure(plant.x), tau_prev]))
            assert np.all(np.isfinite(cmd.forces))
            forces.append(cmd.forces)
            tau_prev = pf.B @ plant.advance(cmd.forces, 0.2)
        out.append((np.array(forces), ctrl.solver_failures))
    np.testing.assert_allclose(out[0][0], out[1][0], rtol=0, atol=1e-11)
    assert out[0][1] == out[1][1] >= 1


def _loop(ctrl, pf, ref, steps, hook=None, seed=4):
    plant = Plant(pf, x0=np.array([*ref.start_pose, 0.0, 0.0, 0.0]))
    sens = Sensors(seed=seed)
    tau_prev = np.zeros(3)
    out = []
    for k in range(steps):
        if hook is not None:
            hook(k, ctrl)
        cmd = ctrl.step(k * 0.2, np.concatenate([sens.measure(plant.x), tau_prev]))
        out.append(cmd.forces)
        tau_prev = pf.B @ plant.advance(cmd.forces, 0.2)
    return np.array(out)


def test_changed_gates_reach_the_native_sample():
    """Gating settings changed mid-run apply to the native sample too."""
    ref, pf = Racetrack(), Platform.from_shape("L3")

    def tighten(k, ctrl):
        if k == 20:
            ctrl.mhe.gates = (0.02, 0.02, 0.005)

    res = []
    for native in (True, False):
        ctrl = LBNMPC(pf, ref, native_sample=native)
        f = _loop(ctrl, pf, ref, 60, tighten)
        res.append((f, ctrl.rejected_measurements))
    assert res[0][1] == res[1][1] > 0
    np.testing.assert_allclose(res[0][0], res[1][0], rtol=0, atol=1e-11)


def test_new_reference_takes_effect_at_once():
    """Assigning another reference: the next preparation's horizon ends on it."""
    ref, pf = Racetrack(), Platform.from_shape("single")
    other = Racetrack(straight=0.5, radius=1.0)  # already turning where ref is straight
    for native in (True, False):
        ctrl = LBNMPC(pf, ref, native_sample=native)
        _loop(ctrl, pf, ref, 10)
        ctrl.reference = other
        _loop(ctrl, pf, ref, 1)  # sample 0 of a second loop: t = 0 jumps back, then prepares
        t_end = ctrl.planned_time + ctrl.mpc.N * ctrl.dt
        np.testing.assert_allclose(ctrl.mpc.solver.p[-1, :2], other.state(t_end)[:2], atol=1e-9)
        _loop(ctrl, pf, ref, 3)
        t_end = ctrl.planned_time + ctrl.mpc.N * ctrl.dt
        np.testing.assert_allclose(ctrl.mpc.solver.p[-1, :2], other.state(t_end)[:2], atol=1e-9)


def test_a_very_large_platform_stays_native_and_equal():
    """520 thrusters (beyond any fixed native buffer): native, and equal to Python."""
    ref = Racetrack()
    pf = Platform.from_cells([(i, j) for i in range(13) for j in range(10)])
    out = []
    for native in (True, False):
        ctrl = LBNMPC(pf, ref, native_sample=native)
        out.append((_loop(ctrl, pf, ref, 12, lambda k, c: c.fail_thruster(2) if k == 6 else None),
                    ctrl.sample_counts["native"]))
    assert out[0][1] >= 10 and out[1][1] == 0
    np.testing.assert_allclose(out[0][0], out[1][0], rtol=0, atol=1e-11)


@pytest.mark.parametrize("jitter", [1e-3, 10e-3])
def test_a_jittered_clock_keeps_the_fast_path(jitter):
    """Stamps off the grid by +-1 ms and +-10 ms: every nominal sample is the planned one
    (native), and the commands equal those of exact stamps within what the offset changes."""
    ref, pf = Racetrack(), Platform.from_shape("L3")
    rng = np.random.default_rng(0)
    runs = []
    for j in (0.0, jitter):
        ctrl = LBNMPC(pf, ref)
        plant = Plant(pf, x0=np.array([*ref.start_pose, 0.0, 0.0, 0.0]))
        sens = Sensors(seed=4)
        tau_prev = np.zeros(3)
        f = []
        for k in range(100):
            t = k * 0.2 + (rng.uniform(-j, j) if j and k else 0.0)  # the plan starts at 0
            cmd = ctrl.step(t, np.concatenate([sens.measure(plant.x), tau_prev]))
            f.append(cmd.forces)
            tau_prev = pf.B @ plant.advance(cmd.forces, 0.2)
        runs.append((np.array(f), ctrl.sample_counts))
    (fa, ca), (fb, cb) = runs
    assert ca["native"] == cb["native"] == 99, (ca, cb)  # all but the first sample
    np.testing.assert_allclose(fa, fb, rtol=0, atol=1e-11)  # the plan's clock, not the stamp


def test_stamps_off_the_plan_re_plan_and_say_so_once():
    ref, pf = Racetrack(), Platform.from_shape("single")
    ctrl = LBNMPC(pf, ref)
    y = np.array([*ref.start_pose, 0.0])
    with pytest.warns(RuntimeWarning, match="re-plans"):
        for k in range(6):
            cmd = ctrl.step(k * 0.5, y)  # dt = 0.2 s, but samples every 0.5 s
            assert np.all(np.isfinite(cmd.forces))
    assert ctrl.sample_counts["native"] == 0
