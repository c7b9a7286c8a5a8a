"""Configuration discovery in scenario runs and the ``roboat discover`` manoeuvre.

A scenario with a ``[discovery]`` table (:mod:`roboat.study.scenario`) is an honest run:
the position fix is taken at the antenna hull, the thrust echo is per thruster, and the
controller is wrapped by a :class:`~roboat.control.discovery.LayoutSupervisor` that
starts from the true layout (``told``), from the latch reports (``reports``) or from
nothing (``motion``). :func:`discover` runs the short identification manoeuvre of
``roboat discover``: hold the start pose (or track the path) while identifying the
layout from motion, and stop when it is found.
"""

from __future__ import annotations

import time
from dataclasses import asdict, replace
from typing import Any

import numpy as np

from ..control.discovery import (DiscoveryOptions, LatchReportError, LayoutSupervisor,
                                 canonical_cells, classify, guess_platform, latch_reports,
                                 platform_from_reports)
from ..model.platform import Platform
from ..model.reference import Reference
from ..sim.events import expand_events

__all__ = ["check_discovery", "build_supervisor", "antenna_of", "discover", "hold_pose"]


def antenna_of(sc: Any, platform: Platform) -> int:
    """The antenna hull of a scenario: ``[sensors] antenna``, else (with discovery) the
    smallest hull id."""
    a = sc.sensors.antenna
    return int(min(platform.hull_ids)) if a is None else int(a)


def _reports_layout(sc: Any, platform: Platform, antenna: int) -> Platform:
    d = sc.discovery
    if d.reports is None:
        reports: dict[Any, dict[str, int]] = latch_reports(platform)  # what the latches sense
    else:
        reports = {}
        for k, r in enumerate(d.reports):
            if "hull" not in r:
                raise LatchReportError(f"discovery.reports[{k}] has no hull (the reporting hull's id)")
            reports[r["hull"]] = {s: v for s, v in r.items() if s != "hull"}
    return platform_from_reports(reports, anchor=antenna, hull=platform.hull)


def check_discovery(sc: Any) -> None:
    """Scenario checks of the antenna and discovery keys (:class:`ScenarioError` naming
    the key)."""
    from .scenario import ScenarioError

    if sc.sensors.antenna is None and sc.discovery is None:
        return
    platform = sc.build_platform()
    antenna = antenna_of(sc, platform)
    if antenna not in platform.hull_ids:
        raise ScenarioError(f"{sc.source}: sensors.antenna must be one of the platform's hull "
                            f"ids {list(platform.hull_ids)} (got {antenna})")
    for ev in expand_events(sc.events, platform):
        if getattr(ev, "kind", "") in ("unlatch", "float_free") and ev.hull == antenna:
            raise ScenarioError(f"{sc.source}: events: hull {antenna} carries the antenna "
                                f"(sensors.antenna) and cannot leave the platform ({ev.describe()})")
    if sc.discovery is not None and sc.discovery.start == "reports":
        try:
            _reports_layout(sc, platform, antenna)
        except LatchReportError as exc:
            raise ScenarioError(f"{sc.source}: discovery.reports: {exc}") from None
    if sc.discovery is not None:
        try:
            options_of(sc)
        except ValueError as exc:
            raise ScenarioError(f"{sc.source}: {exc}") from None
    if sc.discovery is not None and sc.controller.kind != "lbnmpc":
        raise ScenarioError(f"{sc.source}: [discovery] needs controller.kind = \"lbnmpc\" "
                            f"(got \"{sc.controller.kind}\")")


def options_of(sc: Any) -> DiscoveryOptions:
    """The :class:`DiscoveryOptions` of a scenario's ``[discovery]`` table and sensors."""
    d = asdict(sc.discovery)
    keep = {k: v for k, v in d.items() if k not in ("start", "reports") and v is not None}
    return DiscoveryOptions(yaw_rate_std=max(sc.sensors.yaw_rate_std, 1e-4), **keep)


def build_supervisor(sc: Any, platform: Platform, reference: Reference,
                     start: str | None = None) -> LayoutSupervisor:
    """The LB-NMPC of ``[controller]`` wrapped by a supervisor starting as ``[discovery]``
    says (or as ``start`` overrides)."""
    antenna = antenna_of(sc, platform)
    how = start or sc.discovery.start
    opt = options_of(sc)
    if how == "motion":
        inner = sc.build_controller(guess_platform(platform.hull_ids, platform.hull), reference)
        return LayoutSupervisor(inner, antenna, hull_ids=platform.hull_ids, options=opt, seed=sc.seed + 2)
    layout = platform if how == "told" else _reports_layout(sc, platform, antenna)
    inner = sc.build_controller(layout, reference)
    return LayoutSupervisor(inner, antenna, layout=layout, options=opt, seed=sc.seed + 2)


def hold_pose(pose: Any) -> Reference:
    """A reference that holds ``pose`` [E, N, psi] (station keeping)."""
    return Reference([(1e-6, 0.0)], speed=1.0, start=tuple(float(v) for v in pose))


def discover(sc: Any, timeout: float = 30.0, track: bool = False) -> dict[str, Any]:
    """The identification manoeuvre: the scenario's platform (the simulator's truth) holds
    where it starts (the antenna's position and the heading; ``track``: follows the path) while the supervisor identifies the layout
    from motion; stops at the first layout found or after ``timeout`` seconds.

    Returns
    -------
    dict
        ``found`` (bool), ``cells`` (``{hull id: [i, j]}``, translated to start at 0),
        ``confidence``, ``time_s``, ``alternatives`` (candidates it could not tell apart,
        with their posterior), ``truth`` (the simulated layout) and ``verdict``
        (correct / equivalent / wrong / undecided), ``max_drift_m`` and
        ``max_heading_change_rad`` (how far the manoeuvre moved the centre of mass and
        turned the platform), ``samples``, ``wall_s``.
    """
    from ..sim import Plant, Sensors, run_closed_loop
    from .scenario import ScenarioError

    if sc.discovery is None:
        sc = replace(sc, discovery=_default_discovery())
    platform = sc.build_platform()
    path = sc.build_reference()
    x0 = np.concatenate([path.start_pose + np.asarray(sc.initial.offset), np.zeros(3)])
    antenna = antenna_of(sc, platform)
    if track:
        reference = path
    else:  # "stay where you are": the point the controller tracks until it knows more
        o = platform.hull_offsets[platform.index_of(antenna)]
        c, s_ = np.cos(x0[2]), np.sin(x0[2])
        reference = hold_pose([x0[0] + c * o[0] - s_ * o[1], x0[1] + s_ * o[0] + c * o[1], x0[2]])
    sup = build_supervisor(sc, platform, reference, start="motion")
    d = sc.disturbance
    plant = Plant(platform, x0, dt=sc.plant.dt, current=d.current, thruster_lag=d.thruster_lag,
                  reverse_efficiency=d.reverse_efficiency,
                  quadratic_drag=None if d.quadratic_drag is None else np.array(d.quadratic_drag))
    sensors = Sensors(**{**asdict(sc.sensors), "antenna": sup.antenna}, seed=sc.seed)

    if not (timeout > 0):
        raise ScenarioError(f"timeout must be > 0 s (got {timeout!r})")
    t0 = time.perf_counter()
    res = run_closed_loop(plant, sensors, sup, reference, timeout, dt=sc.controller.dt,
                          honest=True, stop=lambda t: bool(sup.findings))
    wall = time.perf_counter() - t0
    found = sup.findings[0] if sup.findings else None
    out: dict[str, Any] = {
        "found": found is not None, "antenna": sup.antenna,
        "truth": {h: list(c) for h, c in sorted(canonical_cells(platform).items())},
        "verdict": classify(found.layout if found else None, platform),
        "max_drift_m": float(np.nanmax(np.hypot(*(res.x[:, :2] - res.x[0, :2]).T))) if res.n_samples else None,
        "max_heading_change_rad": float(np.nanmax(np.abs(res.x[:, 2] - res.x[0, 2]))) if res.n_samples else None,
        "samples": res.n_samples, "wall_s": wall,
    }
    if found is not None:
        out.update(cells={h: list(c) for h, c in sorted(canonical_cells(found.layout).items())},
                   confidence=found.confidence, time_s=found.t - found.since,
                   alternatives=[{"cells": {h: list(c) for h, c in sorted(canonical_cells(p).items())},
                                  "posterior": q} for p, q in found.alternatives])
    else:
        top = sup.candidates()
        out.update(cells=None, confidence=top[0][1] if top else 0.0, time_s=None,
                   alternatives=[{"cells": {h: list(c) for h, c in sorted(canonical_cells(p).items())},
                                  "posterior": q} for p, q in top])
    return out


def _default_discovery() -> Any:
    from .scenario import DiscoveryConfig

    return DiscoveryConfig()
