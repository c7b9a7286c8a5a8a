"""Fault table: LB-NMPC on L3 with each fault event at 30 s, over seeds (default 6).

    python benchmarks/faults.py [N_SEEDS]

Recovery = time until the error stays below 0.1 m for 5 s; error means over 15-30 s and from
20 s after the fault clears. Uses the harness of tests/test_events.py.
"""
import sys, math, numpy as np
sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[1] / "tests"))
from test_events import FAULTS, _run, recovery_time, _mean_error, T_FAULT, DURATION
extra = {"outlier_1m": ([{"t": T_FAULT, "kind": "outlier", "size": 1.0, "direction": 1.0}], T_FAULT),
         "outlier_0.3m": ([{"t": T_FAULT, "kind": "outlier", "size": 0.3, "direction": 1.0}], T_FAULT),
         "none": ([], T_FAULT)}
cases = {k: (v[0], v[1]) for k, v in FAULTS.items()} | extra
seeds = range(int(sys.argv[1]) if len(sys.argv) > 1 else 6)
print(f"{'fault':26s} {'rec s (seed0, max)':>20s} {'peak m':>14s} {'before':>7s} {'after':>7s} alpha before->after  drop rej")
for name, (tables, tc) in cases.items():
    recs, peaks, bef, aft, a0, a1, drops = [], [], [], [], [], [], []
    for s in seeds:
        r = _run(*tables, seed=s)
        assert r.completed
        recs.append(recovery_time(r, tc)); peaks.append(r.error[(r.t >= T_FAULT) & (r.t < tc + 10)].max())
        bef.append(_mean_error(r, 15, T_FAULT)); aft.append(_mean_error(r, tc + 20, DURATION))
        a0.append(np.mean(r.alpha[(r.t >= 15) & (r.t < T_FAULT), 0])); a1.append(np.mean(r.alpha[r.t >= 60, 0]))
        drops.append((r.counters.get("dropped_measurements"), r.counters.get("rejected_measurements")))
    print(f"{name:26s} {recs[0]:8.1f} {max(recs):6.1f}      {min(peaks):.3f}-{max(peaks):.3f} {np.mean(bef):7.3f} {np.mean(aft):7.3f} "
          f"{np.mean(a0):.2f}->{np.mean(a1):.2f}  {drops[0]}")
