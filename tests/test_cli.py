"""Tests for the roboat command line (roboat.cli.main, in process and as a subprocess)."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pytest

import roboat
import roboat.study
import roboat.viz
from roboat.control.baseline import BaselineController
from roboat.cli import ascii_platform, main
from roboat.model.platform import SHAPES

SRC = Path(__file__).resolve().parents[1] / "src"

SHORT = """\
name = "cli_short"
duration = 4.0
[platform]
shape = "back_to_front"
[controller]
kind = "baseline"
"""


@pytest.fixture
def scenario_file(tmp_path: Path) -> Path:
    p = tmp_path / "short.toml"
    p.write_text(SHORT)
    return p


def test_help_lists_every_subcommand(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(["--help"])
    assert info.value.code == 0
    out = capsys.readouterr().out
    for cmd in ("run", "shapes", "paper"):
        assert cmd in out
    for cmd in ("run", "shapes", "paper"):
        with pytest.raises(SystemExit) as info:
            main([cmd, "--help"])
        assert info.value.code == 0
    assert "--duration" in capsys.readouterr().out


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0 and roboat.__version__ in capsys.readouterr().out


def test_no_command_prints_help_and_exits_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([]) == 2
    assert "usage" in capsys.readouterr().err


def test_shapes(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["shapes"]) == 0
    out = capsys.readouterr().out
    for name, cells in SHAPES.items():
        assert f"{name}: {len(cells)} hull" in out
    assert "[[0, 0], [1, 0], [0, 1]]" in out and "[]" in out


def test_ascii_platform_drawing() -> None:
    # bow up (larger i first), port left (larger j first)
    assert ascii_platform(SHAPES["L3"]) == [" .[]", "[][]"]
    assert ascii_platform(SHAPES["back_to_front"]) == ["[]", "[]"]
    assert ascii_platform(SHAPES["side_by_side"]) == ["[][]"]


def test_run_writes_results(scenario_file: Path, tmp_path: Path,
                            capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    assert main(["run", str(scenario_file), "--out", str(out), "--no-plots"]) == 0
    captured = capsys.readouterr()
    assert "mean_error_m" in captured.out and str(out) in captured.out
    assert "100%" in captured.err and "Traceback" not in captured.err
    metrics = json.loads((out / "metrics.json").read_text())
    for key in ("mean_error_m", "max_error_m", "mean_cross_track_m", "max_abs_force_N",
                "n_hulls", "completed"):
        assert key in metrics
    assert metrics["completed"] is True and metrics["n_hulls"] == 2
    with open(out / "timeseries.csv") as fh:
        rows = list(csv.reader(fh))
    assert rows[0][0] == "t" and len(rows) == 1 + 21
    meta = json.loads((out / "meta.json").read_text())
    assert meta["name"] == "cli_short" and meta["scenario"]["controller"]["kind"] == "baseline"


def test_run_overrides_seed_and_duration(scenario_file: Path, tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "o"
    assert main(["run", str(scenario_file), "--out", str(out), "--seed", "5",
                 "--duration", "2", "--quiet", "--no-plots"]) == 0
    captured = capsys.readouterr()
    assert "%" not in captured.err and "mean_error_m" not in captured.out
    meta = json.loads((out / "meta.json").read_text())
    assert meta["seed"] == 5 and meta["scenario"]["duration"] == 2.0
    assert json.loads((out / "metrics.json").read_text())["n_samples"] == 11


def test_run_with_plots_or_a_warning(scenario_file: Path, tmp_path: Path,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "p"
    assert main(["run", str(scenario_file), "--out", str(out), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert (out / "path.png").is_file() or "warning: plots skipped" in err
    assert "Traceback" not in err


def test_plot_failure_is_a_warning(scenario_file: Path, tmp_path: Path,
                                   monkeypatch: pytest.MonkeyPatch,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    def broken(*args: object, **kwargs: object) -> None:
        raise RuntimeError("no display")

    monkeypatch.setitem(sys.modules, "roboat.viz.plots", types.SimpleNamespace(plot_run=broken))
    monkeypatch.setattr(roboat.viz, "plots", sys.modules["roboat.viz.plots"], raising=False)
    assert main(["run", str(scenario_file), "--out", str(tmp_path / "w"), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "warning: plots skipped" in err and "no display" in err
    assert (tmp_path / "w" / "metrics.json").is_file()


@pytest.mark.parametrize("argv_tail, needle", [
    (["missing.toml"], "does not exist"),
    (["BAD"], "controller.horizon must be an integer in [1, 200] (got 0)"),
    (["SYNTAX"], "line 1"),
    (["CELLS"], "platform.cells"),
])
def test_bad_input_exits_2_without_traceback(argv_tail: list[str], needle: str, tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    files = {"BAD": "[controller]\nhorizon = 0\n", "SYNTAX": "name = \n",
             "CELLS": "[platform]\ncells = [[0, 0], [3, 3]]\n"}
    arg = argv_tail[0]
    if arg in files:
        (tmp_path / f"{arg}.toml").write_text(files[arg])
        arg = str(tmp_path / f"{arg}.toml")
    else:
        arg = str(tmp_path / arg)
    assert main(["run", arg, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("roboat: error: ") and "error" in err and needle in err
    assert "Traceback" not in err
    assert not (tmp_path / "o").exists()


def test_bad_option_values_exit_2(scenario_file: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for opt in (["--duration", "-3"], ["--duration", "x"], ["--seed", "-1"]):
        with pytest.raises(SystemExit) as info:
            main(["run", str(scenario_file), *opt])
        assert info.value.code == 2
    err = capsys.readouterr().err
    assert "error" in err and "Traceback" not in err


def test_out_is_a_file_exits_2(scenario_file: Path, tmp_path: Path,
                               capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["run", str(scenario_file), "--out", str(f)]) == 2
    assert "not a directory" in capsys.readouterr().err


def _break_baseline(monkeypatch: pytest.MonkeyPatch, exc: BaseException) -> None:
    original = BaselineController.step

    def step(self: BaselineController, t: float, y: np.ndarray):  # type: ignore[no-untyped-def]
        if t > 1.0:
            raise exc
        return original(self, t, y)

    monkeypatch.setattr(BaselineController, "step", step)


def test_failed_run_still_saves_and_exits_1(scenario_file: Path, tmp_path: Path,
                                            monkeypatch: pytest.MonkeyPatch,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    _break_baseline(monkeypatch, RuntimeError("thruster exploded"))
    out = tmp_path / "f"
    assert main(["run", str(scenario_file), "--out", str(out), "--no-plots"]) == 1
    err = capsys.readouterr().err
    assert "thruster exploded" in err and "Traceback" not in err
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["completed"] is False and metrics["n_samples"] == 6


def test_interrupted_run_saves_and_exits_130(scenario_file: Path, tmp_path: Path,
                                             monkeypatch: pytest.MonkeyPatch,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    _break_baseline(monkeypatch, KeyboardInterrupt())
    out = tmp_path / "i"
    assert main(["run", str(scenario_file), "--out", str(out), "--no-plots"]) == 130
    assert "interrupted" in capsys.readouterr().err
    assert json.loads((out / "metrics.json").read_text())["completed"] is False


def test_paper_calls_run_paper(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                               capsys: pytest.CaptureFixture[str]) -> None:
    calls: list[dict] = []

    def run_paper(**kwargs: object) -> dict:
        calls.append(kwargs)
        out = Path(str(kwargs["out"]))
        out.mkdir(parents=True, exist_ok=True)
        (out / "summary.md").write_text("| table |")
        return {"configs": {}, "failures": []}

    fake = types.SimpleNamespace(run_paper=run_paper, LEARN_SET=("a", "b"))
    monkeypatch.setitem(sys.modules, "roboat.study.experiments", fake)
    monkeypatch.setattr(roboat.study, "experiments", fake, raising=False)
    out = tmp_path / "paper"
    assert main(["paper", "--reps", "2", "--out", str(out), "--seed", "3", "--quick"]) == 0
    assert calls == [{"reps": 2, "seed": 3, "out": out, "progress": True, "quick": True,
                      "controllers": None, "force": False}]
    assert main(["paper", "--out", str(out), "--learn", "all", "--quiet"]) == 0
    assert calls[-1]["controllers"] == ("a", "b")
    printed = capsys.readouterr().out
    assert str(out) in printed and "| table |" in printed
    assert main(["paper", "--out", str(out), "--quiet"]) == 0
    assert calls[-1]["reps"] == 10 and calls[-1]["seed"] == 0 and calls[-1]["progress"] is False
    with pytest.raises(SystemExit) as info:
        main(["paper", "--reps", "0"])
    assert info.value.code == 2


def test_module_entry_point_subprocess() -> None:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(SRC), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run([sys.executable, "-m", "roboat.cli", "shapes"], capture_output=True,
                          text=True, env=env, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "square4: 4 hulls" in proc.stdout and proc.stderr == ""
