"""Soak benchmark: LB-NMPC on L3 for a simulated hour of racetrack laps.

Paper sensor noise and a slowly varying water current (a ``current_change`` event every
``--current-every`` seconds following a slow sinusoid of amplitude ``--current-amp``).
Reports the mean tracking error of every lap and, per block of ``--block`` minutes, the
median and p99 controller step time, the process RSS, (with ``--tracemalloc``) the
Python heap traced by :mod:`tracemalloc`, and the learned alpha's range. Prints a table
and writes JSON. It asserts nothing: it is for spotting drift (error, step time, memory
or alpha creeping up over a long run).

Usage::

    PYTHONPATH=src python benchmarks/soak.py                 # one simulated hour
    PYTHONPATH=src python benchmarks/soak.py --minutes 10 --json soak10.json
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform as _platform
import resource
import sys
import time
import tracemalloc
from typing import Any

import numpy as np

from roboat.model.reference import Racetrack
from roboat.study.scenario import simulate


def rss_mb() -> float:
    """Current resident set size (MB); the peak (ru_maxrss) where /proc is missing."""
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError, IndexError):
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        return peak / 2**20 if sys.platform == "darwin" else peak / 2**10


def current_events(duration: float, every: float, amp: float, period: float) -> list[dict[str, Any]]:
    """``current_change`` tables every ``every`` s: E = amp sin(w t), N = amp/2 sin(w t + 1)."""
    w = 2 * math.pi / period
    return [{"t": float(t), "kind": "current_change",
             "current": [amp * math.sin(w * t), 0.5 * amp * math.sin(w * t + 1.0)]}
            for t in np.arange(every, duration + 1e-9, every)]


class _Probe:
    """Progress callback: memory at every block boundary (and at the end)."""

    def __init__(self, n_samples: int, dt: float, block_s: float, trace: bool):
        self.K, self.dt, self.block_s, self.trace = n_samples, dt, block_s, trace
        self.next_t = block_s
        self.rows: list[dict[str, float]] = []
        self.wall0 = time.perf_counter()

    def snapshot(self, t: float) -> None:
        row = {"t_s": t, "rss_mb": rss_mb(), "wall_s": time.perf_counter() - self.wall0}
        if self.trace:
            cur, peak = tracemalloc.get_traced_memory()
            row["traced_mb"], row["traced_peak_mb"] = cur / 2**20, peak / 2**20
        self.rows.append(row)

    def __call__(self, fraction: float) -> None:
        k = int(round(fraction * self.K))  # samples done
        t = k * self.dt
        if not self.rows:  # after the first sample: everything is imported and built
            self.snapshot(0.0)
        if k == self.K and len(self.rows) > 1 and self.rows[-1]["t_s"] >= t - self.dt - 1e-9:
            self.rows.pop()  # the last block ended one sample ago: it gets the final sample
            self.next_t -= self.block_s
        if t >= self.next_t - 1e-9 or k == self.K:
            self.snapshot(t)
            self.next_t += self.block_s


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=60.0, help="simulated minutes (default 60)")
    ap.add_argument("--block", type=float, default=5.0, help="block length in minutes (default 5)")
    ap.add_argument("--shape", default="L3", help="platform shape (default L3)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--current-amp", type=float, default=0.03, help="current amplitude (m/s)")
    ap.add_argument("--current-period", type=float, default=1200.0,
                    help="period of the current's sinusoid (s, default 1200)")
    ap.add_argument("--current-every", type=float, default=60.0,
                    help="seconds between current changes (default 60)")
    ap.add_argument("--tracemalloc", action="store_true",
                    help="also trace the Python heap (slows the run; step times grow)")
    ap.add_argument("--json", default="soak.json", help="output JSON file (default soak.json)")
    args = ap.parse_args(argv)
    if not (args.minutes > 0 and args.block > 0):
        ap.error("--minutes and --block must be > 0")

    duration = 60.0 * args.minutes
    lap_time = Racetrack().end_time
    laps = max(1, math.ceil(duration / lap_time - 1e-9))
    scenario = {"name": "soak", "seed": args.seed, "duration": duration,
                "platform": {"shape": args.shape}, "path": {"kind": "racetrack", "laps": laps},
                "events": current_events(duration, args.current_every, args.current_amp,
                                         args.current_period)}
    dt = 0.2
    K = int(math.floor(duration / dt + 1e-9)) + 1
    block_s = 60.0 * args.block
    if args.tracemalloc:
        tracemalloc.start()
    probe = _Probe(K, dt, block_s, args.tracemalloc)
    rss_before = rss_mb()
    wall0 = time.perf_counter()
    res = simulate(scenario, progress=probe)
    wall = time.perf_counter() - wall0
    if args.tracemalloc:
        tracemalloc.stop()

    t, e, step = res.t, res.error, res.timing["step"]
    alpha = res.alpha[:, 0] if res.alpha.size else np.full(res.n_samples, np.nan)
    lap_rows = []
    for i in range(laps):
        m = (t >= i * lap_time - 1e-9) & (t < (i + 1) * lap_time - 1e-9)
        if m.any():
            lap_rows.append({"lap": i + 1, "t0_s": i * lap_time, "mean_error_m": float(e[m].mean()),
                             "max_error_m": float(e[m].max()), "complete": bool(t[m][-1] >= (i + 1)
                                                                                 * lap_time - dt - 1e-9)})
    blocks = []
    n_blocks = len(probe.rows) - 1
    for b, snap in enumerate(probe.rows[1:]):
        m = (t >= b * block_s - 1e-9) & ((t < (b + 1) * block_s - 1e-9) | (b == n_blocks - 1))
        if not m.any():
            continue
        s = step[m][np.isfinite(step[m])] * 1e3
        blocks.append({"block": b + 1, "t0_min": b * args.block, "mean_error_m": float(e[m].mean()),
                       "step_ms_median": float(np.median(s)), "step_ms_p99": float(np.percentile(s, 99)),
                       "alpha_min": float(np.nanmin(alpha[m])), "alpha_max": float(np.nanmax(alpha[m])),
                       **{k: v for k, v in snap.items() if k not in ("t_s",)}})
    met = res.metrics()
    summary = {
        "completed": res.completed, "error": res.meta.get("error"), "simulated_s": float(t[-1]),
        "wall_s": wall, "realtime_factor": float(t[-1] / wall) if wall > 0 else None,
        "laps": laps, "lap_time_s": lap_time, "mean_error_m": met["mean_error_m"],
        "max_error_m": met["max_error_m"], "alpha_min": float(np.nanmin(alpha)),
        "alpha_max": float(np.nanmax(alpha)), "step_ms_median": met.get("step_ms_median"),
        "step_ms_p99": met.get("step_ms_p99"), "step_ms_max": met.get("step_ms_max"),
        "rss_mb_before_build": rss_before, "rss_mb_start": probe.rows[0]["rss_mb"],
        "rss_mb_end": probe.rows[-1]["rss_mb"],
        "counters": res.counters,
    }
    out = {"config": {**vars(args), "python": sys.version.split()[0],
                      "machine": _platform.machine()}, "summary": summary,
           "laps": lap_rows, "blocks": blocks}

    w = sys.stdout.write
    w(f"soak: {args.shape}, {args.minutes:g} simulated min ({laps} laps of {lap_time:.1f} s), "
      f"seed {args.seed}, current amp {args.current_amp:g} m/s every {args.current_every:g} s\n\n")
    w("lap  mean err (m)  max err (m)\n")
    for r in lap_rows:
        w(f"{r['lap']:3d}  {r['mean_error_m']:12.4f}  {r['max_error_m']:11.4f}"
          f"{'' if r['complete'] else '  (partial)'}\n")
    tr = args.tracemalloc
    w(f"\nblock  t0 (min)  mean err (m)  step median (ms)  step p99 (ms)  RSS (MB)"
      f"{'  traced (MB)' if tr else ''}  alpha min..max\n")
    for b in blocks:
        traced = f"  {b['traced_mb']:11.2f}" if tr else ""
        w(f"{b['block']:5d}  {b['t0_min']:8.0f}  {b['mean_error_m']:12.4f}  {b['step_ms_median']:16.3f}  "
          f"{b['step_ms_p99']:13.3f}  {b['rss_mb']:8.1f}{traced}"
          f"  {b['alpha_min']:.2f}..{b['alpha_max']:.2f}\n")
    w(f"\ncompleted {summary['completed']}, {summary['simulated_s']:.0f} s simulated in {wall:.1f} s wall "
      f"({summary['realtime_factor']:.0f}x real time); mean error {summary['mean_error_m']:.4f} m, "
      f"max {summary['max_error_m']:.4f} m; alpha {summary['alpha_min']:.2f}..{summary['alpha_max']:.2f}; "
      f"RSS {summary['rss_mb_start']:.1f} -> {summary['rss_mb_end']:.1f} MB; counters {res.counters}\n")
    with open(args.json, "w") as fh:
        json.dump(out, fh, indent=2, default=lambda v: None)
    w(f"written {args.json}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
