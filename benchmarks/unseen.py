"""The default LB-NMPC on platforms, paths, speeds and currents that no issue names.

Each case runs, over the same sensor-noise seeds, the default controller (``lbnmpc``), its
oracle (the same controller with the model parameters frozen at the truth plant's values
and the current known: :func:`roboat.control.lbnmpc.oracle_parameters`), the EKF peer
(``estimator = "ekf"``) and the PID with a sway loop (``baseline_sway``), through the
scenario layer as a user's run would. The table gives each one's mean time-indexed error
(mean over seeds), the LB-NMPC's worst max error, and the ratios the control-quality issue
is judged by (lbnmpc / oracle <= 1.1; lbnmpc <= 0.025 m wherever the oracle is <= 0.022 m).
Then a 3 x 3 platform started at alpha0 = 1 on the paper racetrack (max error <= 0.15 m).

Usage::

    python benchmarks/unseen.py                  # 3 seeds per case, 10 for the 3x3 start
    python benchmarks/unseen.py --seeds 1 --start-seeds 3 --json unseen.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any

import numpy as np

from roboat.control.lbnmpc import oracle_parameters
from roboat.model.platform import Platform
from roboat.study.scenario import simulate

SHAPES: dict[str, list[tuple[int, int]]] = {
    "side_by_side": [(0, 0), (0, 1)],
    "back_to_front": [(0, 0), (1, 0)],
    "single": [(0, 0)],
    "L3": [(0, 0), (1, 0), (1, 1)],
    "wide3": [(0, 0), (0, 1), (0, 2)],
    "T4": [(0, 0), (1, 0), (2, 0), (1, 1)],
    "sq2x2": [(0, 0), (1, 0), (0, 1), (1, 1)],
    "line4": [(0, 0), (1, 0), (2, 0), (3, 0)],
    "plus5": [(1, 0), (0, 1), (1, 1), (2, 1), (1, 2)],
    "S6": [(0, 0), (1, 0), (1, 1), (2, 1), (2, 2), (3, 2)],
    "U7": [(0, 0), (0, 1), (0, 2), (1, 0), (2, 0), (2, 1), (2, 2)],
    "L8": [(0, 0), (1, 0), (2, 0), (3, 0), (0, 1), (0, 2), (0, 3), (1, 3)],
    "sq3x3": [(i, j) for i in range(3) for j in range(3)],
}

PATHS: dict[str, dict[str, Any]] = {
    "race": {"kind": "racetrack"},
    "eight": {"kind": "figure8", "radius": 2.0},
    "wp": {"kind": "waypoints", "corner_radius": 1.0,
           "points": [[0, 0], [6, 0], [6, 4], [1, 5], [-2, 2], [0, 0.5]]},
}

# (shape, path, speed m/s, current [E, N] m/s): every hull count 1-9, all three paths,
# speeds 0.1-0.5, still water and currents up to 0.1 m/s from several directions
CASES: list[tuple[str, str, float, tuple[float, float]]] = [
    ("side_by_side", "wp", 0.10, (0.0, 0.0)),
    ("wide3", "race", 0.30, (0.07, 0.07)),
    ("T4", "eight", 0.20, (0.0, 0.0)),
    ("sq2x2", "wp", 0.50, (-0.1, 0.0)),
    ("plus5", "eight", 0.30, (0.0, -0.07)),
    ("S6", "wp", 0.40, (0.0, 0.1)),
    ("U7", "race", 0.20, (0.05, -0.05)),
    ("L8", "race", 0.10, (0.0, 0.0)),
    ("sq3x3", "eight", 0.25, (-0.06, 0.06)),
    ("line4", "race", 0.50, (0.0, 0.0)),
    ("L3", "wp", 0.20, (0.1, 0.0)),
    ("single", "eight", 0.50, (0.0, 0.0)),
    ("back_to_front", "race", 0.35, (0.0, -0.1)),
    ("sq3x3", "race", 0.20, (0.0, 0.0)),
]

VARIANTS = ("lbnmpc", "oracle", "lbnmpc_ekf", "baseline_sway")


def _controller(variant: str, cells: list[tuple[int, int]], current: tuple[float, float]) -> dict[str, Any]:
    if variant == "lbnmpc":
        return {"kind": "lbnmpc"}
    if variant == "lbnmpc_ekf":
        return {"kind": "lbnmpc", "estimator": "ekf"}
    if variant == "oracle":
        p = oracle_parameters(Platform.from_cells(cells), current=current)
        return {"kind": "lbnmpc", "freeze_alpha": True, "alpha0": [float(v) for v in p]}
    if variant == "baseline_sway":
        return {"kind": "baseline", "sway": True}
    raise ValueError(f"variant must be one of {VARIANTS} (got {variant!r})")


def run_case(shape: str, path: str, speed: float, current: tuple[float, float], variant: str,
             seed: int) -> dict[str, float]:
    """One run: mean and max time-indexed error (m)."""
    cells = SHAPES[shape]
    sc = {"name": f"{shape}_{path}_{variant}_{seed}", "seed": seed,
          "platform": {"cells": [list(c) for c in cells]},
          "path": {**PATHS[path], "speed": speed},
          "disturbance": {"current": list(current)},
          "controller": _controller(variant, cells, current)}
    r = simulate(sc)
    if not r.completed:
        return {"mean": float("nan"), "max": float("nan")}
    return {"mean": float(np.mean(r.error)), "max": float(np.max(r.error))}


def start_3x3(seed: int) -> dict[str, float]:
    """The 3 x 3 platform started at alpha0 = 1 on the paper racetrack."""
    cells = SHAPES["sq3x3"]
    r = simulate({"name": f"start3x3_{seed}", "seed": seed,
                  "platform": {"cells": [list(c) for c in cells]}, "path": {"kind": "racetrack"}})
    return {"mean": float(np.mean(r.error)), "max": float(np.max(r.error))}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=3, help="sensor-noise seeds per case")
    ap.add_argument("--start-seeds", type=int, default=10, help="seeds of the 3x3 start")
    ap.add_argument("--json", default=None, help="write every row to this file")
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    rows: list[dict[str, Any]] = []
    print(f"{'platform (hulls)':>18} {'path':>5} {'m/s':>4} {'current':>13} "
          + " ".join(f"{v:>13}" for v in VARIANTS) + f" {'lb max':>6} {'lb/oracle':>9} {'ekf/oracle':>10}")
    for shape, path, speed, current in CASES:
        res = {v: [run_case(shape, path, speed, current, v, s) for s in range(a.seeds)] for v in VARIANTS}
        mean = {v: float(np.mean([r["mean"] for r in rs])) for v, rs in res.items()}
        worst = float(np.max([r["max"] for r in res["lbnmpc"]]))
        row = {"shape": shape, "hulls": len(SHAPES[shape]), "path": path, "speed": speed,
               "current": list(current), **{f"mean_{v}": m for v, m in mean.items()},
               "max_lbnmpc": worst, "ratio": mean["lbnmpc"] / mean["oracle"],
               "ratio_ekf": mean["lbnmpc_ekf"] / mean["oracle"]}
        rows.append(row)
        print(f"{shape + ' (' + str(len(SHAPES[shape])) + ')':>18} {path:>5} {speed:>4.2f} "
              f"{'(' + format(current[0], '.2f') + ', ' + format(current[1], '.2f') + ')':>13} "
              + " ".join(f"{mean[v]:>13.4f}" for v in VARIANTS)
              + f" {worst:>6.3f} {row['ratio']:>9.2f} {row['ratio_ekf']:>10.2f}")
        sys.stdout.flush()
    ratios = np.array([r["ratio"] for r in rows])
    small = [r for r in rows if r["mean_oracle"] <= 0.022]
    print(f"\nlbnmpc / oracle: median {np.median(ratios):.2f}, range {ratios.min():.2f}-{ratios.max():.2f}, "
          f"<= 1.1 in {int(np.sum(ratios <= 1.1))} of {len(rows)}; lbnmpc <= 0.025 m where the oracle "
          f"is <= 0.022 m: {sum(r['mean_lbnmpc'] <= 0.025 for r in small)} of {len(small)}; "
          f"lbnmpc below baseline_sway: {sum(r['mean_lbnmpc'] < r['mean_baseline_sway'] for r in rows)} of {len(rows)}")
    starts = [start_3x3(s) for s in range(a.start_seeds)]
    mx = np.array([s["max"] for s in starts])
    print(f"3x3 from alpha0 = 1, paper racetrack, {len(starts)} seeds: max error per seed "
          + ", ".join(f"{v:.3f}" for v in mx)
          + f"; median {np.median(mx):.3f}, <= 0.15 m in {int(np.sum(mx <= 0.15))}; mean error "
          f"{np.mean([s['mean'] for s in starts]):.4f}")
    print(f"(total {time.perf_counter() - t0:.0f} s)")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump({"cases": rows, "start_3x3": starts}, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
