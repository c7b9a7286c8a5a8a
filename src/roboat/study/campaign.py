"""Campaigns: many scenario runs over a sweep of axes, locally or on a Dask cluster.

A sweep file names a base scenario and the axes to vary::

    base = "racetrack_L3.toml"          # relative to the sweep file (or a [base] table)
    [axes]
    "platform.shape" = ["single", "L3"]
    seed = { range = [0, 6] }             # 0..5
    "disturbance.current" = [[0.0, 0.0], [0.05, 0.0]]
    "controller.kind" = ["lbnmpc", "baseline"]

Every combination is one run, named by a hash of its axis values. An axis over
``controller.kind`` drops the base's options that the other kind does not have. Each finished run is
written atomically under ``DIR/runs/<id>/`` as it completes; a re-run skips runs that are
already there (resumable after a crash or Ctrl-C); a failing run is recorded with its error
and does not stop the others. The result is one table with a row per run (axes + metrics):
``DIR/results.parquet`` when pyarrow is installed, always ``DIR/results.csv``, and a summary.
With ``scheduler`` the runs execute on a Dask distributed cluster.
"""

from __future__ import annotations

import copy
import csv
import hashlib
import itertools
import json
import os
import shutil
import sys
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

from .scenario import ScenarioError, load_scenario

__all__ = ["Sweep", "load_sweep", "run_campaign"]

try:
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib  # type: ignore[no-redef]


class Sweep:
    """A base scenario (as a dict) and its axes: ``{"dotted.key": [values...]}``."""

    def __init__(self, base: dict[str, Any], axes: dict[str, list[Any]], source: str = "sweep"):
        self.base, self.axes, self.source = base, axes, source

    def runs(self) -> list[tuple[str, dict[str, Any], dict[str, Any]]]:
        """Every combination: ``(run_id, axis_values, scenario_dict)``, validated."""
        names = list(self.axes)
        out = []
        for combo in itertools.product(*(self.axes[n] for n in names)):
            values = dict(zip(names, combo))
            sc = copy.deepcopy(self.base)
            for key, v in values.items():
                _set(sc, key, v)
            if "controller.kind" in values:
                _prune_controller(sc)
            try:
                load_scenario(sc)
            except ScenarioError as exc:
                raise ScenarioError(f"{self.source}: the run {values} is not a valid scenario: {exc}") from None
            rid = hashlib.sha256(json.dumps(values, sort_keys=True).encode()).hexdigest()[:12]
            out.append((rid, values, sc))
        return out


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
            parsed[key] = list(range(r[0], r[1]))
        elif isinstance(v, list) and v:
            parsed[key] = v
        else:
            raise ScenarioError(f"{path.name}: axes.{key} must be a non-empty list of values or "
                                f"{{ range = [start, stop] }} (got {v!r})")
    return Sweep(base, parsed, source=path.name)


def _run_one(run_id: str, values: dict[str, Any], scenario: dict[str, Any], out: str) -> dict[str, Any]:
    """Worker: simulate one run and write it atomically; returns its table row."""
    from .scenario import simulate

    row: dict[str, Any] = {"run_id": run_id, **{k: json.dumps(v) if isinstance(v, list) else v
                                                 for k, v in values.items()}}
    final = Path(out) / "runs" / run_id
    tmp = Path(tempfile.mkdtemp(prefix=f".{run_id}.", dir=Path(out) / "runs"))
    try:
        res = simulate(load_scenario(scenario))
        res.save(tmp)
        m = res.metrics()
        row.update({k: v for k, v in m.items() if isinstance(v, (int, float, str, bool)) or v is None})
        row["status"] = "ok" if res.completed else "incomplete"
    except Exception as exc:  # noqa: BLE001 - a failing run is recorded, the others go on
        row["status"] = "failed"
        row["error"] = f"{type(exc).__name__}: {exc}"
    (tmp / "row.json").write_text(json.dumps(row))
    if final.exists():
        shutil.rmtree(final)
    os.replace(tmp, final)
    return row


def run_campaign(sweep: Sweep, out: str | Path, workers: int | None = None,
                 scheduler: str | None = None, progress: bool = True,
                 max_runs: int | None = None) -> list[dict[str, Any]]:
    """Run every not yet finished run of ``sweep`` and write the table.

    Parameters
    ----------
    sweep : Sweep
        From :func:`load_sweep`.
    out : path
        Output directory; ``runs/<id>/`` per run, ``results.csv`` (+ ``.parquet``), ``summary.md``.
    workers : int, optional
        Local processes (default: CPUs). Ignored with ``scheduler``.
    scheduler : str, optional
        Address of a Dask distributed scheduler (``tcp://host:8786``) to run on.
    progress : bool
        Progress bar with ETA on stderr.
    max_runs : int, optional
        Stop after this many new runs (the rest stays for a later resume).

    Returns
    -------
    list of dict
        One row per run of the sweep (finished earlier or now).
    """
    out = Path(out)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    for stale in (out / "runs").glob(".*"):  # half-written runs of a killed campaign
        shutil.rmtree(stale, ignore_errors=True)
    runs = sweep.runs()
    done = {rid for rid, _, _ in runs if (out / "runs" / rid / "row.json").is_file()}
    todo = [r for r in runs if r[0] not in done]
    if max_runs is not None:
        todo = todo[: max(0, int(max_runs))]
    from .experiments import _progress_printer

    tick = _progress_printer(len(todo)) if (progress and todo) else (lambda label: None)
    if todo and scheduler:
        from dask.distributed import Client, as_completed as d_completed

        with Client(scheduler) as client:
            futs = [client.submit(_run_one, rid, v, sc, str(out), key=f"roboat-{rid}", pure=False)
                    for rid, v, sc in todo]
            for f in d_completed(futs):
                row = f.result()
                tick(f"{row['run_id']} {row['status']}")
    elif todo:
        n = workers or min(4, os.cpu_count() or 1)
        if n <= 1:
            for rid, v, sc in todo:
                row = _run_one(rid, v, sc, str(out))
                tick(f"{rid} {row['status']}")
        else:
            with ProcessPoolExecutor(max_workers=n) as ex:
                futs = [ex.submit(_run_one, rid, v, sc, str(out)) for rid, v, sc in todo]
                for f in as_completed(futs):
                    row = f.result()
                    tick(f"{row['run_id']} {row['status']}")
    rows = []
    for rid, v, _ in runs:
        p = out / "runs" / rid / "row.json"
        if p.is_file():
            rows.append(json.loads(p.read_text()))
    _write_table(rows, out, list(sweep.axes))
    return rows


def _write_table(rows: list[dict[str, Any]], out: Path, axes: list[str]) -> None:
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
    lines = ["# roboat campaign", "", f"{len(rows)} runs; "
             f"{sum(r.get('status') == 'ok' for r in rows)} ok, "
             f"{sum(r.get('status') == 'failed' for r in rows)} failed, "
             f"{sum(r.get('status') == 'incomplete' for r in rows)} incomplete.", "",
             "| " + " | ".join(keys + ["runs", "mean error (m)", "min", "max"]) + " |",
             "|" + "---|" * (len(keys) + 4)]
    for g, errs in sorted(groups.items()):
        lines.append("| " + " | ".join(list(g) + [str(len(errs)), f"{sum(errs) / len(errs):.4f}",
                                                   f"{min(errs):.4f}", f"{max(errs):.4f}"]) + " |")
    failed = [r for r in rows if r.get("status") == "failed"]
    if failed:
        lines += ["", "## Failed runs", ""] + [f"- {r['run_id']}: {r.get('error')}" for r in failed]
    (out / "summary.md").write_text("\n".join(lines) + "\n")
