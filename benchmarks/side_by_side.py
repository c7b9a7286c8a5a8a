"""Two roboat installations timed side by side on the same machine, in one session.

Each round runs ``roboat bench --json --ipopt-samples 0`` once with each interpreter, in
alternating order, so that a change of machine load hits both alike; the table reports
the median over rounds of each run's per-sample median and p99 (ms) of the L3 sample
(``total``, ``feedback``, ``prepare``) and their ratio. The speed budget of the project
("a nominal LB-NMPC sample costs at most 1.5x that of commit a23763e") is checked with it::

    git worktree add /tmp/base a23763e && python3 -m venv /tmp/base-venv
    /tmp/base-venv/bin/pip install -e /tmp/base
    python benchmarks/side_by_side.py --other /tmp/base-venv/bin/python --rounds 5
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

import numpy as np

KEYS = ("total", "feedback", "prepare", "mhe_prepare", "nmpc_prepare")


def _bench(python: str, steps: int) -> dict:
    out = subprocess.run([python, "-c", "from roboat.cli import main; raise SystemExit(main())",
                          "bench", "--json", "--ipopt-samples", "0", "--steps", str(steps)],
                         capture_output=True, text=True, timeout=1800, check=True)
    return json.loads(out.stdout)["lbnmpc_L3"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--other", required=True, help="interpreter of the installation to compare with")
    ap.add_argument("--this", default=sys.executable, help="interpreter of this installation")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--json", help="also write the raw results here")
    args = ap.parse_args(argv)
    runs: dict[str, list[dict]] = {"this": [], "other": []}
    for r in range(args.rounds):
        order = ("this", "other") if r % 2 == 0 else ("other", "this")
        for name in order:
            runs[name].append(_bench(getattr(args, name), args.steps))
            print(f"round {r + 1}/{args.rounds}: {name} total median "
                  f"{runs[name][-1]['total']['median_ms']:.4f} ms", file=sys.stderr)
    w = sys.stdout.write
    w(f"{'per sample (ms)':<14} {'this med':>9} {'other med':>10} {'ratio':>6} "
      f"{'this p99':>9} {'other p99':>10} {'ratio':>6}\n")
    summary = {}
    for key in KEYS:
        row = {}
        for stat in ("median_ms", "p99_ms"):
            a = float(np.median([x[key][stat] for x in runs["this"]]))
            b = float(np.median([x[key][stat] for x in runs["other"]]))
            row[stat] = (a, b, a / b)
        summary[key] = row
        (am, bm, rm), (ap_, bp, rp) = row["median_ms"], row["p99_ms"]
        w(f"{key:<14} {am:9.4f} {bm:10.4f} {rm:6.2f} {ap_:9.4f} {bp:10.4f} {rp:6.2f}\n")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"summary": summary, "runs": runs}, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
