"""What ``roboat node``, ``roboat sim-node`` and ``roboat sitl`` do (cli.py stays thin).

Each checks the ``roboat[runtime]`` extra before any work. SIGINT and SIGTERM stop a node
cleanly: the controller publishes zero thrust on every thruster before it exits, and both
write their ``--log``.
"""

from __future__ import annotations

import argparse
import signal
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

from .extra import require_runtime

__all__ = ["add_runtime_commands", "cmd_node", "cmd_sim_node", "cmd_sitl"]


def _nonneg_domain(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        v = -1
    if not 0 <= v <= 232:
        raise argparse.ArgumentTypeError(f"must be an integer in [0, 232] (ROS_DOMAIN_ID) (got {text!r})")
    return v


def _pos(text: str) -> float:
    import math

    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"must be a number > 0 (got {text!r})")
    return v


def add_runtime_commands(sub: Any) -> None:
    """Add ``node``, ``sim-node`` and ``sitl`` to the ``roboat`` subparsers."""
    def common(p: argparse.ArgumentParser) -> None:
        p.add_argument("scenario", metavar="SCENARIO.toml", help="scenario file")
        p.add_argument("--ns", default="roboat", metavar="NAME",
                       help="ROS 2 namespace of the topics (default: roboat -> /roboat/odom ...)")
        p.add_argument("--domain", type=_nonneg_domain, default=0, metavar="ID",
                       help="DDS domain = ROS_DOMAIN_ID (default 0)")
        p.add_argument("--quiet", action="store_true", help="no status output")
        p.add_argument("--rt-priority", type=int, default=None, metavar="N",
                       help="run under SCHED_FIFO priority N (1..99; needs root or CAP_SYS_NICE), "
                            "as real-time controllers do: fewer late samples on a busy machine")

    node = sub.add_parser(
        "node", help="run the controller as a ROS 2-compatible node (Cyclone DDS)",
        description="LB-NMPC of the scenario as a process on Cyclone DDS with ROS 2's wire "
                    "conventions: nav_msgs/Odometry on <ns>/odom in, std_msgs/Float64 per "
                    "thruster on <ns>/thrusters/h<id>_f<k>/thrust and all of them on <ns>/thrust "
                    "out (see docs/runtime.md). Needs roboat[runtime].")
    common(node)
    node.add_argument("--use-sim-time", action="store_true", help="run on /clock, not wall time")
    node.add_argument("--no-enable", action="store_true",
                      help="start at the first valid odometry (default: zero thrust until "
                           "<ns>/enable is true; t = 0 of the path is that moment)")
    node.add_argument("--t0", type=float, default=None, metavar="STAMP",
                      help="time 0 of the path on the node's clock (resume after a restart: "
                           "the diagnostics report reference_t0)")
    node.add_argument("--odom-timeout", type=_pos, default=0.5, metavar="S",
                      help="zero thrust when no valid odometry for S seconds (default 0.5)")
    node.add_argument("--log", metavar="FILE", help="write every sample as JSON at exit")
    node.add_argument("--bag", metavar="DIR", help="record a ROS 2 bag (MCAP) of every topic")
    node.add_argument("--live", action="store_true", help="serve a Foxglove live view (ws://127.0.0.1:8765)")
    node.add_argument("--live-port", type=int, default=8765, metavar="PORT", help=argparse.SUPPRESS)

    sim = sub.add_parser(
        "sim-node", help="run the scenario's simulated boat as a ROS 2-compatible node",
        description="Truth plant, sensors, disturbances and events of the scenario on its own "
                    "clock (/clock), real time or --rate K faster: odometry out, <ns>/thrust in "
                    "(zero after --esc-timeout without a command). Needs roboat[runtime].")
    common(sim)
    sim.add_argument("--rate", type=_pos, default=1.0, metavar="K", help="simulated s per wall s (1)")
    sim.add_argument("--odom-rate", type=_pos, default=None, metavar="HZ",
                     help="odometry rate (default: the controller rate)")
    sim.add_argument("--esc-timeout", type=_pos, default=0.5, metavar="S",
                     help="thrust 0 after S simulated seconds without a command (0.5)")
    sim.add_argument("--echo", action="store_true", help="publish the applied thrust on <ns>/thrust_applied")
    sim.add_argument("--seed", type=int, default=None, metavar="S", help="override the scenario's seed")
    sim.add_argument("--duration", type=_pos, default=None, metavar="T",
                     help="simulated seconds (default: the scenario's duration + 1)")
    sim.add_argument("--log", metavar="FILE", help="write what was simulated as JSON at exit")

    sitl = sub.add_parser(
        "sitl", help="software in the loop: node and sim-node as two processes on loopback",
        description="Run 'roboat node' and 'roboat sim-node' of one scenario as separate processes "
                    "on a loopback-only Cyclone DDS configuration (CYCLONEDDS_URI overrides it) "
                    "and write the run directory of 'roboat run' plus sitl.json (latency "
                    "odometry -> thrust, overruns, lost commands). Needs roboat[runtime].")
    common(sitl)
    sitl.add_argument("--out", metavar="DIR", required=True, help="output directory")
    sitl.add_argument("--rate", type=_pos, default=1.0, metavar="K", help="simulated s per wall s (1)")
    sitl.add_argument("--seed", type=int, default=None, metavar="S", help="override the scenario's seed")
    sitl.add_argument("--duration", type=_pos, default=None, metavar="T", help="simulated seconds")
    sitl.add_argument("--odom-rate", type=_pos, default=None, metavar="HZ", help="odometry rate")
    sitl.add_argument("--echo", action="store_true", help="the boat echoes the applied thrust")
    sitl.add_argument("--bag", metavar="DIR", help="record a ROS 2 bag (MCAP) of every topic")
    sitl.add_argument("--live", action="store_true", help="serve a Foxglove live view")


def _load(path: str, seed: int | None = None) -> Any:
    from ..study.scenario import load_scenario

    sc = load_scenario(Path(path))
    return sc if seed is None else replace(sc, seed=seed)


def _realtime(priority: int | None) -> None:
    """SCHED_FIFO at ``priority`` if asked; a warning (not an error) when not permitted."""
    import os

    if priority is None:
        return
    if not 1 <= priority <= 99:
        raise ValueError(f"--rt-priority must be in 1..99 (got {priority})")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as exc:
        sys.stderr.write(f"roboat: warning: --rt-priority {priority} not applied ({exc}); "
                         "running at normal priority\n")


def _on_signals(stop: Any) -> None:
    def handler(signum: int, frame: Any) -> None:
        stop()
    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)


def cmd_node(args: argparse.Namespace) -> int:
    """``roboat node``."""
    require_runtime(("cyclonedds", "rosbags") + (("foxglove",) if args.live else ()))
    from .cyclone import CycloneTransport
    from .node import ControllerNode, NodeOptions

    sc = _load(args.scenario)
    _realtime(args.rt_priority)
    opts = NodeOptions(namespace=args.ns, use_sim_time=args.use_sim_time,
                       require_enable=not args.no_enable, t0=args.t0, odom_timeout=args.odom_timeout)
    recorder = live = None
    if args.bag:
        from .record import BagRecorder

        recorder = BagRecorder(args.bag)
    if args.live:
        from .record import LiveView

        live = LiveView(port=args.live_port)
    tr = CycloneTransport(args.domain)
    node = ControllerNode(sc, tr, opts, recorder=recorder, live=live)
    _on_signals(node.stop)
    sys.stdout.write(f"roboat node ready: /{args.ns.strip('/')} on domain {args.domain}, "
                     f"{len(node.names)} thrusters, {'/clock' if args.use_sim_time else 'wall clock'}\n")
    sys.stdout.flush()
    try:
        node.run()
    finally:
        if args.log:
            node.write_log(Path(args.log))
        if recorder is not None:
            recorder.close()
        if live is not None:
            live.close()
        tr.close()
    if not args.quiet:
        c = node.counters
        sys.stderr.write(f"roboat node: {c['commands']} commands, {c['overruns']} overruns, "
                         f"{c['rejected']} rejected messages, {c['stale']} stale samples\n")
    return 0


def cmd_sim_node(args: argparse.Namespace) -> int:
    """``roboat sim-node``."""
    require_runtime()
    from .cyclone import CycloneTransport
    from .simnode import SimNode

    sc = _load(args.scenario, args.seed)
    _realtime(args.rt_priority)
    tr = CycloneTransport(args.domain)
    sim = SimNode(sc, tr, namespace=args.ns, rate=args.rate, odom_rate=args.odom_rate,
                  esc_timeout=args.esc_timeout, echo=args.echo, duration=args.duration)
    _on_signals(sim.stop)
    if not args.quiet:
        sys.stdout.write(f"roboat sim-node: {sc.name} at {args.rate:g}x real time\n")
        sys.stdout.flush()
    try:
        sim.run()
    finally:
        if args.log:
            sim.write_log(Path(args.log))
        tr.close()
    return 0


def cmd_sitl(args: argparse.Namespace) -> int:
    """``roboat sitl``."""
    require_runtime(("cyclonedds", "rosbags") + (("foxglove",) if args.live else ()))
    from .sitl import run_sitl

    _load(args.scenario)  # bad input fails here, before any process starts
    result, fig = run_sitl(args.scenario, args.out, rate=args.rate, domain=args.domain,
                           namespace=args.ns, seed=args.seed, duration=args.duration,
                           bag=args.bag, live=args.live, echo=args.echo, odom_rate=args.odom_rate,
                           rt_priority=args.rt_priority)
    m = result.metrics()
    if not args.quiet:
        def f(v: Any) -> str:
            return "-" if v is None else f"{v:.4g}"
        sys.stdout.write(
            f"mean error {f(m.get('mean_error_m'))} m over {m['n_samples']} samples; latency "
            f"odometry -> thrust median {f(fig['latency_ms_median'])} ms, p99 "
            f"{f(fig['latency_ms_p99'])} ms, max {f(fig['latency_ms_max'])} ms (on the wire: "
            f"median {f(fig['wire_latency_ms_median'])} ms); {fig['overruns']} overruns, "
            f"{fig['lost_commands']} lost commands of {fig['commands']}\n")
    sys.stdout.write(f"results written to {args.out}\n")
    return 0 if result.completed else 1
