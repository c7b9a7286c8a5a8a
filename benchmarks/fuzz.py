"""Robustness sweep: random scenarios no issue names, every one must end honestly.

Random connected platforms of 1-7 hulls on random racetracks / figure-eights, a random
controller variant (default LB-NMPC, the EKF peer, the alpha / mass_damping sets, no current
estimate, tuned weights, the PID with sway), random faults (thruster failures told or not,
dropouts, outliers, NaN measurements), latches, unlatches and current changes, a current and
a thruster lag, and configuration discovery on some (told or from motion, events unannounced).
A run is bad if it does not complete, or sends a non-finite or out-of-range thruster command, or
raises; scenarios the loader refuses (an unlatch that would split the platform, ...) are listed.

Usage::

    python benchmarks/fuzz.py [SEED] [RUNS]        # default: seed 0, 30 runs
"""
import sys
import traceback
import warnings
from pathlib import Path

import numpy as np

warnings.simplefilter("ignore")
sys.path.insert(0, str(Path(__file__).resolve().parent))
import discovery as d  # noqa: E402  (random_path and the platform helpers)
from roboat.control.discovery import random_platform  # noqa: E402
from roboat.control.discovery.layout import free_cells, unlatch_candidates  # noqa: E402
from roboat.study.scenario import ScenarioError, simulate  # noqa: E402

rng = np.random.default_rng(int(sys.argv[1]) if len(sys.argv) > 1 else 0)
ctrls = [{"kind": "lbnmpc"}, {"kind": "lbnmpc", "estimator": "ekf"}, {"kind": "baseline", "sway": True},
         {"kind": "lbnmpc", "learn": "alpha"}, {"kind": "lbnmpc", "learn": "mass_damping"},
         {"kind": "lbnmpc", "estimate_current": False}, {"kind": "lbnmpc", "weights": "tuned"}]
bad = 0
for k in range(int(sys.argv[2]) if len(sys.argv) > 2 else 30):
    n = int(rng.integers(1, 8)); truth = random_platform(n, rng)
    path = d.random_path(rng)
    ev = []
    T = 60.0
    kinds = rng.choice(["thruster_failure", "sensor_dropout", "outlier", "nan_measurement", "latch", "unlatch", "current_change"], size=int(rng.integers(0, 4)))
    for kd in map(str, kinds):
        t = float(np.round(rng.uniform(5, 50), 1))
        if kd == "thruster_failure": ev.append({"t": t, "kind": kd, "hull": int(rng.integers(n)), "thruster": f"f{int(rng.integers(1,5))}", "known": bool(rng.random() < 0.5)})
        elif kd == "sensor_dropout": ev.append({"t": t, "kind": kd, "duration": float(rng.uniform(0.5, 3))})
        elif kd == "outlier": ev.append({"t": t, "kind": kd, "size": float(rng.uniform(0.5, 3))})
        elif kd == "nan_measurement": ev.append({"t": t, "kind": kd})
        elif kd == "latch": ev.append({"t": t, "kind": kd, "cell": [int(v) for v in free_cells(truth)[0]]})
        elif kd == "unlatch" and n > 1:
            c = unlatch_candidates(truth)
            if c: ev.append({"t": t, "kind": kd, "hull": int(c[0][0])})
        elif kd == "current_change": ev.append({"t": t, "kind": kd, "current": [float(v) for v in rng.uniform(-0.08, 0.08, 2)]})
    ctrl = ctrls[int(rng.integers(len(ctrls)))]
    sc = {"name": f"fz{k}", "seed": k, "duration": T, "platform": {"cells": d._cells(truth)}, "path": path,
          "controller": ctrl, "events": ev,
          "disturbance": {"current": [float(v) for v in rng.uniform(-0.05, 0.05, 2)], "thruster_lag": float(rng.choice([0, 0.1, 0.3]))}}
    if rng.random() < 0.3 and ctrl["kind"] == "lbnmpc" and ctrl.get("estimator") != "ekf" or rng.random() < 0.1:
        sc["sensors"] = {"antenna": 0}; sc["discovery"] = {"start": str(rng.choice(["told", "motion"]))}
        for e in sc["events"]:
            if e["kind"] in ("latch", "unlatch") and rng.random() < 0.5: e["known"] = False
    try:
        r = simulate(sc)
        m = r.metrics()
        ok = r.completed and m["nonfinite_commands"] == 0 and np.nanmax(np.abs(r.forces)) <= 35.0 + 1e-9
        flag = "" if ok else "  <-- " + str(r.meta.get("error"))
        if not ok: bad += 1
        print(f"{k:>3} n={n} {ctrl} ev={[e['kind'] for e in ev]} disc={'discovery' in sc} err={m['mean_error_m']:.3f} max={m['max_error_m']:.2f} done={r.completed}{flag}", flush=True)
    except ScenarioError as exc:
        print(k, "scenario error", exc)
    except Exception as exc:
        bad += 1
        print(k, "EXC", type(exc).__name__, exc, sc); traceback.print_exc()
print(f"bad runs: {bad}")
raise SystemExit(1 if bad else 0)
