"""LB-NMPC defences: garbage measurements never give a non-finite or out-of-range command."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from roboat import Platform, Racetrack
from roboat.control.lbnmpc import LBNMPC
from roboat.sim import Plant, Sensors, run_closed_loop

_PLATFORM = Platform.from_shape("L3")
_REF = Racetrack()

garbage = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.floats(-1e6, 1e6),
    st.sampled_from([0.0, np.nan, np.inf, -np.inf, 1e308, -1e308, 5e-324]),
)


_CLOCK = {"t": 0.0}  # the shared controller's clock across hypothesis examples


@pytest.fixture(scope="module")
def ctrl():
    return LBNMPC(_PLATFORM, _REF)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(ys=st.lists(st.lists(garbage, min_size=7, max_size=7), min_size=1, max_size=8))
def test_garbage_measurements_give_finite_in_limit_commands(ctrl, ys):
    t0 = _CLOCK["t"]
    for k, y in enumerate(ys):
        cmd = ctrl.step(t0 + 0.2 * k, np.array(y, dtype=float))
        assert np.all(np.isfinite(cmd.forces))
        assert np.all(np.abs(cmd.forces) <= 35.0 + 1e-9)
        assert np.all(np.isfinite(cmd.tau))
    _CLOCK["t"] = t0 + 0.2 * len(ys)


def test_an_outlier_is_rejected_and_tracking_is_unaffected():
    ref = _REF
    def run(hook):
        plant = Plant(_PLATFORM, x0=np.array([*ref.start_pose, 0, 0, 0]))
        ctrl = LBNMPC(_PLATFORM, ref)
        res = run_closed_loop(plant, Sensors(seed=2), ctrl, ref, 40.0, measurement_hook=hook)
        return res, ctrl

    def jump(t, y):
        if abs(t - 20.0) < 1e-9:
            y = y.copy()
            y[0] += 2.0
        return y

    clean, _ = run(None)
    hit, ctrl = run(jump)
    assert ctrl.mhe.rejected_measurements >= 1
    e_clean, e_hit = clean.error[100:], hit.error[100:]
    assert np.max(np.abs(e_hit - e_clean)) < 0.05  # the 2 m jump did not reach the controller


def test_tracking_survives_a_long_dropout_and_resyncs():
    ref = _REF
    plant = Plant(_PLATFORM, x0=np.array([*ref.start_pose, 0, 0, 0]))
    ctrl = LBNMPC(_PLATFORM, ref)

    def dropout(t, y):
        if 20.0 <= t < 26.0:
            y = y.copy()
            y[:3] = np.nan
        return y

    res = run_closed_loop(plant, Sensors(seed=4), ctrl, ref, 50.0, measurement_hook=dropout)
    assert res.completed
    assert ctrl.dropped_measurements - ctrl.mhe.rejected_measurements == 30  # the gap itself
    assert ctrl.mhe.rejected_measurements <= 2  # the widened gate lets the fix back in
    after = res.t >= 36.0
    assert res.error[after].max() < 0.1
    assert np.all(np.isfinite(res.forces)) and np.abs(res.forces).max() <= 35.0


def test_an_unannounced_thruster_failure_is_detected_and_allocated_around():
    from roboat.sim import ThrusterFailure

    pf = Platform.from_shape("single")
    plant = Plant(pf, x0=np.array([*_REF.start_pose, 0, 0, 0]))
    ctrl = LBNMPC(pf, _REF)
    ev = [ThrusterFailure(t=30.0, hull=0, thruster="f3", known=False)]
    res = run_closed_loop(plant, Sensors(seed=0), ctrl, _REF, 80.0, events=ev)
    assert ctrl.detected_failures == [2]
    assert np.all(res.forces[res.t > 32.0, 2] == 0.0)  # nothing more asked of the dead one
    assert res.error[res.t > 40.0].max() < 0.15


def test_weaker_reverse_thrust_is_not_mistaken_for_a_failure():
    pf = Platform.from_shape("L3")
    plant = Plant(pf, x0=np.array([*_REF.start_pose, 0, 0, 0]), reverse_efficiency=0.7)
    ctrl = LBNMPC(pf, _REF)
    res = run_closed_loop(plant, Sensors(seed=0), ctrl, _REF, 60.0)
    assert ctrl.detected_failures == []
    assert res.metrics()["mean_error_m"] < 0.06
