"""``roboat sitl``: ``roboat node`` and ``roboat sim-node`` as two processes on loopback,
merged into the run directory ``roboat run`` writes, plus latency and overruns.

Latency of a sample = wall time after the node's ``<ns>/thrust`` write returned minus the
wall time the simulator wrote the odometry it answers (``latency_*``, both processes on
one machine and clock); ``wire_latency_*`` uses the time the simulator *received* that
command instead (odometry stamp -> command on the wire, back at the boat). A command is
*lost* when the simulator never received it. Overruns are the node's (a command published
later than 0.25 dt after its tick).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..model.results import RunResult

__all__ = ["run_sitl", "merge_logs"]


def _stats(ms: list[float], key: str) -> dict[str, float | None]:
    a = np.asarray(ms, dtype=float)
    if not a.size:
        return {f"{key}_ms_median": None, f"{key}_ms_p99": None, f"{key}_ms_max": None}
    return {f"{key}_ms_median": float(np.median(a)), f"{key}_ms_p99": float(np.percentile(a, 99)),
            f"{key}_ms_max": float(a.max())}


def merge_logs(scenario: Any, node_log: dict[str, Any], sim_log: dict[str, Any],
               meta: dict[str, Any] | None = None) -> tuple[RunResult, dict[str, Any]]:
    """The :class:`RunResult` of a SITL run and its timing figures, from the two logs."""
    platform = scenario.build_platform()
    ref = scenario.build_reference()
    dt = float(node_log["dt"])
    start = float(sim_log["start"])
    odom = sim_log["odom"]
    if not odom:
        raise RuntimeError("the simulator published no odometry")
    by_stamp = {round(o["stamp"], 6): o for o in odom}
    t_end_sim = odom[-1]["stamp"]
    wall_lo, wall_hi = odom[0]["wall"], odom[-1]["wall"]
    samples = [s for s in node_log["samples"] if s["t_tick"] <= t_end_sim + 1e-6]
    duration = scenario.duration if scenario.duration is not None else ref.end_time
    samples = [s for s in samples if s["t_tick"] - start <= duration + 1e-6]
    K = len(samples)
    n_f = max([len(s["forces"]) for s in samples] + [platform.n_thrusters])
    x = np.full((K, 6), np.nan)
    y = np.full((K, 4), np.nan)
    t = np.full(K, np.nan)
    forces = np.full((K, n_f), np.nan)
    applied = np.full((K, n_f), np.nan)
    tau = np.full((K, 3), np.nan)
    x_hat = np.full((K, 6), np.nan)
    n_a = max([len(s["alpha"]) for s in samples if s["alpha"]] + [0])
    alpha = np.full((K, n_a), np.nan)
    lat, wire, received = [], [], list(sim_log["commands"])
    used = [False] * len(received)
    lost = 0
    ri = 0
    for i, s in enumerate(samples):
        t[i] = s["t_tick"] - start
        o = by_stamp.get(round(s["t_tick"], 6))
        if o is not None:
            x[i] = o["x"]
            y[i] = o["y"]
        f = s["forces"]
        forces[i, :len(f)] = f
        nxt = by_stamp.get(round(s["t_tick"] + dt, 6))
        if nxt is not None:
            applied[i, :len(nxt["f_cmd"])] = nxt["f_cmd"]
        if s["tau"] is not None:
            tau[i] = s["tau"]
        if s["x_hat"] is not None:
            x_hat[i] = s["x_hat"]
        if s["alpha"]:
            alpha[i, :len(s["alpha"])] = s["alpha"]
        src = by_stamp.get(round(s["stamp"], 6)) if s["stamp"] is not None else None
        if src is not None:
            lat.append(1e3 * (s["t_pub"] - src["wall"]))
        if wall_lo <= s["t_pub"] <= wall_hi:  # the simulator was there to receive it
            j, found = ri, None  # (received after the sample began, in order, same values)
            while j < len(received) and received[j]["wall"] <= s["t_pub"] + 1.0:
                if not used[j] and received[j]["wall"] >= s["t_fire"] and \
                        np.allclose(received[j]["forces"], f, rtol=0, atol=1e-9):
                    found = j
                    break
                j += 1
            if found is None:
                lost += 1
            else:
                used[found] = True
                ri = found + 1
                if src is not None:
                    wire.append(1e3 * (received[found]["wall"] - src["wall"]))
    B = np.array(platform.B)
    tau_applied = np.full((K, 3), np.nan)
    ok = np.all(np.isfinite(applied[:, :B.shape[1]]), axis=1)
    tau_applied[ok] = applied[ok, :B.shape[1]] @ B.T
    x_ref = ref.states(t) if K else np.zeros((0, 6))
    cross = ref.cross_track(x[:, 0], x[:, 1]) if K else np.zeros(0)
    runs = [s for s in samples if wall_lo <= s["t_pub"] <= wall_hi]
    timing = {"sitl_latency": np.array([1e-3 * v for v in lat] + [np.nan] * (K - len(lat)))[:K],
              "feedback": np.array([np.nan if s["feedback_s"] is None else s["feedback_s"]
                                    for s in samples])}
    figures = {**_stats(lat, "latency"), **_stats(wire, "wire_latency"),
               "overruns": int(sum(bool(s["overrun"]) for s in runs)),
               "lost_commands": int(lost), "commands": len(runs),
               "late_ms_max": float(max([1e3 * s["late"] for s in runs] + [0.0])),
               "samples_without_odometry": int(sum(s["stamp"] is None for s in runs)),
               "rate": float(sim_log["rate"]), "node_counters": node_log["counters"],
               "sim_counters": sim_log["counters"]}
    counters = {"overruns": figures["overruns"], "lost_commands": lost,
                "samples_without_odometry": figures["samples_without_odometry"],
                "rejected_measurements": int(node_log["counters"].get("rejected", 0)),
                "esc_timeouts": int(sim_log["counters"].get("esc_timeouts", 0))}
    m = {"scenario": scenario.to_dict(), "controller": scenario.controller.kind,
         "seed": scenario.seed, "name": scenario.name, "platform": platform.name,
         "n_hulls": platform.n_hulls, "cells": [list(c) for c in platform.cells], "dt": dt,
         "planned_duration": duration, "completed": K > 0 and t[-1] >= duration - dt - 1e-6,
         "events_applied": sim_log.get("events_applied", []), "counters": counters,
         "alpha_names": ["alpha"] * n_a if n_a == 1 else [f"p{i}" for i in range(n_a)],
         "sitl": {k: v for k, v in figures.items() if not isinstance(v, dict)}, **(meta or {})}
    result = RunResult(t=t, x=x, x_ref=x_ref, y=y, x_hat=x_hat, alpha=alpha, tau=tau,
                       tau_applied=tau_applied, forces=forces, forces_applied=applied,
                       saturated=np.zeros(K, dtype=bool), cross_track=cross, timing=timing,
                       counters=counters, meta=m)
    return result, figures


def _roboat(*args: str) -> list[str]:
    return [sys.executable, "-m", "roboat.cli", *args]


def _stop(p: subprocess.Popen, grace: float = 5.0) -> None:
    if p.poll() is None:
        p.send_signal(signal.SIGTERM)
        try:
            p.wait(grace)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def run_sitl(scenario_path: str | Path, out: str | Path, *, rate: float = 1.0, domain: int = 0,
             namespace: str = "roboat", seed: int | None = None, duration: float | None = None,
             bag: str | None = None, live: bool = False, echo: bool = False,
             odom_rate: float | None = None, rt_priority: int | None = None,
             progress: Any = None) -> tuple[RunResult, dict[str, Any]]:
    """Run a scenario as SITL (two processes) and write its run directory ``out``."""
    from dataclasses import replace

    from ..study.scenario import load_scenario

    sc = load_scenario(scenario_path)
    if seed is not None:
        sc = replace(sc, seed=seed)
    if duration is not None:
        sc = replace(sc, duration=duration)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    node_log, sim_log = out / "node_log.json", out / "sim_log.json"
    for p in (node_log, sim_log):
        p.unlink(missing_ok=True)
    common = ["--ns", namespace, "--domain", str(domain)]
    if rt_priority is not None:
        common += ["--rt-priority", str(rt_priority)]
    node_cmd = _roboat("node", str(scenario_path), *common, "--no-enable", "--log", str(node_log),
                       "--quiet")
    if rate != 1.0:
        node_cmd.append("--use-sim-time")
    if bag:
        node_cmd += ["--bag", str(bag)]
    if live:
        node_cmd.append("--live")
    sim_dur = (sc.duration if sc.duration is not None else sc.build_reference().end_time) + 2 * sc.controller.dt
    sim_cmd = _roboat("sim-node", str(scenario_path), *common, "--rate", repr(rate), "--log",
                      str(sim_log), "--seed", str(sc.seed), "--duration", repr(sim_dur), "--quiet")
    if echo:
        sim_cmd.append("--echo")
    if odom_rate:
        sim_cmd += ["--odom-rate", repr(odom_rate)]
    env = dict(os.environ)
    node = subprocess.Popen(node_cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    sim = None
    try:
        line = node.stdout.readline() if node.stdout else ""
        if "ready" not in line:
            node.wait(10)
            raise RuntimeError(f"roboat node did not start: {line}{node.stderr.read() if node.stderr else ''}")
        time.sleep(0.5)  # discovery on loopback
        sim = subprocess.Popen(sim_cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        limit = time.monotonic() + sim_dur / rate + 60.0
        while sim.poll() is None:
            if time.monotonic() > limit:
                raise RuntimeError("roboat sim-node did not finish in time")
            if node.poll() is not None:
                raise RuntimeError(f"roboat node exited early: {node.stderr.read() if node.stderr else ''}")
            time.sleep(0.2)
        if sim.returncode != 0:
            raise RuntimeError(f"roboat sim-node failed: {sim.stderr.read() if sim.stderr else ''}")
    finally:
        if sim is not None:
            _stop(sim)
        _stop(node)
    if not node_log.is_file() or not sim_log.is_file():
        raise RuntimeError("a SITL process wrote no log")
    result, figures = merge_logs(sc, json.loads(node_log.read_text()), json.loads(sim_log.read_text()),
                                 meta={"sitl_rate": rate, "domain": domain})
    result.save(out)
    (out / "sitl.json").write_text(json.dumps(figures, indent=2))
    return result, figures
