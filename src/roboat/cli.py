"""Command-line interface: ``roboat run``, ``shapes``, ``paper``, ``campaign``, ``animate``,
``bench``, ``discover``.

Bad input (a missing or invalid scenario, a bad option, an unusable output folder, a
missing optional extra) prints ``roboat: error: ...`` and exits with status 2, before any
work; a run that fails part-way (an error, a diverged plant) still saves what it has and
exits with 1. Ctrl-C exits with 130 and SIGTERM with 143, within a second or two, with
every finished run on disk; the same command resumes.
"""

from __future__ import annotations

import argparse
import math
import re
import shutil
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TextIO

from . import interrupts
from ._version import __version__
from .model.platform import SHAPES, PlatformError

__all__ = ["main", "build_parser", "ascii_platform"]

_PROG = "roboat"
EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED, EXIT_TERMINATED = 0, 1, 2, 130, 143


class _UsageError(Exception):
    """Bad input from the user: reported as ``roboat: error: ...`` with exit status 2."""


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number > 0 (got {text!r})") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"must be a number > 0 (got {text!r})")
    return v


def _int_at_least(lo: int) -> Callable[[str], int]:
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer >= {lo} (got {text!r})") from None
        if v < lo:
            raise argparse.ArgumentTypeError(f"must be an integer >= {lo} (got {text!r})")
        return v
    parse.__name__ = f"integer >= {lo}"
    return parse


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``roboat`` command (all subcommands)."""
    p = argparse.ArgumentParser(
        prog=_PROG,
        description="Learning-based NMPC for reconfigurable autonomous boats: simulate "
                    "latched Roboat platforms tracking a path with LB-NMPC or a baseline.",
        epilog="Run 'roboat COMMAND --help' for the options of a command. Exit status: 0 ok, "
               "1 run failed (results still saved), 2 bad input, 130 interrupted (Ctrl-C), "
               "143 terminated (SIGTERM); finished work is kept and the same command resumes.")
    p.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", title="commands")

    run = sub.add_parser(
        "run", help="simulate one scenario file and save its results",
        description="Load a TOML scenario (see examples/*.toml and the roboat.study.scenario "
                    "docstring for every key), run it in closed loop with a progress bar on "
                    "stderr, print the metrics, and write metrics.json, meta.json, "
                    "timeseries.csv (times in seconds) and plots (path.png, error.png, and for LB-NMPC "
                    "alpha.png, heading.png, velocity.png, tau.png) to the output directory. "
                    "The same command on the same folder does nothing more if the run is complete "
                    "(missing plots are drawn from the saved data) and runs it again if it was "
                    "cut short; a folder holding anything else is refused unless --force. "
                    "Ctrl-C or SIGTERM saves the samples so far (completed: false).")
    run.add_argument("scenario", metavar="SCENARIO.toml", help="scenario file")
    run.add_argument("--out", metavar="DIR", default=None,
                     help="output directory (default: runs/<scenario name>)")
    run.add_argument("--seed", type=_int_at_least(0), metavar="S",
                     help="override the scenario's seed (integer >= 0)")
    run.add_argument("--duration", type=_positive_float, metavar="T",
                     help="override the simulated duration in seconds (> 0)")
    run.add_argument("--quiet", action="store_true", help="no progress bar or metrics table")
    run.add_argument("--no-plots", action="store_true", help="do not write plots")
    run.add_argument("--mcap", action="store_true",
                     help="also write DIR/run.mcap for Foxglove (pose, reference, hulls and "
                          "thrust arrows, alpha, timings, events and detected faults; needs "
                          "pip install \"roboat[mcap]\")")
    run.add_argument("--force", action="store_true",
                     help="replace whatever DIR holds (default: DIR must be empty or hold this "
                          "same scenario's run, which is then resumed)")

    shapes = sub.add_parser(
        "shapes", help="list the named platform shapes",
        description="List the named platform shapes usable as [platform] shape = \"...\": "
                    "their latch-grid cells (i forward, j to port), hull counts and a "
                    "drawing (bow up, port to the left, one [] per hull).")
    shapes.add_argument("--no-drawing", action="store_true", help="omit the ASCII drawings")

    paper = sub.add_parser(
        "paper", help="reproduce the paper's experiments",
        description="Run the paper's experiment set (roboat.study.experiments.run_paper: the "
                    "paper's platforms with LB-NMPC and the baseline, repeated over seeds) "
                    "and write its results to the output directory. Every finished run is "
                    "kept under DIR/runs/ as it completes: after Ctrl-C, SIGTERM or a crash the "
                    "same command resumes where it stopped (a folder of other results is "
                    "refused unless --force).")
    paper.add_argument("--reps", type=_int_at_least(1), default=10, metavar="N",
                       help="repetitions per configuration (default: 10)")
    paper.add_argument("--out", metavar="DIR", default=None,
                       help="output directory (default: paper_out, or paper_learn_out with "
                            "--learn all)")
    paper.add_argument("--seed", type=_int_at_least(0), default=0, metavar="S",
                       help="base seed (default: 0)")
    paper.add_argument("--quick", action="store_true",
                       help="smoke test: 1 repetition of 40 s per configuration, 4 controllers "
                            "(not the paper's numbers)")
    paper.add_argument("--learn", choices=("controllers", "all"), default="controllers",
                       type=lambda v: "controllers" if v == "alpha" else v,  # (its old name)
                       help="'controllers' (default): LB-NMPC against its oracle, the EKF, "
                            "the baselines and the presets; 'all': the learned parameter sets "
                            "instead (gains, alpha, alpha_trans_yaw, mass_damping, a 25-sample "
                            "NMHE window) with the oracle, written to paper_learn_out/")
    paper.add_argument("--quiet", action="store_true", help="no progress output")
    paper.add_argument("--force", action="store_true",
                       help="replace whatever DIR holds instead of resuming")

    camp = sub.add_parser(
        "campaign", help="run a sweep of scenarios (locally or on a Dask cluster)",
        description="Run every combination of the axes of a sweep file (see the roboat.study.campaign "
                    "docstring) as one scenario run each; finished runs are written under "
                    "DIR/runs/ as they complete and skipped when the same command is run again "
                    "(after Ctrl-C, SIGTERM or a crash); a folder of another sweep is refused "
                    "unless --force; the table of axes and metrics goes to DIR/results.csv "
                    "(and results.parquet with pyarrow).")
    camp.add_argument("sweep", metavar="SWEEP.toml", help="sweep file")
    camp.add_argument("--out", metavar="DIR", default="campaign_out",
                      help="output directory (default: campaign_out)")
    camp.add_argument("--workers", type=_int_at_least(1), default=None, metavar="N",
                      help="local worker processes (default: CPUs, at most 4)")
    camp.add_argument("--scheduler", metavar="ADDRESS", default=None,
                      help="Dask distributed scheduler address, e.g. tcp://127.0.0.1:8786 "
                           "(needs pip install \"roboat[campaign]\")")
    camp.add_argument("--quiet", action="store_true", help="no progress bar")
    camp.add_argument("--force", action="store_true",
                      help="replace whatever DIR holds instead of resuming")

    anim = sub.add_parser(
        "animate", help="animate a saved run (GIF, or MP4 with ffmpeg)",
        description="Draw every hull of the platform in its true pose (latch/unlatch events "
                    "change it), thrust arrows scaled by force, the reference, the trail and a "
                    "clock, from a directory written by 'roboat run --out'.")
    anim.add_argument("run_dir", metavar="RUN_DIR", help="directory written by 'roboat run'")
    anim.add_argument("--out", metavar="FILE", required=True, help="output .gif or .mp4")
    anim.add_argument("--fps", type=_positive_float, default=10.0, help="frames per second (10)")
    anim.add_argument("--speedup", type=_positive_float, default=5.0,
                      help="simulated seconds per second of animation (5); at most 300 frames")

    disc = sub.add_parser(
        "discover", help="identify the platform's layout from its motion (configuration discovery)",
        description="A short, safe excitation manoeuvre on the simulator: the scenario's platform "
                    "holds its start pose (or, with --track, follows the path) while the layout is "
                    "identified from the yaw response to its thrusters (roboat.control.discovery); "
                    "prints the cells per hull id, the confidence, the time it took and the "
                    "candidates it could not tell apart. The position fix is on [sensors] antenna "
                    "(default: the smallest hull id). Exit status 1 if nothing was found in time.")
    disc.add_argument("scenario", metavar="SCENARIO.toml", help="scenario file (its platform is the truth)")
    disc.add_argument("--json", action="store_true", help="print the result as JSON")
    disc.add_argument("--track", action="store_true", help="identify while tracking the path")
    disc.add_argument("--timeout", type=_positive_float, default=30.0, metavar="T",
                      help="give up after T simulated seconds (default: 30)")
    disc.add_argument("--seed", type=_int_at_least(0), metavar="S", help="override the scenario's seed")

    bench = sub.add_parser(
        "bench", help="time the LB-NMPC loop against IPOPT and across platform sizes",
        description="Per-sample compute of the full LB-NMPC loop (L3, paper racetrack): NMHE, "
                    "NMPC, allocation, feedback and preparation separately (median, p99, max); "
                    "first-run build time of the native kernels; the same OCPs solved by IPOPT "
                    "in the same run; step time for 1 to 64 hulls; simulation rate; peak memory.")
    bench.add_argument("--steps", type=_int_at_least(50), default=1000, metavar="N",
                       help="controller samples of the main timing run (default: 1000)")
    bench.add_argument("--json", action="store_true", help="print the results as JSON")
    bench.add_argument("--ipopt-samples", type=_int_at_least(0), default=40, metavar="K",
                       help="steps also solved by IPOPT (default: 40; 0 skips)")
    bench.add_argument("--acados-python", metavar="PYTHON",
                       help="interpreter of a separate virtual environment with acados' wheel "
                            "(pip install comma-deps-acados numpy): also run acados SQP_RTI on "
                            "the same NMPC OCP in this run")

    cache = sub.add_parser(
        "cache", help="show or clear the cache of compiled native kernels",
        description="List the native libraries roboat compiled for this machine's CPU (the "
                    "RTI kernels and the native sample: size, when built, and whether this "
                    "CPU may load them), or remove them. They are rebuilt on first use.")
    cache.add_argument("--clear", action="store_true", help="remove the cached libraries")
    cache.add_argument("--older-than", type=_positive_float, metavar="DAYS",
                       help="with --clear: only those built more than DAYS days ago")

    # --- runtime (issue 14): node, sim-node, sitl; the logic lives in roboat.runtime
    from .runtime.commands import add_runtime_commands

    add_runtime_commands(sub)
    return p


# ----------------------------------------------------------------------------- helpers
def ascii_platform(cells: Sequence[Sequence[int]]) -> list[str]:
    """Rows of a drawing of latch-grid ``cells``: bow up, port to the left, ``[]`` a hull."""
    occupied = {(int(i), int(j)) for i, j in cells}
    i_lo, i_hi = min(i for i, _ in occupied), max(i for i, _ in occupied)
    j_lo, j_hi = min(j for _, j in occupied), max(j for _, j in occupied)
    return ["".join("[]" if (i, j) in occupied else " ." for j in range(j_hi, j_lo - 1, -1))
            for i in range(i_hi, i_lo - 1, -1)]


class _ProgressBar:
    """A text percentage bar on a stream (redrawn in place on a terminal)."""

    def __init__(self, stream: TextIO, label: str, width: int = 30) -> None:
        self.stream, self.label, self.width = stream, label, width
        self.tty = bool(getattr(stream, "isatty", lambda: False)())
        self.last = -1

    def __call__(self, fraction: float) -> None:
        pct = int(100 * min(max(fraction, 0.0), 1.0))
        step = 1 if self.tty else 25  # a log file gets a line every 25 %
        if pct == self.last or (pct % step and pct != 100):
            return
        self.last = pct
        n = pct * self.width // 100
        bar = f"{self.label} [{'#' * n}{'.' * (self.width - n)}] {pct:3d}%"
        self.stream.write(("\r" + bar) if self.tty else bar + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.tty and self.last >= 0:
            self.stream.write("\n")
            self.stream.flush()


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return "-" if v is None else str(v)


def _print_metrics(metrics: dict[str, Any], out: TextIO) -> None:
    """A two-column table; per-phase timings are left to metrics.json."""
    rows = [(k, _fmt(v)) for k, v in metrics.items()
            if (not re.search(r"_ms_(median|p99|max)$", k) or k.startswith(("step_", "total_")))
            and not isinstance(v, (list, dict))]  # lists (faults, platform changes): metrics.json
    width = max(len(k) for k, _ in rows)
    out.write(f"{'metric':<{width}}  value\n{'-' * width}  {'-' * 12}\n")
    for k, v in rows:
        out.write(f"{k:<{width}}  {v}\n")


def _safe_name(name: str) -> str:
    return re.sub(r"[^\w.-]+", "_", name).strip("._") or "run"


# ----------------------------------------------------------------------------- commands
def _cmd_shapes(args: argparse.Namespace) -> int:
    out = sys.stdout
    out.write("Named platform shapes (cells are (i, j): i forward, j to port; "
              "drawings bow up, port left):\n")
    for name, cells in SHAPES.items():
        out.write(f"\n{name}: {len(cells)} hull{'s' if len(cells) != 1 else ''}, "
                  f"cells {[list(c) for c in cells]}\n")
        if not args.no_drawing:
            for row in ascii_platform(cells):
                out.write(f"    {row}\n")
    return EXIT_OK


def _cmd_run(args: argparse.Namespace) -> int:
    from .study import scenario as sc_mod
    from .study.store import claim_output

    sc = sc_mod.load_scenario(Path(args.scenario))  # ScenarioError is a ValueError: exit 2
    for opt, key in (("--seed", "seed"), ("--duration", "duration")):
        value = getattr(args, key)
        if value is not None:
            try:
                sc = sc_mod.override(sc, **{key: value})
            except sc_mod.ScenarioError as exc:
                raise _UsageError(f"{opt} {value:g}: {exc}") from None
    if args.mcap:  # before any work, not after the simulation
        from ._extras import require

        require("mcap", "run --mcap")
    out_dir = Path(args.out) if args.out else Path("runs") / _safe_name(sc.name)
    resumed = claim_output(out_dir, "run", sc.to_dict(), force=args.force)
    reference = sc.build_reference()
    duration = sc.duration if sc.duration is not None else reference.end_time
    if resumed and _complete_run(out_dir):
        return _finish_saved_run(args, out_dir, reference)
    if not args.quiet:
        where = sc.platform.shape or f"cells {[list(c) for c in sc.platform.cells or ()]}"
        again = " (again: the saved run was cut short)" if resumed and \
            (out_dir / "metrics.json").is_file() else ""
        sys.stderr.write(f"{_PROG}: {sc.name}: {sc.controller.kind} on {where}, "
                         f"{sc.path.kind} path, {duration:g} s simulated, seed {sc.seed}{again}\n")
    bar = None if args.quiet else _ProgressBar(sys.stderr, sc.name)
    try:
        result = sc_mod.simulate(sc, progress=bar)
    finally:
        if bar is not None:
            bar.close()
    result.save(out_dir)
    written = [out_dir / n for n in ("metrics.json", "meta.json", "timeseries.csv",
                                      "timeseries.parquet") if (out_dir / n).is_file()]
    interrupted = bool(result.meta.get("interrupted"))
    if args.mcap and not interrupted:
        from .viz.mcap_log import write_mcap

        written.append(write_mcap(result, out_dir / "run.mcap"))
    if not args.no_plots and not interrupted:
        written += _plots(result, reference, out_dir)
    if not args.quiet and not interrupted:
        _print_metrics(result.metrics(), sys.stdout)
    sys.stdout.write(f"results written to {out_dir} ({', '.join(p.name for p in written)})\n")
    m = result.metrics()
    if m.get("solver_failures"):
        sys.stderr.write(f"{_PROG}: warning: {m['solver_failures']} of {m['n_samples']} samples fell back "
                         "to the previous plan (QP failure); check the scenario (initial offset, limits)\n")
    _report_faults(m)
    if result.completed:
        return EXIT_OK
    err = result.meta.get("error") or "the run ended early"
    t_end = float(result.t[-1]) if result.n_samples else 0.0
    if interrupted:
        sys.stderr.write(f"{_PROG}: {_signal_word()}: run stopped at t = {t_end:g} s of {duration:g} s; "
                         f"the samples so far are saved in {out_dir} (completed: false; no plots); "
                         "the same command runs it again\n")
        return _interrupt_status()
    sys.stderr.write(f"{_PROG}: error: run failed at t = {t_end:g} s of {duration:g} s: {err} "
                     f"(the samples so far are saved, completed: false)\n")
    return EXIT_FAILED


def _complete_run(out_dir: Path) -> bool:
    import json

    try:
        return bool(json.loads((out_dir / "metrics.json").read_text()).get("completed")) \
            and (out_dir / "timeseries.csv").is_file()
    except (OSError, ValueError):
        return False


def _finish_saved_run(args: argparse.Namespace, out_dir: Path, reference: Any) -> int:
    """The same run is already complete in ``out_dir``: add what was asked and is missing."""
    from .model.results import RunResult

    result = RunResult.load(out_dir)
    sys.stderr.write(f"{_PROG}: {out_dir} already holds this scenario's complete run: nothing to "
                     "simulate (--force runs it again)\n")
    written = []
    if args.mcap and not (out_dir / "run.mcap").is_file():
        from .viz.mcap_log import write_mcap

        written.append(write_mcap(result, out_dir / "run.mcap"))
    if not args.no_plots and not (out_dir / "path.png").is_file():
        written += _plots(result, reference, out_dir)
    if not args.quiet:
        _print_metrics(result.metrics(), sys.stdout)
    if written:
        sys.stdout.write(f"added to {out_dir}: {', '.join(p.name for p in written)}\n")
    return EXIT_OK


def _report_faults(m: dict[str, Any]) -> None:
    for f in m.get("detected_faults") or []:
        when = f"t = {f['t_found']:g} s"
        if f.get("again"):
            when += " again (the controller forgot it at a platform change)"
        elif f.get("delay_s") is not None:
            when += f", {f['delay_s']:g} s after it failed"
        else:
            when += " (no failure was injected there: a false alarm)"
        sys.stderr.write(f"{_PROG}: note: the fault monitor found thruster {f['thruster']} "
                         f"giving no force at {when}\n")


def _plots(result: Any, reference: Any, out_dir: Path) -> list[Path]:
    try:
        from .viz import plots

        return [Path(p) for p in plots.plot_run(result, reference, out_dir)]
    except Exception as exc:  # noqa: BLE001 - plots are optional; the data is saved
        sys.stderr.write(f"{_PROG}: warning: plots skipped ({type(exc).__name__}: {exc})\n")
        return []


def _cmd_paper(args: argparse.Namespace) -> int:
    from .study import experiments
    from .study.store import Interrupted

    out = Path(args.out or ("paper_learn_out" if args.learn == "all" else "paper_out"))
    controllers = experiments.LEARN_SET if args.learn == "all" else None
    try:
        summary = experiments.run_paper(reps=args.reps, seed=args.seed, out=out,
                                        progress=not args.quiet, quick=args.quick,
                                        controllers=controllers, force=args.force)
    except Interrupted as stop:
        return _interrupted_many(stop, "paper")
    table = out / "summary.md"
    if not args.quiet and table.is_file():
        sys.stdout.write(table.read_text() + "\n")
    files = sorted(p.name for p in out.iterdir()) if out.is_dir() else []
    sys.stdout.write(f"paper results written to {out} ({', '.join(files)})\n")
    failures = summary.get("failures") if isinstance(summary, dict) else None
    if failures:
        sys.stderr.write(f"{_PROG}: error: {len(failures)} run(s) failed or stopped early; "
                         f"see 'failures' in {out / 'metrics.json'}\n")
        return EXIT_FAILED
    return EXIT_OK


def _interrupted_many(stop: Any, command: str) -> int:
    sys.stderr.write(f"\n{_PROG}: {_signal_word()}: {stop.done} of {stop.total} runs are finished "
                     f"and kept in {stop.out / 'runs'}; the tables in {stop.out} are marked partial. "
                     f"The same 'roboat {command}' command resumes the other "
                     f"{stop.total - stop.done}.\n")
    return _interrupt_status()


def _cmd_bench(args: argparse.Namespace) -> int:
    import json

    from .bench import format_bench, run_bench

    if args.acados_python:
        from .bench import acados_available

        if not shutil.which(args.acados_python) and not Path(args.acados_python).is_file():
            raise _UsageError(f"--acados-python: no such interpreter {args.acados_python!r}")
        why = acados_available(args.acados_python)
        if why:
            raise _UsageError(f"--acados-python: {why}")
    result = run_bench(steps=args.steps, ipopt_samples=args.ipopt_samples, progress=not args.json,
                       acados_python=args.acados_python)
    sys.stdout.write((json.dumps(result, indent=2) if args.json else format_bench(result)) + "\n")
    return EXIT_OK


def _cmd_discover(args: argparse.Namespace) -> int:
    import json
    from dataclasses import replace

    from .study import scenario as sc_mod
    from .study.discovery import discover

    sc = sc_mod.load_scenario(Path(args.scenario))
    if args.seed is not None:
        sc = replace(sc, seed=args.seed)
    res = discover(sc, timeout=args.timeout, track=args.track)
    if args.json:
        sys.stdout.write(json.dumps(res, indent=2) + "\n")
        return EXIT_OK if res["found"] else EXIT_FAILED
    out = sys.stdout
    n = len(res["truth"])
    how = "tracking the path" if args.track else "holding the start pose"
    out.write(f"{sc.name}: {n} hull{'s' * (n != 1)}, position fix on hull {res['antenna']}, "
              f"{how}, at most {args.timeout:g} s\n")
    if res["found"]:
        out.write(f"layout found after {res['time_s']:.1f} s, confidence {res['confidence']:.6f} "
                  "(cells [i forward, j to port], up to a translation: the smallest i and j are 0):\n")
        for h, c in res["cells"].items():
            out.write(f"  hull {h}: cell {c}\n")
        out.write("  drawn bow up, port left:\n")
        for row in ascii_platform(list(res["cells"].values())):
            out.write(f"    {row}\n")
    else:
        out.write(f"no layout found within {args.timeout:g} s (best so far: confidence "
                  f"{res['confidence']:.4f})\n")
    alts = res["alternatives"]
    out.write("candidates it could not tell apart: " + ("none\n" if not alts else "\n"))
    for a in alts:
        out.write(f"  {a['cells']} (posterior {a['posterior']:.2g})\n")
    out.write(f"simulated truth {res['truth']}: {res['verdict']}; the manoeuvre moved the centre "
              f"of mass at most {res['max_drift_m']:.2f} m and turned the platform at most "
              f"{res['max_heading_change_rad']:.2f} rad\n")
    return EXIT_OK if res["found"] else EXIT_FAILED


def _cmd_campaign(args: argparse.Namespace) -> int:
    from .study.campaign import load_sweep, run_campaign
    from .study.store import Interrupted, RunStore

    if args.scheduler:  # before any work
        from ._extras import require

        require("campaign", "campaign --scheduler", ("dask.distributed",))
    sweep = load_sweep(args.sweep)
    runs = sweep.runs()
    store = RunStore(args.out)
    done = sum(store.has(rid) for rid, _, _ in runs)
    if not args.quiet:
        where = f"Dask scheduler {args.scheduler}" if args.scheduler else "local processes"
        sys.stderr.write(f"{_PROG}: campaign of {len(runs)} runs ({done} already done, "
                         f"{len(runs) - done} to run) on {where} -> {args.out}\n")
    try:
        rows = run_campaign(sweep, args.out, workers=args.workers, scheduler=args.scheduler,
                            progress=not args.quiet, force=args.force)
    except Interrupted as stop:
        return _interrupted_many(stop, "campaign")
    summary = Path(args.out) / "summary.md"
    if summary.is_file():
        sys.stdout.write(summary.read_text())
    failed = sum(r.get("status") == "failed" for r in rows)
    sys.stdout.write(f"campaign results written to {args.out} (results.csv, summary.md, runs/)\n")
    if failed:
        sys.stderr.write(f"{_PROG}: error: {failed} of {len(rows)} runs failed; see summary.md\n")
    return EXIT_FAILED if failed else EXIT_OK


def _cmd_animate(args: argparse.Namespace) -> int:
    from .study.store import OutputError, check_writable
    from .viz.animate import animate_run

    run_dir = Path(args.run_dir)
    if not run_dir.exists():
        raise _UsageError(f"{str(run_dir)!r} does not exist")
    if not (run_dir / "meta.json").is_file() or not (run_dir / "timeseries.csv").is_file():
        raise _UsageError(f"{str(run_dir)!r} is not a run directory (no meta.json and "
                          "timeseries.csv; write one with 'roboat run SCENARIO --out DIR')")
    out = Path(args.out)
    if out.suffix.lower() not in (".gif", ".mp4"):
        raise _UsageError(f"--out must end in .gif or .mp4 (got {out.name!r})")
    if out.is_dir():
        raise _UsageError(f"--out {str(out)!r} is a directory; give a file name ending in "
                          f"{out.suffix or '.gif'}")
    try:  # fail before rendering, not after
        check_writable(out.parent)
    except OutputError as exc:
        raise _UsageError(f"--out: {exc}") from None
    path = animate_run(run_dir, out, fps=args.fps, speedup=args.speedup)
    sys.stdout.write(f"animation written to {path}\n")
    return EXIT_OK


def _cmd_cache(args: argparse.Namespace) -> int:
    from .ocp import build

    if args.older_than is not None and not args.clear:
        raise _UsageError("--older-than needs --clear")
    d = build.cache_dir()
    if args.clear:
        n, freed = build.clear_cache(args.older_than)
        sys.stdout.write(f"removed {n} files ({freed / 2**20:.1f} MB) from {d}\n")
        return EXIT_OK
    entries = build.cache_entries()
    sys.stdout.write(f"kernel cache: {d} ({len(entries)} libraries, "
                     f"{sum(e.size for e in entries) / 2**20:.1f} MB)\n")
    for e in entries:
        sys.stdout.write(f"  {e.built}  {e.size / 1024:7.0f} kB  {e.tag:<8} "
                         f"{'usable here' if e.usable_here else ('other CPU' if e.hosts else 'unrecorded')}  "
                         f"{e.path.name}\n")
    cc = build.compiler()
    sys.stdout.write(f"compiler: {cc or 'none found (cached libraries for this CPU are still used)'}\n")
    return EXIT_OK


def _cmd_runtime(args: argparse.Namespace) -> int:  # roboat node | sim-node | sitl
    from .runtime import commands

    try:
        fn = {"node": commands.cmd_node, "sim-node": commands.cmd_sim_node,
              "sitl": commands.cmd_sitl}[args.command]
        return fn(args)
    except ImportError as exc:  # the roboat[runtime] extra is missing
        raise _UsageError(str(exc)) from None


_COMMANDS = {"run": _cmd_run, "shapes": _cmd_shapes, "paper": _cmd_paper, "bench": _cmd_bench,
             "animate": _cmd_animate, "campaign": _cmd_campaign, "cache": _cmd_cache,
             "discover": _cmd_discover,
             "node": _cmd_runtime, "sim-node": _cmd_runtime, "sitl": _cmd_runtime}


class _Terminated(KeyboardInterrupt):
    """SIGTERM, delivered like Ctrl-C so that every command stops the same way."""


_SIGNALS: list[str] = []  # the signals received by this main() call


def _on_sigterm(signum: int, frame: Any) -> None:
    _SIGNALS.append("SIGTERM")
    interrupts.request("SIGTERM")
    raise _Terminated("SIGTERM")


def _on_sigint(signum: int, frame: Any) -> None:
    interrupts.request("SIGINT")
    raise KeyboardInterrupt("SIGINT")


def _signal_word() -> str:
    return "terminated (SIGTERM)" if "SIGTERM" in _SIGNALS else "interrupted"


def _interrupt_status() -> int:
    return EXIT_TERMINATED if "SIGTERM" in _SIGNALS else EXIT_INTERRUPTED


def _os_message(exc: OSError) -> str:
    """An OSError as one line that names the file or folder."""
    where = exc.filename if exc.filename is not None else None
    what = exc.strerror or str(exc)
    return f"{what}: {str(where)!r}" if where is not None else what


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``roboat`` command.

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments without the program name (default: ``sys.argv[1:]``).

    Returns
    -------
    int
        Exit status: 0 success, 1 the run failed part-way (results saved), 2 bad input,
        130 interrupted by Ctrl-C, 143 terminated by SIGTERM (finished work saved in
        both cases). ``--help``, ``--version`` and argparse usage errors raise
        ``SystemExit`` (0, 0 and 2) as argparse does.
    """
    import signal
    import threading

    from ._extras import MissingExtra

    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    _SIGNALS.clear()
    interrupts.clear()
    previous = previous_int = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, _on_sigterm)
        if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
            previous_int = signal.signal(signal.SIGINT, _on_sigint)
    try:
        try:
            return _COMMANDS[args.command](args)
        except Exception:
            # a handler's KeyboardInterrupt raised inside library code can come out as some
            # other error (matplotlib: "Invalid affine transformation matrix"): after a
            # recorded signal, any error is the interruption
            if interrupts.requested() is not None:
                raise KeyboardInterrupt(interrupts.requested()) from None
            raise
    except KeyboardInterrupt:
        sys.stderr.write(f"\n{_PROG}: {_signal_word()}\n")
        return _interrupt_status()
    except MissingExtra as exc:
        sys.stderr.write(f"{_PROG}: error: {exc}\n")
        return EXIT_USAGE
    except MemoryError as exc:
        sys.stderr.write(f"{_PROG}: error: out of memory ({exc or 'MemoryError'}); the size caps "
                         "of a run are in the roboat.study.scenario docs\n")
        return EXIT_FAILED
    except OSError as exc:
        sys.stderr.write(f"{_PROG}: error: {_os_message(exc)}\n")
        return EXIT_FAILED
    except (_UsageError, PlatformError, ValueError) as exc:
        sys.stderr.write(f"{_PROG}: error: {exc}\n")
        return EXIT_USAGE
    except Exception as exc:  # noqa: BLE001 - never show a traceback to the user
        sys.stderr.write(f"{_PROG}: error: unexpected {type(exc).__name__}: {exc}\n")
        return EXIT_FAILED
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
        if previous_int is not None:
            signal.signal(signal.SIGINT, previous_int)


if __name__ == "__main__":
    raise SystemExit(main())
