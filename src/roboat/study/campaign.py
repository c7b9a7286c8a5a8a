"""Campaigns: many scenario runs over a sweep of axes, locally or on a Dask cluster.

A sweep file names a base scenario and the axes to vary::

    base = "racetrack_L3.toml"          # relative to the sweep file (or a [base] table)
    [axes]
    "platform.shape" = ["single", "L3"]
    seed = { range = [0, 6] }             # 0..5
    "disturbance.current" = [[0.0, 0.0], [0.05, 0.0]]
    "controller.kind" = ["lbnmpc", "baseline"]

Every combination is one run, named by a hash of its axis values; a sweep has at most
:data:`MAX_RUNS` (100,000) runs, checked before any run is built. An axis over
``controller.kind`` drops the base's options that the other kind does not have; an axis over
``platform.shape`` replaces the base's ``platform.cells`` and the other way round. Each
finished run is written atomically under ``DIR/runs/<id>/`` as it completes
(:mod:`roboat.study.store`, the same mechanism as ``roboat paper``); the same command with
the same sweep resumes (runs already there are skipped, after a crash, Ctrl-C or SIGTERM),
a folder holding anything else is refused unless ``force``; a failing run (an error, a
diverged plant) is recorded with its error and does not stop the others. The result is one table with a row per run (axes + metrics):
``DIR/results.parquet`` when pyarrow is installed, always ``DIR/results.csv``, and a summary.
With ``scheduler`` the runs execute on a Dask distributed cluster.
"""

from __future__ import annotations

import copy
import csv
import hashlib
import itertools
import json
import math
import os
from pathlib import Path
from typing import Any

from .._extras import require
from .scenario import ScenarioError, load_scenario
from .store import Interrupted, RunStore, claim_output, execute, progress_printer, stored_rows

__all__ = ["Sweep", "load_sweep", "run_campaign", "sweep_config", "MAX_RUNS"]

MAX_RUNS = 100_000
"""Largest sweep (number of runs) a campaign accepts; checked before any run is built."""

try:
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib  # type: ignore[no-redef]


class Sweep:
    """A base scenario (as a dict) and its axes: ``{"dotted.key": [values...]}``."""

    def __init__(self, base: dict[str, Any], axes: dict[str, list[Any]], source: str = "sweep"):
        self.base, self.axes, self.source = base, axes, source

    @property
    def size(self) -> int:
        """Number of runs (the product of the axis lengths)."""
        return math.prod(len(v) for v in self.axes.values())

    def runs(self) -> list[tuple[str, dict[str, Any], dict[str, Any]]]:
        """Every combination: ``(run_id, axis_values, scenario_dict)``, validated."""
        _check_size(self.source, {k: len(v) for k, v in self.axes.items()})
        names = list(self.axes)
        out = []
        for combo in itertools.product(*(self.axes[n] for n in names)):
            values = dict(zip(names, combo))
            sc = copy.deepcopy(self.base)
            for key, v in values.items():
                _set(sc, key, v)
            if "controller.kind" in values:
                _prune_controller(sc)
            plat = sc.get("platform")
            if isinstance(plat, dict):  # an axis over shape or cells replaces the base's other
                if "platform.shape" in values and "platform.cells" not in values:
                    plat.pop("cells", None)
                if "platform.cells" in values and "platform.shape" not in values:
                    plat.pop("shape", None)
            try:
                load_scenario(sc)
            except ScenarioError as exc:
                raise ScenarioError(f"{self.source}: the run {values} is not a valid scenario: {exc}") from None
            rid = hashlib.sha256(json.dumps(values, sort_keys=True).encode()).hexdigest()[:12]
            out.append((rid, values, sc))
        return out


def _check_size(source: str, lengths: dict[str, int]) -> None:
    n = math.prod(lengths.values())
    if n > MAX_RUNS:
        shown = " x ".join(f"{k} {v}" for k, v in lengths.items())
        raise ScenarioError(f"{source}: the sweep has {n:,} runs ({shown}), more than the cap of "
                            f"{MAX_RUNS:,} runs per campaign; split it into several sweeps")


def _prune_controller(sc: dict[str, Any]) -> None:
    """An axis that switches the controller kind drops the base's options of other kinds."""
    from .scenario import _CTRL_KEYS

    ctrl = sc.get("controller", {})
    kind = ctrl.get("kind", "lbnmpc")
    other = {k for kk, keys in _CTRL_KEYS.items() if kk != kind for k in keys} - set(_CTRL_KEYS.get(kind, ()))
    for k in other & set(ctrl):
        del ctrl[k]


def _set(d: dict[str, Any], dotted: str, value: Any) -> None:
    parts = dotted.split(".")
    for p in parts[:-1]:
        d = d.setdefault(p, {})
        if not isinstance(d, dict):
            raise ScenarioError(f"sweep: axis {dotted!r}: {p!r} is not a table")
    d[parts[-1]] = value


def load_sweep(path: str | Path) -> Sweep:
    """Read and validate a sweep TOML file (errors name the key and the allowed values)."""
    path = Path(path)
    if not path.is_file():
        raise ScenarioError(f"sweep file {str(path)!r} does not exist")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path.name}: TOML syntax error: {exc}") from None
    unknown = set(data) - {"base", "axes"}
    if unknown:
        raise ScenarioError(f"{path.name}: unknown key(s) {sorted(unknown)}; allowed: base, axes")
    base = data.get("base")
    if isinstance(base, str):
        bp = (path.parent / base)
        if not bp.is_file():
            raise ScenarioError(f"{path.name}: base scenario {str(bp)!r} does not exist")
        base = tomllib.loads(bp.read_text(encoding="utf-8"))
    elif base is None:
        base = {}
    elif not isinstance(base, dict):
        raise ScenarioError(f"{path.name}: base must be a scenario file name or a [base] table")
    axes = data.get("axes")
    if not isinstance(axes, dict) or not axes:
        raise ScenarioError(f"{path.name}: [axes] must be a table of at least one axis")
    parsed: dict[str, list[Any]] = {}
    for key, v in axes.items():
        if isinstance(v, dict) and set(v) == {"range"}:
            r = v["range"]
            if not (isinstance(r, list) and len(r) == 2 and all(isinstance(i, int) for i in r) and r[0] < r[1]):
                raise ScenarioError(f"{path.name}: axes.{key}.range must be [start, stop) integers, start < stop (got {r!r})")
            if r[1] - r[0] > MAX_RUNS:
                raise ScenarioError(f"{path.name}: axes.{key}.range {r!r} has {r[1] - r[0]:,} values, "
                                    f"more than the cap of {MAX_RUNS:,} runs per campaign")
            parsed[key] = list(range(r[0], r[1]))
        elif isinstance(v, list) and v:
            parsed[key] = v
        else:
            raise ScenarioError(f"{path.name}: axes.{key} must be a non-empty list of values or "
                                f"{{ range = [start, stop] }} (got {v!r})")
    _check_size(path.name, {k: len(v) for k, v in parsed.items()})
    return Sweep(base, parsed, source=path.name)


def _run_one(run_id: str, values: dict[str, Any], scenario: dict[str, Any], out: str) -> dict[str, Any]:
    """Worker: simulate one run and store it atomically; returns its table row.

    A run interrupted part-way (Ctrl-C, SIGTERM) is not stored: ``KeyboardInterrupt``
    propagates and the run is done again on resume. A run that fails (an error, a
    diverged plant) is stored with its error and status ``failed``.
    """
    from .scenario import simulate

    row: dict[str, Any] = {"run_id": run_id, **{k: json.dumps(v) if isinstance(v, list) else v
                                                 for k, v in values.items()}}
    res = None
    try:
        res = simulate(load_scenario(scenario))
    except Exception as exc:  # noqa: BLE001 - a failing run is recorded, the others go on
        row["status"] = "failed"
        row["error"] = f"{type(exc).__name__}: {exc}"
    if res is not None:
        if res.meta.get("interrupted"):
            raise KeyboardInterrupt(res.meta.get("error", "interrupted"))
        m = res.metrics()
        row.update({k: v for k, v in m.items() if isinstance(v, (int, float, str, bool)) or v is None})
        row["status"] = "ok" if res.completed else "failed"
        if not res.completed:
            row["error"] = res.meta.get("error") or "the run ended early"
    return RunStore(out).write(run_id, row, result=res)


def _run_task(task: tuple[str, dict[str, Any], dict[str, Any], str]) -> dict[str, Any]:
    return _run_one(*task)


def sweep_config(sweep: Sweep) -> dict[str, Any]:
    """What determines a campaign's results (compared when a folder is resumed)."""
    return {"base": sweep.base, "axes": sweep.axes}


def run_campaign(sweep: Sweep, out: str | Path, workers: int | None = None,
                 scheduler: str | None = None, progress: bool = True,
                 max_runs: int | None = None, force: bool = False) -> list[dict[str, Any]]:
    """Run every not yet finished run of ``sweep`` and write the table.

    Parameters
    ----------
    sweep : Sweep
        From :func:`load_sweep`.
    out : path
        Output folder (:func:`roboat.study.store.claim_output`: resumed if it holds this
        sweep's runs, refused if it holds anything else): ``runs/<id>/`` per run,
        ``results.csv`` (+ ``.parquet``), ``summary.md``.
    workers : int, optional
        Local processes (default: CPUs, at most 4). Ignored with ``scheduler``.
    scheduler : str, optional
        Address of a Dask distributed scheduler (``tcp://host:8786``) to run on; needs
        ``pip install "roboat[campaign]"`` (checked before any work).
    progress : bool
        Progress bar with ETA on stderr.
    max_runs : int, optional
        Stop after this many new runs (the rest stays for a later resume).
    force : bool
        Replace whatever ``out`` holds.

    Returns
    -------
    list of dict
        One row per finished run of the sweep (earlier or now).

    Raises
    ------
    roboat.study.store.Interrupted
        On Ctrl-C or SIGTERM, after the finished runs' table was written (marked partial).
    """
    if scheduler:
        require("campaign", "campaign --scheduler", ("dask.distributed",))
    out = Path(out)
    runs = sweep.runs()
    claim_output(out, "campaign", sweep_config(sweep), force=force)
    store = RunStore(out)
    store.prepare()
    done = {rid for rid, _, _ in runs if store.has(rid)}
    todo = [(rid, v, sc, str(out)) for rid, v, sc in runs if rid not in done]
    if max_runs is not None:
        todo = todo[: max(0, int(max_runs))]
    tick = progress_printer(len(runs), done=len(done)) if (progress and todo) else (lambda label: None)
    n = workers or min(4, os.cpu_count() or 1)
    interrupted = False
    try:
        execute(_run_task, todo, lambda row: tick(f"{row['run_id']} {row['status']}"),
                workers=n, scheduler=scheduler)
    except KeyboardInterrupt:
        interrupted = True
    rows = list(stored_rows(store, [rid for rid, _, _ in runs]).values())
    _write_table(rows, out, list(sweep.axes), planned=len(runs), interrupted=interrupted)
    if interrupted:
        raise Interrupted(len(rows), len(runs), out)
    return rows


def _write_table(rows: list[dict[str, Any]], out: Path, axes: list[str], planned: int | None = None,
                 interrupted: bool = False) -> None:
    cols: list[str] = ["run_id", *axes, "status"]
    for r in rows:
        for k in r:
            if k not in cols:
                cols.append(k)
    tmp = out / "results.csv.tmp"
    with open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        for r in sorted(rows, key=lambda r: r["run_id"]):
            w.writerow(r)
    tmp.replace(out / "results.csv")
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq

        table = pa.table({c: [str(r.get(c)) if isinstance(r.get(c), (list, dict)) else r.get(c)
                              for r in sorted(rows, key=lambda r: r["run_id"])] for c in cols})
        pq.write_table(table, out / "results.parquet")
    except ImportError:
        pass
    # summary: mean error per combination of the non-seed axes
    groups: dict[tuple, list[float]] = {}
    keys = [a for a in axes if a != "seed"]
    for r in rows:
        if r.get("status") == "ok" and r.get("mean_error_m") is not None:
            groups.setdefault(tuple(str(r.get(k)) for k in keys), []).append(float(r["mean_error_m"]))
    planned = len(rows) if planned is None else planned
    lines = ["# roboat campaign", ""]
    if len(rows) < planned:
        why = "interrupted" if interrupted else "stopped early"
        lines += [f"**PARTIAL: {len(rows)} of {planned} runs finished ({why}).** The same "
                  "command with the same sweep file resumes the rest.", ""]
    lines += [f"{len(rows)} runs; "
              f"{sum(r.get('status') == 'ok' for r in rows)} ok, "
              f"{sum(r.get('status') == 'failed' for r in rows)} failed.", "",
              "One row per combination of the axes other than `seed`: `runs` is how many finished "
              "runs (seeds) completed in it, `mean error (m)` the mean over those runs of each "
              "run's time-indexed Euclidean tracking error averaged over the run, `min` and `max` "
              "the smallest and largest of those per-run means. Failed runs are not in the "
              "table; they are listed below. Every run's metrics are in `results.csv`.", "",
              "| " + " | ".join(keys + ["runs", "mean error (m)", "min", "max"]) + " |",
              "|" + "---|" * (len(keys) + 4)]
    for g, errs in sorted(groups.items()):
        lines.append("| " + " | ".join(list(g) + [str(len(errs)), f"{sum(errs) / len(errs):.4f}",
                                                   f"{min(errs):.4f}", f"{max(errs):.4f}"]) + " |")
    failed = [r for r in rows if r.get("status") == "failed"]
    if failed:
        lines += ["", "## Failed runs", ""] + [f"- {r['run_id']}: {r.get('error')}" for r in failed]
    (out / "summary.md").write_text("\n".join(lines) + "\n")
