"""Current estimation: LB-NMPC with and without ``estimate_current`` in a steady current.

    python benchmarks/current.py [SPEED ...]      (default: 0.05 0.1 m/s)

Single hull and L3 on the paper racetrack, seeds 0 and 1; the current points 37 degrees
north of east. Prints mean time-indexed error and the learned current.
"""

import sys

import numpy as np

from roboat import LBNMPC, Platform, Racetrack
from roboat.sim import Plant, Sensors, run_closed_loop


def main() -> None:
    speeds = [float(a) for a in sys.argv[1:]] or [0.05, 0.1]
    ref = Racetrack()
    print(f"{'current m/s':>11} {'estimate':>9} {'single m':>9} {'L3 m':>8}  learned current (L3)")
    for cur in speeds:
        for est in (False, True):
            row, learned = [], ""
            for cfg in ("single", "L3"):
                errs = []
                for seed in (0, 1):
                    pf = Platform.from_shape(cfg)
                    plant = Plant(pf, x0=np.array([*ref.start_pose, 0, 0, 0]), current=(0.8 * cur, 0.6 * cur))
                    res = run_closed_loop(plant, Sensors(seed=seed), LBNMPC(pf, ref, estimate_current=est),
                                          ref, ref.end_time)
                    m = res.metrics()
                    errs.append(m["mean_error_m"])
                    if est and cfg == "L3":
                        learned = f"({m['current_E_mean_last']:.3f}, {m['current_N_mean_last']:.3f}) " \
                                  f"true ({0.8 * cur:.3f}, {0.6 * cur:.3f})"
                row.append(np.mean(errs))
            print(f"{cur:11.2f} {str(est):>9} {row[0]:9.4f} {row[1]:8.4f}  {learned}")


if __name__ == "__main__":
    main()
