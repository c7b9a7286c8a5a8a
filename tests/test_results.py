"""Tests for roboat.model.results.RunResult: metrics by hand, save/load round trip."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from roboat.model.platform import Platform
from roboat.model.reference import Racetrack
from roboat.model.results import RunResult
from roboat.sim import Plant, Sensors, run_closed_loop


def synthetic(alpha_names: list[str] | None = ("alpha",), counters_in_meta: bool = True
              ) -> RunResult:
    """Four samples with hand-chosen errors.

    Position errors (x - x_ref): (3, 4) -> 5, (0, 0) -> 0, (1, 0) -> 1, (0, -2) -> 2.
    mean 2.0, max 5.0, rms sqrt((25 + 0 + 1 + 4) / 4) = sqrt(7.5), final 2.0.
    Cross-track 0.1, 0.3, 0.2, 0.4 -> mean 0.25, max 0.4.
    Forces: rows 1 and 3 each hold a NaN -> 2 non-finite rows; the largest |f| ignoring
    NaNs is |-40| = 40. Saturated flags F T T F -> 2 steps.
    """
    t = np.array([0.0, 0.2, 0.4, 0.6])
    x = np.zeros((4, 6))
    x_ref = np.zeros((4, 6))
    x[:, :2] = [[3, 4], [1, 1], [2, 1], [5, 3]]
    x_ref[:, :2] = [[0, 0], [1, 1], [1, 1], [5, 5]]
    x[:, 2] = [0.1, 0.2, np.nan, 0.4]  # NaN in a non-metric column must survive I/O
    y = np.full((4, 4), np.nan)
    y[0] = [3.01, 4.0, 0.1, 0.0]
    x_hat = np.full((4, 6), np.nan)
    forces = np.array([[1.0, -2.0, 3.0, 0.0],
                       [np.nan, 5.0, 0.0, 0.0],
                       [10.0, -12.5, 0.0, 1.0],
                       [-40.0, 0.0, 0.0, np.nan]])
    alpha = np.array([[1.0], [1.5], [np.nan], [2.5]])
    meta = {"n_hulls": 3, "completed": True, "controller": "test", "seed": 4,
            "weird": float("nan")}
    if alpha_names:
        meta["alpha_names"] = list(alpha_names)
    if counters_in_meta:  # as run_closed_loop does
        meta["counters"] = {"solver_failures": 2}
    return RunResult(
        t=t, x=x, x_ref=x_ref, y=y, x_hat=x_hat, alpha=alpha,
        tau=np.arange(12.0).reshape(4, 3), tau_applied=np.arange(12.0).reshape(4, 3) * 0.5,
        forces=forces, forces_applied=np.clip(np.nan_to_num(forces), -35, 35),
        saturated=np.array([False, True, True, False]),
        cross_track=np.array([0.1, 0.3, 0.2, 0.4]),
        timing={"step": np.array([0.001, 0.002, 0.003, 0.004])},
        counters={"solver_failures": 2}, meta=meta,
    )


def test_error_signal() -> None:
    np.testing.assert_allclose(synthetic().error, [5.0, 0.0, 1.0, 2.0])


def test_metrics_by_hand() -> None:
    m = synthetic().metrics()
    for key in ("mean_error_m", "max_error_m", "mean_cross_track_m", "max_abs_force_N",
                "n_hulls", "completed", "nonfinite_commands", "saturated_steps"):
        assert key in m, key
    assert m["mean_error_m"] == pytest.approx(2.0)
    assert m["max_error_m"] == pytest.approx(5.0)
    assert m["rms_error_m"] == pytest.approx(math.sqrt(7.5))
    assert m["final_error_m"] == pytest.approx(2.0)
    assert m["mean_cross_track_m"] == pytest.approx(0.25)
    assert m["max_cross_track_m"] == pytest.approx(0.4)
    assert m["max_abs_force_N"] == pytest.approx(40.0)  # |-40|, NaNs ignored
    assert m["n_hulls"] == 3
    assert m["completed"] is True
    assert m["nonfinite_commands"] == 2  # rows 1 and 3
    assert m["saturated_steps"] == 2
    assert m["n_samples"] == 4
    assert m["duration_s"] == pytest.approx(0.6)
    assert m["solver_failures"] == 2
    assert m["controller"] == "test"
    # alpha over the last 0.3 s (t >= 0.3): samples 0.4 (NaN) and 0.6 -> 2.5
    m2 = synthetic().metrics(alpha_window=0.3)
    assert m2["alpha_mean_last"] == pytest.approx(2.5)
    assert m2["alpha_min"] == pytest.approx(1.0) and m2["alpha_max"] == pytest.approx(2.5)
    # over everything: mean of 1, 1.5, 2.5
    assert m["alpha_mean_last"] == pytest.approx(5.0 / 3.0)
    # timing in ms
    assert m["step_ms_median"] == pytest.approx(2.5)
    assert m["step_ms_max"] == pytest.approx(4.0)
    assert "error" not in m


def test_metrics_nan_error_reported_as_none() -> None:
    r = synthetic()
    r.x[1, 0] = np.nan
    m = r.metrics()
    assert m["mean_error_m"] is None and m["max_error_m"] is None
    json.dumps(m, allow_nan=False)


def test_metrics_incomplete_run_reports_error() -> None:
    r = synthetic()
    r.meta["completed"] = False
    r.meta["error"] = "RuntimeError: boom"
    m = r.metrics()
    assert m["completed"] is False and m["error"] == "RuntimeError: boom"


def _read_csv(path):
    with open(path) as fh:
        rows = list(csv.reader(fh))
    return rows[0], rows[1:]


def test_save_writes_files(tmp_path) -> None:
    r = synthetic()
    out = r.save(tmp_path / "run")
    assert out == tmp_path / "run"
    for name in ("metrics.json", "meta.json", "timeseries.csv"):
        assert (out / name).is_file(), name
    assert not list(out.glob("*.tmp"))
    text = (out / "metrics.json").read_text()
    assert "NaN" not in text and "Infinity" not in text
    metrics = json.loads(text)
    assert metrics["mean_error_m"] == pytest.approx(2.0)
    assert metrics["nonfinite_commands"] == 2
    meta_text = (out / "meta.json").read_text()
    assert "NaN" not in meta_text
    meta = json.loads(meta_text)
    assert meta["weird"] is None and meta["seed"] == 4
    header, rows = _read_csv(out / "timeseries.csv")
    assert len(rows) == 4
    for col in ("t", "E", "N", "psi", "u", "v", "r", "E_ref", "E_meas", "E_hat", "tau_u",
                "tau_u_applied", "alpha", "f1", "f4", "f1_applied", "saturated", "error",
                "cross_track", "time_step_s"):
        assert col in header, col
    assert float(rows[0][header.index("error")]) == pytest.approx(5.0)
    assert len(set(header)) == len(header)


def _assert_roundtrip(a: RunResult, b: RunResult) -> None:
    for name in ("t", "x", "x_ref", "y", "x_hat", "alpha", "tau", "tau_applied", "forces",
                 "forces_applied", "cross_track"):
        va, vb = getattr(a, name), getattr(b, name)
        assert vb.shape == va.shape, name
        np.testing.assert_allclose(vb, va, rtol=0, atol=0, equal_nan=True, err_msg=name)
    np.testing.assert_array_equal(b.saturated, a.saturated)
    assert b.saturated.dtype == bool
    assert set(b.timing) == set(a.timing)
    for k in a.timing:
        np.testing.assert_allclose(b.timing[k], a.timing[k], equal_nan=True)


def test_load_roundtrip_exact_with_nans(tmp_path) -> None:
    r = synthetic()
    r.save(tmp_path)
    back = RunResult.load(tmp_path)
    _assert_roundtrip(r, back)
    assert back.counters == {"solver_failures": 2}
    assert np.isnan(back.x[2, 2]) and np.isnan(back.forces[1, 0])
    assert back.meta["n_hulls"] == 3 and back.completed
    m_a, m_b = r.metrics(), back.metrics()
    for key in ("mean_error_m", "max_error_m", "nonfinite_commands", "saturated_steps"):
        assert m_b[key] == m_a[key]


def test_load_roundtrip_alpha_without_names(tmp_path) -> None:
    r = synthetic(alpha_names=None)
    r.save(tmp_path)
    back = RunResult.load(tmp_path)
    assert back.alpha.shape == (4, 1)
    np.testing.assert_allclose(back.alpha, r.alpha, equal_nan=True)


def test_load_roundtrip_counters_not_in_meta(tmp_path) -> None:
    r = synthetic(counters_in_meta=False)
    r.save(tmp_path)
    assert RunResult.load(tmp_path).counters == {"solver_failures": 2}


def test_roundtrip_of_a_real_closed_loop_run(tmp_path) -> None:
    class Const:
        def step(self, t, y):
            return np.array([5.0, 5.0, 1.0, -1.0, 0.0, 2.0, 0.0, 0.0])

    plat = Platform.from_shape("side_by_side")
    res = run_closed_loop(Plant(plat), Sensors(seed=2), Const(), Racetrack(), 2.0,
                          meta={"controller": "const"})
    res.save(tmp_path)
    back = RunResult.load(tmp_path)
    _assert_roundtrip(res, back)
    assert back.counters == res.counters
    assert back.meta["controller"] == "const"
    assert back.meta["cells"] == [[0, 0], [0, 1]]


def test_empty_run_saves_and_loads(tmp_path) -> None:
    class Boom:
        def step(self, t, y):
            raise ValueError("no solver")

    res = run_closed_loop(Plant(Platform.from_shape("single")), Sensors(seed=0), Boom(),
                          Racetrack(), 1.0)
    assert res.n_samples == 0 and not res.completed
    m = res.metrics()
    assert m["mean_error_m"] is None and m["n_samples"] == 0 and m["completed"] is False
    res.save(tmp_path)
    back = RunResult.load(tmp_path)
    assert back.n_samples == 0
    assert back.x.shape == (0, 6) and back.forces.shape == (0, 4)
    assert "no solver" in json.loads((tmp_path / "metrics.json").read_text())["error"]
