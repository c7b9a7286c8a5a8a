"""A stop asked for by a signal (Ctrl-C, SIGTERM), for loops to honour between steps.

A signal handler that raises can fire inside C code that swallows or rewraps the exception
(a numpy conversion of a CasADi value turns it into ``SystemError``; a guard that must never
let an allocation crash catches it). So the ``roboat`` command also records the signal
here (:func:`request`), and long loops (the closed-loop runner) call :func:`check` between
steps and treat any error raised after a request as the interruption it is.
"""

from __future__ import annotations

__all__ = ["request", "requested", "clear", "check"]

_requested: list[str] = []


def request(name: str) -> None:
    """Record that a stop was asked for (``name``: the signal)."""
    _requested.append(name)


def requested() -> str | None:
    """The signal that asked for a stop, or None."""
    return _requested[-1] if _requested else None


def clear() -> None:
    """Forget earlier requests (a new command starts)."""
    _requested.clear()


def check() -> None:
    """Raise ``KeyboardInterrupt`` if a stop was asked for."""
    if _requested:
        raise KeyboardInterrupt(_requested[-1])
