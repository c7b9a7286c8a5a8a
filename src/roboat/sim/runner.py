"""Closed-loop runner (Algorithm 1 around any controller) at the control rate."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from ..model.reference import Reference
from ..control.command import Command, Controller
from ..model.results import RunResult
from .plant import Plant
from .sensors import Sensors

__all__ = ["run_closed_loop"]


def run_closed_loop(
    plant: Plant,
    sensors: Sensors,
    controller: Controller,
    reference: Reference,
    duration: float,
    dt: float = 0.2,
    events: Sequence[Any] = (),
    measurement_hook: Callable[[float, np.ndarray], np.ndarray] | None = None,
    progress: Callable[[float], None] | None = None,
    meta: dict[str, Any] | None = None,
) -> RunResult:
    """Run the loop: measure -> controller.step -> plant.advance, every ``dt`` seconds.

    Never loses data: an exception in the controller (or Ctrl-C) ends the loop, and the
    result holds every sample taken so far with ``meta["completed"] = False`` and the
    error text. ``KeyboardInterrupt`` sets ``meta["interrupted"] = True``.

    Parameters
    ----------
    plant, sensors, controller, reference
        The parts of the loop.
    duration : float
        Simulated seconds.
    dt : float
        Control period (s); 0.2 in the paper.
    events : sequence
        Objects with ``t`` and ``apply(loop)`` (see :mod:`roboat.sim.events`); applied
        once, in time order, at the first sample with time >= ``t``. ``loop`` is a dict
        with the ``plant``, ``sensors``, ``controller`` and ``state``. An event with
        ``corrupt(t, y) -> y`` then corrupts the measurement ``[E, N, psi, r]`` of that
        sample and of every later one with time < ``t + duration`` (its ``duration``
        attribute; 0 or absent: that one sample).
    measurement_hook : callable, optional
        ``hook(t, y) -> y`` to corrupt measurements (faults); called after the events'
        ``corrupt``.
    progress : callable, optional
        Called with the fraction done after each sample.
    """
    K = int(np.floor(duration / dt + 1e-9)) + 1
    n_f = plant.platform.n_thrusters
    buf = {
        "t": np.full(K, np.nan), "x": np.full((K, 6), np.nan), "x_ref": np.full((K, 6), np.nan),
        "y": np.full((K, 4), np.nan), "x_hat": np.full((K, 6), np.nan),
        "tau": np.full((K, 3), np.nan), "tau_applied": np.full((K, 3), np.nan),
        "forces": np.full((K, n_f), np.nan), "forces_applied": np.full((K, n_f), np.nan),
        "saturated": np.zeros(K, dtype=bool),
    }
    alpha_buf = np.full((K, 0), np.nan)  # preallocated: a long run's log does not grow
    timing: dict[str, np.ndarray] = {"step": np.full(K, np.nan)}
    meta = dict(meta or {})
    meta.setdefault("controller", type(controller).__name__)
    if getattr(controller, "param_names", None):
        meta.setdefault("alpha_names", list(controller.param_names))
    meta.setdefault("n_hulls", plant.platform.n_hulls)
    meta.setdefault("cells", [list(c) for c in plant.platform.cells])
    meta["dt"] = dt
    meta["planned_duration"] = duration
    pending = sorted(events, key=lambda e: e.t)
    corrupting: list[Any] = []  # applied events still corrupting measurements
    state: dict[str, Any] = {"counters": {}, "platform_log": []}
    loop = {"plant": plant, "sensors": sensors, "controller": controller, "state": state}
    tau_prev = np.zeros(3)
    k_done = 0
    completed = False
    try:
        for k in range(K):
            t = k * dt
            while pending and pending[0].t <= t + 1e-9:
                ev = pending.pop(0)
                ev.apply(loop)
                entry = {"t": t, "event": getattr(ev, "kind", type(ev).__name__)}
                if callable(getattr(ev, "describe", None)):
                    entry["description"] = ev.describe()
                entry["cells"] = [list(c) for c in plant.platform.cells]
                state["platform_log"].append(entry)
                if callable(getattr(ev, "corrupt", None)):
                    corrupting.append(ev)
            x = plant.x.copy()
            ym = sensors.measure(x)
            if corrupting:
                for ev in corrupting:
                    ym = np.asarray(ev.corrupt(t, ym), dtype=float)
                counters = state["counters"]
                counters["corrupted_measurements"] = counters.get("corrupted_measurements", 0) + 1
                corrupting = [ev for ev in corrupting
                              if t + dt < ev.t + float(getattr(ev, "duration", 0.0) or 0.0) - 1e-9]
            if measurement_hook is not None:
                ym = measurement_hook(t, ym)
            y = np.concatenate([ym, tau_prev])
            t0 = time.perf_counter()
            cmd = controller.step(t, y)
            t_step = time.perf_counter() - t0
            if not isinstance(cmd, Command):
                cmd = Command(forces=np.asarray(cmd, dtype=float))
            f_cmd = np.asarray(cmd.forces, dtype=float).reshape(-1)
            if f_cmd.shape[0] != plant.platform.n_thrusters:
                raise ValueError(f"controller returned {f_cmd.shape[0]} forces for "
                                 f"{plant.platform.n_thrusters} thrusters")
            f_applied = plant.advance(f_cmd, dt)
            tau_prev = plant._B @ f_applied
            n_now = f_cmd.shape[0]
            if n_now != buf["forces"].shape[1]:  # platform changed size: widen the log
                for key in ("forces", "forces_applied"):
                    old = buf[key]
                    new = np.full((K, max(n_now, old.shape[1])), np.nan)
                    new[:, : old.shape[1]] = old
                    buf[key] = new
            buf["t"][k] = t
            buf["x"][k] = x
            buf["x_ref"][k] = reference.state(t)
            buf["y"][k] = ym
            buf["forces"][k, :n_now] = f_cmd
            buf["forces_applied"][k, :n_now] = f_applied
            buf["tau_applied"][k] = tau_prev
            buf["tau"][k] = cmd.tau if cmd.tau is not None else tau_prev
            buf["saturated"][k] = bool(cmd.saturated)
            if cmd.x_hat is not None:
                buf["x_hat"][k] = cmd.x_hat
            if cmd.alpha is not None:
                a = np.atleast_1d(np.asarray(cmd.alpha, float))
                if a.shape[0] > alpha_buf.shape[1]:
                    wider = np.full((K, a.shape[0]), np.nan)
                    wider[:, : alpha_buf.shape[1]] = alpha_buf
                    alpha_buf = wider
                alpha_buf[k, : a.shape[0]] = a
            timing["step"][k] = t_step
            for key, val in cmd.timing.items():
                if key not in timing:
                    timing[key] = np.full(K, np.nan)
                timing[key][k] = val
            k_done = k + 1
            if progress is not None:
                progress(k_done / K)
        completed = True
    except KeyboardInterrupt:
        meta["interrupted"] = True
        meta["error"] = "interrupted (KeyboardInterrupt)"
    except Exception as exc:  # noqa: BLE001 - the run's data must survive any failure
        meta["error"] = f"{type(exc).__name__}: {exc}"
    meta["completed"] = completed
    alpha = alpha_buf[:k_done]
    sl = slice(0, k_done)
    xs = buf["x"][sl]
    cross = reference.cross_track(xs[:, 0], xs[:, 1]) if k_done else np.zeros(0)
    counters = dict(state["counters"])
    for key in ("solver_failures", "dropped_measurements", "rejected_measurements"):
        val = getattr(controller, key, None)
        if isinstance(val, (int, np.integer)):
            counters[key] = int(val)
    paths = getattr(controller, "sample_counts", None)  # native vs Python samples (LB-NMPC)
    if isinstance(paths, dict):
        counters.update({f"{k}_samples": int(v) for k, v in paths.items()})
    meta["counters"] = counters
    meta["events_applied"] = state["platform_log"]
    return RunResult(
        t=buf["t"][sl], x=xs, x_ref=buf["x_ref"][sl], y=buf["y"][sl], x_hat=buf["x_hat"][sl],
        alpha=alpha, tau=buf["tau"][sl], tau_applied=buf["tau_applied"][sl],
        forces=buf["forces"][sl], forces_applied=buf["forces_applied"][sl],
        saturated=buf["saturated"][sl], cross_track=cross,
        timing={k: v[sl] for k, v in timing.items()}, counters=counters, meta=meta,
    )
