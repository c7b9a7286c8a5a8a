"""The output-folder rule and the run store that `run`, `paper` and `campaign` share; optional
extras checked before any work; public names."""

from __future__ import annotations

import json
import sys
import types
from pathlib import Path

import pytest

import roboat
import roboat.study
from roboat.cli import main
from roboat.study.store import MANIFEST, OutputError, RunStore, claim_output

SHORT = 'name = "s"\nduration = 3.0\n[controller]\nkind = "baseline"\n'


def test_the_folder_rule(tmp_path: Path) -> None:
    out = tmp_path / "o"
    assert claim_output(out, "paper", {"reps": 2}) is False  # new
    assert claim_output(out, "paper", {"reps": 2}) is True  # same command and configuration
    with pytest.raises(OutputError, match=r"reps = 3 here, 2 there.*--force"):
        claim_output(out, "paper", {"reps": 3})
    with pytest.raises(OutputError, match="holds the results of 'roboat paper', not of 'roboat campaign'"):
        claim_output(out, "campaign", {"reps": 2})
    (out / "mine.txt").write_text("x")
    assert claim_output(out, "paper", {"reps": 3}, force=True) is False
    assert not (out / "mine.txt").exists() and (out / MANIFEST).is_file()
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.md").write_text("x")
    with pytest.raises(OutputError, match=r"is not empty \(notes.md\) and was not written by 'roboat run'"):
        claim_output(other, "run", {})


def test_an_unwritable_output_is_named_up_front(tmp_path: Path, capsys) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(OutputError, match="cannot write to .*file/sub"):
        claim_output(blocker / "sub", "paper", {})
    sc = tmp_path / "s.toml"
    sc.write_text(SHORT)
    assert main(["run", str(sc), "--out", str(blocker / "sub")]) == 2
    assert main(["campaign", str(sc), "--out", str(blocker / "sub")]) == 2  # (also not a sweep)
    run = tmp_path / "run"
    assert main(["run", str(sc), "--out", str(run), "--quiet", "--no-plots"]) == 0
    assert main(["animate", str(run), "--out", str(blocker / "a.gif")]) == 2
    err = capsys.readouterr().err
    assert "cannot write to" in err and "Errno" not in err and "Traceback" not in err


def test_run_resumes_refuses_and_forces(tmp_path: Path, capsys) -> None:
    sc = tmp_path / "s.toml"
    sc.write_text(SHORT)
    out = tmp_path / "o"
    assert main(["run", str(sc), "--out", str(out), "--quiet", "--no-plots"]) == 0
    stamp = (out / "timeseries.csv").stat().st_mtime_ns
    assert main(["run", str(sc), "--out", str(out), "--quiet"]) == 0  # complete: plots only
    assert (out / "timeseries.csv").stat().st_mtime_ns == stamp and (out / "path.png").is_file()
    assert "already holds this scenario's complete run" in capsys.readouterr().err
    assert main(["run", str(sc), "--out", str(out), "--seed", "4", "--quiet"]) == 2
    assert "seed = 4 here, 0 there" in capsys.readouterr().err
    assert main(["run", str(sc), "--out", str(out), "--seed", "4", "--quiet", "--force",
                 "--no-plots"]) == 0
    assert json.loads((out / "meta.json").read_text())["seed"] == 4
    assert not (out / "path.png").exists()  # replaced


def test_run_store_is_atomic_and_skips_half_written_runs(tmp_path: Path) -> None:
    store = RunStore(tmp_path)
    store.prepare()
    (store.dir / ".abc.partial").mkdir()  # a killed writer's leftovers
    store.write("abc", {"run_id": "abc", "status": "ok"})
    assert store.has("abc") and store.row("abc")["status"] == "ok"
    store.prepare()
    assert [p.name for p in store.dir.iterdir()] == ["abc"]


def test_extras_are_checked_before_any_work(tmp_path: Path, monkeypatch, capsys) -> None:
    sweep = tmp_path / "s.toml"
    sweep.write_text('[axes]\nseed = [0, 1]\n')
    monkeypatch.setitem(sys.modules, "dask.distributed", None)  # as if not installed
    assert main(["campaign", str(sweep), "--out", str(tmp_path / "c"), "--scheduler",
                 "tcp://127.0.0.1:1"]) == 2
    assert 'pip install "roboat[campaign]"' in capsys.readouterr().err
    assert not (tmp_path / "c").exists()
    sc = tmp_path / "r.toml"
    sc.write_text(SHORT)
    monkeypatch.setitem(sys.modules, "mcap.writer", None)
    assert main(["run", str(sc), "--out", str(tmp_path / "r"), "--mcap"]) == 2
    assert 'pip install "roboat[mcap]"' in capsys.readouterr().err
    assert not (tmp_path / "r").exists()  # nothing simulated


def test_paper_learn_all_has_its_own_folder(tmp_path: Path, monkeypatch) -> None:
    calls: list[dict] = []

    def run_paper(**kw: object) -> dict:
        calls.append(kw)
        return {"configs": {}, "failures": []}

    fake = types.SimpleNamespace(run_paper=run_paper, LEARN_SET=("a",))
    monkeypatch.setitem(sys.modules, "roboat.study.experiments", fake)
    monkeypatch.setattr(roboat.study, "experiments", fake, raising=False)
    monkeypatch.chdir(tmp_path)
    assert main(["paper", "--quiet"]) == 0 and main(["paper", "--learn", "all", "--quiet"]) == 0
    assert [c["out"] for c in calls] == [Path("paper_out"), Path("paper_learn_out")]


def test_sweep_axes_over_shape_and_cells_replace_each_other() -> None:
    from roboat.study.campaign import Sweep

    runs = Sweep({"platform": {"shape": "L3"}, "duration": 2.0},
                 {"platform.cells": [[[0, 0], [1, 0]], [[0, 0], [0, 1]]]}).runs()
    assert [r[2]["platform"] for r in runs] == [{"cells": [[0, 0], [1, 0]]}, {"cells": [[0, 0], [0, 1]]}]
    runs = Sweep({"platform": {"cells": [[0, 0], [1, 0]]}, "duration": 2.0},
                 {"platform.shape": ["single"]}).runs()
    assert runs[0][2]["platform"] == {"shape": "single"}


def test_a_huge_sweep_is_refused_before_it_is_built(tmp_path: Path) -> None:
    from roboat.study.campaign import load_sweep
    from roboat.study.scenario import ScenarioError

    p = tmp_path / "s.toml"
    p.write_text('[axes]\nseed = { range = [0, 100000000] }\n')
    with pytest.raises(ScenarioError, match="100,000,000 values, more than the cap of 100,000"):
        load_sweep(p)
    p.write_text('[axes]\nseed = { range = [0, 1000] }\n"controller.dt" = ' + str([0.2] * 200) + '\n')
    with pytest.raises(ScenarioError, match="200,000 runs .* more than the cap"):
        load_sweep(p)


def test_public_names() -> None:
    for name in ("LBNMPC", "load_scenario", "simulate", "Scenario", "Command", "Platform",
                 "RunResult", "BaselineController"):
        assert name in dir(roboat) and getattr(roboat, name) is not None
    import importlib

    for mod in (importlib.import_module("roboat.sim"), importlib.import_module("roboat.study.store")):
        for name in mod.__all__:
            assert getattr(mod, name) is not None


def test_paper_summary_explains_its_columns_for_the_repetitions_run(tmp_path: Path) -> None:
    from roboat.study.experiments import run_paper

    m = run_paper(reps=2, out=tmp_path / "two", progress=False, controllers=("baseline",),
                  configs=("single",), workers=1, duration=4.0)
    text = (tmp_path / "two" / "summary.md").read_text()
    row = next(line for line in text.splitlines() if line.startswith("| single | 0.0950"))
    assert " ± " in row and "over the 2 repetitions" in text and "sample standard deviation" in text
    assert "`paper (pool)`: the mean error the paper reports" in text
    assert m["configs"]["single"]["baseline"]["mean_error_stats"]["n"] == 2
    run_paper(reps=1, out=tmp_path / "one", progress=False, controllers=("baseline",),
              configs=("single",), workers=1, duration=4.0)
    text = (tmp_path / "one" / "summary.md").read_text()
    row = next(line for line in text.splitlines() if line.startswith("| single | 0.0950"))
    assert "±" not in row and "with a single repetition there is no spread" in text
    with pytest.raises(OutputError, match="reps = 2 here, 1 there"):
        run_paper(reps=2, out=tmp_path / "one", progress=False, controllers=("baseline",),
                  configs=("single",), workers=1, duration=4.0)
