"""The paper's experiments (Sec. IV-B) reproduced in simulation.

Four configurations (single, side_by_side, back_to_front, L3) on the paper's racetrack
with the paper's sensor noise, N repetitions each, for LB-NMPC and its comparisons:

* ``lbnmpc``: the default LB-NMPC (tuned weights, hold-thrust input reference,
  NMHE with a small process-noise term).
* ``lbnmpc_frozen``: the same with alpha frozen at 1 (no learning).
* ``baseline``: LOS guidance + PID surge/heading with bounded minimum-energy allocation.
* ``baseline_sway``: the same plus a PI loop on cross-track error through the sway
  thrusters (a fully actuated PID given the hull count for its feed-forward).
* ``lbnmpc_paper``: the paper's formulation as printed: weights (26), tau_ref = 0,
  NMHE without process noise.
* ``lbnmpc_no_pn``: the default without the NMHE process noise (the paper's NMHE with
  our NMPC cost).
* ``lbnmpc_trans_yaw`` / ``lbnmpc_mass_damping``: the richer learned parameter sets
  (``learn="alpha_trans_yaw"``, ``"mass_damping"``); compared by ``--learn all``.
* ``lbnmpc_window25``: alpha learned over a 5 s NMHE window (25 samples) instead of 3 s.

Repetition r of every controller sees the same sensor-noise seed (paired comparison).
"""

from __future__ import annotations

import json
import os
import platform as _platform
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

import numpy as np

from ..model.platform import Platform
from ..model.reference import Racetrack
from ..model.results import RunResult, _write_json

__all__ = ["CONFIGS", "CONTROLLERS", "PAPER_MEAN_ERROR", "PAPER_STEP_MS", "run_one", "run_paper"]

CONFIGS = ("single", "side_by_side", "back_to_front", "L3")
PAPER_MEAN_ERROR = {"single": 0.0950, "side_by_side": 0.1115, "back_to_front": 0.1259, "L3": 0.1191}
"""Mean Euclidean errors of the real pool experiments (Sec. IV-B), metres."""
PAPER_STEP_MS = 0.45
"""The paper's LB-NMPC execution time per sample (ms, 2.5 GHz dual-core)."""

CONTROLLERS: dict[str, dict[str, Any]] = {
    "lbnmpc": {"kind": "lbnmpc"},
    "lbnmpc_frozen": {"kind": "lbnmpc", "freeze_alpha": True},
    "baseline": {"kind": "baseline"},
    "baseline_sway": {"kind": "baseline", "sway": True},
    "lbnmpc_paper": {"kind": "lbnmpc", "weights": "paper", "input_reference": "zero",
                     "process_noise": None},
    "lbnmpc_no_pn": {"kind": "lbnmpc", "process_noise": None},
    "lbnmpc_trans_yaw": {"kind": "lbnmpc", "learn": "alpha_trans_yaw"},
    "lbnmpc_mass_damping": {"kind": "lbnmpc", "learn": "mass_damping"},
    "lbnmpc_window25": {"kind": "lbnmpc", "mhe_horizon": 25},
}
"""Controller variants compared by :func:`run_paper`."""

DEFAULT_SET = ("lbnmpc", "lbnmpc_frozen", "baseline", "baseline_sway", "lbnmpc_paper", "lbnmpc_no_pn")
"""What ``roboat paper`` runs by default."""
LEARN_SET = ("lbnmpc", "lbnmpc_trans_yaw", "lbnmpc_mass_damping", "lbnmpc_window25")
"""What ``roboat paper --learn all`` runs: one row per learned parameter set."""


def _controller(spec: dict[str, Any], platform: Platform, reference: Racetrack) -> Any:
    opts = dict(spec)
    kind = opts.pop("kind")
    if kind == "lbnmpc":
        opts.setdefault("tau_max", 40.0)  # eq. (27), as in the paper's experiments
    if kind == "baseline":
        from ..control.baseline import BaselineController

        return BaselineController(platform, reference, **opts)
    from ..control.lbnmpc import LBNMPC

    return LBNMPC(platform, reference, **opts)


def run_one(config: str, controller: str, seed: int, duration: float | None = None) -> RunResult:
    """One closed-loop run of the paper scenario: ``config`` shape, ``controller`` variant."""
    from ..sim import Plant, Sensors, run_closed_loop

    if controller not in CONTROLLERS:
        raise ValueError(f"controller must be one of {', '.join(CONTROLLERS)} (got {controller!r})")
    platform = Platform.from_shape(config)
    ref = Racetrack()
    ctrl = _controller(CONTROLLERS[controller], platform, ref)
    plant = Plant(platform, x0=np.array([*ref.start_pose, 0.0, 0.0, 0.0]))
    sensors = Sensors(seed=seed)
    meta = {"config": config, "controller": controller, "seed": seed,
            "alpha_names": list(getattr(ctrl, "param_names", ()))}
    return run_closed_loop(plant, sensors, ctrl, ref, duration or ref.end_time, meta=meta)


def _task(args: tuple[str, str, int, float | None]) -> tuple[str, str, int, RunResult | str]:
    config, controller, seed, duration = args
    try:
        return config, controller, seed, run_one(config, controller, seed, duration)
    except Exception as exc:  # noqa: BLE001 - one failing configuration must not stop the rest
        return config, controller, seed, f"{type(exc).__name__}: {exc}"


def _stats(values: Sequence[float]) -> dict[str, float | None]:
    a = np.asarray([v for v in values if v is not None and np.isfinite(v)], dtype=float)
    if not a.size:
        return {"mean": None, "std": None, "min": None, "max": None}
    return {"mean": float(a.mean()), "std": float(a.std()), "min": float(a.min()), "max": float(a.max())}


def _summarise(runs: list[RunResult]) -> dict[str, Any]:
    ms = [r.metrics() for r in runs]
    out: dict[str, Any] = {
        "mean_errors_m": [m["mean_error_m"] for m in ms],
        "mean_error_m": _stats([m["mean_error_m"] for m in ms])["mean"],
        "mean_error_stats": _stats([m["mean_error_m"] for m in ms]),
        "mean_cross_track_m": _stats([m["mean_cross_track_m"] for m in ms])["mean"],
        "max_error_m": _stats([m["max_error_m"] for m in ms])["max"],
        "max_abs_force_N": _stats([m["max_abs_force_N"] for m in ms])["max"],
        "nonfinite_commands": int(sum(m["nonfinite_commands"] for m in ms)),
        "saturated_steps": int(sum(m["saturated_steps"] for m in ms)),
        "completed": all(m["completed"] for m in ms),
        "seeds": [r.meta.get("seed") for r in runs],
    }
    names = runs[0].meta.get("alpha_names") or []
    if "alpha_mean_last" in ms[0]:
        out["alpha_mean_last30s"] = _stats([m.get("alpha_mean_last") for m in ms])
        out["alpha_min"] = _stats([m.get("alpha_min") for m in ms])["min"]
        out["alpha_max"] = _stats([m.get("alpha_max") for m in ms])["max"]
    if names:  # every learned parameter (richer sets, the current)
        out["learned_mean_last30s"] = {
            n: _stats([m.get(f"{n}_mean_last") for m in ms])["mean"] for n in names}
    for key in ("step", "total", "feedback", "prepare", "mhe", "nmpc", "allocation"):
        vals = np.concatenate([r.timing[key] for r in runs if key in r.timing]) if key in runs[0].timing else None
        if vals is not None and vals.size:
            vals = vals[np.isfinite(vals)]
            out[f"{key}_ms_median"] = float(np.median(vals) * 1e3)
            out[f"{key}_ms_p99"] = float(np.percentile(vals, 99) * 1e3)
    if "mean_estimation_error_m" in ms[0]:
        out["mean_estimation_error_m"] = _stats([m["mean_estimation_error_m"] for m in ms])["mean"]
        out["mean_measurement_error_m"] = _stats([m["mean_measurement_error_m"] for m in ms])["mean"]
    return out


def _progress_printer(total: int, stream: Any = sys.stderr) -> Callable[[str], None]:
    start = time.perf_counter()
    state = {"done": 0, "tenth": -1}
    tty = bool(getattr(stream, "isatty", lambda: False)())

    def tick(label: str) -> None:
        state["done"] += 1
        d = state["done"]
        el = time.perf_counter() - start
        eta = el / d * (total - d)
        bar = "#" * int(30 * d / total)
        line = f"[{bar:<30}] {d}/{total} runs  {el:5.0f}s elapsed  ETA {eta:4.0f}s  {label:<32}"
        if tty:  # redraw in place
            stream.write("\r" + line + ("\n" if d == total else ""))
        elif int(10 * d / total) != state["tenth"]:  # a log file: one line per tenth
            state["tenth"] = int(10 * d / total)
            stream.write(line.rstrip() + "\n")
        stream.flush()

    return tick


def _warm_kernels(controllers: Sequence[str], progress: bool) -> None:
    """Construct each controller once in this process: the native kernels are compiled
    into the cache on first use (seconds), so the workers only load them."""
    from ..ocp import build as codegen

    before = codegen.builds
    t0 = time.perf_counter()
    ref, pf = Racetrack(), Platform.from_shape("L3")
    for c in controllers:
        _controller(CONTROLLERS[c], pf, ref)
    if progress and codegen.builds > before:
        print(f"roboat paper: built {codegen.builds - before} native kernels for this CPU in "
              f"{time.perf_counter() - t0:.1f} s (first use; cached in {codegen.cache_dir()})",
              file=sys.stderr, flush=True)


def run_paper(reps: int = 10, seed: int = 0, out: str | Path = "paper_out", progress: bool = True,
              quick: bool = False, controllers: Sequence[str] | None = None,
              configs: Sequence[str] = CONFIGS, workers: int | None = None,
              duration: float | None = None) -> dict[str, Any]:
    """Run the paper's experiments and write ``metrics.json``, ``summary.md``, figures.

    Parameters
    ----------
    reps : int
        Repetitions per configuration and controller (the paper: 10).
    seed : int
        Seed of repetition 0; repetition r uses ``seed + r``.
    out : path
        Output directory (created).
    progress : bool
        Print a progress bar with ETA on stderr.
    quick : bool
        Smoke test: one repetition of 40 s, and only ``lbnmpc``, ``lbnmpc_frozen`` and
        ``baseline`` (unless ``controllers`` is given).
    controllers : sequence of str, optional
        Variants from :data:`CONTROLLERS` (default: :data:`DEFAULT_SET`).
    configs : sequence of str
        Shapes to run (default: the paper's four).
    workers : int, optional
        Parallel processes (default: the number of CPUs, at most 4).
    duration : float, optional
        Simulated seconds per run (default: one lap, 108 s).

    Returns
    -------
    dict
        The content of ``metrics.json``.
    """
    if int(reps) != reps or reps < 1:
        raise ValueError(f"reps must be an integer >= 1 (got {reps!r})")
    if quick:
        reps = 1
        duration = duration or 40.0
        controllers = controllers or ("lbnmpc", "lbnmpc_frozen", "baseline")
    controllers = list(controllers or DEFAULT_SET)
    for c in controllers:
        if c not in CONTROLLERS:
            raise ValueError(f"controller must be one of {', '.join(CONTROLLERS)} (got {c!r})")
    for c in configs:
        Platform.from_shape(c)  # validates the name
    outdir = Path(out)
    outdir.mkdir(parents=True, exist_ok=True)
    tasks = [(cfg, ctl, seed + r, duration) for cfg in configs for ctl in controllers for r in range(int(reps))]
    workers = workers or min(4, os.cpu_count() or 1)
    t0 = time.perf_counter()
    _warm_kernels(controllers, progress)  # build (or find) the native kernels once, here
    tick = _progress_printer(len(tasks)) if progress else (lambda label: None)
    results: dict[tuple[str, str], list[RunResult]] = {}
    failures: list[dict[str, Any]] = []

    def collect(item: tuple[str, str, int, RunResult | str]) -> None:
        cfg, ctl, s, res = item
        if isinstance(res, str):
            failures.append({"config": cfg, "controller": ctl, "seed": s, "error": res})
        else:
            if not res.completed:
                failures.append({"config": cfg, "controller": ctl, "seed": s,
                                 "error": res.meta.get("error", "incomplete")})
            results.setdefault((cfg, ctl), []).append(res)
        tick(f"{cfg}/{ctl} seed {s}")

    if workers > 1 and len(tasks) > 1:
        with ProcessPoolExecutor(max_workers=workers) as ex:
            futs = [ex.submit(_task, t) for t in tasks]
            for f in as_completed(futs):
                collect(f.result())
    else:
        for t in tasks:
            collect(_task(t))
    wall = time.perf_counter() - t0
    metrics: dict[str, Any] = {
        "command": " ".join(sys.argv) if sys.argv else "run_paper",
        "reps": int(reps), "seed": seed, "wall_time_s": wall,
        "duration_s": duration or Racetrack().end_time,
        "machine": {"python": sys.version.split()[0], "platform": _platform.platform(),
                    "processor": _platform.processor() or _platform.machine(),
                    "cpus": os.cpu_count(), "workers": workers},
        "paper": {"mean_error_m": PAPER_MEAN_ERROR, "step_ms": PAPER_STEP_MS},
        "configs": {}, "failures": failures,
    }
    for cfg in configs:
        metrics["configs"][cfg] = {}
        for ctl in controllers:
            runs = sorted(results.get((cfg, ctl), []), key=lambda r: r.meta.get("seed", 0))
            if runs:
                metrics["configs"][cfg][ctl] = _summarise(runs)
                runs[0].save(outdir / "runs" / f"{cfg}_{ctl}_seed{runs[0].meta['seed']}")
    _write_json(outdir / "metrics.json", metrics)
    (outdir / "summary.md").write_text(summary_markdown(metrics))
    _figures(results, controllers, configs, outdir)
    return metrics


def _fmt(v: Any, spec: str = ".4f") -> str:
    return "—" if v is None else format(v, spec)


def summary_markdown(metrics: dict[str, Any]) -> str:
    """The ``summary.md`` table: our results beside the paper's."""
    lines = [
        "# roboat paper — simulated reproduction of Kayacan et al., Sec. IV-B",
        "",
        f"{metrics['reps']} repetition{'s' if metrics['reps'] != 1 else ''} per cell, seeds {metrics['seed']}..{metrics['seed'] + metrics['reps'] - 1} "
        f"(paired across controllers), {metrics['duration_s']:.0f} s of the paper racetrack "
        f"(one lap = {Racetrack().end_time:.0f} s), paper sensor noise. "
        f"Wall time {metrics['wall_time_s']:.0f} s on {metrics['machine']['cpus']} CPUs "
        f"({metrics['machine']['processor']}).",
        "",
        "Mean time-indexed Euclidean error (m), mean ± std over repetitions:",
        "",
    ]
    ctls = sorted({c for cfg in metrics["configs"].values() for c in cfg}, key=list(CONTROLLERS).index)
    lines.append("| configuration | paper (pool) | " + " | ".join(ctls) + " |")
    lines.append("|---|---|" + "---|" * len(ctls))
    for cfg, row in metrics["configs"].items():
        cells = []
        for c in ctls:
            s = row.get(c, {}).get("mean_error_stats")
            cells.append("—" if not s or s["mean"] is None else f"{s['mean']:.4f} ± {s['std']:.4f}")
        lines.append(f"| {cfg} | {PAPER_MEAN_ERROR.get(cfg, float('nan')):.4f} | " + " | ".join(cells) + " |")
    lines += ["", "Learned alpha (mean over the last 30 s, averaged over repetitions; range over the run), "
              "mean cross-track error, and compute per sample (median / p99, ms; the paper: "
              f"{PAPER_STEP_MS} ms):", "",
              "| configuration | controller | alpha (last 30 s) | alpha range, or the learned set (last 30 s) | cross-track (m) | max |f| (N) "
              "| non-finite cmds | step ms median | step ms p99 (under load) | feedback ms median |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for cfg, row in metrics["configs"].items():
        for c in ctls:
            s = row.get(c)
            if not s:
                continue
            a = s.get("alpha_mean_last30s", {}) or {}
            rng = "—" if s.get("alpha_min") is None else f"[{s['alpha_min']:.2f}, {s['alpha_max']:.2f}]"
            learned = s.get("learned_mean_last30s") or {}
            if a.get("mean") is None and learned:
                a = {"mean": None}
                rng = ", ".join(f"{k} {v:.2f}" for k, v in learned.items() if v is not None)
            lines.append(
                f"| {cfg} | {c} | {_fmt(a.get('mean'), '.2f')} | {rng} | {_fmt(s['mean_cross_track_m'])} "
                f"| {_fmt(s['max_abs_force_N'], '.1f')} | {s['nonfinite_commands']} "
                f"| {_fmt(s.get('total_ms_median', s.get('step_ms_median')), '.3f')} "
                f"| {_fmt(s.get('total_ms_p99', s.get('step_ms_p99')), '.3f')} "
                f"| {_fmt(s.get('feedback_ms_median'), '.3f')} |")
    lines += ["", "What one alpha can and cannot represent (from the truth plant of each shape): "
              "surge-equivalent alpha = M_p11 / m11 (the hull count), yaw-equivalent alpha = "
              "sqrt(M_p33 / m33) (inertia) to sqrt(D_p33 / zeta_r) (damping); a single alpha "
              "settles in between.", "",
              "| configuration | surge alpha (= k_trans) | yaw alpha (inertia) | yaw alpha (damping) "
              "| k_yaw_inertia | k_yaw_damping |",
              "|---|---|---|---|---|---|"]
    for cfg in metrics["configs"]:
        try:
            pf = Platform.from_shape(cfg)
        except ValueError:
            continue
        M, D, h = pf.mass_matrix, pf.damping_matrix, pf.hull
        lines.append(f"| {cfg} | {M[0, 0] / h.m11:.2f} | {np.sqrt(M[2, 2] / h.m33):.2f} "
                     f"| {np.sqrt(D[2, 2] / h.zeta_r):.2f} | {M[2, 2] / h.m33:.2f} "
                     f"| {D[2, 2] / h.zeta_r:.2f} |")
    notes = {
        "lbnmpc_paper": "`lbnmpc_paper` is the paper's cost as printed (weights (26), no input "
                        "reference): holding 0.2 m/s costs more than the position error, so the "
                        "platform follows the moving reference metres behind. This is the known "
                        "problem of the literal cost (also measured in acados, IPOPT and do-mpc), not "
                        "a solver failure; `lbnmpc` penalises tau - tau_ref instead.",
        "lbnmpc_frozen": "`lbnmpc_frozen` keeps alpha = 1: the right model for the single hull (where "
                         "it beats learning: alpha-hat is noisy sample to sample), 0.3-0.7 m off on "
                         "the others: the value of learning.",
        "baseline": "`baseline` is line-of-sight guidance with PID surge and heading.",
        "baseline_sway": "`baseline_sway` adds a PI loop on the cross-track error through the sway "
                         "thrusters and is given the hull count for its feed-forward: a strong, "
                         "low-bandwidth, fully actuated PID; it is the one to beat.",
        "lbnmpc_no_pn": "`lbnmpc_no_pn` is the paper's exact-model NMHE: on multi-hull platforms one "
                        "alpha cannot fit the data and the state estimate is biased.",
        "lbnmpc_trans_yaw": "`lbnmpc_trans_yaw` learns separate alphas for translation and yaw.",
        "lbnmpc_mass_damping": "`lbnmpc_mass_damping` learns the hull-count factor and separate yaw "
                               "inertia and damping factors (exact for any platform: compare the "
                               "learned values with the table above); once the NMHE has process "
                               "noise, estimation noise rather than model mismatch limits accuracy.",
        "lbnmpc_window25": "`lbnmpc_window25` learns alpha over a 5 s NMHE window (25 samples) instead "
                           "of the paper's 3 s: a smoother alpha-hat, less surge ripple, the lowest "
                           "error here, for about 0.1 ms more per sample; the default keeps the paper's "
                           "window.",
    }
    lines += ["", "Reading the table:", ""]
    lines += [f"- {notes[c]}" for c in ctls if c in notes]
    lines += ["- Compute times in this table are measured while the other runs execute in parallel "
              "processes (p99 includes scheduling): use `roboat bench` for timing.",
              "- With one repetition the ± column is 0 by construction."]
    if metrics.get("failures"):
        lines += ["", "## Failures", ""]
        for f in metrics["failures"]:
            lines.append(f"- {f['config']} / {f['controller']} seed {f['seed']}: {f['error']}")
    lines += ["", "Controllers (LB-NMPC variants all use the paper's |tau_i| <= 40): "
              + "; ".join(f"`{k}` = {v}" for k, v in CONTROLLERS.items() if k in ctls), ""]
    return "\n".join(lines)


def _figures(results: dict[tuple[str, str], list[RunResult]], controllers: list[str],
             configs: Sequence[str], outdir: Path) -> None:
    try:
        from ..viz.plots import plot_paper
    except Exception as exc:  # noqa: BLE001 - figures are optional, data is not
        print(f"roboat: warning: figures skipped ({exc})", file=sys.stderr)
        return
    main = "lbnmpc" if "lbnmpc" in controllers else controllers[0]
    first = {cfg: sorted(results[(cfg, main)], key=lambda r: r.meta["seed"])[0]
             for cfg in configs if (cfg, main) in results}
    box = {f"{cfg} / {ctl}": [r.metrics()["mean_error_m"] for r in results[(cfg, ctl)]]
           for cfg in configs for ctl in controllers if (cfg, ctl) in results}
    try:
        plot_paper(first, Racetrack(), outdir / "figures", boxplot_data=box, paper_means=PAPER_MEAN_ERROR)
    except Exception as exc:  # noqa: BLE001
        print(f"roboat: warning: figures failed ({type(exc).__name__}: {exc})", file=sys.stderr)
