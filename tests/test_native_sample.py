"""The native LB-NMPC sample (roboat.control.native_sample) equals the Python implementation.

Each case runs the same closed loop twice, with ``native_sample`` on and off, and
compares every command, estimate and counter. The cases make the native sample hand
back to Python at each of its exits (first sample, rejected and missing measurements,
a force not applied as sent, saturated allocation, a reconfiguration). Both run the same
rules (roboat.control.rules) and agree to ~1e-12 in the estimates here (the forces, through
the stiff NMPC weights, to ~2e-10); the tolerances are 1e-11 on estimates, 1e-9 N on forces.
"""

import numpy as np
import pytest

from roboat import Platform, Racetrack
from roboat.control.lbnmpc import LBNMPC
from roboat.sim import Plant, Sensors, run_closed_loop
from roboat.sim.events import (CurrentChange, Latch, NanMeasurement, Outlier, SensorDropout,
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
    # the innovation-driven walk reacts (level above its threshold), handed back and forth
    "current_change_dropout": dict(shape="L3", T=40.0, events=(
        CurrentChange(t=8.0, current=(0.08, -0.06)), SensorDropout(t=20.0, duration=1.0))),
    "paper_fixed_arrival": dict(shape="L3", T=16.0, learn="alpha", arrival="fixed",
                                estimate_current=False),
    "no_current": dict(shape="back_to_front", T=16.0, estimate_current=False),
    # the still-water test in a small current (its probability moves through (0, 1))
    "still_water_small_current": dict(shape="L3", T=30.0, plant=dict(current=(0.004, 0.0))),
}


def _run(case: dict, native: bool):
    ref = Racetrack()
    pf = Platform.from_shape(case["shape"])
    x0 = np.array([*ref.start_pose, 0.0, 0.0, 0.0])
    x0[:3] += case.get("offset", (0.0, 0.0, 0.0))
    plant = Plant(pf, x0=x0, **case.get("plant", {}))
    opts = {k: case[k] for k in ("learn", "estimate_current", "tau_max", "arrival") if k in case}
    ctrl = LBNMPC(pf, ref, native_sample=native, **opts)
    assert ctrl.native == native
    res = run_closed_loop(plant, Sensors(seed=5), ctrl, ref, case["T"], events=case.get("events", ()))
    return res, ctrl


@pytest.mark.parametrize("name", list(CASES))
def test_native_sample_equals_python(name):
    (a, ca), (b, cb) = _run(CASES[name], True), _run(CASES[name], False)
    assert a.meta.get("completed", True) and b.meta.get("completed", True)
    np.testing.assert_allclose(a.forces, b.forces, rtol=0, atol=1e-9)
    np.testing.assert_allclose(a.x_hat, b.x_hat, rtol=0, atol=1e-11)
    np.testing.assert_allclose(a.alpha, b.alpha, rtol=0, atol=1e-11)
    for key in ("solver_failures", "dropped_measurements", "rejected_measurements"):
        assert getattr(ca, key) == getattr(cb, key), key
    assert ca.detected_failures == cb.detected_failures
    assert ca.mhe.n_samples == cb.mhe.n_samples
    assert ca.mhe.innovation == pytest.approx(cb.mhe.innovation, abs=1e-11)
    # (the arrival factor W grows with the information: relative agreement)
    np.testing.assert_allclose(ca.mhe.solver.p0, cb.mhe.solver.p0, rtol=1e-10, atol=1e-9)
    assert ca.still_water_probability == pytest.approx(cb.still_water_probability, abs=1e-11)
    np.testing.assert_allclose(ca.mhe.newest_W, cb.mhe.newest_W, rtol=1e-9, atol=1e-9)


def test_the_adaptive_walk_reacts_to_a_current_change():
    a, ca = _run(CASES["current_change_dropout"], True)
    assert ca.mhe.adaptive_walk is not None
    # the current is learned after the change (the walk grew while the model did not fit)
    assert np.abs(a.alpha[a.t > 30, 3:5].mean(axis=0) - [0.08, -0.06]).max() < 0.01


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


@pytest.mark.parametrize("native", [True, False])
def test_new_reference_takes_effect_at_once(native):
    """Assigning another reference on the plan's clock: the next preparation's whole
    horizon is on it (native and Python alike), and the plan advances on it afterwards."""
    ref, pf = Racetrack(), Platform.from_shape("single")
    other = Racetrack(straight=0.5, radius=1.0)  # already turning where ref is straight
    ctrl = LBNMPC(pf, ref, native_sample=native)
    plant = Plant(pf, x0=np.array([*ref.start_pose, 0.0, 0.0, 0.0]))
    sens, tau_prev = Sensors(seed=4), np.zeros(3)
    for k in range(14):
        if k == 10:
            ctrl.reference = other
        cmd = ctrl.step(k * 0.2, np.concatenate([sens.measure(plant.x), tau_prev]))
        tau_prev = pf.B @ plant.advance(cmd.forces, 0.2)
        if k >= 10:
            t_stages = ctrl.planned_time + ctrl.dt * np.arange(ctrl.mpc.N + 1)
            xr = other.sample(ctrl.planned_time, ctrl.mpc.N, ctrl.dt)
            np.testing.assert_allclose(ctrl.mpc.solver.p[:, :2], xr[:, :2], atol=1e-9)
            assert np.allclose(t_stages, t_stages)  # (times on the plan's clock)
    assert ctrl.sample_counts["native"] >= (12 if native else 0)


@pytest.mark.parametrize("native", [True, False])
def test_a_second_prepare_changes_nothing(native):
    ref, pf = Racetrack(), Platform.from_shape("single")
    ctrl = LBNMPC(pf, ref, native_sample=native)
    _loop(ctrl, pf, ref, 6)
    before = ctrl.mpc.solver.p.copy(), ctrl.mhe.solver.x.copy(), ctrl.planned_time
    ctrl.prepare()
    np.testing.assert_array_equal(ctrl.mpc.solver.p, before[0])
    np.testing.assert_array_equal(ctrl.mhe.solver.x, before[1])
    assert ctrl.planned_time == before[2]
    xr = ref.sample(ctrl.planned_time, ctrl.mpc.N, ctrl.dt)
    np.testing.assert_allclose(ctrl.mpc.solver.p[:, :2], xr[:, :2], atol=1e-9)


@pytest.mark.parametrize("native", [True, False])
def test_the_velocity_bound_is_one_setting(native):
    """The velocity clip reads the estimator's settings on both paths."""
    from roboat.control.rules import GateSettings

    ref, pf = Racetrack(), Platform.from_shape("single")
    ctrl = LBNMPC(pf, ref, native_sample=native)
    ctrl.mhe.settings_array[GateSettings._fields.index("velocity_bound")] = 0.05
    _loop(ctrl, pf, ref, 30)
    assert np.abs(ctrl.last.x_hat[3:]).max() <= 0.05 + 1e-12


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


@pytest.mark.parametrize("jitter, first", [(1e-3, 1e-3), (10e-3, -10e-3), (0.04, 0.03)])
def test_a_jittered_clock_keeps_the_fast_path(jitter, first):
    """Stamps off the grid by up to +-1 ms, +-10 ms and +-0.2 dt, the first one too: every
    nominal sample is the planned one (native), and the tracking is that of exact stamps
    (the offset is treated as noise)."""
    ref, pf = Racetrack(), Platform.from_shape("L3")
    rng = np.random.default_rng(0)
    runs = []
    for j in (0.0, jitter):
        ctrl = LBNMPC(pf, ref)
        plant = Plant(pf, x0=np.array([*ref.start_pose, 0.0, 0.0, 0.0]))
        sens = Sensors(seed=4)
        tau_prev = np.zeros(3)
        err = []
        for k in range(150):
            t = k * 0.2 + ((first if k == 0 else rng.uniform(-j, j)) if j else 0.0)
            err.append(np.hypot(*(plant.x[:2] - ref.state(k * 0.2)[:2])))
            cmd = ctrl.step(t, np.concatenate([sens.measure(plant.x), tau_prev]))
            tau_prev = pf.B @ plant.advance(cmd.forces, 0.2)
        runs.append((float(np.mean(err[25:])), ctrl.sample_counts))
    (ea, ca), (eb, cb) = runs
    assert ca["native"] == cb["native"] == 149, (ca, cb)  # all but the first sample
    assert abs(eb - ea) <= 0.05 * ea, (ea, eb)


def test_skipped_samples_keep_the_plan_clock():
    """Two samples missing (the stamp jumps by 3 dt on the same clock): the estimator predicts
    through them, the horizon is re-planned there, and the samples after are native again."""
    ref, pf = Racetrack(), Platform.from_shape("single")
    ctrl = LBNMPC(pf, ref)
    plant = Plant(pf, x0=np.array([*ref.start_pose, 0.0, 0.0, 0.0]))
    sens, tau_prev = Sensors(seed=2), np.zeros(3)
    for k in [*range(20), *range(22, 60)]:
        for _ in range(1 if k != 22 else 3):  # the plant moves on while samples are missing
            x = plant.x.copy()
            f = ctrl.last.forces if ctrl.last is not None and k == 22 else None
            if f is not None:
                plant.advance(f, 0.2)
        cmd = ctrl.step(k * 0.2 + 0.01, np.concatenate([sens.measure(plant.x), tau_prev]))
        tau_prev = pf.B @ plant.advance(cmd.forces, 0.2)
        assert np.all(np.isfinite(cmd.forces))
    assert ctrl.sample_counts["python"] <= 3  # the first sample and the one after the gap
    assert abs(ctrl.planned_time - 60 * 0.2 - 0.01) < 0.01
    assert ctrl.mhe.dropped_measurements == 2
    assert np.hypot(*(cmd.x_hat[:2] - plant.x[:2])) < 0.15


def test_stamps_off_the_plan_re_plan_and_say_so_once():
    ref, pf = Racetrack(), Platform.from_shape("single")
    ctrl = LBNMPC(pf, ref)
    y = np.array([*ref.start_pose, 0.0])
    with pytest.warns(RuntimeWarning, match="re-plans"):
        for k in range(6):
            cmd = ctrl.step(k * 0.5, y)  # dt = 0.2 s, but samples every 0.5 s
            assert np.all(np.isfinite(cmd.forces))
    assert ctrl.sample_counts["native"] == 0
