"""The ``roboat[runtime]`` extra: checked before any runtime command does any work."""

from __future__ import annotations

import importlib.util

__all__ = ["RUNTIME_PACKAGES", "missing_runtime", "require_runtime"]

RUNTIME_PACKAGES = {"cyclonedds": "cyclonedds", "rosbags": "rosbags", "foxglove": "foxglove-sdk"}
"""Import name -> distribution of what the runtime needs."""

HINT = 'pip install "roboat[runtime]"  (cyclonedds, rosbags, foxglove-sdk)'


def missing_runtime(needed: tuple[str, ...] = ("cyclonedds", "rosbags")) -> list[str]:
    """The distributions among ``needed`` (import names) that are not installed."""
    return [RUNTIME_PACKAGES[m] for m in needed if importlib.util.find_spec(m) is None]


def require_runtime(needed: tuple[str, ...] = ("cyclonedds", "rosbags")) -> None:
    """Raise ImportError naming the pip install that provides what is missing."""
    miss = missing_runtime(needed)
    if miss:
        raise ImportError(f"the runtime needs {', '.join(miss)}: {HINT}")
