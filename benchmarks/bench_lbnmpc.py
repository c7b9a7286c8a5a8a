"""Benchmark of the LB-NMPC loop; the same as ``roboat bench``.

    python benchmarks/bench_lbnmpc.py [--steps N] [--acados-python PYTHON] [--out FILE.json]

Prints the report and writes the JSON (default: benchmarks/results/bench.json).
"""

import argparse
import json
from pathlib import Path

from roboat.bench import format_bench, run_bench


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--ipopt-samples", type=int, default=40)
    ap.add_argument("--acados-python", default=None,
                    help="interpreter of a venv with comma-deps-acados (see README.md)")
    ap.add_argument("--out", default=str(Path(__file__).with_name("results") / "bench.json"))
    args = ap.parse_args()
    res = run_bench(steps=args.steps, ipopt_samples=args.ipopt_samples,
                    acados_python=args.acados_python)
    print(format_bench(res))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=2))
    print(f"written {out}")


if __name__ == "__main__":
    main()
