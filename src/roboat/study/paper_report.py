"""The report of ``roboat paper``: ``summary.md`` (every column explained) and the figures.

Both read what :func:`roboat.study.experiments.run_paper` stored (``metrics.json``'s
content and the run directories); they never re-run anything.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..model.platform import Platform
from ..model.reference import Racetrack
from ..model.results import RunResult
from .store import RunStore

__all__ = ["summary_markdown", "paper_figures"]


def _fmt(v: Any, spec: str = ".4f") -> str:
    return "—" if v is None else format(v, spec)


def _error_cell(s: dict[str, Any] | None, reps: int) -> str:
    if not s or s.get("mean") is None:
        return "—"
    cell = f"{s['mean']:.4f}"
    if s.get("std") is not None:
        cell += f" ± {s['std']:.4f}"
    n = s.get("n", reps)
    if n < reps:
        cell += f" (n = {n})"
    return cell


_NOTES = {
    "lbnmpc": "`lbnmpc` is LB-NMPC as we ship it: the NMHE (carried-forward arrival cost) learns "
              "the platform's input gains and yaw damping ratio (exact for any platform of "
              "identical hulls) and the water current; the NMPC uses the hold-thrust input "
              "reference. It is the column to compare with `paper (pool)`.",
    "oracle": "`oracle` is the default controller given the truth plant's model (the input gains "
              "and yaw damping ratio of the platform, the current) with nothing learned: the floor "
              "of the learned variants (their ratios to it are tabled above).",
    "lbnmpc_ekf": "`lbnmpc_ekf` replaces the NMHE by an extended Kalman filter with the parameters "
                  "as augmented states and the same noise model (the classical peer).",
    "lbnmpc_no_current": "`lbnmpc_no_current` does not estimate the current: in still water the "
                         "difference to `lbnmpc` is what offset-free tracking costs.",
    "lbnmpc_legacy": "`lbnmpc_legacy` is the earlier default of this package: one alpha, the `tuned` "
                     "weights, process noise 0.02 m/s per sample, the fixed arrival cost.",
    "lbnmpc_alpha": "`lbnmpc_alpha` learns the paper's one alpha with the default estimator: one "
                    "alpha cannot represent a multi-hull platform.",
    "lbnmpc_paper": "`lbnmpc_paper` is the paper's formulation as printed (one alpha, weights (26), "
                    "no input reference, exact-model NMHE with the fixed arrival cost): holding "
                    "0.2 m/s costs more than the position error, so the platform follows the "
                    "moving reference metres behind. This is the known problem of the literal "
                    "cost (also measured in acados, IPOPT and do-mpc), not a solver failure; "
                    "`lbnmpc` penalises tau - tau_ref instead.",
    "lbnmpc_frozen": "`lbnmpc_frozen` keeps the parameters at a single hull: the right model for "
                     "the single hull, far off on the others: the value of learning.",
    "baseline": "`baseline` is line-of-sight guidance with PID surge and heading.",
    "baseline_sway": "`baseline_sway` adds a PI loop on the cross-track error through the sway "
                     "thrusters and is given the hull count for its feed-forward: a strong, "
                     "low-bandwidth, fully actuated PID; it is the one to beat.",
    "lbnmpc_no_pn": "`lbnmpc_no_pn` is the default without the NMHE's process noise (an exact "
                    "model trusted completely).",
    "lbnmpc_trans_yaw": "`lbnmpc_trans_yaw` learns separate alphas for translation and yaw.",
    "lbnmpc_mass_damping": "`lbnmpc_mass_damping` learns the hull-count factor and separate yaw "
                           "inertia and damping factors (exact for any platform: compare the "
                           "learned values with the table above); once the NMHE has process "
                           "noise, estimation noise rather than model mismatch limits accuracy.",
    "lbnmpc_window25": "`lbnmpc_window25` uses a 5 s NMHE window (25 samples) instead of the "
                       "default 2 s; with the carried-forward arrival cost the window length "
                       "matters little (the arrival cost carries the older samples).",
}


def summary_markdown(metrics: dict[str, Any]) -> str:
    """The ``summary.md`` of ``roboat paper``: our results beside the paper's, every column
    explained, failures and a partial result marked."""
    from .experiments import CONTROLLERS, PAPER_MEAN_ERROR, PAPER_STEP_MS, oracle_ratios

    reps = int(metrics["reps"])
    lines = ["# roboat paper — simulated reproduction of Kayacan et al., Sec. IV-B", ""]
    if metrics.get("partial"):
        lines += [f"**PARTIAL: {metrics.get('runs_done')} of {metrics.get('runs_planned')} runs "
                  "finished (interrupted).** The tables below cover the finished runs only; the "
                  "same command on the same folder resumes the others and rewrites this file.", ""]
    resumed = metrics.get("runs_resumed") or 0
    lines += [
        f"{reps} repetition{'s' if reps != 1 else ''} per cell, seeds {metrics['seed']}.."
        f"{metrics['seed'] + reps - 1} (paired: repetition r of every controller sees the same "
        f"sensor-noise seed), {metrics['duration_s']:.0f} s of the paper racetrack (one lap = "
        f"{Racetrack().end_time:.0f} s), the paper's sensor noise. Wall time "
        f"{metrics['wall_time_s']:.0f} s on {metrics['machine']['cpus']} CPUs "
        f"({metrics['machine']['processor']})"
        + (f"; {resumed} runs were finished by an earlier, interrupted invocation." if resumed else "."),
        "",
        "## Mean tracking error (m)",
        "",
        "Each run's error is its time-indexed Euclidean error e(t) = |(E, N)(t) - (E_r, N_r)(t)| "
        "averaged over the run (the paper's Fig. 5b/7 metric).",
        "",
        "- `configuration`: the platform (the paper's four shapes).",
        "- `paper (pool)`: the mean error the paper reports for LB-NMPC in its real pool "
        "experiments with the Roboat hulls (Sec. IV-B, Fig. 7; 10 repetitions). It is measured on "
        "water, not simulated here: compare it with the `lbnmpc` column.",
        "- one column per controller variant (explained under the second table): "
        + ("the mean over the repetitions ± the sample standard deviation (n - 1 in the "
           f"denominator) over the {reps} repetitions of the per-run mean error."
           if reps > 1 else
           "the one run's mean error; with a single repetition there is no spread to report "
           "(no ± is shown; run `--reps 2` or more)."),
        "- `(n = k)`: only k runs of the cell finished without failing (failures are listed "
        "at the end); the statistics are over those k.",
        "",
    ]
    ctls = sorted({c for cfg in metrics["configs"].values() for c in cfg}, key=list(CONTROLLERS).index)
    lines.append("| configuration | paper (pool) | " + " | ".join(ctls) + " |")
    lines.append("|---|---|" + "---|" * len(ctls))
    for cfg, row in metrics["configs"].items():
        cells = [_error_cell(row.get(c, {}).get("mean_error_stats"), reps) for c in ctls]
        paper = PAPER_MEAN_ERROR.get(cfg)
        lines.append(f"| {cfg} | {_fmt(paper)} | " + " | ".join(cells) + " |")
    ratios = oracle_ratios(metrics)
    if ratios:
        cfgs = list(metrics["configs"])
        lines += ["", "## Learning against the oracle", "",
                  "Each learned variant's mean error divided by the oracle's (`oracle`: the default "
                  "controller and estimator with the model parameters frozen at the truth plant's "
                  "values and the current known; the ratio of the means over the same seeds; 1 = "
                  "learning costs nothing):", "",
                  "| variant | " + " | ".join(cfgs) + " |", "|---|" + "---|" * len(cfgs)]
        for c in ctls:
            if c in ratios:
                lines.append(f"| {c} | " + " | ".join(_fmt(ratios[c].get(g), ".3f") for g in cfgs) + " |")
    lines += [
        "", "## Learned parameters, thrust and compute per cell", "",
        "- `alpha (last 30 s)`: the learned alpha-hat averaged over each run's last 30 s "
        "(alpha-hat is noisy sample to sample), then over the repetitions; — for controllers "
        "that learn nothing.",
        "- `alpha range, or the learned set`: the smallest and largest alpha-hat of any sample "
        "of any repetition; for the richer parameter sets, each learned parameter's last-30 s "
        "mean instead.",
        "- `cross-track (m)`: mean distance from the path (not time-indexed), over all runs.",
        "- `max |f| (N)`: the largest thruster command of any sample of any run (the thrusters "
        "give at most 35 N).",
        "- `non-finite cmds`: samples whose thruster command was NaN or infinite (must be 0).",
        "- `step ms median` / `p99`: wall time of one controller sample (LB-NMPC's `total`: "
        "NMHE, NMPC, allocation and the preparation of the next sample), pooled over every "
        f"sample of every repetition (the paper: {PAPER_STEP_MS} ms); measured while the other "
        "runs execute in parallel processes, so p99 includes scheduling: use `roboat bench` "
        "for timing.",
        "- `feedback ms median`: the latency part of the sample (measurement in, forces out).",
        "",
        "| configuration | controller | alpha (last 30 s) | alpha range, or the learned set (last 30 s) "
        "| cross-track (m) | max \\|f\\| (N) | non-finite cmds | step ms median | step ms p99 "
        "| feedback ms median |",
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
    lines += ["", "## What one alpha can represent", "",
              "From the truth plant of each shape: the surge-equivalent alpha is M_p11 / m11 (the "
              "hull count), the yaw-equivalent alpha sqrt(M_p33 / m33) (inertia) to "
              "sqrt(D_p33 / zeta_r) (damping); a single alpha settles in between. `k_yaw_inertia` "
              "and `k_yaw_damping` are the ratios M_p33 / m33 and D_p33 / zeta_r that the "
              "`mass_damping` set learns.", "",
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
    lines += ["", "## The controllers", ""]
    lines += [f"- {_NOTES[c]}" for c in ctls if c in _NOTES]
    if metrics.get("failures"):
        lines += ["", "## Failures", "",
                  "Runs that raised an error or whose plant diverged (not in the statistics):", ""]
        for f in metrics["failures"]:
            lines.append(f"- {f['config']} / {f['controller']} seed {f['seed']}: {f['error']}")
    lines += ["", "Settings (LB-NMPC variants all use the paper's |tau_i| <= 40): "
              + "; ".join(f"`{k}` = {v}" for k, v in CONTROLLERS.items() if k in ctls), ""]
    return "\n".join(lines)


def paper_figures(store: RunStore, rows: dict[str, dict[str, Any]], controllers: Sequence[str],
                  configs: Sequence[str], outdir: Path, seed: int) -> list[Path]:
    """Fig. 5-7 from the stored runs: Fig. 5a and 6 show repetition 0 (seed ``seed``) and
    say so; Fig. 5b and 5c show every finished repetition; Fig. 7 every run's mean error."""
    from .experiments import PAPER_MEAN_ERROR, run_id

    try:
        from ..viz.plots import plot_paper
    except Exception as exc:  # noqa: BLE001 - figures are optional, data is not
        print(f"roboat: warning: figures skipped ({exc})", file=sys.stderr)
        return []
    main = "lbnmpc" if "lbnmpc" in controllers else controllers[0]
    ok = [r for r in rows.values() if r.get("status") == "ok"]
    first: dict[str, RunResult] = {}
    reps: dict[str, list[dict[str, np.ndarray]]] = {}
    for cfg in configs:
        rid = run_id(cfg, main, seed)
        if store.has(rid) and (store.path(rid) / "timeseries.csv").is_file():
            first[cfg] = RunResult.load(store.path(rid))
        mine = sorted((r for r in ok if r["config"] == cfg and r["controller"] == main),
                      key=lambda r: r["seed"])
        if mine:
            reps[cfg] = [store.series(r["run_id"]) for r in mine]
    box = {f"{cfg} / {ctl}": [r["mean_error_m"] for r in ok if r["config"] == cfg
                              and r["controller"] == ctl and r.get("mean_error_m") is not None]
           for cfg in configs for ctl in controllers}
    box = {k: v for k, v in box.items() if v}
    try:
        return plot_paper(first, Racetrack(), outdir / "figures", boxplot_data=box,
                          paper_means=PAPER_MEAN_ERROR, repetitions=reps, controller=main)
    except Exception as exc:  # noqa: BLE001
        print(f"roboat: warning: figures failed ({type(exc).__name__}: {exc})", file=sys.stderr)
        return []
