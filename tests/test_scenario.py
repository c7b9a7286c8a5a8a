"""Tests for roboat.study.scenario (TOML scenario files -> validated Scenario -> simulate)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from roboat.model.platform import SHAPES
from roboat.model.reference import FigureEight, Racetrack, Waypoints
from roboat.study.scenario import Scenario, ScenarioError, load_scenario, simulate

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
EXAMPLE_FILES = sorted(EXAMPLES.glob("*.toml"))


def _write(tmp_path: Path, text: str, name: str = "scenario.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _error(scenario: object) -> str:
    with pytest.raises(ScenarioError) as info:
        load_scenario(scenario)  # type: ignore[arg-type]
    return str(info.value)


# ----------------------------------------------------------------------------- defaults
def test_defaults_of_an_empty_scenario() -> None:
    sc = load_scenario({})
    assert sc == Scenario()
    assert (sc.name, sc.seed, sc.duration) == ("run", 0, None)
    assert sc.platform.shape == "single" and sc.platform.cells is None
    p = sc.path
    assert (p.kind, p.speed, p.straight, p.direction, p.laps) == ("racetrack", 0.2, 6.0, "cw", 1)
    assert p.radius == pytest.approx(0.2 / 0.13) and p.start == (0.0, 0.0, 0.0)
    assert (sc.sensors.position_std, sc.sensors.heading_std, sc.sensors.yaw_rate_std) == \
        (0.05, 0.07, 0.01)
    d = sc.disturbance
    assert d.current == (0.0, 0.0) and d.waves is None and d.quadratic_drag is None
    assert (d.thruster_lag, d.reverse_efficiency) == (0.0, 1.0)
    c = sc.controller
    # None: the controller's own default (learn="gains", weights="default", the current learned)
    assert (c.kind, c.dt, c.horizon, c.alpha0, c.learn) == ("lbnmpc", 0.2, 15, 1.0, None)
    assert (c.weights, c.input_reference, c.freeze_alpha, c.tau_max) == (None, "hold", False, None)  # None: auto from the platform
    assert c.estimate_current is None and c.estimator is None
    assert c.process_noise is None and c.area is None and c.speed_limits is None
    assert sc.initial.offset == (0.0, 0.0, 0.0) and sc.plant.dt == 0.01
    ref = sc.build_reference()
    assert isinstance(ref, Racetrack) and sc.build_platform().n_hulls == 1


def test_kind_defaults() -> None:
    f8 = load_scenario({"path": {"kind": "figure8"}})
    assert f8.path.radius == 1.5 and f8.path.straight is None and f8.path.direction is None
    assert isinstance(f8.build_reference(), FigureEight)
    wp = load_scenario({"path": {"kind": "waypoints"}})
    assert wp.path.corner_radius == 0.5 and len(wp.path.points or ()) >= 2
    assert wp.path.laps is None and isinstance(wp.build_reference(), Waypoints)
    base = load_scenario({"controller": {"kind": "baseline"}})
    assert base.controller.learn is None and base.controller.lookahead == 0.5
    assert base.controller.sway is False


def test_waves_table_switches_waves_on_with_defaults() -> None:
    sc = load_scenario({"disturbance": {"waves": {"amplitude": 2.0}}})
    w = sc.disturbance.waves
    assert w is not None and (w.amplitude, w.period, w.components) == (2.0, 2.0, 5)


@pytest.mark.parametrize("path", EXAMPLE_FILES, ids=lambda p: p.name)
def test_each_example_loads_and_round_trips(path: Path) -> None:
    sc = load_scenario(path)
    assert sc.source == str(path)
    assert load_scenario(sc.to_dict()) == sc
    sc.build_platform()
    assert sc.build_reference().end_time > 0


def test_expected_example_files_exist() -> None:
    names = {p.name for p in EXAMPLE_FILES}
    assert {"racetrack_single.toml", "racetrack_L3.toml", "racetrack_side_by_side.toml",
            "racetrack_back_to_front.toml", "baseline_L3.toml", "figure8_square4.toml",
            "waypoints_current.toml"} <= names
    assert load_scenario(EXAMPLES / "baseline_L3.toml").controller.kind == "baseline"
    wc = load_scenario(EXAMPLES / "waypoints_current.toml")
    assert wc.platform.cells is not None and wc.disturbance.current == (0.05, 0.0)
    assert wc.path.kind == "waypoints"


def test_to_dict_round_trip_of_a_full_scenario(tmp_path: Path) -> None:
    text = """
name = "full"
seed = 7
duration = 12.5
[platform]
cells = [[0, 0], [1, 0], [1, 1]]
[path]
kind = "racetrack"
straight = 3
radius = 1.0
direction = "ccw"
laps = 2
start = [1, 2, 0.5]
[sensors]
position_std = 0.0
[disturbance]
current = [0.02, -0.01]
thruster_lag = 0.1
reverse_efficiency = 0.8
quadratic_drag = [1, 2, 0.1]
[disturbance.waves]
amplitude = 0.5
period = 3
direction = 1.0
components = 3
[controller]
dt = 0.25
horizon = 10
alpha0 = 2
freeze_alpha = true
weights = "paper"
input_reference = "zero"
process_noise = [0.01, 0.01, 0.01, 0.02, 0.02, 0.02]
tau_max = 30
area = [-5, 20, -10, 5]
speed_limits = [0.5, 0.3, 0.4]
[initial]
offset = [0.1, -0.1, 0.05]
[plant]
dt = 0.005
"""
    sc = load_scenario(_write(tmp_path, text))
    assert sc.platform.cells == ((0, 0), (1, 0), (1, 1)) and sc.platform.shape is None
    assert sc.path.straight == 3.0 and isinstance(sc.path.straight, float)
    assert sc.controller.alpha0 == 2.0 and sc.controller.freeze_alpha is True
    d = sc.to_dict()
    assert d["platform"] == {"cells": [[0, 0], [1, 0], [1, 1]]}
    assert "duration" in d and d["disturbance"]["waves"]["components"] == 3
    again = load_scenario(d)
    assert again == sc and again.to_dict() == d


def test_to_dict_omits_keys_of_other_kinds() -> None:
    d = load_scenario({"path": {"kind": "waypoints"}, "controller": {"kind": "baseline"}}).to_dict()
    assert set(d["path"]) == {"kind", "speed", "points", "corner_radius"}
    assert set(d["controller"]) == {"kind", "dt", "horizon", "alpha0", "lookahead", "sway"}
    assert "duration" not in d and "waves" not in d["disturbance"]


# ----------------------------------------------------------------------------- errors
def test_error_names_file_key_value_and_range(tmp_path: Path) -> None:
    p = _write(tmp_path, "[controller]\nhorizon = 0\n")
    msg = _error(p)
    assert msg == f"{p}: controller.horizon must be an integer in [1, 200] (got 0)"


def test_unknown_top_level_key() -> None:
    msg = _error({"nmae": "x"})
    assert "unknown key nmae" in msg and "top level" in msg and "name" in msg


def test_unknown_nested_key() -> None:
    msg = _error({"sensors": {"position_sd": 0.1}})
    assert "unknown key sensors.position_sd" in msg and "position_std" in msg
    msg = _error({"disturbance": {"waves": {"height": 1}}})
    assert "disturbance.waves.height" in msg and "amplitude" in msg


def test_parameter_of_another_path_kind_is_unknown_for_this_kind() -> None:
    msg = _error({"path": {"kind": "waypoints", "straight": 3.0}})
    assert "path.straight" in msg and 'path kind "waypoints"' in msg
    assert "points, corner_radius" in msg
    msg = _error({"path": {"kind": "figure8", "direction": "cw"}})
    assert "path.direction" in msg and "kind, speed, radius, laps, start" in msg


def test_lbnmpc_key_with_baseline_is_an_error() -> None:
    msg = _error({"controller": {"kind": "baseline", "weights": "paper"}})
    assert "controller.weights" in msg and 'controller kind "baseline"' in msg
    msg = _error({"controller": {"kind": "lbnmpc", "lookahead": 1.0}})
    assert "controller.lookahead" in msg


@pytest.mark.parametrize("data, key, got", [
    ({"sensors": {"position_std": "0.05"}}, "sensors.position_std", '"0.05"'),
    ({"controller": {"dt": True}}, "controller.dt", "true"),
    ({"controller": {"horizon": 15.0}}, "controller.horizon", "15.0"),
    ({"seed": -1}, "seed", "-1"),
    ({"disturbance": {"current": [0.1]}}, "disturbance.current", "[0.1]"),
    ({"path": {"start": [0, 0]}}, "path.start", "[0, 0]"),
    ({"path": {"laps": 0}}, "path.laps", "0"),
    ({"path": {"direction": "left"}}, "path.direction", '"left"'),
    ({"controller": {"freeze_alpha": 1}}, "controller.freeze_alpha", "1"),
    ({"controller": {"weights": "fast"}}, "controller.weights", '"fast"'),
    ({"controller": {"process_noise": [0.1] * 5}}, "controller.process_noise", "[0.1"),
    ({"plant": {"dt": 0.05}}, "plant.dt", "0.05"),
    ({"disturbance": {"reverse_efficiency": 0}}, "disturbance.reverse_efficiency", "0"),
    ({"duration": float("inf")}, "duration", "Infinity"),
    ({"platform": {"shape": "triangle"}}, "platform.shape", '"triangle"'),
])
def test_wrong_type_or_out_of_range(data: dict, key: str, got: str) -> None:
    msg = _error(data)
    assert f"{key} must be" in msg and f"(got {got}" in msg


def test_messages_say_what_is_allowed() -> None:
    assert "in (0, 0.02]" in _error({"plant": {"dt": 0}})
    assert '"default", "tuned", "paper"' in _error({"controller": {"weights": 1}})
    assert "alpha in [0.25, 10]" in _error({"controller": {"learn": "alpha", "alpha0": 50}})
    assert "g_trans in [0.01, 4]" in _error({"controller": {"alpha0": 50}})
    assert "E_min < E_max" in _error({"controller": {"area": [5, 0, 0, 1]}})
    assert ">= plant.dt" in _error({"controller": {"dt": 0.001}})
    assert "must be a table" in _error({"path": 3})


def test_alpha0_may_give_the_current_it_starts_from() -> None:
    """With estimate_current, alpha0 may end with the current's initial [E, N] (any sign,
    within the estimator's bounds); without it, that many values are an error."""
    from roboat import load_scenario

    sc = load_scenario({"controller": {"alpha0": [0.5, 0.4, 1.2, -0.1, 0.05], "freeze_alpha": True}})
    ctrl = sc.build_controller(sc.build_platform(), sc.build_reference())
    assert np.allclose(ctrl.mhe.p_init, [0.5, 0.4, 1.2, -0.1, 0.05])
    assert "current_E in [-1, 1]" in _error({"controller": {"alpha0": [0.5, 0.4, 1.2, -3, 0]}})
    msg = _error({"controller": {"alpha0": [0.5, 0.4, 1.2, -0.1, 0], "estimate_current": False}})
    assert "list of 3 " in msg and "current" not in msg.split("(got")[0].split("learn")[0]
    assert "g_trans in [0.01, 4]" in _error({"controller": {"alpha0": [-1, 1, 1]}})


def test_shape_and_cells_both_given() -> None:
    msg = _error({"platform": {"shape": "L3", "cells": [[0, 0]]}})
    assert "platform.shape" in msg and "platform.cells" in msg and "both" in msg


def test_disconnected_cells_message_names_cells() -> None:
    msg = _error({"platform": {"cells": [[0, 0], [2, 0]]}})
    assert msg.startswith("scenario: platform.cells: ") and "connected" in msg
    assert "platform.cells" in _error({"platform": {"cells": [[0, 0], [0, 0]]}})
    assert "platform.cells" in _error({"platform": {"cells": [[0, 0.5]]}})
    assert "platform.cells" in _error({"platform": {"cells": []}})


def test_bad_waypoints() -> None:
    msg = _error({"path": {"kind": "waypoints", "points": [[0, 0], [1, 0], [1, 1]],
                           "corner_radius": 5.0}})
    assert msg.startswith("scenario: path.corner_radius: ") and "does not fit" in msg
    msg = _error({"path": {"kind": "waypoints", "points": [[0, 0], [0, 0], [1, 1]]}})
    assert "path.points" in msg and "duplicate" in msg
    assert "path.points must be" in _error({"path": {"kind": "waypoints", "points": [[0, 0]]}})
    assert "path.points must be" in _error({"path": {"kind": "waypoints", "points": [[0, "a"], [1, 1]]}})


def test_toml_syntax_error_gives_file_and_line(tmp_path: Path) -> None:
    p = _write(tmp_path, 'name = "x"\n[controller]\nhorizon = = 3\n', "bad.toml")
    msg = _error(p)
    assert str(p) in msg and "line 3" in msg and "TOML" in msg


def test_missing_file_and_directory(tmp_path: Path) -> None:
    msg = _error(str(tmp_path / "nope.toml"))
    assert "nope.toml" in msg and "does not exist" in msg
    assert "directory" in _error(tmp_path)


def test_scenario_is_frozen() -> None:
    sc = load_scenario({})
    with pytest.raises(AttributeError):
        sc.seed = 3  # type: ignore[misc]


# ----------------------------------------------------------------------------- simulate
SHORT_BASELINE = {"name": "short", "duration": 8.0, "platform": {"shape": "L3"},
                  "controller": {"kind": "baseline"}, "initial": {"offset": [0.2, -0.1, 0.05]}}


def test_simulate_short_baseline() -> None:
    res = simulate(SHORT_BASELINE)
    assert res.completed and res.n_samples == 41
    m = res.metrics()
    for k in ("mean_error_m", "max_error_m", "mean_cross_track_m", "max_abs_force_N"):
        assert m[k] is not None and math.isfinite(m[k])
    assert m["n_hulls"] == 3 and m["controller"] == "baseline"
    assert np.allclose(res.x[0, :3], [0.2, -0.1, 0.05]) and np.allclose(res.x[0, 3:], 0)
    assert res.meta["scenario"] == load_scenario(SHORT_BASELINE).to_dict()
    assert (res.meta["seed"], res.meta["name"], res.meta["alpha_names"]) == (0, "short", [])


def test_simulate_is_reproducible_from_the_seed() -> None:
    a, b = simulate(SHORT_BASELINE), simulate(SHORT_BASELINE)
    c = simulate({**SHORT_BASELINE, "seed": 1})
    for sig in ("x", "y", "forces", "forces_applied", "tau"):
        assert np.array_equal(getattr(a, sig), getattr(b, sig)), sig
    assert not np.array_equal(a.y, c.y) and not np.array_equal(a.x, c.x)


def test_simulate_with_waves_current_and_lag_is_seeded() -> None:
    sc = {**SHORT_BASELINE, "disturbance": {"current": [0.05, 0.0], "thruster_lag": 0.1,
                                            "waves": {"amplitude": 0.5}}}
    a, b = simulate(sc), simulate(sc)
    assert a.completed and np.array_equal(a.x, b.x)
    assert not np.array_equal(a.x, simulate(SHORT_BASELINE).x)


def test_simulate_short_lbnmpc_learns() -> None:
    res = simulate({"duration": 6.0, "platform": {"shape": "side_by_side"},
                    "controller": {"horizon": 10}})
    assert res.completed and res.meta["alpha_names"] == ["g_trans", "g_yaw", "yaw_damping_ratio",
                                                         "current_E", "current_N"]
    assert res.alpha.shape == (31, 5) and np.all(np.isfinite(res.alpha))
    assert math.isfinite(res.metrics()["mean_error_m"])


def test_simulate_named_shapes_build() -> None:
    for shape in SHAPES:
        assert load_scenario({"platform": {"shape": shape}}).build_platform().n_hulls == len(SHAPES[shape])


def test_lbnmpc_options_reach_the_controller() -> None:
    from roboat.study.scenario import load_scenario

    sc = load_scenario({"controller": {"kind": "lbnmpc", "mhe_horizon": 20, "estimate_current": True,
                                       "detect_failures": False, "learn": "alpha_trans_yaw",
                                       "process_noise": [0, 0, 0, 0, 0, 0]}})
    ctrl = sc.build_controller(sc.build_platform(), sc.build_reference())
    assert ctrl.mhe.N == 20 and ctrl.mpc.N == 15
    assert ctrl.param_names == ("alpha_t", "alpha_psi", "current_E", "current_N")
    assert ctrl.detect_failures is False
    assert ctrl.mhe.process_noise is None  # all zeros: the paper's exact-model NMHE
