"""Ctrl-C and SIGTERM sent to real `roboat` processes: every command stops within seconds,
keeps its finished work on disk, marks the partial result, and the same command resumes.

Each test starts its own process (loopback only, no network) and always kills it, also on
failure. The exit latency asserted here is generous (a loaded 2-core CI machine); the
measured numbers are in the issue report.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
EXIT_WITHIN = 8.0  # seconds from the signal to the process' exit (measured: 0.1-1.5 s)


@contextmanager
def _roboat(args: list[str], cwd: Path) -> Iterator[subprocess.Popen]:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(SRC), os.environ.get("PYTHONPATH", "")])}
    err = open(cwd / "stderr.txt", "w")
    p = subprocess.Popen([sys.executable, "-m", "roboat.cli", *args], cwd=cwd, env=env,
                         stdout=subprocess.DEVNULL, stderr=err, start_new_session=True)
    try:
        yield p
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
        err.close()


def _wait_for(cond: Callable[[], bool], p: subprocess.Popen, timeout: float = 60.0) -> None:
    t_end = time.monotonic() + timeout
    while not cond():
        assert p.poll() is None, "the command ended before it could be interrupted"
        assert time.monotonic() < t_end, "the command did not get going"
        time.sleep(0.05)


def _stop(p: subprocess.Popen, sig: int) -> tuple[int, float]:
    t0 = time.monotonic()
    p.send_signal(sig)
    try:
        rc = p.wait(timeout=30)
    except subprocess.TimeoutExpired:
        pytest.fail("the command hung after the signal")
    return rc, time.monotonic() - t0


def _runs(out: Path) -> dict[str, int]:
    d = out / "runs"
    return {p.name: p.stat().st_mtime_ns for p in d.iterdir() if not p.name.startswith(".")} \
        if d.is_dir() else {}


@pytest.mark.slow
def test_paper_stops_on_ctrl_c_keeps_runs_and_resumes(tmp_path: Path) -> None:
    from roboat.study.experiments import CONFIGS, paper_config

    cfg = paper_config(quick=True)
    planned = cfg["reps"] * len(cfg["controllers"]) * len(CONFIGS)
    out = tmp_path / "p"
    with _roboat(["paper", "--quick", "--out", str(out)], tmp_path) as p:
        _wait_for(lambda: len(_runs(out)) >= 2, p)
        rc, dt = _stop(p, signal.SIGINT)
    assert rc == 130 and dt < EXIT_WITHIN
    first = _runs(out)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["partial"] and metrics["runs_done"] == len(first) and metrics["runs_planned"] == planned
    assert "PARTIAL" in (out / "summary.md").read_text()
    err = (tmp_path / "stderr.txt").read_text()
    assert "resumes" in err and "Traceback" not in err
    with _roboat(["paper", "--quick", "--out", str(out), "--quiet"], tmp_path) as p:
        assert p.wait(timeout=300) == 0
    after = _runs(out)
    assert len(after) == planned and all(after[k] == v for k, v in first.items())  # not redone
    metrics = json.loads((out / "metrics.json").read_text())
    assert not metrics["partial"] and metrics["runs_resumed"] == len(first)
    assert (out / "figures" / "fig7_boxplot.png").is_file()


@pytest.mark.slow
def test_campaign_stops_on_sigterm_and_resumes(tmp_path: Path) -> None:
    sweep = tmp_path / "s.toml"
    sweep.write_text('[base]\nduration = 25.0\n[axes]\nseed = { range = [0, 8] }\n')
    out = tmp_path / "c"
    with _roboat(["campaign", str(sweep), "--out", str(out), "--workers", "2"], tmp_path) as p:
        _wait_for(lambda: len(_runs(out)) >= 1, p)
        rc, dt = _stop(p, signal.SIGTERM)
    assert rc == 143 and dt < EXIT_WITHIN
    first = _runs(out)
    assert 1 <= len(first) < 8 and "PARTIAL" in (out / "summary.md").read_text()
    assert "terminated (SIGTERM)" in (tmp_path / "stderr.txt").read_text()
    with _roboat(["campaign", str(sweep), "--out", str(out), "--quiet"], tmp_path) as p:
        assert p.wait(timeout=300) == 0
    after = _runs(out)
    assert len(after) == 8 and all(after[k] == v for k, v in first.items())
    assert "PARTIAL" not in (out / "summary.md").read_text()


@pytest.mark.slow
@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_run_saves_the_samples_so_far(tmp_path: Path, sig: int, code: int) -> None:
    sc = tmp_path / "long.toml"
    sc.write_text('name = "long"\nduration = 3000.0\n[path]\nlaps = 30\n')
    out = tmp_path / "r"
    with _roboat(["run", str(sc), "--out", str(out)], tmp_path) as p:
        _wait_for(lambda: "long [" in (tmp_path / "stderr.txt").read_text(), p)
        time.sleep(0.5)
        rc, dt = _stop(p, sig)
    assert rc == code and dt < EXIT_WITHIN
    m = json.loads((out / "metrics.json").read_text())
    assert m["completed"] is False and m["interrupted"] is True and m["n_samples"] > 1
    assert not (out / "path.png").exists()  # no plots of a cut-short run


@pytest.mark.slow
def test_animate_and_bench_stop_promptly(tmp_path: Path) -> None:
    from roboat.study.scenario import simulate

    run = tmp_path / "run"
    simulate({"duration": 60.0}).save(run)
    gif = tmp_path / "a.gif"
    with _roboat(["animate", str(run), "--out", str(gif), "--speedup", "0.5"], tmp_path) as p:
        time.sleep(3.0)  # imports, then rendering (300 frames: ~7 s)
        assert p.poll() is None
        rc, dt = _stop(p, signal.SIGINT)
    assert rc == 130 and dt < EXIT_WITHIN
    assert not gif.exists() and not (tmp_path / "a.part.gif").exists()  # no half-written file
    with _roboat(["bench", "--steps", "100000", "--ipopt-samples", "0"], tmp_path) as p:
        time.sleep(3.0)
        assert p.poll() is None
        rc, dt = _stop(p, signal.SIGINT)
    assert rc == 130 and dt < EXIT_WITHIN


def test_an_error_after_a_recorded_signal_is_the_interruption(monkeypatch: pytest.MonkeyPatch,
                                                              capsys: pytest.CaptureFixture) -> None:
    """A KeyboardInterrupt rewrapped by library code (matplotlib raised ValueError) exits 130."""
    from roboat import cli, interrupts

    def rewrapped(args: object) -> int:
        interrupts.request("SIGINT")
        raise ValueError("Invalid affine transformation matrix")

    monkeypatch.setitem(cli._COMMANDS, "cache", rewrapped)
    assert cli.main(["cache"]) == cli.EXIT_INTERRUPTED
    assert "interrupted" in capsys.readouterr().err

    def plain(args: object) -> int:
        raise ValueError("bad value")

    monkeypatch.setitem(cli._COMMANDS, "cache", plain)
    assert cli.main(["cache"]) == cli.EXIT_USAGE  # no signal: the error is the user's
