"""Tests for roboat.viz.plots: every figure is written as a valid PNG and nothing stays open."""

from __future__ import annotations

from pathlib import Path

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg", force=False)
import matplotlib.pyplot as plt  # noqa: E402

from roboat.viz.plots import PAPER_MEANS, plot_paper, plot_run  # noqa: E402
from roboat.model.reference import Racetrack  # noqa: E402
from roboat.model.results import RunResult  # noqa: E402

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
RUN_FILES = ["path.png", "error.png"]
EST_FILES = ["alpha.png", "heading.png", "velocity.png", "tau.png"]


def _synthetic(reference: Racetrack, K: int = 300, estimates: bool = True,
               cells: list[list[int]] | None = None, seed: int = 0) -> RunResult:
    """A hand-built run: the reference plus noise, optional estimates and alpha."""
    rng = np.random.default_rng(seed)
    dt = 0.2
    t = np.arange(K) * dt
    x_ref = reference.states(t)
    x = x_ref + rng.normal(0.0, [0.05, 0.05, 0.02, 0.01, 0.005, 0.005], (K, 6))
    y = np.column_stack([x[:, 0], x[:, 1], np.angle(np.exp(1j * x[:, 2])), x[:, 5]])
    y = y + rng.normal(0.0, 0.02, y.shape)
    y[rng.random(K) < 0.1] = np.nan  # dropped measurements
    n_f = 4 * len(cells or [[0, 0]])
    tau = np.clip(rng.normal([15.0, 0.0, 0.0], 5.0, (K, 3)), -40, 40)
    if estimates:
        x_hat = x + rng.normal(0.0, 0.01, (K, 6))
        alpha = (1.0 + 1.5 * (1 - np.exp(-t / 5.0)) + rng.normal(0, 0.1, K))[:, None]
        meta_extra = {"alpha_names": ["alpha"], "controller": "lbnmpc"}
    else:
        x_hat = np.full((K, 6), np.nan)
        alpha = np.full((K, 0), np.nan)
        meta_extra = {"controller": "nmpc"}
    forces = rng.normal(0.0, 5.0, (K, n_f))
    return RunResult(
        t=t, x=x, x_ref=x_ref, y=y, x_hat=x_hat, alpha=alpha, tau=tau, tau_applied=tau.copy(),
        forces=forces, forces_applied=forces.copy(), saturated=np.zeros(K, dtype=bool),
        cross_track=reference.cross_track(x[:, 0], x[:, 1]),
        timing={"step": np.full(K, 3e-3)},
        meta={"cells": cells or [[0, 0]], "completed": True, **meta_extra},
    )


def _assert_pngs(paths: list[Path], expected: list[str], out: Path) -> None:
    assert sorted(p.name for p in paths) == sorted(expected)
    for p in paths:
        assert p.parent == out
        assert p.is_file() and p.stat().st_size > 0
        with open(p, "rb") as fh:
            assert fh.read(8) == PNG_MAGIC, p


@pytest.fixture(scope="module")
def reference() -> Racetrack:
    return Racetrack()


@pytest.fixture(autouse=True)
def _no_open_figures():
    plt.close("all")
    yield
    assert plt.get_fignums() == []


def test_plot_run_with_estimates(reference: Racetrack, tmp_path: Path) -> None:
    res = _synthetic(reference, cells=[[0, 0], [1, 0], [0, 1]])
    paths = plot_run(res, reference, tmp_path, prefix="L3_")
    _assert_pngs(paths, [f"L3_{n}" for n in RUN_FILES + EST_FILES], tmp_path)
    assert plt.get_fignums() == []


def test_plot_run_without_estimates(reference: Racetrack, tmp_path: Path) -> None:
    res = _synthetic(reference, estimates=False)
    paths = plot_run(res, reference, tmp_path / "sub")  # creates the directory
    _assert_pngs(paths, RUN_FILES, tmp_path / "sub")


def test_plot_run_without_cells_or_alpha(reference: Racetrack, tmp_path: Path) -> None:
    res = _synthetic(reference)
    res.meta.pop("cells")
    res.alpha = np.full((res.n_samples, 1), np.nan)  # estimates but nothing learned
    paths = plot_run(res, reference, tmp_path)
    _assert_pngs(paths, RUN_FILES + ["heading.png", "velocity.png", "tau.png"], tmp_path)


def test_plot_run_empty_result(reference: Racetrack, tmp_path: Path) -> None:
    res = _synthetic(reference, K=300)
    for name in ("t", "x", "x_ref", "y", "x_hat", "alpha", "tau", "tau_applied", "forces",
                 "forces_applied", "saturated", "cross_track"):
        setattr(res, name, getattr(res, name)[:0])
    _assert_pngs(plot_run(res, reference, tmp_path), RUN_FILES, tmp_path)


def test_plot_paper_all_figures(reference: Racetrack, tmp_path: Path) -> None:
    shapes = {"single": [[0, 0]], "side_by_side": [[0, 0], [0, 1]],
              "back_to_front": [[0, 0], [1, 0]], "L3": [[0, 0], [1, 0], [0, 1]]}
    results = {k: _synthetic(reference, K=200, cells=c, seed=i)
               for i, (k, c) in enumerate(shapes.items())}
    rng = np.random.default_rng(1)
    box = {f"{k} / {c}": list(0.1 + 0.01 * rng.standard_normal(5))
           for c in ("lbnmpc", "nmpc") for k in shapes}
    box["single / nmpc"].append(float("nan"))  # ignored, not fatal
    paths = plot_paper(results, reference, tmp_path, boxplot_data=box, paper_means=PAPER_MEANS)
    _assert_pngs(paths, ["fig5a_paths.png", "fig5b_errors.png", "fig5c_alpha.png",
                         "fig6_L3.png", "fig7_boxplot.png"], tmp_path)


def test_plot_paper_optional_figures_skipped(reference: Racetrack, tmp_path: Path) -> None:
    results = {"single": _synthetic(reference, K=150, estimates=False),
               "side_by_side": _synthetic(reference, K=150, estimates=False,
                                          cells=[[0, 0], [0, 1]]),
               "L3": _synthetic(reference, K=150, estimates=False,
                                cells=[[0, 0], [1, 0], [0, 1]])}
    paths = plot_paper(results, reference, tmp_path)
    _assert_pngs(paths, ["fig5a_paths.png", "fig5b_errors.png"], tmp_path)
    assert plot_paper({}, reference, tmp_path / "none") == []


def test_repeated_plotting_keeps_no_figures(reference: Racetrack, tmp_path: Path) -> None:
    res = _synthetic(reference, K=100, estimates=False)
    for _ in range(2):
        plot_run(res, reference, tmp_path)
        assert plt.get_fignums() == []
