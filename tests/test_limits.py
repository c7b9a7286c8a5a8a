"""Runs that cannot be simulated are refused before any allocation; a diverging plant ends
the run as failed with its samples kept; Python callers get the same care as TOML."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from roboat.cli import main
from roboat.model.platform import Platform
from roboat.model.reference import Racetrack
from roboat.sim import Plant, Sensors, run_closed_loop
from roboat.control.baseline import BaselineController
from roboat.study.scenario import ScenarioError, load_scenario, simulate, top_speed


@pytest.mark.parametrize("data, needle", [
    ({"disturbance": {"current": [1e3, 0.0]}}, "disturbance.current"),
    ({"path": {"speed": 1e6}}, "path.speed 1e+06 m/s"),
    ({"controller": {"dt": 50.0}}, "controller.dt = 50 s"),
    ({"duration": 1.0, "controller": {"dt": 1.5}}, "longer than the run"),
    ({"duration": 1e9}, "duration must be a finite number in (0, 86400]"),
    ({"controller": {"horizon": 100000}}, "controller.horizon must be an integer in [1, 200]"),
    ({"controller": {"mhe_horizon": 100000}}, "controller.mhe_horizon must be an integer in [2, 200]"),
    ({"controller": {"integrator_steps": 10**9}}, "controller.integrator_steps"),
    ({"path": {"laps": 10**9}}, "path.laps must be an integer in [1, 1,000]"),
    ({"path": {"speed": 1e-9}}, "path's end time"),
    ({"disturbance": {"waves": {"components": 10**9}}}, "disturbance.waves.components"),
    ({"platform": {"cells": [[i, 0] for i in range(300)]}}, "cap of 256"),
    ({"duration": 20.0, "events": [{"t": 5.0, "kind": "current_change", "current": [5.0, 0.0]}]},
     "events[0].current"),
])
def test_unsimulatable_values_are_refused_at_load_naming_the_key(data, needle) -> None:
    with pytest.raises(ScenarioError) as info:
        load_scenario(data)
    assert needle in str(info.value)


def test_a_large_platform_for_a_day_hits_the_log_cap_not_memory() -> None:
    cells = [[i, j] for i in range(8) for j in range(8)]  # 64 hulls
    with pytest.raises(ScenarioError, match="above the cap of 50,000,000"):
        load_scenario({"duration": 86400.0, "platform": {"cells": cells}})


def test_the_top_speed_is_the_thrust_against_the_surge_drag() -> None:
    for shape in ("single", "L3"):
        pf = Platform.from_shape(shape)
        assert top_speed(pf) == pytest.approx(2 * 35.0 / 23.52, rel=1e-9)  # same for any n
    assert top_speed(Platform.from_shape("single"), (5.0, 10.0, 0.5)) < 2 * 35.0 / 23.52
    load_scenario({"path": {"speed": 1.0}, "disturbance": {"current": [0.5, 0.0]}})  # fine


def test_a_diverging_plant_is_a_failed_run_with_its_samples(tmp_path: Path, capsys) -> None:
    sc = tmp_path / "w.toml"
    sc.write_text('duration = 5.0\n[controller]\nkind = "baseline"\n[disturbance.waves]\namplitude = 1e6\n')
    out = tmp_path / "o"
    with _no_warnings():
        assert main(["run", str(sc), "--out", str(out), "--quiet", "--no-plots"]) == 1
    err = capsys.readouterr().err
    assert "diverged" in err and "not finite" in err and "Traceback" not in err
    m = json.loads((out / "metrics.json").read_text())
    assert m["completed"] is False and m["diverged"] is True and m["n_samples"] >= 1
    assert "diverged at t = " in m["error"]


class _no_warnings:
    def __enter__(self):
        import warnings

        self._w = warnings.catch_warnings()
        self._w.__enter__()
        warnings.simplefilter("error", RuntimeWarning)  # no numpy overflow warning either

    def __exit__(self, *exc):
        return self._w.__exit__(*exc)


def test_an_absurd_speed_is_divergence() -> None:
    from roboat.sim.limits import MAX_SPEED, diverged

    assert diverged(np.zeros(6)) is None
    assert "speed" in diverged(np.array([0, 0, 0, MAX_SPEED * 2, 0, 0]))
    assert "not finite (u)" in diverged(np.array([0, 0, 0, np.nan, 0, 0]))


def test_python_api_arguments_are_checked_with_the_name() -> None:
    pf = Platform.from_shape("single")
    with pytest.raises(ValueError, match=r"Plant: x0 must be 6 finite numbers .* \(got shape \(3,\)\)"):
        Plant(pf, x0=np.zeros(3))
    with pytest.raises(TypeError, match="Plant: platform must be a roboat Platform"):
        Plant("L3")
    with pytest.raises(ValueError, match="Plant: current must be 2 finite numbers"):
        Plant(pf, current=(np.nan, 0.0))
    ref = Racetrack()
    plant = Plant(pf, x0=np.array([*ref.start_pose, 0, 0, 0]))
    ctrl = BaselineController(pf, ref)
    with pytest.raises(ValueError, match=r"run_closed_loop: duration must be a finite number .* \(got -5\)"):
        run_closed_loop(plant, Sensors(), ctrl, ref, -5)
    with pytest.raises(ValueError, match="duration must be at most 86400 s"):
        run_closed_loop(plant, Sensors(), ctrl, ref, 1e12)  # not a MemoryError
    with pytest.raises(ValueError, match="run_closed_loop: dt must be"):
        run_closed_loop(plant, Sensors(), ctrl, ref, 10.0, dt=0)
    with pytest.raises(TypeError, match="run_closed_loop: controller must have step"):
        run_closed_loop(plant, Sensors(), object(), ref, 10.0)
    with pytest.raises(ValueError, match=r"events\[0\] must have a time t >= 0"):
        run_closed_loop(plant, Sensors(), ctrl, ref, 10.0, events=[object()])


def test_cli_duration_override_is_checked_like_the_file(tmp_path: Path, capsys) -> None:
    sc = tmp_path / "s.toml"
    sc.write_text('duration = 4.0\n[controller]\nkind = "baseline"\n')
    assert main(["run", str(sc), "--duration", "1e12", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "--duration 1e+12" in err and "86400" in err and "MemoryError" not in err


def test_a_fault_run_records_detections_and_platform_changes() -> None:
    res = simulate({"duration": 12.0, "platform": {"shape": "L3"},
                    "events": [{"t": 3.0, "kind": "thruster_failure", "hull": 2, "thruster": "f1",
                                "known": False},
                               {"t": 6.0, "kind": "latch", "cell": [1, 1]}]})
    m = res.metrics()
    assert m["platform_changes"][0]["n_hulls"] == 4 and m["platform_changes"][0]["t"] == 6.0
    assert res.meta["tau_max"] != res.meta["events_applied"][-1]["tau_max"]  # scales with hulls
    found = [f for f in m["detected_faults"] if f["thruster"] == "h2_f1"]
    assert found and found[0]["t_fault"] == 3.0 and 0 < found[0]["delay_s"] < 3.0
