"""roboat: learning-based NMPC for reconfigurable autonomous boats.

Platforms of latched hulls, a truth-plant simulator, reference paths, thrust
allocation, an NMHE that learns the platform parameter alpha online, an NMPC on the
learned model, both solved by one real-time-iteration engine.
"""

from .platform import SHAPES, Platform, PlatformError
from .reference import FigureEight, Racetrack, Reference, Waypoints
from .results import RunResult
from .vessel import ROBOAT_HULL, Hull

__version__ = "0.1.0"

__all__ = [
    "Platform", "PlatformError", "SHAPES", "Hull", "ROBOAT_HULL",
    "Reference", "Racetrack", "FigureEight", "Waypoints", "RunResult",
    "LBNMPC", "load_scenario", "simulate", "Scenario", "__version__",
]


def __getattr__(name: str):  # lazy: keep `import roboat` light (CasADi loads on demand)
    if name == "LBNMPC":
        from .lbnmpc import LBNMPC
        return LBNMPC
    if name in ("load_scenario", "simulate", "Scenario"):
        from . import scenario
        return getattr(scenario, name)
    raise AttributeError(f"module 'roboat' has no attribute {name!r}")
