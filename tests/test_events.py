"""Tests for roboat.sim.events: faults and reconfiguration injected into closed-loop runs.

The closed-loop tests run LB-NMPC on L3 (seed 0, paper noise) for 90 s with the fault at
30 s, after alpha has converged. Recovery time is the time from when the fault clears
until the tracking error is below 0.1 m and stays there for 5 s. The limits below are the
measured values (seeds 0-5) with margin:

=========================  ===============  ==============  ==========
fault at 30 s              recovery (s)     peak error (m)  limit (s)
=========================  ===============  ==============  ==========
thruster_failure (known)   0                0.05-0.09       5
thruster_failure (unknown) 0-4.2            0.07-0.12       10
sensor_dropout 2 s         0-2.0            0.06-0.11       5
outlier 1 m / 0.3 m        0                0.05-0.09       10
nan_measurement            0                0.05-0.09       5
latch [1, 1] (-> 4 hulls)  4.4-6.2          0.16-0.22       10
unlatch hull 2 (-> 2)      1.8-2.2          0.20-0.27       6
current_change 0.036 m/s   0                0.05-0.07       10
=========================  ===============  ==============  ==========

The normal L3 tracking error is 0.03 m on average, with peaks of up to 0.095 m.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from roboat.cli import main
from roboat.model.platform import Platform
from roboat.model.reference import Racetrack
from roboat.model.results import RunResult
from roboat.study.scenario import ScenarioError, load_scenario, simulate
from roboat.control import Command
from roboat.sim import Plant, Sensors, run_closed_loop
from roboat.sim.events import (CurrentChange, Latch, NanMeasurement, Outlier, SensorDropout,
                               ThrusterFailure, Unlatch, event_from_table)

T_FAULT = 30.0
DURATION = 90.0
F_MAX = 35.0


def _run(*events: dict[str, Any], shape: str = "L3", duration: float = DURATION,
         seed: int = 0) -> RunResult:
    return simulate({"platform": {"shape": shape}, "duration": duration, "seed": seed,
                     "events": list(events)})


def recovery_time(r: RunResult, t_clear: float, threshold: float = 0.1,
                  hold: float = 5.0) -> float:
    """Seconds after ``t_clear`` until the error is < threshold for ``hold`` seconds (inf: never)."""
    t, ok = r.t, r.error < threshold
    for k in np.where(t >= t_clear - 1e-9)[0]:
        if t[k] + hold > t[-1]:
            break
        if ok[(t >= t[k]) & (t <= t[k] + hold + 1e-9)].all():
            return float(t[k] - t_clear)
    return math.inf


def _thrusters_per_sample(r: RunResult) -> np.ndarray:
    """Number of thrusters of the platform at each sample (from the event log)."""
    n = np.full(r.n_samples, len(r.meta["cells"]) * 4)
    for entry in r.meta["events_applied"]:
        n[r.t >= entry["t"] - 1e-9] = 4 * len(entry["cells"])
    return n


def _check_commands(r: RunResult, zero: dict[int, float] | None = None) -> None:
    """Every command finite and within limits; thruster i exactly 0 from time zero[i] on."""
    n = _thrusters_per_sample(r)
    for k in range(r.n_samples):
        f = r.forces[k, : n[k]]
        assert np.all(np.isfinite(f)), f"non-finite command at t={r.t[k]}: {f}"
        assert np.all(np.abs(f) <= F_MAX + 1e-9), f"command beyond {F_MAX} N at t={r.t[k]}: {f}"
        assert np.all(np.isnan(r.forces[k, n[k]:]))
    for i, t0 in (zero or {}).items():
        after = r.t >= t0 - 1e-9
        assert np.all(r.forces[after, i] == 0.0), f"failed thruster {i} commanded"
        assert np.all(r.forces_applied[after, i] == 0.0)


def _mean_error(r: RunResult, t0: float, t1: float) -> float:
    return float(r.error[(r.t >= t0) & (r.t < t1)].mean())


# ----------------------------------------------------------------------------- closed loop
FAULTS = {  # name: (event tables, time the fault clears, recovery limit (s), zeroed thrusters)
    "thruster_failure": ([{"t": T_FAULT, "kind": "thruster_failure", "hull": 0, "thruster": "f1"}],
                         T_FAULT, 5.0, {0: T_FAULT}),
    "thruster_failure_unknown": ([{"t": T_FAULT, "kind": "thruster_failure", "hull": 1,
                                   "thruster": "f2", "known": False}], T_FAULT, 10.0, {}),
    "sensor_dropout": ([{"t": T_FAULT, "kind": "sensor_dropout", "duration": 2.0}],
                       T_FAULT + 2.0, 5.0, {}),
    "nan_measurement": ([{"t": T_FAULT, "kind": "nan_measurement"}], T_FAULT, 5.0, {}),
    "latch": ([{"t": T_FAULT, "kind": "latch", "cell": [1, 1]}], T_FAULT, 10.0, {}),
    "unlatch": ([{"t": T_FAULT, "kind": "unlatch", "hull": 2}], T_FAULT, 6.0, {}),
    "current_change": ([{"t": T_FAULT, "kind": "current_change", "current": [0.03, -0.02]}],
                       T_FAULT, 10.0, {}),
}


@pytest.fixture(scope="module")
def nominal() -> RunResult:
    return _run()


@pytest.mark.parametrize("name", list(FAULTS))
def test_fault_completes_within_limits_and_recovers(name: str, nominal: RunResult) -> None:
    tables, t_clear, limit, zero = FAULTS[name]
    r = _run(*tables)
    assert r.completed, r.meta.get("error")
    assert r.n_samples == nominal.n_samples
    assert [e["event"] for e in r.meta["events_applied"]] == [tables[0]["kind"]]
    assert r.counters["events_applied"] == 1
    _check_commands(r, zero)
    assert recovery_time(r, t_clear) <= limit
    before, after = _mean_error(r, 15.0, T_FAULT), _mean_error(r, t_clear + 20.0, DURATION)
    assert before < 0.05 and after < 0.06, (before, after)
    m = r.metrics()
    assert m["max_abs_force_N"] <= F_MAX
    if not r.counters.get("platform_changes"):  # metrics() counts the NaN of absent thrusters
        assert m["nonfinite_commands"] == 0


def test_dropout_and_nan_are_counted(nominal: RunResult) -> None:
    assert nominal.counters.get("dropped_measurements") == 0
    drop = _run(*FAULTS["sensor_dropout"][0])
    assert np.isnan(drop.y[(drop.t >= 30) & (drop.t < 32), :3]).all()
    assert np.isfinite(drop.y[(drop.t >= 30) & (drop.t < 32), 3]).all()  # the IMU still arrives
    assert np.isfinite(drop.y[drop.t >= 32]).all()
    m = drop.metrics()
    assert m["dropped_measurements"] == 10 and m["corrupted_measurements"] == 10
    nan = _run(*FAULTS["nan_measurement"][0])
    assert nan.metrics()["dropped_measurements"] == 1 and np.isnan(nan.y[nan.t == 30.0]).all()


def test_latch_learns_a_bigger_alpha_and_unlatch_a_smaller_one() -> None:
    lat, unl = _run(*FAULTS["latch"][0]), _run(*FAULTS["unlatch"][0])
    assert lat.meta["events_applied"][0]["cells"] == [[0, 0], [1, 0], [0, 1], [1, 1]]
    assert unl.meta["events_applied"][0]["cells"] == [[0, 0], [1, 0]]
    # the learned translational gain is 1 / (hull count): 1/3 for L3 (a straight's estimate
    # shares the evidence with the current: measured 0.41 on the first straight)
    before = float(np.mean(lat.alpha[(lat.t >= 15) & (lat.t < T_FAULT), 0]))
    assert 1 / 3 - 0.02 < before < 0.5
    assert np.mean(lat.alpha[lat.t >= DURATION - 30, 0]) == pytest.approx(1 / 4, rel=0.03)
    assert np.mean(unl.alpha[unl.t >= DURATION - 30, 0]) == pytest.approx(1 / 2, rel=0.03)
    assert lat.forces.shape[1] == 16 and unl.forces.shape[1] == 12


@pytest.mark.parametrize("size", [1.0, 0.3])
def test_outlier(size: float, nominal: RunResult) -> None:
    r = _run({"t": T_FAULT, "kind": "outlier", "size": size, "direction": 1.0})
    assert r.completed
    _check_commands(r)
    k = int(np.argmax(r.t >= T_FAULT - 1e-9))
    jump = r.y[k, :2] - nominal.y[k, :2]  # same seed: the same noise
    np.testing.assert_allclose(jump, [size * math.cos(1.0), size * math.sin(1.0)], atol=1e-9)
    assert recovery_time(r, T_FAULT) <= 10.0  # passes with the NMHE's innovation gate


def test_known_failure_survives_latch_and_unlatch() -> None:
    # hull 2 (cell [0, 1]) loses f2 (index 9); a hull latches at [1, 1] (index 9 stays);
    # hull 1 (cell [1, 0]) leaves, so cell [0, 1] becomes hull 1 and f2 index 5
    r = _run({"t": 20.0, "kind": "thruster_failure", "hull": 2, "thruster": "f2"},
             {"t": 30.0, "kind": "latch", "cell": [1, 1]},
             {"t": 50.0, "kind": "unlatch", "hull": 1}, duration=80.0)
    assert r.completed, r.meta.get("error")
    assert [e["cells"] for e in r.meta["events_applied"]][1:] == [
        [[0, 0], [1, 0], [0, 1], [1, 1]], [[0, 0], [0, 1], [1, 1]]]
    seg1, seg2 = (r.t >= 20) & (r.t < 50), r.t >= 50
    assert np.all(r.forces[seg1, 9] == 0) and np.all(r.forces_applied[seg1, 9] == 0)
    assert np.all(r.forces[seg2, 5] == 0) and np.all(r.forces_applied[seg2, 5] == 0)
    assert np.any(r.forces[seg2, 9] != 0)  # that index is now another hull's working thruster
    _check_commands(r)
    assert recovery_time(r, 50.0) <= 10.0
    assert r.counters["platform_changes"] == 2 and r.counters["thruster_failures"] == 1


# ----------------------------------------------------------------------------- mechanics
class _Recorder:
    """Zero thrust; records measurements and the platform/failure calls it gets."""

    def __init__(self, platform: Platform):
        self.n, self.ys, self.calls = platform.n_thrusters, [], []  # type: ignore[var-annotated]

    def step(self, t: float, y: np.ndarray) -> Command:
        self.ys.append(np.array(y))
        return Command(forces=np.zeros(self.n))

    def set_platform(self, platform: Platform) -> None:
        self.n = platform.n_thrusters
        self.calls.append(("set_platform", platform.cells))

    def fail_thruster(self, index: int) -> None:
        self.calls.append(("fail_thruster", index))


def _loop(events: list[Any], shape: str = "L3", x0: Any = (1.0, 2.0, 0.7, 0.1, 0.05, 0.1),
          duration: float = 4.0) -> tuple[RunResult, _Recorder, Plant]:
    plat = Platform.from_shape(shape)
    ctrl, plant = _Recorder(plat), Plant(plat, np.array(x0, float))
    res = run_closed_loop(plant, Sensors(0, 0, 0), ctrl, Racetrack(), duration, events=events)
    return res, ctrl, plant


def _hull_positions(x: np.ndarray, platform: Platform) -> dict[tuple[int, int], np.ndarray]:
    c, s = math.cos(x[2]), math.sin(x[2])
    R = np.array([[c, -s], [s, c]])
    return {cell: x[:2] + R @ off for cell, off in zip(platform.cells, platform.hull_offsets)}


@pytest.mark.parametrize("event", [Latch(1.0, (1, 1)), Unlatch(1.0, 2)])
def test_platform_change_keeps_the_hulls_in_place(event: Any) -> None:
    plat = Platform.from_shape("L3")
    plant = Plant(plat, np.array([1.0, 2.0, 0.7, 0.1, 0.05, 0.1]))
    loop = {"plant": plant, "sensors": None, "controller": _Recorder(plat), "state": {}}
    x_old, before = plant.x.copy(), _hull_positions(plant.x, plat)
    event.apply(loop)
    after = _hull_positions(plant.x, plant.platform)
    for cell in set(before) & set(after):
        np.testing.assert_allclose(after[cell], before[cell], atol=1e-12)
    d = plant.platform.cm - plat.cm  # rigid-body velocity at the new origin
    np.testing.assert_allclose(plant.x[3:5], [x_old[3] - x_old[5] * d[1], x_old[4] + x_old[5] * d[0]])
    assert plant.x[2] == x_old[2] and plant.x[5] == x_old[5]
    assert loop["controller"].calls == [("set_platform", plant.platform.cells)]


def test_measurement_corruption_windows() -> None:
    res, ctrl, _ = _loop([SensorDropout(1.1, 1.0), Outlier(0.4, 0.5, math.pi / 2),
                          NanMeasurement(3.0)])
    y = np.array(ctrl.ys)[:, :4]
    t = np.round(res.t, 9)
    drop = (t >= 1.2 - 1e-9) & (t < 2.1)  # applied at 1.2; active while t < 2.1
    assert np.isnan(y[drop, :3]).all() and np.isfinite(y[drop, 3]).all()
    assert np.isfinite(y[~drop & (t != 3.0)]).all()
    np.testing.assert_allclose(y[t == 0.4, :2] - res.x[t == 0.4, :2], [[0.0, 0.5]], atol=1e-12)
    np.testing.assert_allclose(y[t == 0.6, :2], res.x[t == 0.6, :2], atol=1e-12)  # one sample
    assert np.isnan(y[t == 3.0]).all()
    np.testing.assert_array_equal(res.y, y)
    assert res.counters["corrupted_measurements"] == 5 + 1 + 1
    assert res.counters["events_applied"] == 3


def test_measurement_hook_still_works_with_events() -> None:
    plat = Platform.from_shape("single")
    ctrl = _Recorder(plat)
    res = run_closed_loop(Plant(plat), Sensors(0, 0, 0), ctrl, Racetrack(), 1.0,
                          events=[NanMeasurement(0.4)],
                          measurement_hook=lambda t, y: y + np.array([0, 0, 0, 1.0]))
    assert np.isnan(res.y[2]).all() and np.all(res.y[[0, 1, 3, 4, 5], 3] == 1.0)


def test_unknown_failure_is_not_told_and_current_changes() -> None:
    res, ctrl, plant = _loop([ThrusterFailure(0.5, 1, "f3", known=False),
                              ThrusterFailure(0.5, 0, "f4"), CurrentChange(1.0, (0.1, -0.2))])
    assert ctrl.calls == [("fail_thruster", 3)]
    assert plant.working.tolist() == [i not in (3, 6) for i in range(12)]
    np.testing.assert_array_equal(plant.current, [0.1, -0.2])
    assert "controller not told" in ThrusterFailure(0.5, 1, "f3", known=False).describe()
    assert [e["description"] for e in res.meta["events_applied"]][2].endswith("[0.1, -0.2] m/s")


def test_event_failing_at_run_time_keeps_the_data() -> None:
    class NoReconfig:
        def step(self, t: float, y: np.ndarray) -> np.ndarray:
            return np.zeros(12)

    plat = Platform.from_shape("L3")
    res = run_closed_loop(Plant(plat), Sensors(seed=0), NoReconfig(), Racetrack(), 3.0,
                          events=[Latch(1.0, (1, 1))])
    assert not res.completed and res.n_samples == 5
    assert "set_platform" in res.meta["error"]


# ----------------------------------------------------------------------------- scenarios
GOOD = [{"t": 5, "kind": "thruster_failure", "hull": 1, "thruster": "f3", "known": False},
        {"t": 6.5, "kind": "sensor_dropout", "duration": 2},
        {"t": 7, "kind": "outlier", "size": 0.5},
        {"t": 8, "kind": "nan_measurement"},
        {"t": 20, "kind": "latch", "cell": [2, 1]},  # adjacent only after the latch at 10
        {"t": 10, "kind": "latch", "cell": [1, 1]},
        {"t": 30, "kind": "unlatch", "hull": 4},
        {"t": 40, "kind": "current_change", "current": [0.02, -0.01]}]


def test_scenario_events_parse_and_round_trip(tmp_path: Path) -> None:
    sc = load_scenario({"platform": {"shape": "L3"}, "duration": 60, "events": GOOD})
    assert [e.kind for e in sc.events] == [g["kind"] for g in GOOD]
    assert sc.events[0] == ThrusterFailure(5.0, 1, "f3", known=False)
    assert sc.events[2] == Outlier(7.0, 0.5, 0.0) and sc.events[4] == Latch(20.0, (2, 1))
    d = sc.to_dict()
    assert d["events"][4] == {"t": 20.0, "cell": [2, 1], "known": True, "kind": "latch"}
    again = load_scenario(d)
    assert again == sc and again.to_dict() == d
    assert "events" not in load_scenario({}).to_dict() and load_scenario({}).events == ()
    p = tmp_path / "ev.toml"
    p.write_text('duration = 30\n[platform]\nshape = "L3"\n[[events]]\nt = 10\nkind = "latch"\n'
                 'cell = [1, 1]\n[[events]]\nt = 12\nkind = "sensor_dropout"\nduration = 1.5\n')
    assert load_scenario(p).events == (Latch(10.0, (1, 1)), SensorDropout(12.0, 1.5))


L3 = {"platform": {"shape": "L3"}, "duration": 90.0}
BAD = [  # (events, what the one error line must contain)
    ({"t": 1}, "events must be an array of tables [[events]]"),
    ([3], "events[0] must be a table [[events]]"),
    ([{"t": 5, "kind": "explode"}], 'events[0] (at t=5.0): kind must be one of "thruster_failure"'),
    ([{"t": 5}], "events[0] (at t=5.0): missing key kind; allowed kinds: \"thruster_failure\""),
    ([{"kind": "latch", "cell": [1, 1]}], "events[0] (latch): missing key t"),
    ([{"t": 200, "kind": "nan_measurement"}],
     "events[0] (nan_measurement): t must be a finite number in [0, 90] (the run's duration) (got 200)"),
    ([{"t": -1, "kind": "nan_measurement"}], "t must be a finite number in [0, 90]"),
    ([{"t": True, "kind": "nan_measurement"}], "(got true)"),
    ([{"t": 5, "kind": "latch", "hull": 1, "cell": [1, 1]}],
     'events[0] (latch at t=5.0): unknown key hull; allowed keys for kind "latch": t, kind, cell, '
     'known, fails_after, hull_id'),
    ([{"t": 5, "kind": "nan_measurement", "duration": 1}], "unknown key duration"),
    ([{"t": 5, "kind": "thruster_failure", "hull": 0}],
     "events[0] (thruster_failure at t=5.0): missing key thruster"),
    ([{"t": 5, "kind": "thruster_failure", "hull": 0, "thruster": "f5"}],
     'thruster must be one of "f1", "f2", "f3", "f4" (port, starboard, bow, stern) (got "f5")'),
    ([{"t": 5, "kind": "thruster_failure", "hull": 0, "thruster": "f1", "known": "yes"}],
     "known must be true or false"),
    ([{"t": 5, "kind": "thruster_failure", "hull": 3, "thruster": "f1"}],
     "events[0] (thruster_failure at t=5.0): no hull with id 3 on the platform at that time "
     "(hull ids [0, 1, 2]"),
    ([{"t": 10, "kind": "unlatch", "hull": 2}, {"t": 20, "kind": "thruster_failure", "hull": 2,
                                                "thruster": "f1"}],
     "events[1] (thruster_failure at t=20.0): no hull with id 2 on the platform at that time "
     "(hull ids [0, 1]"),
    ([{"t": 5, "kind": "thruster_failure", "hull": -1, "thruster": "f1"}],
     "hull must be an integer >= 0"),
    ([{"t": 5, "kind": "latch", "cell": [1, 0]}],
     "events[0] (latch at t=5.0): cell [1, 0] is occupied (hull 1"),
    ([{"t": 1, "kind": "nan_measurement"}, {"t": 2, "kind": "nan_measurement"},
      {"t": 30, "kind": "latch", "cell": [5, 5]}],
     "events[2] (latch at t=30.0): cell [5, 5] is not edge-adjacent to the platform "
     "[[0, 0], [1, 0], [0, 1]] at that time; free adjacent cells:"),
    ([{"t": 20, "kind": "latch", "cell": [2, 1]}, {"t": 30, "kind": "latch", "cell": [1, 1]}],
     "events[0] (latch at t=20.0): cell [2, 1] is not edge-adjacent"),
    ([{"t": 5, "kind": "latch", "cell": [1.5, 0]}], "cell must be [i, j], two integers"),
    ([{"t": 5, "kind": "latch", "cell": "1, 1"}], "cell must be [i, j]"),
    ([{"t": 5, "kind": "unlatch", "hull": 0}],
     "events[0] (unlatch at t=5.0): unlatching hull 0 (cell [0, 0]) of the platform "
     "[[0, 0], [1, 0], [0, 1]] would disconnect it"),
    ([{"t": 5, "kind": "unlatch", "hull": 1}, {"t": 6, "kind": "unlatch", "hull": 0},
      {"t": 7, "kind": "unlatch", "hull": 2}], "events[2] (unlatch at t=7.0): hull 2 (cell [0, 1]) "
     "is the last hull"),
    ([{"t": 5, "kind": "unlatch", "hull": 1}, {"t": 6, "kind": "unlatch", "hull": 1}],
     "events[1] (unlatch at t=6.0): no hull with id 1 on the platform at that time (hull ids [0, 2]"),
    ([{"t": 5, "kind": "latch", "cell": [1, 1], "hull_id": 2}],
     "events[0] (latch at t=5.0): hull_id 2 is already on the platform"),
    ([{"t": 5, "kind": "latch", "cell": [1, 1], "fails_after": 0}],
     "fails_after must be a finite number > 0 (s after the latch)"),
    ([{"t": 5, "kind": "latch", "cell": [1, 1], "fails_after": 2},
      {"t": 6, "kind": "unlatch", "hull": 3}],
     "events[0] (latch at t=5.0): its latch fails at t=7.0: no hull with id 3"),
    ([{"t": 5, "kind": "unlatch", "hull": 1, "known": 0}], "known must be true or false (got 0)"),
    ([{"t": 5, "kind": "sensor_dropout", "duration": 0}], "duration must be a finite number > 0"),
    ([{"t": 5, "kind": "sensor_dropout", "duration": "2"}], '(got "2")'),
    ([{"t": 5, "kind": "outlier", "size": -1}], "size must be a finite number > 0 (m)"),
    ([{"t": 5, "kind": "outlier", "size": 1, "direction": "north"}], "direction must be a finite"),
    ([{"t": 5, "kind": "current_change", "current": [0.1]}], "current must be [E, N], two finite"),
]


@pytest.mark.parametrize("events, needle", BAD, ids=[f"bad{i}" for i in range(len(BAD))])
def test_malformed_events_give_one_clear_error(events: Any, needle: str) -> None:
    with pytest.raises(ScenarioError) as info:
        load_scenario({**L3, "events": events})
    msg = str(info.value)
    assert msg.startswith("scenario: events") and "\n" not in msg
    assert needle in msg, msg


def test_event_t_is_checked_against_the_path_end_without_duration() -> None:
    end = Racetrack().end_time
    load_scenario({"events": [{"t": end, "kind": "nan_measurement"}]})
    with pytest.raises(ScenarioError, match=f"in \\[0, {end:g}\\]"):
        load_scenario({"events": [{"t": end + 1, "kind": "nan_measurement"}]})
    with pytest.raises(ValueError, match="missing key size"):
        event_from_table({"t": 1, "kind": "outlier"})


def test_cli_malformed_events_exit_2_one_line(tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    p = tmp_path / "bad.toml"
    p.write_text('duration = 20\n[platform]\nshape = "L3"\n[[events]]\nt = 5\nkind = "latch"\n'
                 'cell = [5, 5]\n')
    assert main(["run", str(p), "--out", str(tmp_path / "o"), "--no-plots", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith(f"roboat: error: {p}: events[0] (latch at t=5.0): cell [5, 5] is not")
    assert not (tmp_path / "o").exists()
