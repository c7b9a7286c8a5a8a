"""Configuration discovery benchmark: identification from motion and unannounced events.

Random connected platforms (``random_platform``: grown one random free cell at a time, ids
shuffled over the cells; the antenna on hull 0), random paths (racetracks and figure
eights of random size, speed, direction and start heading), random event times; paper
sensor noise; every run goes through the scenario layer as a user's would.

* **Identification** (``--sizes``, ``--seeds`` per size): ``[discovery] start = "motion"``
  while tracking; the first layout reported within 20 s is correct / equivalent / wrong,
  else undecided; also the time to decide and whether any wrong layout was ever
  reported (at the confidence threshold) during the run.
* **Unannounced events** (``--event-seeds`` per kind): each event (``latch``, ``unlatch``,
  a ``latch`` that ``fails_after`` T) runs twice, told and unannounced, on the same seed:
  detection time, mean and peak error over the 20 s after the event, and whether the
  unannounced run is within 1.2 x (+1 cm) of the told run's mean and 0.10 m of its peak.
* **Nominal** (``--event-seeds`` runs): the supervisor on a told platform with nothing
  happening, against plain LB-NMPC measuring the centre of mass: what the antenna and the
  watch probe cost.

Usage::

    PYTHONPATH=src python benchmarks/discovery.py                      # full tables
    PYTHONPATH=src python benchmarks/discovery.py --seeds 10 --event-seeds 10 --json out.json
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from typing import Any

import numpy as np

from roboat.control.discovery import classify, random_platform, unlatch_candidates
from roboat.control.discovery.layout import free_cells
from roboat.model.platform import Platform
from roboat.study.scenario import simulate


OPTIONS: dict[str, Any] = {}
"""Extra [discovery] settings for every run (``--set key=value``)."""


def random_path(rng: np.random.Generator) -> dict[str, Any]:
    """A racetrack or figure eight of random size, speed, direction and heading."""
    speed = float(rng.uniform(0.15, 0.3))
    start = [0.0, 0.0, float(rng.uniform(-math.pi, math.pi))]
    if rng.random() < 0.6:
        return {"kind": "racetrack", "speed": speed, "straight": float(rng.uniform(2, 8)),
                "radius": float(rng.uniform(1.0, 3.0)), "direction": str(rng.choice(["cw", "ccw"])),
                "laps": 3, "start": start}
    return {"kind": "figure8", "speed": speed, "radius": float(rng.uniform(1.2, 3.0)), "laps": 3,
            "start": start}


def _cells(p: Platform) -> list[list[int]]:
    return [list(p.cell_of(h)) for h in range(p.n_hulls)]


def _layout(cells: dict[Any, list[int]]) -> Platform:
    return Platform.from_hull_map({int(h): tuple(c) for h, c in cells.items()})


def identification(n: int, seed: int, horizon: float = 20.0) -> dict[str, Any]:
    rng = np.random.default_rng(10_000 * n + seed)
    truth = random_platform(n, rng)
    sc = {"name": f"id{n}_{seed}", "seed": seed, "duration": horizon + 10.0,
          "platform": {"cells": _cells(truth)}, "path": random_path(rng),
          "sensors": {"antenna": 0}, "discovery": {"start": "motion", **OPTIONS}}
    t0 = time.perf_counter()
    r = simulate(sc)
    wall = time.perf_counter() - t0
    if not r.completed:
        raise RuntimeError(f"identification n={n} seed {seed} failed: {r.meta.get('error')}")
    reports = [e for e in r.meta["discovery"]["log"] if e["kind"] == "identified"]
    verdicts = [classify(_layout(e["cells"]), truth) for e in reports]
    first = next((k for k, e in enumerate(reports) if e["t"] <= horizon + 1e-9), None)
    return {"n": n, "seed": seed, "completed": r.completed,
            "verdict": "undecided" if first is None else verdicts[first],
            "t_decide": None if first is None else reports[first]["t"],
            "confidence": None if first is None else reports[first]["confidence"],
            "any_wrong": any(v == "wrong" for v in verdicts), "reports": len(reports),
            "mean_error_after": float(np.mean(r.error[r.t >= reports[first]["t"] + 5]))
            if first is not None and np.any(r.t >= reports[first]["t"] + 5) else None,
            "wall_s": wall}


def event_pair(kind: str, seed: int) -> dict[str, Any] | None:
    rng = np.random.default_rng(20_000 + 1000 * ["latch", "unlatch", "failed"].index(kind) + seed)
    n = int(rng.integers(2, 8))
    truth = random_platform(n, rng)
    te = float(np.round(rng.uniform(25.0, 70.0), 1))
    base = {"seed": seed, "platform": {"cells": _cells(truth)}, "path": random_path(rng),
            "sensors": {"antenna": 0}, "discovery": {"start": "told", **OPTIONS}}
    t_event = te
    if kind == "unlatch":
        cand = unlatch_candidates(truth, keep=[0])
        if not cand:
            return None
        h = int(cand[int(rng.integers(len(cand)))][0])
        told = [{"t": te, "kind": "unlatch", "hull": h}]
        unk = [{"t": te, "kind": "unlatch", "hull": h, "known": False}]
    else:
        cells = free_cells(truth)
        c = [int(v) for v in cells[int(rng.integers(len(cells)))]]
        if kind == "latch":
            told = [{"t": te, "kind": "latch", "cell": c}]
            unk = [{"t": te, "kind": "latch", "cell": c, "known": False}]
        else:
            after = float(np.round(rng.uniform(3.0, 15.0), 1))
            told = [{"t": te, "kind": "latch", "cell": c}, {"t": te + after, "kind": "unlatch", "hull": n}]
            unk = [{"t": te, "kind": "latch", "cell": c, "fails_after": after}]
            t_event = te + after
    dur = t_event + 25.0
    out: dict[str, Any] = {"kind": kind, "n": n, "seed": seed, "t_event": t_event}
    for label, ev in (("told", told), ("unannounced", unk)):
        r = simulate({**base, "name": f"{kind}{seed}_{label}", "duration": dur, "events": ev})
        if not r.completed:
            raise RuntimeError(f"{kind} seed {seed} ({label}) failed: {r.meta.get('error')}")
        w = (r.t >= t_event - 1e-9) & (r.t < t_event + 20.0)
        out[f"mean_{label}"] = float(np.mean(r.error[w]))
        out[f"peak_{label}"] = float(np.max(r.error[w]))
        out[f"completed_{label}"] = r.completed
        if label == "unannounced":
            found = [e for e in r.meta["discovery"]["log"]
                     if e["kind"] in ("latched", "unlatched") and e["t"] >= t_event - 1e-9]
            out["t_detect"] = found[0]["t"] - t_event if found else None
            out["wrong_layout"] = bool(found) and not _right_after(found[0], truth, ev)
            out["misfits"] = sum(e["kind"] == "misfit" for e in r.meta["discovery"]["log"])
    out["ok_mean"] = out["mean_unannounced"] <= 1.2 * out["mean_told"] + 0.01
    out["ok_peak"] = out["peak_unannounced"] <= out["peak_told"] + 0.10
    return out


def _right_after(entry: dict[str, Any], truth: Platform, events: list[dict[str, Any]]) -> bool:
    p = truth
    for ev in events:
        if ev["kind"] == "latch":
            p = p.with_hull(tuple(ev["cell"]))
            if "fails_after" in ev:
                p = p.without_hull_id(max(p.hull_ids))
        else:
            p = p.without_hull_id(ev["hull"])
    return classify(_layout(entry["cells"]), p) in ("correct", "equivalent")


def nominal(seed: int) -> dict[str, Any]:
    rng = np.random.default_rng(30_000 + seed)
    truth = random_platform(int(rng.integers(2, 8)), rng)
    base = {"seed": seed, "platform": {"cells": _cells(truth)}, "path": random_path(rng),
            "duration": 90.0}
    plain = simulate({**base, "name": "plain"})
    sup = simulate({**base, "name": "supervised", "sensors": {"antenna": 0},
                    "discovery": {"start": "told", **OPTIONS}})
    events = [e["kind"] for e in sup.meta["discovery"]["log"]]
    tail = plain.t >= 20.0
    return {"n": truth.n_hulls, "seed": seed, "plain": float(np.mean(plain.error[tail])),
            "supervised": float(np.mean(sup.error[tail])), "false_findings": len(events),
            "probe_rms_N": float(np.sqrt(np.nanmean((sup.forces_applied - plain.forces_applied) ** 2)))}


def _fmt(v: Any, spec: str = ".3f") -> str:
    return "-" if v is None else format(v, spec)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default="2-8", help="hull counts, e.g. 2-8 or 3,5")
    ap.add_argument("--seeds", type=int, default=40, help="identification runs per size")
    ap.add_argument("--event-seeds", type=int, default=40, help="runs per event kind")
    ap.add_argument("--only", choices=("ident", "events", "nominal"), default=None)
    ap.add_argument("--json", default=None, help="write every row to this file")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a [discovery] setting for every run, e.g. --set watch=0.1")
    ap.add_argument("--kinds", default="latch,unlatch,failed", help="event kinds to run")
    a = ap.parse_args(argv)
    for item in a.set:
        k, _, v = item.partition("=")
        OPTIONS[k.strip()] = json.loads(v)
    if "-" in a.sizes:
        lo, hi = (int(v) for v in a.sizes.split("-"))
        sizes = list(range(lo, hi + 1))
    else:
        sizes = [int(v) for v in a.sizes.split(",")]
    rows: dict[str, list[dict[str, Any]]] = {"identification": [], "events": [], "nominal": []}
    t_all = time.perf_counter()
    if a.only in (None, "ident"):
        print("Identification from motion while tracking (first report within 20 s)")
        print(f"{'hulls':>5} {'runs':>4} {'correct':>7} {'equiv':>5} {'wrong':>5} {'undec':>5} "
              f"{'ok %':>6} {'t med':>6} {'t p90':>6} {'t max':>6} {'wrong ever':>10} {'err after':>9}")
        for n in sizes:
            rs = [identification(n, s) for s in range(a.seeds)]
            rows["identification"] += rs
            c = {k: sum(r["verdict"] == k for r in rs) for k in ("correct", "equivalent", "wrong", "undecided")}
            td = np.array([r["t_decide"] for r in rs if r["t_decide"] is not None])
            ea = [r["mean_error_after"] for r in rs if r["mean_error_after"] is not None]
            print(f"{n:>5} {len(rs):>4} {c['correct']:>7} {c['equivalent']:>5} {c['wrong']:>5} "
                  f"{c['undecided']:>5} {100 * (c['correct'] + c['equivalent']) / len(rs):>6.1f} "
                  f"{_fmt(np.median(td) if td.size else None, '.1f'):>6} "
                  f"{_fmt(np.percentile(td, 90) if td.size else None, '.1f'):>6} "
                  f"{_fmt(td.max() if td.size else None, '.1f'):>6} "
                  f"{sum(r['any_wrong'] for r in rs):>10} {_fmt(np.mean(ea) if ea else None):>9}")
            sys.stdout.flush()
    if a.only in (None, "events"):
        print("\nUnannounced events vs the same run told (20 s after the event; hulls 2-7 before it)")
        print(f"{'event':>8} {'runs':>4} {'det med':>7} {'det max':>7} {'<=3s':>5} {'wrong':>5} "
              f"{'mean told':>9} {'mean unk':>8} {'ratio med':>9} {'ok mean':>7} "
              f"{'peak told':>9} {'peak unk':>8} {'ok peak':>7}")
        for kind in a.kinds.split(","):
            rs = [r for r in (event_pair(kind, s) for s in range(a.event_seeds)) if r is not None]
            rows["events"] += rs
            td = np.array([math.inf if r["t_detect"] is None else r["t_detect"] for r in rs])
            limit = 5.0 if kind == "failed" else 3.0
            print(f"{kind:>8} {len(rs):>4} {np.median(td):>7.1f} {td.max():>7.1f} "
                  f"{int(np.sum(td <= limit)):>5} {sum(r['wrong_layout'] for r in rs):>5} "
                  f"{np.mean([r['mean_told'] for r in rs]):>9.3f} "
                  f"{np.mean([r['mean_unannounced'] for r in rs]):>8.3f} "
                  f"{np.median([r['mean_unannounced'] / r['mean_told'] for r in rs]):>9.2f} "
                  f"{sum(r['ok_mean'] for r in rs):>7} "
                  f"{np.mean([r['peak_told'] for r in rs]):>9.3f} "
                  f"{np.mean([r['peak_unannounced'] for r in rs]):>8.3f} {sum(r['ok_peak'] for r in rs):>7}")
            sys.stdout.flush()
        print("(<=3s: detected within 3 s; 5 s for the failed latch, counted from floating free)")
    if a.only in (None, "nominal"):
        rs = [nominal(s) for s in range(a.event_seeds)]
        rows["nominal"] = rs
        print("\nNominal (told, nothing happens, 20-90 s): plain LB-NMPC measuring the CM vs the "
              "supervisor with the antenna on hull 0 and the watch probe")
        print(f"  runs {len(rs)}: mean error plain {np.mean([r['plain'] for r in rs]):.4f} m, "
              f"supervised {np.mean([r['supervised'] for r in rs]):.4f} m; findings in runs where "
              f"nothing happened: {sum(r['false_findings'] for r in rs)}; probe thrust RMS "
              f"{np.mean([r['probe_rms_N'] for r in rs]):.1f} N per thruster")
    print(f"\n(total {time.perf_counter() - t_all:.0f} s)")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(rows, fh, indent=1, default=float)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
