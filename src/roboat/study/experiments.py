"""The paper's experiments (Sec. IV-B) reproduced in simulation.

Four configurations (single, side_by_side, back_to_front, L3) on the paper's racetrack
with the paper's sensor noise, N repetitions each, for LB-NMPC and its comparisons:

* ``lbnmpc``: the default LB-NMPC (learns the input gains and the yaw damping ratio,
  exact for any platform of identical hulls, and the water current; NMHE with a
  carried-forward arrival cost; ``default`` weights, hold-thrust input reference).
* ``oracle``: the same controller and estimator settings with the model parameters frozen
  at the truth plant's values (:func:`roboat.control.lbnmpc.oracle_parameters`) and the
  current known (zero here): the floor every learned variant is judged against.
* ``lbnmpc_ekf``: the default with an extended Kalman filter (parameters as augmented
  states, the same noise model) in place of the NMHE: the classical peer.
* ``lbnmpc_frozen``: the default with the parameters frozen at a single hull (no learning).
* ``baseline``: LOS guidance + PID surge/heading with bounded minimum-energy allocation.
* ``baseline_sway``: the same plus a PI loop on cross-track error through the sway
  thrusters (a fully actuated PID given the hull count for its feed-forward).
* ``lbnmpc_paper``: the paper's formulation as printed (the ``paper`` preset): one alpha,
  weights (26), tau_ref = 0, NMHE without process noise and with the fixed arrival cost.
* ``lbnmpc_legacy``: the earlier default (the ``legacy`` preset: one alpha,
  ``tuned`` weights, process noise 0.02 on the velocities, fixed arrival cost).
* ``lbnmpc_no_pn``: the default without the NMHE process noise.
* ``lbnmpc_no_current``: the default without the current estimate (not offset-free in a
  current; what estimating the current costs in still water).
* ``lbnmpc_alpha`` / ``lbnmpc_trans_yaw`` / ``lbnmpc_mass_damping``: the other learned
  parameter sets with the default estimator; compared by ``--learn all``.
* ``lbnmpc_window25``: the default over a 5 s NMHE window (25 samples) instead of 2 s.

Repetition r of every controller sees the same sensor-noise seed (paired comparison).
"""

from __future__ import annotations

import json
import os
import platform as _platform
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..model.platform import Platform
from ..model.reference import Racetrack
from ..model.results import RunResult, _write_json
from .store import Interrupted, RunStore, claim_output, execute, progress_printer, stored_rows

__all__ = ["CONFIGS", "CONTROLLERS", "PAPER_MEAN_ERROR", "PAPER_STEP_MS", "DEFAULT_SET", "LEARN_SET",
           "ORACLE", "oracle_ratios", "learned",
           "run_one", "run_paper", "run_id", "paper_config", "summary_markdown"]

CONFIGS = ("single", "side_by_side", "back_to_front", "L3")
PAPER_MEAN_ERROR = {"single": 0.0950, "side_by_side": 0.1115, "back_to_front": 0.1259, "L3": 0.1191}
"""Mean Euclidean errors of the real pool experiments (Sec. IV-B), metres."""
PAPER_STEP_MS = 0.45
"""The paper's LB-NMPC execution time per sample (ms, 2.5 GHz dual-core)."""

CONTROLLERS: dict[str, dict[str, Any]] = {
    "lbnmpc": {"kind": "lbnmpc"},
    "oracle": {"kind": "lbnmpc", "oracle": True},
    "lbnmpc_ekf": {"kind": "lbnmpc", "estimator": "ekf"},
    "lbnmpc_frozen": {"kind": "lbnmpc", "freeze_alpha": True},
    "baseline": {"kind": "baseline"},
    "baseline_sway": {"kind": "baseline", "sway": True},
    "lbnmpc_paper": {"kind": "lbnmpc", "preset": "paper"},
    "lbnmpc_legacy": {"kind": "lbnmpc", "preset": "legacy"},
    "lbnmpc_no_pn": {"kind": "lbnmpc", "process_noise": None},
    "lbnmpc_no_current": {"kind": "lbnmpc", "estimate_current": False},
    "lbnmpc_alpha": {"kind": "lbnmpc", "learn": "alpha"},
    "lbnmpc_trans_yaw": {"kind": "lbnmpc", "learn": "alpha_trans_yaw"},
    "lbnmpc_mass_damping": {"kind": "lbnmpc", "learn": "mass_damping"},
    "lbnmpc_window25": {"kind": "lbnmpc", "mhe_horizon": 25},
}
"""Controller variants compared by :func:`run_paper`."""

DEFAULT_SET = ("lbnmpc", "oracle", "lbnmpc_ekf", "lbnmpc_frozen", "baseline", "baseline_sway",
               "lbnmpc_paper", "lbnmpc_legacy")
"""What ``roboat paper`` runs by default."""
LEARN_SET = ("lbnmpc", "oracle", "lbnmpc_alpha", "lbnmpc_trans_yaw", "lbnmpc_mass_damping",
             "lbnmpc_window25")
"""What ``roboat paper --learn all`` runs: one row per learned parameter set."""
ORACLE = "oracle"
"""The column every learned variant's error is divided by in ``summary.md``."""


def _controller(spec: dict[str, Any], platform: Platform, reference: Racetrack) -> Any:
    opts = dict(spec)
    kind = opts.pop("kind")
    if kind == "lbnmpc":
        opts.setdefault("tau_max", 40.0)  # eq. (27), as in the paper's experiments
    if kind == "baseline":
        from ..control.baseline import BaselineController

        return BaselineController(platform, reference, **opts)
    from ..control.lbnmpc import DEFAULT_LEARN, LBNMPC, oracle_parameters

    if opts.pop("oracle", False):  # the truth plant's parameters, frozen; no current here
        opts["freeze_alpha"] = True
        opts["alpha0"] = oracle_parameters(platform, opts.get("learn", DEFAULT_LEARN))
    preset = opts.pop("preset", None)
    if preset is not None:
        return LBNMPC.preset(preset, platform, reference, **opts)
    return LBNMPC(platform, reference, **opts)


def learned(spec: dict[str, Any]) -> bool:
    """Whether a variant learns (an LB-NMPC that is neither frozen nor the oracle)."""
    return spec.get("kind") == "lbnmpc" and not spec.get("oracle") and not spec.get("freeze_alpha")


def oracle_ratios(metrics: dict[str, Any]) -> dict[str, dict[str, float]]:
    """Each learned variant's mean error over the oracle's, per configuration: the ratio of
    the means over the same (paired) seeds."""
    out: dict[str, dict[str, float]] = {}
    for cfg, row in metrics["configs"].items():
        orc = row.get(ORACLE)
        if not orc:
            continue
        om = dict(zip(orc["seeds"], orc["mean_errors_m"]))
        for c, summ in row.items():
            if c == ORACLE or c not in CONTROLLERS or not learned(CONTROLLERS[c]):
                continue
            pairs = [(e, om[s]) for s, e in zip(summ["seeds"], summ["mean_errors_m"])
                     if s in om and e is not None and om[s] is not None]
            if pairs:
                out.setdefault(c, {})[cfg] = float(np.mean([a for a, _ in pairs]) / np.mean([b for _, b in pairs]))
    return out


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


def run_id(config: str, controller: str, seed: int) -> str:
    """The name of one paper run under ``DIR/runs/``."""
    return f"{config}_{controller}_seed{seed}"


def _series(res: RunResult) -> dict[str, np.ndarray]:
    """What the summary and the figures over all repetitions need of a run."""
    out = {"t": res.t, "error": res.error, "alpha": res.alpha}
    out.update({f"timing_{k}": np.asarray(v, dtype=float) for k, v in res.timing.items()})
    return out


def _task(args: tuple[str, str, int, float | None, str, bool]) -> dict[str, Any]:
    """Worker: one run, stored atomically under ``out/runs/`` (the full time series when
    ``full``, else metrics and compact series); returns its row."""
    config, controller, seed, duration, out, full = args
    rid = run_id(config, controller, seed)
    row: dict[str, Any] = {"run_id": rid, "config": config, "controller": controller, "seed": seed}
    t0 = time.perf_counter()
    try:
        res = run_one(config, controller, seed, duration)
    except Exception as exc:  # noqa: BLE001 - one failing configuration must not stop the rest
        row.update(status="failed", error=f"{type(exc).__name__}: {exc}")
        return RunStore(out).write(rid, row)
    if res.meta.get("interrupted"):  # not stored: done again on resume
        raise KeyboardInterrupt(res.meta.get("error", "interrupted"))
    m = res.metrics()
    row.update({k: v for k, v in m.items() if isinstance(v, (int, float, str, bool)) or v is None})
    row["alpha_names"] = list(res.meta.get("alpha_names") or [])
    row["wall_s"] = time.perf_counter() - t0
    row["status"] = "ok" if res.completed else "failed"
    if not res.completed:
        row["error"] = res.meta.get("error") or "the run ended early"
    return RunStore(out).write(rid, row, result=res, series=_series(res), full=full)


def _stats(values: Sequence[float]) -> dict[str, float | None]:
    """Mean, sample standard deviation (ddof 1; None for one value), min and max."""
    a = np.asarray([v for v in values if v is not None and np.isfinite(v)], dtype=float)
    if not a.size:
        return {"mean": None, "std": None, "min": None, "max": None, "n": 0}
    return {"mean": float(a.mean()), "std": float(a.std(ddof=1)) if a.size > 1 else None,
            "min": float(a.min()), "max": float(a.max()), "n": int(a.size)}


def _summarise(rows: list[dict[str, Any]], series: list[dict[str, np.ndarray]]) -> dict[str, Any]:
    """One table cell: the finished runs (``rows``, each run's metrics) of a configuration
    and controller, and their stored series (pooled compute times)."""
    ms = rows
    out: dict[str, Any] = {
        "n_runs": len(ms),
        "mean_errors_m": [m["mean_error_m"] for m in ms],
        "mean_error_m": _stats([m["mean_error_m"] for m in ms])["mean"],
        "mean_error_stats": _stats([m["mean_error_m"] for m in ms]),
        "mean_cross_track_m": _stats([m["mean_cross_track_m"] for m in ms])["mean"],
        "max_error_m": _stats([m["max_error_m"] for m in ms])["max"],
        "max_abs_force_N": _stats([m["max_abs_force_N"] for m in ms])["max"],
        "nonfinite_commands": int(sum(m["nonfinite_commands"] for m in ms)),
        "saturated_steps": int(sum(m["saturated_steps"] for m in ms)),
        "completed": all(m["completed"] for m in ms),
        "seeds": [m.get("seed") for m in ms],
    }
    names = ms[0].get("alpha_names") or []
    if "alpha_mean_last" in ms[0]:
        out["alpha_mean_last30s"] = _stats([m.get("alpha_mean_last") for m in ms])
        out["alpha_min"] = _stats([m.get("alpha_min") for m in ms])["min"]
        out["alpha_max"] = _stats([m.get("alpha_max") for m in ms])["max"]
    if names:  # every learned parameter (richer sets, the current)
        out["learned_mean_last30s"] = {
            n: _stats([m.get(f"{n}_mean_last") for m in ms])["mean"] for n in names}
    for key in ("step", "total", "feedback", "prepare", "mhe", "nmpc", "allocation"):
        arrays = [s[f"timing_{key}"] for s in series if f"timing_{key}" in s]
        vals = np.concatenate(arrays) if arrays else np.zeros(0)
        vals = vals[np.isfinite(vals)]
        if vals.size:
            out[f"{key}_ms_median"] = float(np.median(vals) * 1e3)
            out[f"{key}_ms_p99"] = float(np.percentile(vals, 99) * 1e3)
    if "mean_estimation_error_m" in ms[0]:
        out["mean_estimation_error_m"] = _stats([m.get("mean_estimation_error_m") for m in ms])["mean"]
        out["mean_measurement_error_m"] = _stats([m.get("mean_measurement_error_m") for m in ms])["mean"]
    return out


_progress_printer = progress_printer  # the old private name, for callers of this module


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


def paper_config(reps: int = 10, seed: int = 0, quick: bool = False,
                 controllers: Sequence[str] | None = None, configs: Sequence[str] = CONFIGS,
                 duration: float | None = None) -> dict[str, Any]:
    """The effective settings of :func:`run_paper` (what a resumed folder must match)."""
    if isinstance(reps, bool) or int(reps) != reps or reps < 1:
        raise ValueError(f"reps must be an integer >= 1 (got {reps!r})")
    if quick:
        reps = 1
        duration = duration or 40.0
        controllers = controllers or ("lbnmpc", "oracle", "lbnmpc_frozen", "baseline")
    controllers = list(controllers or DEFAULT_SET)
    for c in controllers:
        if c not in CONTROLLERS:
            raise ValueError(f"controller must be one of {', '.join(CONTROLLERS)} (got {c!r})")
    for c in configs:
        Platform.from_shape(c)  # validates the name
    if duration is not None and not (np.isfinite(duration) and 0 < duration <= 86400):
        raise ValueError(f"duration must be in (0, 86400] s (got {duration!r})")
    return {"reps": int(reps), "seed": int(seed), "controllers": controllers,
            "configs": list(configs), "duration": duration}


def run_paper(reps: int = 10, seed: int = 0, out: str | Path = "paper_out", progress: bool = True,
              quick: bool = False, controllers: Sequence[str] | None = None,
              configs: Sequence[str] = CONFIGS, workers: int | None = None,
              duration: float | None = None, force: bool = False) -> dict[str, Any]:
    """Run the paper's experiments and write ``metrics.json``, ``summary.md``, figures.

    Every finished run is stored at once under ``out/runs/<config>_<controller>_seed<s>/``
    (:mod:`roboat.study.store`, the mechanism ``roboat campaign`` uses): metrics, meta
    and compact series (error, learned parameters, compute times) for every run, and the
    full time series for the first repetition of each cell. The same call on the same
    folder resumes where an earlier one stopped; a folder of other results is refused
    (``force`` replaces it).

    Parameters
    ----------
    reps : int
        Repetitions per configuration and controller (the paper: 10).
    seed : int
        Seed of repetition 0; repetition r uses ``seed + r``.
    out : path
        Output folder (created).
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
    force : bool
        Replace whatever ``out`` holds.

    Returns
    -------
    dict
        The content of ``metrics.json``.

    Raises
    ------
    roboat.study.store.Interrupted
        On Ctrl-C or SIGTERM, after ``metrics.json`` and ``summary.md`` of the finished
        runs were written (``"partial": true``; no figures).
    """
    cfg = paper_config(reps, seed, quick, controllers, configs, duration)
    reps, controllers, configs, duration = cfg["reps"], cfg["controllers"], cfg["configs"], cfg["duration"]
    outdir = Path(out)
    resumed = claim_output(outdir, "paper", cfg, force=force)
    store = RunStore(outdir)
    store.prepare()
    tasks = [(c, ctl, seed + r, duration, str(outdir), r == 0)
             for c in configs for ctl in controllers for r in range(reps)]
    todo = [t for t in tasks if not store.has(run_id(*t[:3]))]
    workers = workers or min(4, os.cpu_count() or 1)
    t0 = time.perf_counter()
    interrupted = False
    try:
        if todo:
            _warm_kernels(controllers, progress)  # build (or find) the native kernels once, here
        tick = progress_printer(len(tasks), done=len(tasks) - len(todo)) if progress and todo \
            else (lambda label: None)
        execute(_task, todo, lambda row: tick(f"{row['config']}/{row['controller']} seed {row['seed']}"),
                workers=workers)
    except KeyboardInterrupt:
        interrupted = True
    rows = stored_rows(store, [run_id(*t[:3]) for t in tasks])
    metrics: dict[str, Any] = {
        "command": " ".join(sys.argv) if sys.argv else "run_paper",
        "reps": reps, "seed": seed, "wall_time_s": time.perf_counter() - t0,
        "duration_s": duration or Racetrack().end_time,
        "partial": len(rows) < len(tasks), "runs_done": len(rows), "runs_planned": len(tasks),
        "runs_resumed": len(tasks) - len(todo) if resumed else 0,
        "machine": {"python": sys.version.split()[0], "platform": _platform.platform(),
                    "processor": _platform.processor() or _platform.machine(),
                    "cpus": os.cpu_count(), "workers": workers},
        "paper": {"mean_error_m": PAPER_MEAN_ERROR, "step_ms": PAPER_STEP_MS},
        "configs": {}, "failures": [],
    }
    for r in sorted(rows.values(), key=lambda r: r["run_id"]):
        if r.get("status") != "ok":
            metrics["failures"].append({"config": r["config"], "controller": r["controller"],
                                        "seed": r["seed"], "error": r.get("error", "failed")})
    for c in configs:
        metrics["configs"][c] = {}
        for ctl in controllers:
            ok = sorted((r for r in rows.values() if r["config"] == c and r["controller"] == ctl
                         and r.get("status") == "ok"), key=lambda r: r["seed"])
            if ok:
                metrics["configs"][c][ctl] = _summarise(ok, [store.series(r["run_id"]) for r in ok])
    try:
        _write_json(outdir / "metrics.json", metrics)
        (outdir / "summary.md").write_text(summary_markdown(metrics))
        if not interrupted:
            _paper_figures(store, rows, controllers, configs, outdir, seed)
    except KeyboardInterrupt:  # while writing the tables or figures: the runs are all kept
        interrupted = True
    if interrupted:
        raise Interrupted(len(rows), len(tasks), outdir)
    return metrics


from .paper_report import paper_figures as _paper_figures, summary_markdown  # noqa: E402
