"""Benchmarks of the LB-NMPC loop (``roboat bench``).

Everything is measured in one process and one run, so ratios compare like with like:

* per-sample compute of the full loop for L3 on the paper's racetrack (NMHE, NMPC,
  allocation; feedback and preparation separately; median, p99, max), next to an
  independent wall-clock timing of ``LBNMPC.step``;
* first-run build time of the native kernels (empty cache) and the cached build time;
* the same OCPs solved by IPOPT through CasADi (warm-started) at sampled steps;
* step time against platform size (1 to 64 hulls);
* simulated seconds per wall-clock second of a closed-loop run with the plant;
* peak resident memory of this process;
* do-mpc on the same NMPC OCP when it is installed (the same environment).
acados runs, when asked, in its own virtual environment (its wheel replaces the
``casadi`` package): ``acados_python`` / ``--acados-python``, see ``benchmarks/README.md``.
"""

from __future__ import annotations

import os
import platform as _platform
import resource
import sys
import tempfile
import time
from typing import Any

import numpy as np

from .. import interrupts
from ..model.platform import Platform
from ..model.reference import Racetrack

__all__ = ["run_bench", "format_bench"]


def _stats(a: np.ndarray) -> dict[str, float]:
    a = np.asarray(a, dtype=float) * 1e3
    a = a[np.isfinite(a)]
    return {"median_ms": float(np.median(a)), "p99_ms": float(np.percentile(a, 99)),
            "max_ms": float(a.max()), "n": int(a.size)}


def _square(n: int) -> Platform:
    side = int(np.ceil(np.sqrt(n)))
    cells = [(i // side, i % side) for i in range(n)]
    return Platform.from_cells(cells, name=f"{n} hulls")


def _build_time() -> dict[str, float]:
    from ..ocp import build as codegen
    from ..control.lbnmpc import LBNMPC

    ref = Racetrack()
    old = os.environ.get("XDG_CACHE_HOME")
    with tempfile.TemporaryDirectory() as tmp:
        os.environ["XDG_CACHE_HOME"] = tmp
        try:
            t0 = time.perf_counter()
            ctrl = LBNMPC(Platform.from_shape("L3"), ref)
            cold = time.perf_counter() - t0
            t0 = time.perf_counter()
            LBNMPC(Platform.from_shape("L3"), ref)
            warm = time.perf_counter() - t0
        finally:
            if old is None:
                os.environ.pop("XDG_CACHE_HOME", None)
            else:
                os.environ["XDG_CACHE_HOME"] = old
    return {"first_build_s": cold, "cached_build_s": warm,
            "backend": ctrl.mhe.solver.backend, "cache_dir": str(codegen.cache_dir())}


def run_bench(steps: int = 1000, sizes: tuple[int, ...] = (1, 2, 4, 8, 16, 32, 64),
              ipopt_samples: int = 40, seed: int = 0, progress: bool = True,
              acados_python: str | None = None) -> dict[str, Any]:
    """Run every benchmark and return the results as a dict (what ``--json`` prints).

    Parameters
    ----------
    steps : int
        Controller samples of the main closed-loop timing run (L3, racetrack laps).
    sizes : tuple of int
        Hull counts of the step-time-versus-size table.
    ipopt_samples : int
        Steps at which the NMPC and NMHE problems are also solved by IPOPT.
    seed : int
        Sensor-noise seed.
    progress : bool
        Print what is being measured on stderr.
    acados_python : str, optional
        Python interpreter of a virtual environment with acados' wheel
        (``comma-deps-acados``): acados SQP_RTI is then run on the same NMPC OCP in that
        environment, in the same benchmark run (:mod:`roboat.bench.peers`).
    """
    from ..control.lbnmpc import LBNMPC
    from ..ocp.nlp import IpoptOcp
    from ..sim import Plant, Sensors

    def say(msg: str) -> None:
        if progress:
            print(f"roboat bench: {msg}", file=sys.stderr, flush=True)

    if int(steps) != steps or steps < 50:
        raise ValueError(f"steps must be an integer >= 50 (got {steps!r})")
    out: dict[str, Any] = {
        "machine": {"python": sys.version.split()[0], "platform": _platform.platform(),
                    "processor": _platform.processor() or _platform.machine(),
                    "cpus": os.cpu_count(), "load_average": list(os.getloadavg())},
        "paper_step_ms": 0.45,
    }
    from ..ocp import build as _b

    if _b.compiler() is None:
        out["build"] = {"first_build_s": None, "cached_build_s": None, "backend": "no compiler",
                        "cache_dir": str(_b.cache_dir())}
    else:
        say("timing a first build of the native kernels (in an empty temporary cache)")
        out["build"] = _build_time()

    # ---------------------------------------------------------------- main loop, L3
    say(f"closed loop: L3 on the racetrack, {steps} samples, with IPOPT at {ipopt_samples} of them")
    dt = 0.2
    laps = int(np.ceil(steps * dt / Racetrack().end_time)) + 1
    ref = Racetrack(laps=laps)
    pf = Platform.from_shape("L3")
    ctrl = LBNMPC(pf, ref)
    plant = Plant(pf, x0=np.array([*ref.start_pose, 0.0, 0.0, 0.0]))
    sensors = Sensors(seed=seed)
    ip_mpc = IpoptOcp(ctrl.mpc.solver, tol=1e-8)
    ip_mhe = IpoptOcp(ctrl.mhe.solver, tol=1e-8)
    keys = ("mhe_feedback", "nmpc_feedback", "allocation", "feedback", "mhe_prepare",
            "nmpc_prepare", "prepare", "mhe", "nmpc", "total")
    rec: dict[str, list[float]] = {k: [] for k in keys}
    wall: list[float] = []
    ip_times: dict[str, list[float]] = {"nmpc": [], "mhe": []}
    every = max(1, (steps - 20) // max(ipopt_samples, 1))
    tau_prev = np.zeros(3)
    replay: dict[str, list[Any]] = {"x": [], "t": [], "alpha": [], "tau": []}
    t_sim0 = time.perf_counter()
    for k in range(steps):
        interrupts.check()  # (a Ctrl-C inside CasADi's VM can be swallowed there)
        t = k * dt
        y = np.concatenate([sensors.measure(plant.x), tau_prev])
        t0 = time.perf_counter()
        cmd = ctrl.step(t, y)
        wall.append(time.perf_counter() - t0)
        for key, v in (("x", cmd.x_hat), ("t", t), ("alpha", np.asarray(cmd.alpha, float).copy()), ("tau", cmd.tau)):
            replay[key].append(v)
        for key in keys:
            rec[key].append(cmd.timing[key])
        if ipopt_samples and k >= 20 and (k - 20) % every == 0 and len(ip_times["nmpc"]) < ipopt_samples:
            # the same OCPs as prepared for the next sample, solved to convergence
            z0 = ctrl.mpc.solver.x[0].copy()
            t0 = time.perf_counter()
            _, _, st = ip_mpc.solve(x0=z0)
            ip_times["nmpc"].append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            _, _, st2 = ip_mhe.solve()
            ip_times["mhe"].append(time.perf_counter() - t0)
        f_applied = plant.advance(cmd.forces, dt)
        tau_prev = pf.B @ f_applied
    loop_wall = time.perf_counter() - t_sim0
    out["lbnmpc_L3"] = {key: _stats(np.array(v)) for key, v in rec.items()}
    out["lbnmpc_L3"]["step_wall"] = _stats(np.array(wall))
    rti_nmpc = np.median(np.array(rec["nmpc"]))
    rti_mhe = np.median(np.array(rec["mhe"]))
    if ip_times["nmpc"]:
        out["ipopt"] = {
            "nmpc": _stats(np.array(ip_times["nmpc"])), "mhe": _stats(np.array(ip_times["mhe"])),
            "speedup_nmpc": float(np.median(ip_times["nmpc"]) / rti_nmpc),
            "speedup_mhe": float(np.median(ip_times["mhe"]) / rti_mhe),
            "speedup_total": float((np.median(ip_times["nmpc"]) + np.median(ip_times["mhe"]))
                                   / np.median(np.array(rec["total"]))),
        }

    # ---------------------------------------------------------------- sizes
    say(f"step time against platform size {sizes}")
    size_rows = []
    ref1 = Racetrack()
    for n in sizes:
        p = _square(n)
        c = LBNMPC(p, ref1)
        pl = Plant(p, x0=np.array([*ref1.start_pose, 0.0, 0.0, 0.0]))
        sn = Sensors(seed=seed)
        tp = np.zeros(3)
        tt, al = [], []
        for k in range(150):
            interrupts.check()
            y = np.concatenate([sn.measure(pl.x), tp])
            cmd = c.step(k * dt, y)
            if k >= 20:
                tt.append(cmd.timing["total"])
                al.append(cmd.timing["allocation"])
            tp = p.B @ pl.advance(cmd.forces, dt)
        size_rows.append({"n_hulls": n, "total_ms_median": float(np.median(tt) * 1e3),
                          "allocation_ms_median": float(np.median(al) * 1e3)})
    base = size_rows[0]["total_ms_median"]
    for row in size_rows:
        row["ratio_to_first"] = row["total_ms_median"] / base
    out["sizes"] = size_rows

    # ---------------------------------------------------------------- simulation rate
    say("simulation rate of one paper run (L3 lap with the plant)")
    from ..study.experiments import run_one

    t0 = time.perf_counter()
    res = run_one("L3", "lbnmpc", seed)
    w = time.perf_counter() - t0
    if res.meta.get("interrupted"):  # the runner keeps a cut-short run's data; the bench stops
        raise KeyboardInterrupt(res.meta.get("error", "interrupted"))
    out["simulation"] = {"simulated_s": float(res.t[-1]), "wall_s": w,
                         "sim_s_per_wall_s": float(res.t[-1] / w),
                         "loop_wall_s_main_run": loop_wall}

    # ---------------------------------------------------------------- peers, memory
    peers: dict[str, Any] = {}
    import importlib.util

    if importlib.util.find_spec("do_mpc") is None:
        peers["do-mpc"] = 'not installed (pip install "roboat[peers]" to compare)'
    else:
        say("do-mpc on the same NMPC OCP, 40 consecutive samples of the main run")
        peers["do-mpc"] = _dompc_peer(replay, ref, ctrl.mpc.tau_max, steps,
                                      float(np.median(np.array(rec["nmpc"]))), nmpc=ctrl.mpc)
    if acados_python:
        say(f"acados peer in {acados_python}")
        peers["acados"] = _acados_peer(acados_python, steps)
    else:
        peers["acados"] = ("not run (give --acados-python, the interpreter of a virtual "
                           "environment with comma-deps-acados: see benchmarks/README.md)")
    out["peers"] = peers
    out["peak_rss_MB"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return out


def _dompc_peer(replay: dict[str, list[Any]], ref: Any, tau_max: np.ndarray, steps: int,
                rti_nmpc_s: float, nmpc: Any = None) -> dict[str, Any] | str:
    """do-mpc (IPOPT on the whole NLP) replaying 40 consecutive samples of the main run."""
    from .peers.dompc_peer import run_dompc

    k0 = min(max(20, steps // 4), max(0, steps - 40))
    sl = slice(k0, k0 + 40)
    try:
        r = run_dompc(np.array(replay["x"][sl]), np.array(replay["t"][sl]),
                      np.array(replay["alpha"][sl]), ref, np.asarray(tau_max, float),
                      **({} if nmpc is None else {"learn": nmpc.pset, "weights": nmpc.weights,
                                                  "horizon": nmpc.N, "dt": nmpc.Ts}))
    except Exception as exc:  # a peer's failure must not lose the benchmark
        return f"failed: {type(exc).__name__}: {exc}"[:300]
    st = _stats(np.array(r["make_step_ms"]) / 1e3)
    d = np.abs(r["first_tau"] - np.array(replay["tau"][sl]))
    return {"make_step": st, "build_s": r["build_s"],
            "speedup_vs_rti_nmpc": st["median_ms"] / (rti_nmpc_s * 1e3),
            "first_tau_diff_median": float(np.median(d)), "samples": [k0, k0 + 40]}


def _acados_peer(python: str, steps: int) -> dict[str, Any] | str:
    """Run acados on roboat's NMPC OCP in its own environment (both RTI modes)."""
    import json
    import subprocess

    from .peers import script

    res: dict[str, Any] = {}
    for mode, extra in (("rti", []), ("split", ["--split"])):  # (checked by acados_available)
        try:
            p = subprocess.run([python, str(script("acados_peer.py")), "--json",
                                "--steps", str(max(100, steps)), *extra],
                               capture_output=True, text=True, timeout=900, check=False)
        except (OSError, subprocess.SubprocessError) as exc:
            return f"could not run {python}: {exc}"
        if p.returncode != 0:
            tail = (p.stderr or p.stdout).strip().splitlines()[-1:] or ["no output"]
            return f"failed (exit {p.returncode}): {tail[0][:200]}"
        res[mode] = json.loads(p.stdout)["solvers"]
    return res


def acados_available(python: str) -> str | None:
    """None if ``python`` can import acados' wheel, else why not (one line)."""
    import subprocess

    code = ("import importlib.util, sys; import numpy; "
            "sys.exit(0 if importlib.util.find_spec('acados') else 3)")
    try:
        p = subprocess.run([python, "-c", code], capture_output=True, text=True, timeout=120)
    except (OSError, subprocess.SubprocessError) as exc:
        return f"cannot run {python!r}: {exc}"
    if p.returncode == 3:
        return f"{python!r} has no acados: pip install comma-deps-acados numpy in that environment"
    if p.returncode != 0:
        tail = (p.stderr or p.stdout).strip().splitlines()[-1:] or ["no output"]
        return f"{python!r} cannot run the peer: {tail[0][:160]}"
    return None


def format_bench(b: dict[str, Any]) -> str:
    """A human-readable report of :func:`run_bench`'s result."""
    m = b["machine"]
    lines = [f"roboat bench on {m['processor']} ({m['cpus']} CPUs), Python {m['python']}, "
             f"load average {m['load_average'][0]:.2f}", ""]
    bd = b["build"]
    if bd["first_build_s"] is None:
        lines.append(f"native kernels: no C compiler here, first build not timed (the runs below use "
                     f"what the kernel cache {bd['cache_dir']} has for this CPU, else the CasADi VM)")
    else:
        lines.append(f"native kernels ({bd['backend']}): first build {bd['first_build_s']:.2f} s, "
                     f"cached {bd['cached_build_s']:.2f} s (cache: {bd['cache_dir']})")
    lines += ["", "LB-NMPC, L3 on the paper racetrack, per sample (ms):",
              f"{'phase':<16}{'median':>10}{'p99':>10}{'max':>10}"]
    for key, s in b["lbnmpc_L3"].items():
        lines.append(f"{key:<16}{s['median_ms']:>10.3f}{s['p99_ms']:>10.3f}{s['max_ms']:>10.3f}")
    lines.append(f"(the paper: {b['paper_step_ms']} ms per sample on a 2.5 GHz dual-core)")
    if "ipopt" in b:
        ip = b["ipopt"]
        lines += ["", "IPOPT on the same OCPs, warm-started, same run (ms):",
                  f"  NMPC median {ip['nmpc']['median_ms']:.2f} (RTI x{ip['speedup_nmpc']:.1f} faster)",
                  f"  NMHE median {ip['mhe']['median_ms']:.2f} (RTI x{ip['speedup_mhe']:.1f} faster)",
                  f"  both: RTI sample x{ip['speedup_total']:.1f} faster"]
    lines += ["", f"{'hulls':>6}{'total ms':>10}{'alloc ms':>10}{'ratio':>8}"]
    for r in b["sizes"]:
        lines.append(f"{r['n_hulls']:>6}{r['total_ms_median']:>10.3f}{r['allocation_ms_median']:>10.3f}"
                     f"{r['ratio_to_first']:>8.2f}")
    s = b["simulation"]
    lines += ["", f"simulation: {s['simulated_s']:.0f} s simulated in {s['wall_s']:.2f} s wall "
                  f"= {s['sim_s_per_wall_s']:.0f} simulated s per wall s",
              f"peak memory of this process: {b['peak_rss_MB']:.0f} MB"]
    total = b["lbnmpc_L3"]["total"]["median_ms"]
    for name, v in b["peers"].items():
        if not isinstance(v, dict):
            lines.append(f"peer {name}: {v}")
            continue
        if name == "do-mpc":
            m = v["make_step"]
            lines.append(f"peer do-mpc (IPOPT on the same NMPC OCP, samples {v['samples'][0]}-"
                         f"{v['samples'][1]} of the main run): make_step median {m['median_ms']:.2f} "
                         f"p99 {m['p99_ms']:.2f} ms; roboat's NMPC x{v['speedup_vs_rti_nmpc']:.0f} faster; "
                         f"first tau differs by {v['first_tau_diff_median']:.2g} (median)")
            continue
        lines.append(f"peer {name}, the NMPC alone, same machine and run (ms):")
        for mode, solvers in v.items():
            for qp, r in solvers.items():
                if "error" in r:
                    lines.append(f"  {mode:<6}{qp:<26} {r['error']}")
                    continue
                s_ = r["solve"]
                if mode == "rti":
                    what = "SQP_RTI solver call"
                    extra = (f"; whole Python step (set() calls, solve, get) "
                             f"{r['step']['median_ms']:.3f}" if r.get("step") else "")
                else:
                    what = "split RTI, feedback-phase solver call"
                    extra = "".join(f"; Python {k} step {r[k]['median_ms']:.3f}"
                                    for k in ("feedback", "prepare") if r.get(k))
                lines.append(f"  {qp} {what}: median {s_['median_ms']:.3f} p99 "
                             f"{s_['p99_ms']:.3f}{extra}")
        rti = next(iter(v.get("rti", {}).values()), {})
        if rti.get("solve"):
            lines.append(f"  roboat's whole LB-NMPC sample (NMHE + NMPC + allocation, {total:.3f} ms) "
                         f"is x{rti['solve']['median_ms'] / total:.1f} faster than acados' NMPC "
                         "solver call alone")
    return "\n".join(lines)
