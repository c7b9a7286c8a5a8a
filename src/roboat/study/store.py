"""Output folders and run directories: one mechanism for every command that writes runs.

``roboat run``, ``roboat paper`` and ``roboat campaign`` write into an output folder that
follows one rule (:func:`claim_output`):

* the folder is created if needed and must be writable (checked before any work);
* a folder that is empty, or that holds the results of *the same command with the same
  configuration and package version* (its ``roboat.json``), is used: the command resumes
  where it stopped;
* anything else is refused with the difference named; ``force=True`` (``--force``)
  replaces the folder's contents.

Commands of many runs keep each finished run under ``DIR/runs/<id>/`` (:class:`RunStore`):
it is written into a hidden temporary directory and renamed when complete, so a killed
process never leaves half a run, and a re-run skips every run that is there. A run
interrupted part-way is not stored (it is run again on resume); a run that failed is
stored with its error (it fails the same way again).

:func:`execute` runs tasks in this process, in local worker processes or on a Dask
cluster, and stops within a fraction of a second on Ctrl-C or SIGTERM: the workers are
terminated, every finished run is already on disk, and ``KeyboardInterrupt`` propagates
so that the caller can write its partial tables.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .._version import __version__

__all__ = ["OutputError", "MANIFEST", "claim_output", "RunStore", "execute", "progress_printer",
           "stored_rows", "Interrupted", "check_writable"]

MANIFEST = "roboat.json"
"""Name of the file that says which command and configuration wrote an output folder."""


class OutputError(ValueError):
    """An output folder that cannot be used (not writable, or holds other results)."""


class Interrupted(KeyboardInterrupt):
    """Ctrl-C or SIGTERM stopped a command of many runs after its partial tables were
    written; ``done`` of ``total`` runs are on disk under ``out``."""

    def __init__(self, done: int, total: int, out: Path) -> None:
        super().__init__(f"{done} of {total} runs finished")
        self.done, self.total, self.out = done, total, Path(out)


# ----------------------------------------------------------------------------- the folder rule
def _canonical(obj: Any) -> Any:
    """JSON-shaped data compared by value (tuples as lists, numbers as numbers)."""
    return json.loads(json.dumps(obj, sort_keys=True, default=repr))


def _differences(old: Any, new: Any, prefix: str = "") -> list[str]:
    if isinstance(old, dict) and isinstance(new, dict):
        out: list[str] = []
        for k in sorted(set(old) | set(new)):
            key = f"{prefix}.{k}" if prefix else str(k)
            if k not in old:
                out.append(f"{key} = {json.dumps(new[k])} here, absent there")
            elif k not in new:
                out.append(f"{key} = {json.dumps(old[k])} there, absent here")
            else:
                out += _differences(old[k], new[k], key)
        return out
    if old != new:
        return [f"{prefix or 'value'} = {json.dumps(new)} here, {json.dumps(old)} there"]
    return []


def check_writable(path: str | Path) -> None:
    """Create ``path`` (a folder) if needed and check that files can be written in it;
    :class:`OutputError` names the path otherwise."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OutputError(f"{str(path)!r} exists and is not a directory")
    try:
        path.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".roboat_write_test.", dir=path)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise OutputError(f"cannot write to {str(path)!r}: {exc.strerror or exc}") from None


def _refuse_to_clear(path: Path) -> None:
    real = path.resolve()
    protected = {Path("/").resolve(), Path.home().resolve(), Path.cwd().resolve()}
    if real in protected or real in Path.cwd().resolve().parents:
        raise OutputError(f"--force will not empty {str(path)!r} (the root, home or current "
                          "folder or one of its parents); give a folder of its own")


def claim_output(path: str | Path, command: str, config: Mapping[str, Any],
                 force: bool = False) -> bool:
    """Make ``path`` the output folder of ``command`` with ``config`` (see the module doc).

    Parameters
    ----------
    path : path
        The output folder (created with its parents).
    command : str
        The command that writes it, e.g. ``"paper"``.
    config : mapping
        Everything that determines the results (JSON-serialisable).
    force : bool
        Replace whatever the folder holds.

    Returns
    -------
    bool
        True when the folder already held results of this command and configuration
        (the caller resumes), False when it starts empty.

    Raises
    ------
    OutputError
        The folder is not writable, is a file, or holds other results (the message names
        the difference and the ``--force`` way out).
    """
    path = Path(path)
    check_writable(path)
    manifest = path / MANIFEST
    want = {"command": command, "version": __version__, "config": _canonical(config)}
    entries = [p for p in path.iterdir() if not p.name.startswith(".roboat_write_test.")]
    if force and entries:
        _refuse_to_clear(path)
        for p in entries:
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            else:
                p.unlink()
        entries = []
    resumed = False
    if manifest.is_file():
        try:
            have = json.loads(manifest.read_text())
        except (OSError, ValueError):
            have = {}
        if have.get("command") != command:
            raise OutputError(f"{str(path)!r} holds the results of 'roboat {have.get('command', '?')}', "
                              f"not of 'roboat {command}'; choose another folder or add --force "
                              "to replace them")
        diff = _differences(have.get("config"), want["config"])
        if have.get("version") != __version__:
            diff.insert(0, f"roboat version {__version__} here, {have.get('version')} there")
        if diff:
            shown = "; ".join(diff[:4]) + (f"; and {len(diff) - 4} more" if len(diff) > 4 else "")
            raise OutputError(f"{str(path)!r} holds 'roboat {command}' results of another "
                              f"configuration ({shown}); the same command with the same "
                              "configuration resumes them, --force replaces them")
        resumed = True
    elif entries:
        names = ", ".join(sorted(p.name for p in entries)[:5]) + (", ..." if len(entries) > 5 else "")
        raise OutputError(f"{str(path)!r} is not empty ({names}) and was not written by "
                          f"'roboat {command}'; choose an empty folder or add --force to replace "
                          "its contents")
    tmp = manifest.with_name(MANIFEST + ".tmp")
    tmp.write_text(json.dumps({**want, "written": time.strftime("%Y-%m-%dT%H:%M:%S")}, indent=2))
    tmp.replace(manifest)
    return resumed


# ----------------------------------------------------------------------------- run directories
class RunStore:
    """Finished runs under ``root/runs/<id>/``, each written atomically.

    Parameters
    ----------
    root : path
        The output folder; runs go to ``root/runs``.
    """

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        self.dir = self.root / "runs"

    def prepare(self) -> None:
        """Create ``runs/`` and remove half-written runs of a killed process."""
        self.dir.mkdir(parents=True, exist_ok=True)
        for stale in self.dir.glob(".*"):
            shutil.rmtree(stale, ignore_errors=True)

    def path(self, run_id: str) -> Path:
        """The directory of run ``run_id``."""
        return self.dir / run_id

    def has(self, run_id: str) -> bool:
        """Whether run ``run_id`` is finished (its ``row.json`` is there)."""
        return (self.dir / run_id / "row.json").is_file()

    def row(self, run_id: str) -> dict[str, Any]:
        """The table row of a finished run."""
        return json.loads((self.dir / run_id / "row.json").read_text())

    def series(self, run_id: str) -> dict[str, np.ndarray]:
        """The arrays stored with a run (empty if none)."""
        p = self.dir / run_id / "series.npz"
        if not p.is_file():
            return {}
        with np.load(p) as z:
            return {k: z[k] for k in z.files}

    def write(self, run_id: str, row: Mapping[str, Any], result: Any = None,
              series: Mapping[str, np.ndarray] | None = None, full: bool = True) -> dict[str, Any]:
        """Store one finished run atomically and return its row.

        Parameters
        ----------
        run_id : str
            Its name under ``runs/``.
        row : mapping
            Its table row (JSON-serialisable scalars); written as ``row.json``.
        result : RunResult, optional
            Saved with :meth:`RunResult.save` (``full``) or only its ``metrics.json`` and
            ``meta.json`` (``full=False``: no time series).
        series : mapping of str to ndarray, optional
            Compact arrays for later tables and figures (``series.npz``).
        """
        from ..model.results import _write_json

        self.dir.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{run_id}.", dir=self.dir))
        try:
            if result is not None:
                if full:
                    result.save(tmp)
                else:
                    _write_json(tmp / "metrics.json", result.metrics())
                    _write_json(tmp / "meta.json", result.meta)
            if series:
                np.savez_compressed(tmp / "series.npz", **{k: np.asarray(v) for k, v in series.items()})
            _write_json(tmp / "row.json", dict(row))
            final = self.dir / run_id
            if final.exists():
                shutil.rmtree(final)
            os.replace(tmp, final)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return dict(row)


# ----------------------------------------------------------------------------- execution
def _worker_init() -> None:
    """Worker processes leave Ctrl-C to the parent (which terminates them) and die on SIGTERM."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def execute(fn: Callable[[Any], Any], tasks: Sequence[Any], on_done: Callable[[Any], None],
            workers: int = 1, scheduler: str | None = None) -> None:
    """Run ``fn(task)`` for every task and call ``on_done(result)`` here as each finishes.

    Parameters
    ----------
    fn : callable
        A module-level function (it is sent to worker processes); it stores its own
        result (e.g. with :meth:`RunStore.write`) and raises ``KeyboardInterrupt`` for a
        run that was interrupted.
    tasks : sequence
        Its arguments.
    on_done : callable
        Called in this process with each result, in completion order.
    workers : int
        Local processes (1: run in this process).
    scheduler : str, optional
        A Dask distributed scheduler address; ``workers`` is then ignored.

    Raises
    ------
    KeyboardInterrupt
        On Ctrl-C or SIGTERM, after the workers were stopped (local processes are
        terminated; Dask tasks are cancelled).
    """
    if not tasks:
        return
    if scheduler:
        from dask.distributed import Client, as_completed as d_completed

        client = Client(scheduler, timeout="10s")
        futs = []
        try:
            futs = [client.submit(fn, t, pure=False) for t in tasks]
            for f in d_completed(futs):
                on_done(f.result())
        except BaseException:
            client.cancel(futs, force=True)
            raise
        finally:
            client.close(timeout=2)
        return
    if workers <= 1 or len(tasks) == 1:
        for t in tasks:
            on_done(fn(t))
        return
    import multiprocessing as mp

    pool = mp.get_context().Pool(min(workers, len(tasks)), initializer=_worker_init)
    try:
        for res in pool.imap_unordered(fn, tasks, chunksize=1):
            on_done(res)
        pool.close()
    except BaseException:
        pool.terminate()
        raise
    finally:
        pool.join()


def progress_printer(total: int, stream: Any = sys.stderr, done: int = 0) -> Callable[[str], None]:
    """A progress line with elapsed time and ETA; call it with a label per finished run.

    ``done`` runs were finished before (a resumed command): they count towards the bar
    but not towards the rate.
    """
    start = time.perf_counter()
    state = {"done": done, "new": 0, "tenth": -1}
    tty = bool(getattr(stream, "isatty", lambda: False)())

    def tick(label: str) -> None:
        state["done"] += 1
        state["new"] += 1
        d = state["done"]
        el = time.perf_counter() - start
        eta = el / state["new"] * (total - d)
        bar = "#" * int(30 * d / max(total, 1))
        line = f"[{bar:<30}] {d}/{total} runs  {el:5.0f}s elapsed  ETA {eta:4.0f}s  {label:<32}"
        if tty:  # redraw in place
            stream.write("\r" + line + ("\n" if d == total else ""))
        elif int(10 * d / max(total, 1)) != state["tenth"]:  # a log file: one line per tenth
            state["tenth"] = int(10 * d / max(total, 1))
            stream.write(line.rstrip() + "\n")
        stream.flush()

    return tick


def stored_rows(store: RunStore, run_ids: Iterable[str]) -> dict[str, dict[str, Any]]:
    """The rows of the finished runs among ``run_ids``."""
    return {rid: store.row(rid) for rid in run_ids if store.has(rid)}
