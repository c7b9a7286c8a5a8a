"""Closed-loop runner (Algorithm 1 around any controller) at the control rate."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from ..model.reference import Reference
from .. import interrupts
from ..control.command import Command, Controller
from ..model.results import RunResult
from .limits import check_run_size, diverged
from .bus import ThrusterBus
from .events import expand_events
from .plant import Plant
from .sensors import Sensors

__all__ = ["run_closed_loop"]


def _check_inputs(plant: Any, sensors: Any, controller: Any, reference: Any, duration: Any,
                  dt: Any, events: Any, measurement_hook: Any, progress: Any) -> None:
    """Python callers get the same care as scenario files: the argument is named."""
    for name, obj, attrs in (("plant", plant, ("advance", "x", "platform")),
                             ("sensors", sensors, ("measure",)),
                             ("controller", controller, ("step",)),
                             ("reference", reference, ("state", "cross_track"))):
        missing = [a for a in attrs if not hasattr(obj, a)]
        if missing:
            raise TypeError(f"run_closed_loop: {name} must have {', '.join(attrs)} (got "
                            f"{type(obj).__name__}, without {', '.join(missing)})")
    for name, v in (("duration", duration), ("dt", dt)):
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) \
                or not math.isfinite(float(v)) or v <= 0:
            raise ValueError(f"run_closed_loop: {name} must be a finite number of seconds > 0 "
                             f"(got {v!r})")
    if dt > duration:
        raise ValueError(f"run_closed_loop: dt = {dt:g} s is longer than the run (duration = "
                         f"{duration:g} s)")
    for i, ev in enumerate(events):
        t = getattr(ev, "t", None)
        if not callable(getattr(ev, "apply", None)) or isinstance(t, bool) \
                or not isinstance(t, (int, float)) or not math.isfinite(t) or t < 0:
            raise ValueError(f"run_closed_loop: events[{i}] must have a time t >= 0 (s) and "
                             f"apply(loop), e.g. roboat.sim.ThrusterFailure (got {ev!r})")
    for name, f in (("measurement_hook", measurement_hook), ("progress", progress)):
        if f is not None and not callable(f):
            raise TypeError(f"run_closed_loop: {name} must be callable or None (got {f!r})")


def _tau_bound(controller: Any) -> list[float] | None:
    """The controller's bound on |tau| per axis (N, N, N m), if it has one."""
    tm = getattr(controller, "tau_max", None)
    if tm is None:
        tm = getattr(getattr(controller, "mpc", None), "tau_max", None)
    if tm is None:
        return None
    a = np.broadcast_to(np.asarray(tm, dtype=float), (3,))
    return [float(v) for v in a] if np.all(np.isfinite(a)) else None


def _param_bounds(controller: Any) -> dict[str, list[float]] | None:
    """The learned parameters' bounds of the controller's estimator, by name, if known."""
    pb = getattr(controller, "param_bounds", None)
    if isinstance(pb, dict):
        return {str(n): [float(a), float(b)] for n, (a, b) in pb.items()}
    pset = getattr(getattr(controller, "mhe", None), "pset", None)
    names, lo, hi = (getattr(pset, k, None) for k in ("names", "lower", "upper"))
    if names is None or lo is None or hi is None or not (len(names) == len(lo) == len(hi)):
        return None
    return {str(n): [float(a), float(b)] for n, a, b in zip(names, lo, hi)}


def _failed_names(plant: Any) -> set[str]:
    names = getattr(plant.platform, "thruster_names", None)
    working = getattr(plant, "working", None)
    if names is None or working is None:
        return set()
    return {n for n, ok in zip(names, working) if not ok}


def _note_detections(controller: Any, plant: Any, t: float, seen: int,
                     fault_times: dict[str, float], log: list[dict[str, Any]]) -> int:
    """Append the thrusters the controller found failed since the last sample."""
    found = getattr(controller, "fault_log", None)  # [{t, thruster, name}] (LB-NMPC)
    if isinstance(found, list):
        found = [(f["thruster"], f["name"]) for f in found]
    else:  # any controller with a list of indices found failed
        found = getattr(controller, "detected_failures", None)
        if not isinstance(found, list):
            return seen
        names = getattr(plant.platform, "thruster_names", ())
        found = [(i, names[i] if 0 <= i < len(names) else f"thruster {i}") for i in found]
    if len(found) <= seen:
        return seen
    for idx, name in found[seen:]:
        t_fault = fault_times.get(name)
        again = any(f["thruster"] == name for f in log)
        log.append({"thruster": name, "index": int(idx), "t_found": round(t, 9), "t_fault": t_fault,
                    "delay_s": None if t_fault is None else round(t - t_fault, 9),
                    "true_failure": t_fault is not None, "again": again})
    return len(found)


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
    honest: bool | None = None,
    stop: Callable[[float], bool] | None = None,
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
    meta : dict, optional
        Copied into the result's ``meta``.
    honest : bool, optional
        Give the controller only what a boat can sense: ``y = [E, N, psi, r]`` (no tau:
        nobody measures it) and, if the controller has ``observe_thrusters(names,
        forces, announced)``, each thruster's echo of the previous sample (names
        ``h<id>_f<k>``, applied forces, hull ids announced by an unannounced latch)
        before ``step``. Commands are routed by name (``controller.thruster_names``, or
        its ``platform.thruster_names``) through a :class:`~roboat.sim.bus.ThrusterBus`,
        so a controller that was not told of a change still drives what is there. Default:
        on when the controller has ``observe_thrusters``, a platform change is unannounced
        (``latch``/``unlatch`` with ``known = false``, ``fails_after``) or the sensors have
        an ``antenna`` hull.
        The ``forces`` log then holds the commands the platform's thrusters received.
    stop : callable, optional
        ``stop(t) -> bool`` after each sample: True ends the run there (completed, with
        ``meta["stopped_at"]``), e.g. once a manoeuvre has done its job.

    Returns
    -------
    RunResult
        ``meta`` also holds ``completed``, ``error``, ``interrupted``, ``diverged``,
        ``tau_max`` (the controller's bound per axis at the start, if it has one),
        ``events_applied`` (time, kind, cells and ``tau_max`` after each event) and
        ``detected_faults`` (thruster name, time found, fault time and delay).

    Raises
    ------
    ValueError, TypeError
        An argument that cannot be run (named), or a run above the size caps of
        :mod:`roboat.sim.limits` (checked before anything is allocated).

    Notes
    -----
    A plant state that is not finite or not physical (:func:`roboat.sim.limits.diverged`)
    ends the run as failed (``completed = False``, ``diverged = True``); the samples
    before it are kept.
    """
    _check_inputs(plant, sensors, controller, reference, duration, dt, events, measurement_hook,
                  progress)
    K = check_run_size(float(duration), float(dt), plant.platform.n_thrusters)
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
    if _tau_bound(controller) is not None:
        meta["tau_max"] = _tau_bound(controller)
    if _param_bounds(controller) is not None:
        meta["param_bounds"] = _param_bounds(controller)
    detections: list[dict[str, Any]] = []
    fault_times: dict[str, float] = {}
    n_detected = len(getattr(controller, "detected_failures", None) or [])
    pending = expand_events(events, plant.platform) if events else []
    if honest is None:
        honest = (callable(getattr(controller, "observe_thrusters", None))
                  or getattr(sensors, "antenna", None) is not None
                  or any(getattr(e, "kind", "") in ("latch", "unlatch", "float_free")
                         and not e.known for e in pending))
    corrupting: list[Any] = []  # applied events still corrupting measurements
    state: dict[str, Any] = {"counters": {}, "platform_log": []}
    loop = {"plant": plant, "sensors": sensors, "controller": controller, "state": state}
    bus = ThrusterBus(plant) if honest else None
    if bus is not None:
        loop["bus"] = bus
        observe = getattr(controller, "observe_thrusters", None)
        echo: tuple[tuple[str, ...], np.ndarray] | None = None
        meta["honest"] = True
    if getattr(sensors, "antenna", None) is not None:  # the fix is a hull's, not the CM's
        meta["antenna"] = int(sensors.antenna)
    tau_prev = np.zeros(3)
    k_done = 0
    completed = False
    try:
        for k in range(K):
            t = k * dt
            while pending and pending[0].t <= t + 1e-9:
                ev = pending.pop(0)
                failed_before = _failed_names(plant)
                ev.apply(loop)
                entry = {"t": t, "event": getattr(ev, "kind", type(ev).__name__)}
                if callable(getattr(ev, "describe", None)):
                    entry["description"] = ev.describe()
                entry["cells"] = [list(c) for c in plant.platform.cells]
                if _tau_bound(controller) is not None:
                    entry["tau_max"] = _tau_bound(controller)
                for name in _failed_names(plant) - failed_before:
                    fault_times.setdefault(name, t)
                state["platform_log"].append(entry)
                if callable(getattr(ev, "corrupt", None)):
                    corrupting.append(ev)
            x = plant.x.copy()
            why = diverged(x)
            if why is not None:
                meta["diverged"] = True
                raise RuntimeError(f"diverged at t = {t:g} s: {why}")
            ym = sensors.measure(x, plant.platform) if bus is not None else sensors.measure(x)
            if corrupting:
                for ev in corrupting:
                    ym = np.asarray(ev.corrupt(t, ym), dtype=float)
                counters = state["counters"]
                counters["corrupted_measurements"] = counters.get("corrupted_measurements", 0) + 1
                corrupting = [ev for ev in corrupting
                              if t + dt < ev.t + float(getattr(ev, "duration", 0.0) or 0.0) - 1e-9]
            if measurement_hook is not None:
                ym = measurement_hook(t, ym)
            if bus is None:
                y = np.concatenate([ym, tau_prev])
            else:
                y = ym
                if observe is not None and echo is not None:
                    observe(echo[0], echo[1], bus.take_announced())
            t0 = time.perf_counter()
            cmd = controller.step(t, y)
            t_step = time.perf_counter() - t0
            if not isinstance(cmd, Command):
                cmd = Command(forces=np.asarray(cmd, dtype=float))
            f_cmd = np.asarray(cmd.forces, dtype=float).reshape(-1)
            if bus is not None:
                names = getattr(controller, "thruster_names", None)
                if names is None:
                    names = controller.platform.thruster_names  # type: ignore[attr-defined]
                f_cmd, f_det = bus.route(names, f_cmd)
            elif f_cmd.shape[0] != plant.platform.n_thrusters:
                raise ValueError(f"controller returned {f_cmd.shape[0]} forces for "
                                 f"{plant.platform.n_thrusters} thrusters")
            f_applied = plant.advance(f_cmd, dt)
            if bus is not None:
                echo = (bus.names, bus.echo(f_applied, f_det))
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
            n_detected = _note_detections(controller, plant, t, n_detected, fault_times, detections)
            k_done = k + 1
            if progress is not None:
                progress(k_done / K)
            interrupts.check()  # a signal that a guard swallowed stops the run here
            if stop is not None and stop(t):
                meta["stopped_at"] = t
                break
        completed = True
    except KeyboardInterrupt as exc:
        meta["interrupted"] = True
        meta["error"] = f"interrupted ({str(exc) or type(exc).__name__})"
    except Exception as exc:  # noqa: BLE001 - the run's data must survive any failure
        if interrupts.requested():  # a signal that surfaced as another error inside C code
            meta["interrupted"] = True
            meta["error"] = f"interrupted ({interrupts.requested()})"
        else:
            meta["error"] = str(exc) if meta.get("diverged") else f"{type(exc).__name__}: {exc}"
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
    meta["detected_faults"] = detections
    return RunResult(
        t=buf["t"][sl], x=xs, x_ref=buf["x_ref"][sl], y=buf["y"][sl], x_hat=buf["x_hat"][sl],
        alpha=alpha, tau=buf["tau"][sl], tau_applied=buf["tau_applied"][sl],
        forces=buf["forces"][sl], forces_applied=buf["forces_applied"][sl],
        saturated=buf["saturated"][sl], cross_track=cross,
        timing={k: v[sl] for k, v in timing.items()}, counters=counters, meta=meta,
    )
