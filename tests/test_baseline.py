"""Closed-loop tests of the LOS + PID baseline on the paper's racetrack."""

from __future__ import annotations

import numpy as np
import pytest

from roboat.control.baseline import BaselineController
from roboat.model.platform import Platform
from roboat.model.reference import Racetrack
from roboat.sim import Plant, Sensors, run_closed_loop


def _run(shape: str, lateral_offset: float = 0.0, seed: int = 0):
    plat = Platform.from_shape(shape)
    ref = Racetrack()
    x_r = ref.state(0.0)
    # start on the reference pose (moving at path speed), optionally shifted to port
    psi = x_r[2]
    E = x_r[0] - np.sin(psi) * lateral_offset
    N = x_r[1] + np.cos(psi) * lateral_offset
    plant = Plant(plat, x0=np.array([E, N, psi, x_r[3], 0.0, 0.0]), dt=0.01)
    ctrl = BaselineController(plat, ref)
    res = run_closed_loop(plant, Sensors(seed=seed), ctrl, ref, ref.end_time, dt=0.2,
                          meta={"controller": "baseline"})
    return ref, res


@pytest.mark.slow
@pytest.mark.parametrize("shape", ["single", "L3", "side_by_side"])
def test_baseline_full_lap(shape: str) -> None:
    ref, res = _run(shape)
    m = res.metrics()
    assert res.completed, res.meta.get("error")
    # full lap: 2 * 6 m + 2 pi * (0.2 / 0.13) m at 0.2 m/s
    lap = (12 + 2 * np.pi * 0.2 / 0.13) / 0.2
    assert ref.end_time == pytest.approx(lap)
    assert res.n_samples == int(np.floor(lap / 0.2 + 1e-9)) + 1
    assert m["mean_error_m"] < 0.1
    assert m["max_error_m"] < 0.5
    assert np.all(np.isfinite(res.forces))
    assert np.abs(res.forces).max() <= 35.0 + 1e-9
    assert m["max_abs_force_N"] <= 35.0 + 1e-9
    assert m["nonfinite_commands"] == 0
    # it really went round: heading turned by -2 pi (clockwise lap) and came back near start
    assert res.x[-1, 2] - res.x[0, 2] == pytest.approx(-2 * np.pi, abs=0.3)
    assert np.hypot(*(res.x[-1, :2] - ref.start_pose[:2])) < 0.3
    assert m["mean_cross_track_m"] < 0.1


@pytest.mark.slow
def test_baseline_converges_from_lateral_offset() -> None:
    ref, res = _run("single", lateral_offset=0.5)
    assert res.completed, res.meta.get("error")
    e = res.error
    assert e[0] == pytest.approx(0.5, abs=1e-9)
    last = res.t >= res.t[-1] - 30.0
    assert e[last].max() < 0.1
    assert np.abs(res.forces).max() <= 35.0 + 1e-9


def test_baseline_set_platform_keeps_tuning() -> None:
    ref = Racetrack()
    kw = dict(lookahead=1.5, bandwidth=(0.4, 0.3, 0.5), integral=0.1)
    switched = BaselineController(Platform.from_shape("single"), ref, **kw)
    switched.set_platform(Platform.from_shape("L3"))
    fresh = BaselineController(Platform.from_shape("L3"), ref, **kw)
    y = np.array([0.3, -0.2, 0.1, 0.02, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(switched.step(0.0, y).tau, fresh.step(0.0, y).tau, rtol=1e-12)


def test_baseline_switch_platform_resizes_forces() -> None:
    ref = Racetrack()
    ctrl = BaselineController(Platform.from_shape("single"), ref)
    y = np.array([0.0, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0])
    assert ctrl.step(0.0, y).forces.shape == (4,)
    ctrl.set_platform(Platform.from_shape("L3"))
    cmd = ctrl.step(0.2, y)
    assert cmd.forces.shape == (12,)
    assert np.abs(cmd.forces).max() <= 35.0 + 1e-9


def test_baseline_reacts_in_the_right_direction() -> None:
    """At t = 0 the path heads east from (0, 0). A boat 0.3 m to port (north) must turn
    to starboard (and, with the sway loop, be pushed to starboard: tau_v < 0); a boat
    behind must be pushed forward more."""
    ref = Racetrack()
    plat = Platform.from_shape("single")
    base = BaselineController(plat, ref).step(0.0, np.zeros(7)).tau
    port = BaselineController(plat, ref).step(0.0, np.array([0, 0.3, 0, 0, 0, 0, 0.0])).tau
    behind = BaselineController(plat, ref).step(0.0, np.array([-0.3, 0, 0, 0, 0, 0, 0.0])).tau
    assert port[1] == base[1] == 0.0  # classic LOS: no sway command
    assert port[2] < base[2]  # turn right (clockwise) back towards the path
    sway = BaselineController(plat, ref, sway=True).step(0.0, np.array([0, 0.3, 0, 0, 0, 0, 0.0])).tau
    assert sway[1] < base[1]
    assert behind[0] > base[0]
    # on the path at path speed the surge command is the damping feed-forward n zeta_u u
    assert base[0] == pytest.approx(23.52 * 0.2, rel=1e-9)
