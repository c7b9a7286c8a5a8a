"""Campaigns: local pool and Dask LocalCluster give identical tables; resumable; failures kept."""

import csv
from pathlib import Path

import pytest

from roboat.study.campaign import Sweep, load_sweep, run_campaign
from roboat.cli import main
from roboat.study.scenario import ScenarioError

BASE = {"duration": 3.0, "platform": {"shape": "single"}}
AXES = {"platform.shape": ["single", "L3"], "controller.kind": ["lbnmpc", "baseline"],
        "seed": list(range(6))}


def _table(out: Path) -> dict[str, dict[str, str]]:
    with open(out / "results.csv") as fh:
        return {r["run_id"]: r for r in csv.DictReader(fh)}


def _metric_view(table):
    keys = ("platform.shape", "controller.kind", "seed", "status", "mean_error_m", "max_error_m",
            "mean_cross_track_m", "max_abs_force_N")
    return {rid: tuple(r.get(k) for k in keys) for rid, r in table.items()}


def test_24_runs_locally_and_on_a_dask_local_cluster_give_identical_tables(tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    sweep = Sweep(BASE, AXES)
    assert len(sweep.runs()) == 24
    run_campaign(sweep, tmp_path / "local", workers=2, progress=False)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        run_campaign(sweep, tmp_path / "dask", scheduler=cluster.scheduler_address, progress=False)
    a, b = _table(tmp_path / "local"), _table(tmp_path / "dask")
    assert len(a) == 24 and _metric_view(a) == _metric_view(b)
    assert all(r["status"] == "ok" for r in a.values())


def test_a_rerun_finishes_only_the_missing_runs(tmp_path):
    sweep = Sweep(BASE, {"seed": list(range(6))})
    run_campaign(sweep, tmp_path, workers=1, progress=False, max_runs=2)  # "killed" after 2
    first = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "runs").iterdir()}
    assert len(first) == 2
    rows = run_campaign(sweep, tmp_path, workers=1, progress=False)
    after = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "runs").iterdir() if not p.name.startswith(".")}
    assert len(rows) == 6 and len(after) == 6
    assert all(after[k] == v for k, v in first.items())  # the finished ones were not redone


def test_a_failing_run_is_recorded_and_the_others_finish(tmp_path, monkeypatch):
    import roboat.study.scenario as sc

    real = sc.simulate

    def flaky(scenario, *a, **k):
        if scenario.seed == 1:
            raise RuntimeError("boom")
        return real(scenario, *a, **k)

    monkeypatch.setattr(sc, "simulate", flaky)
    rows = run_campaign(Sweep(BASE, {"seed": [0, 1, 2]}), tmp_path, workers=1, progress=False)
    status = {r["seed"]: r["status"] for r in rows}
    assert status == {0: "ok", 1: "failed", 2: "ok"}
    assert "boom" in (tmp_path / "summary.md").read_text()


def test_sweep_file_errors_are_clear(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text('[axes]\nseed = { range = [3, 1] }\n')
    with pytest.raises(ScenarioError, match="range"):
        load_sweep(p)
    p.write_text('[axes]\n"platform.shape" = ["single", "hexagon"]\n')
    with pytest.raises(ScenarioError, match="hexagon"):
        load_sweep(p).runs()
    assert main(["campaign", str(tmp_path / "missing.toml")]) == 2
