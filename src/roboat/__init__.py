"""roboat: learning-based NMPC for reconfigurable autonomous boats.

Platforms of latched hulls, a truth-plant simulator, reference paths, thrust
allocation, an NMHE that learns the platform parameter alpha online, an NMPC on the
learned model, both solved by one real-time-iteration engine.

The package is layered (each layer imports only the ones listed before it; checked by
``lint-imports``): :mod:`roboat.model` (hulls, platforms, dynamics, paths, run results),
:mod:`roboat.ocp` (the least-squares OCP and its RTI solver, native kernels),
:mod:`roboat.control` (NMHE, NMPC, allocation, LB-NMPC, baseline), :mod:`roboat.sim`
(truth plant, sensors, events, closed loop), :mod:`roboat.viz` (figures, animations, logs),
:mod:`roboat.study` (scenario files, the paper's experiments, campaigns),
:mod:`roboat.runtime` (clock and middleware), then :mod:`roboat.cli` and :mod:`roboat.bench`.
"""

from . import _moved
from ._version import __version__
from .model.platform import SHAPES, Platform, PlatformError
from .model.reference import FigureEight, Racetrack, Reference, Waypoints
from .model.results import RunResult
from .model.vessel import ROBOAT_HULL, Hull

__all__ = [
    "Platform", "PlatformError", "SHAPES", "Hull", "ROBOAT_HULL",
    "Reference", "Racetrack", "FigureEight", "Waypoints", "RunResult",
    "LBNMPC", "BaselineController", "Command", "load_scenario", "simulate", "Scenario",
    "__version__",
]

_LAZY = {  # keep `import roboat` light: CasADi loads on first use
    "LBNMPC": "roboat.control.lbnmpc",
    "BaselineController": "roboat.control.baseline",
    "Command": "roboat.control.command",
    "load_scenario": "roboat.study.scenario",
    "simulate": "roboat.study.scenario",
    "Scenario": "roboat.study.scenario",
}


def __getattr__(name: str):
    import importlib

    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    if name in _moved.MOVED_TOP:
        return importlib.import_module(f"roboat.{name}")  # a moved module (deprecated path)
    raise AttributeError(f"module 'roboat' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
