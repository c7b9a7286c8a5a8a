"""The accuracy cost of a jittered sample clock.

The controller treats a measurement stamped within 0.25 dt of its planned sample time as
that sample and the stamp offset as measurement noise (``roboat.control.clock``). This
benchmark samples the plant at truly jittered instants (``t_k = k dt + U(-j, j)``: the
measurement is taken then, the command held until the next instant) and reports the mean
tracking error against the exact clock on the same seeds, and how many samples took the
native fast path::

    python benchmarks/jitter.py                       # paper racetrack, 4 shapes x 3 seeds
    python benchmarks/jitter.py --jitter 0 0.001 0.01 0.05 --seeds 5
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from roboat import Platform, Racetrack
from roboat.control.lbnmpc import LBNMPC
from roboat.sim import Plant, Sensors


def run(shape: str, seed: int, jitter: float, duration: float) -> tuple[float, float]:
    """Mean time-indexed error (m) and the fraction of native samples."""
    ref, pf = Racetrack(), Platform.from_shape(shape)
    ctrl = LBNMPC(pf, ref, tau_max=40.0)
    plant = Plant(pf, x0=np.array([*ref.start_pose, 0.0, 0.0, 0.0]))
    sens, rng = Sensors(seed=seed), np.random.default_rng(1000 + seed)
    n = int(duration / 0.2)
    stamps = np.arange(n + 1) * 0.2 + np.r_[0.0, rng.uniform(-jitter, jitter, n)]
    tau_prev, err = np.zeros(3), []
    for k in range(n):
        x = plant.x.copy()
        err.append(np.hypot(*(x[:2] - ref.state(stamps[k])[:2])))
        cmd = ctrl.step(float(stamps[k]), np.concatenate([sens.measure(x), tau_prev]))
        tau_prev = pf.B @ plant.advance(cmd.forces, float(stamps[k + 1] - stamps[k]))
    return float(np.mean(err)), ctrl.sample_counts["native"] / n


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--jitter", type=float, nargs="+", default=[0.0, 0.001, 0.01, 0.025, 0.05],
                    help="half-widths of the uniform stamp jitter (s)")
    ap.add_argument("--shapes", nargs="+", default=["single", "side_by_side", "back_to_front", "L3"])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--duration", type=float, default=Racetrack().end_time)
    args = ap.parse_args(argv)
    w = sys.stdout.write
    w(f"{'jitter (ms)':>11} " + " ".join(f"{s:>13}" for s in args.shapes) + "   native\n")
    base = None
    for j in args.jitter:
        res = [[run(s, seed, j, args.duration) for seed in range(args.seeds)] for s in args.shapes]
        means = [float(np.mean([r[0] for r in rs])) for rs in res]
        native = float(np.mean([r[1] for rs in res for r in rs]))
        base = means if base is None else base
        cells = " ".join(f"{m:.4f} ({m / b:4.2f})" for m, b in zip(means, base))
        w(f"{1e3 * j:11.1f} {cells}   {native:5.3f}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
