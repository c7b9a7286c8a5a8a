"""Run results: one object holding every sampled signal of a closed-loop run.

Plotting and metrics read a :class:`RunResult`; they never re-run anything.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["RunResult", "SIGNALS"]

SIGNALS: dict[str, tuple[str, ...]] = {
    "x": ("E", "N", "psi", "u", "v", "r"),
    "x_ref": ("E_ref", "N_ref", "psi_ref", "u_ref", "v_ref", "r_ref"),
    "y": ("E_meas", "N_meas", "psi_meas", "r_meas"),
    "x_hat": ("E_hat", "N_hat", "psi_hat", "u_hat", "v_hat", "r_hat"),
    "tau": ("tau_u", "tau_v", "tau_r"),
    "tau_applied": ("tau_u_applied", "tau_v_applied", "tau_r_applied"),
}
"""Multi-column signals and their column names in the exported table."""


def _finite_or_none(v: float) -> float | None:
    return float(v) if v is not None and math.isfinite(v) else None


@dataclass
class RunResult:
    """Every sampled signal of one closed-loop run (K control samples).

    Attributes
    ----------
    t : ndarray (K,)
        Sample times (s).
    x : ndarray (K, 6)
        True state at each sample, before the command is applied.
    x_ref : ndarray (K, 6)
        Reference state.
    y : ndarray (K, 4)
        Measurements [E, N, psi (wrapped), r]; NaN where none arrived.
    x_hat : ndarray (K, 6)
        Controller's state estimate (NaN if it gives none).
    alpha : ndarray (K, n_p)
        Learned parameters (NaN if none).
    tau : ndarray (K, 3)
        Generalised force the controller asked for.
    tau_applied : ndarray (K, 3)
        ``B f`` of the forces the plant produced.
    forces : ndarray (K, 4n)
        Thruster commands as sent by the controller (after its own allocation).
    forces_applied : ndarray (K, 4n)
        Forces the thrusters produced (limits, failures, lag).
    saturated : ndarray (K,) of bool
        Allocation could not reproduce the asked tau within thruster limits.
    cross_track : ndarray (K,)
        Distance of the true position from the path (m).
    timing : dict of str to ndarray (K,)
        Per-sample compute times (s): at least ``step`` (wall time of the controller
        call); LB-NMPC adds its own phases.
    meta : dict
        Platform cells, controller, seed, scenario, events, ``completed`` and ``error``.
    """

    t: np.ndarray
    x: np.ndarray
    x_ref: np.ndarray
    y: np.ndarray
    x_hat: np.ndarray
    alpha: np.ndarray
    tau: np.ndarray
    tau_applied: np.ndarray
    forces: np.ndarray
    forces_applied: np.ndarray
    saturated: np.ndarray
    cross_track: np.ndarray
    timing: dict[str, np.ndarray] = field(default_factory=dict)
    counters: dict[str, int] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)

    # ------------------------------------------------------------------ derived
    @property
    def n_samples(self) -> int:
        """Number of control samples K."""
        return int(self.t.shape[0])

    @property
    def completed(self) -> bool:
        """True when the run reached its planned duration without an error."""
        return bool(self.meta.get("completed", False))

    @property
    def error(self) -> np.ndarray:
        """Time-indexed Euclidean tracking error ``||(E, N) - (E_r, N_r)||`` (m)."""
        return np.hypot(self.x[:, 0] - self.x_ref[:, 0], self.x[:, 1] - self.x_ref[:, 1])

    def cells_at(self, t: float) -> list[list[int]]:
        """The platform's latch-grid cells at time ``t`` (latch/unlatch events change them)."""
        cells = self.meta.get("cells") or [[0, 0]]
        for ev in self.meta.get("events_applied") or []:
            if ev.get("cells") and ev.get("t", float("inf")) <= t:
                cells = ev["cells"]
        return cells

    def metrics(self, alpha_window: float = 30.0) -> dict[str, Any]:
        """The tracking and compute figures of this run.

        Keys: ``mean_error_m``, ``rms_error_m``, ``max_error_m``, ``final_error_m``
        (time-indexed Euclidean error), ``mean_cross_track_m``, ``max_cross_track_m``,
        ``max_abs_force_N``, ``nonfinite_commands``, ``saturated_steps``, ``n_hulls``,
        ``completed`` (with ``interrupted`` / ``diverged`` and ``error`` when it did not),
        ``duration_s``, ``n_samples``, ``faults_detected``, ``detected_faults`` (thruster
        name, ``t_found``, ``t_fault``, ``delay_s``, ``true_failure`` per detection) and
        ``first_detection_delay_s`` when the controller detects faults, ``platform_changes``
        (time, event, hull count, cells of each latch / unlatch), the controller's counters
        (``solver_failures``, ``dropped_measurements``, ...), estimation errors when the
        controller estimates, ``<param>_mean_last`` / ``_min`` / ``_max`` for each learned
        parameter, and ``<phase>_ms_median`` / ``_ms_p99`` / ``_ms_max`` per timed phase.

        Parameters
        ----------
        alpha_window : float
            Learned parameters are reported as their mean over the last this many
            seconds (alpha-hat is noisy sample to sample).
        """
        e = self.error
        K = self.n_samples
        out: dict[str, Any] = {
            "completed": self.completed,
            "n_samples": K,
            "duration_s": float(self.t[-1] - self.t[0]) if K else 0.0,
            "n_hulls": int(self.meta.get("n_hulls", 0)),
            "n_hulls_final": int(len(self.meta["events_applied"][-1]["cells"]))
            if self.meta.get("events_applied") and self.meta["events_applied"][-1].get("cells")
            else int(self.meta.get("n_hulls", 0)),
            "controller": self.meta.get("controller"),
            "mean_error_m": _finite_or_none(e.mean()) if K else None,
            "rms_error_m": _finite_or_none(np.sqrt(np.mean(e**2))) if K else None,
            "max_error_m": _finite_or_none(e.max()) if K else None,
            "final_error_m": _finite_or_none(e[-1]) if K else None,
            "mean_cross_track_m": _finite_or_none(self.cross_track.mean()) if K else None,
            "max_cross_track_m": _finite_or_none(self.cross_track.max()) if K else None,
            "max_abs_force_N": _finite_or_none(np.nanmax(np.abs(self.forces))) if K else None,
            # thrusters present at a sample have a finite applied force (absent: NaN padding
            # after the platform shrank or before it grew)
            "nonfinite_commands": int(np.sum(np.any(~np.isfinite(self.forces)
                                                    & np.isfinite(self.forces_applied), axis=1))),
            "saturated_steps": int(np.sum(self.saturated)),
        }
        out.update({k: int(v) for k, v in self.counters.items()})
        if K and np.isfinite(self.x_hat[:, 0]).any():
            ok = np.isfinite(self.x_hat[:, 0])
            est = np.hypot(*(self.x_hat[ok, :2] - self.x[ok, :2]).T)
            out["mean_estimation_error_m"] = _finite_or_none(est.mean())
            okm = np.isfinite(self.y[:, 0])
            raw = np.hypot(*(self.y[okm, :2] - self.x[okm, :2]).T)
            # (a fix on an antenna hull is not a measurement of the CM: no such error then)
            out["mean_measurement_error_m"] = (_finite_or_none(raw.mean()) if okm.any()
                                               and self.meta.get("antenna") is None else None)
        if K and self.alpha.size and np.isfinite(self.alpha).any():
            last = self.t >= self.t[-1] - alpha_window
            names = self.meta.get("alpha_names") or [f"p{i}" for i in range(self.alpha.shape[1])]
            for i, name in enumerate(names):
                col = self.alpha[last, i]
                col = col[np.isfinite(col)]
                out[f"{name}_mean_last"] = _finite_or_none(col.mean()) if col.size else None
                allc = self.alpha[:, i][np.isfinite(self.alpha[:, i])]
                out[f"{name}_min"] = _finite_or_none(allc.min()) if allc.size else None
                out[f"{name}_max"] = _finite_or_none(allc.max()) if allc.size else None
        for key, arr in self.timing.items():
            a = np.asarray(arr, dtype=float)
            a = a[np.isfinite(a)]
            if a.size:
                out[f"{key}_ms_median"] = float(np.median(a) * 1e3)
                out[f"{key}_ms_p99"] = float(np.percentile(a, 99) * 1e3)
                out[f"{key}_ms_max"] = float(a.max() * 1e3)
        for key in ("interrupted", "diverged"):
            if self.meta.get(key):
                out[key] = True
        faults = list(self.meta.get("detected_faults") or [])
        if faults or "detected_faults" in self.meta:
            out["faults_detected"] = len(faults)
            out["detected_faults"] = faults
            delays = [f["delay_s"] for f in faults if f.get("delay_s") is not None]
            out["first_detection_delay_s"] = float(min(delays)) if delays else None
        changes = [{"t": ev.get("t"), "event": ev.get("event"), "n_hulls": len(ev["cells"]),
                    "cells": ev["cells"]}
                   for ev in self.meta.get("events_applied") or []
                   if ev.get("event") in ("latch", "unlatch") and ev.get("cells")]
        out["platform_changes"] = changes
        if self.meta.get("error"):
            out["error"] = self.meta["error"]
        return out

    # ------------------------------------------------------------------ export
    def columns(self) -> dict[str, np.ndarray]:
        """All signals as named 1-D columns (what :meth:`save` and :meth:`to_frame` use)."""
        cols: dict[str, np.ndarray] = {"t": self.t}
        for sig, names in SIGNALS.items():
            arr = getattr(self, sig)
            for i, n in enumerate(names):
                cols[n] = arr[:, i]
        names = list(self.meta.get("alpha_names") or [])
        for i in range(self.alpha.shape[1]):
            cols[names[i] if i < len(names) else f"p{i}"] = self.alpha[:, i]
        for i in range(self.forces.shape[1]):
            cols[f"f{i + 1}"] = self.forces[:, i]
        for i in range(self.forces_applied.shape[1]):
            cols[f"f{i + 1}_applied"] = self.forces_applied[:, i]
        cols["saturated"] = self.saturated.astype(int)
        cols["error"] = self.error
        cols["cross_track"] = self.cross_track
        for k, v in self.timing.items():
            cols[f"time_{k}_s"] = np.asarray(v, dtype=float)  # seconds
        return cols

    def to_frame(self) -> Any:
        """The time series as a pandas DataFrame (needs pandas)."""
        try:
            import pandas as pd
        except ImportError as exc:  # pragma: no cover - depends on the environment
            raise ImportError('RunResult.to_frame needs pandas: pip install "roboat[parquet]"') from exc
        return pd.DataFrame(self.columns())

    def save(self, directory: str | Path) -> Path:
        """Write ``metrics.json``, ``meta.json`` and ``timeseries.csv`` (and
        ``timeseries.parquet`` if pyarrow is installed) into ``directory``.

        Files are written to a temporary name and renamed, so a crash never leaves a
        half-written file.
        """
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        cols = self.columns()
        names = list(cols)
        data = np.column_stack([np.asarray(cols[n], dtype=float) for n in names]) if self.n_samples \
            else np.zeros((0, len(names)))
        tmp = d / "timeseries.csv.tmp"
        with open(tmp, "w", newline="") as fh:
            csv.writer(fh).writerow(names)
            rows = data.tolist()  # Python floats: repr round-trips exactly (and is fast)
            for i in range(0, len(rows), 4096):
                fh.write("".join(",".join(map(repr, r)) + "\r\n" for r in rows[i:i + 4096]))
        tmp.replace(d / "timeseries.csv")
        try:  # optional columnar export
            import pyarrow as pa
            import pyarrow.parquet as pq

            pq.write_table(pa.table({n: data[:, i] for i, n in enumerate(names)}),
                           d / "timeseries.parquet")
        except ImportError:
            pass
        _write_json(d / "metrics.json", self.metrics())
        n_p = self.alpha.shape[1]
        alpha_names = list(self.meta.get("alpha_names") or [])
        alpha_names = alpha_names[:n_p] + [f"p{i}" for i in range(len(alpha_names), n_p)]
        _write_json(d / "meta.json", {**self.meta, "alpha_names": alpha_names, "counters": self.counters})
        return d

    @classmethod
    def load(cls, directory: str | Path) -> "RunResult":
        """Read a run written by :meth:`save`."""
        d = Path(directory)
        meta = json.loads((d / "meta.json").read_text())
        with open(d / "timeseries.csv") as fh:
            rows = list(csv.reader(fh))
        names = rows[0]
        data = np.array([[float(v) for v in r] for r in rows[1:]]).reshape(-1, len(names))
        col = {n: data[:, i] for i, n in enumerate(names)}

        def stack(ns: list[str] | tuple[str, ...]) -> np.ndarray:
            return np.column_stack([col[n] for n in ns]) if ns else np.zeros((data.shape[0], 0))

        n_f = sum(1 for n in names if n.startswith("f") and n[1:].isdigit())
        alpha_names = meta.get("alpha_names") or []
        timing = {n[5:-2] if n.endswith("_s") else n[5:]: col[n] for n in names if n.startswith("time_")}
        return cls(
            t=col["t"], x=stack(SIGNALS["x"]), x_ref=stack(SIGNALS["x_ref"]), y=stack(SIGNALS["y"]),
            x_hat=stack(SIGNALS["x_hat"]), alpha=stack(alpha_names),
            tau=stack(SIGNALS["tau"]), tau_applied=stack(SIGNALS["tau_applied"]),
            forces=stack([f"f{i + 1}" for i in range(n_f)]),
            forces_applied=stack([f"f{i + 1}_applied" for i in range(n_f)]),
            saturated=col["saturated"].astype(bool), cross_track=col["cross_track"],
            timing=timing, counters=dict(meta.get("counters", {})), meta=meta,
        )


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    return obj


def _write_json(path: Path, obj: Any) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(_jsonable(obj), indent=2, sort_keys=False))
    tmp.replace(path)
