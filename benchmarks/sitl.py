"""SITL against `roboat run`: tracking error, end-to-end latency, overruns, lost commands.

    python benchmarks/sitl.py [SCENARIO.toml] [--rates 1,20] [--seed S] [--domain D] [--out DIR]

For each rate, `roboat sitl` runs the scenario (node and sim-node as two processes on the
loopback Cyclone DDS configuration) and the same scenario and seed run by `roboat run`
(`simulate`, no middleware) in the same invocation is the reference. Latency = odometry
written by the simulator -> `<ns>/thrust` written by the node (median, p99, max over every
sample), and on the wire = -> received back by the simulator; the controller's own feedback
time from the node's log is printed beside it.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("scenario", nargs="?", default=str(ROOT / "examples" / "racetrack_L3.toml"))
    ap.add_argument("--rates", default="1,20")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--domain", type=int, default=90)
    ap.add_argument("--duration", type=float, default=None)
    ap.add_argument("--out", default="/tmp/roboat_sitl_bench")
    ap.add_argument("--rt-priority", type=int, default=None)
    a = ap.parse_args()
    from dataclasses import replace

    from roboat.runtime.sitl import run_sitl
    from roboat.study.scenario import load_scenario, simulate

    sc = replace(load_scenario(a.scenario), seed=a.seed)
    if a.duration:
        sc = replace(sc, duration=a.duration)
    t0 = time.perf_counter()
    ref = simulate(sc).metrics()
    print(f"roboat run ({sc.name}, seed {a.seed}): mean error {ref['mean_error_m']:.4f} m "
          f"({time.perf_counter() - t0:.1f} s)")
    rows = []
    for rate in [float(r) for r in a.rates.split(",")]:
        out = Path(a.out) / f"rate{rate:g}{'_rt' if a.rt_priority else ''}"
        t0 = time.perf_counter()
        res, fig = run_sitl(a.scenario, out, rate=rate, domain=a.domain, seed=a.seed, duration=a.duration,
                            rt_priority=a.rt_priority)
        m = res.metrics()
        node = json.loads((out / "node_log.json").read_text())
        fb = [s["feedback_s"] * 1e3 for s in node["samples"] if s["feedback_s"] is not None]
        rel = m["mean_error_m"] / ref["mean_error_m"] - 1.0
        row = {"rate": rate, "mean_error_m": m["mean_error_m"], "vs_run": rel,
               "wall_s": time.perf_counter() - t0, **{k: v for k, v in fig.items() if not isinstance(v, dict)},
               "feedback_ms_median": float(np.median(fb)), "feedback_ms_p99": float(np.percentile(fb, 99))}
        rows.append(row)
        print(f"sitl --rate {rate:g}: mean error {m['mean_error_m']:.4f} m ({100 * rel:+.1f} % vs run), "
              f"{fig['commands']} commands, {fig['overruns']} overruns, {fig['lost_commands']} lost, "
              f"{fig['samples_without_odometry']} samples without odometry; latency odom -> thrust "
              f"median {fig['latency_ms_median']:.3f} ms p99 {fig['latency_ms_p99']:.3f} ms max "
              f"{fig['latency_ms_max']:.3f} ms; on the wire median {fig['wire_latency_ms_median']:.3f} ms "
              f"p99 {fig['wire_latency_ms_p99']:.3f} ms; controller feedback median "
              f"{row['feedback_ms_median']:.3f} ms p99 {row['feedback_ms_p99']:.3f} ms "
              f"({row['wall_s']:.0f} s wall)")
    (Path(a.out) / "summary.json").write_text(json.dumps({"run": ref, "sitl": rows}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
