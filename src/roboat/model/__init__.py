"""The model layer: hulls and thruster layout, platforms (cells -> CM, B, truth M_p, D_p),
the controller model CVDM and the truth plant (numeric and symbolic, one formula),
reference paths and the run-result data object. Imports nothing else of roboat."""

from __future__ import annotations

__all__ = ["FigureEight", "Hull", "PARAMETER_SETS", "ParameterSet", "Platform", "PlatformError", "ROBOAT_HULL", "Racetrack", "Reference", "RunResult", "SHAPES", "Waypoints", "cvdm_rhs", "cvdm_rhs_sym", "hold_thrust", "parameter_set", "rk4", "truth_rhs", "truth_rhs_sym", "wrap_angle"]

_WHERE = {
    "Hull": "vessel",
    "ROBOAT_HULL": "vessel",
    "Platform": "platform",
    "PlatformError": "platform",
    "SHAPES": "platform",
    "ParameterSet": "dynamics",
    "PARAMETER_SETS": "dynamics",
    "parameter_set": "dynamics",
    "cvdm_rhs": "dynamics",
    "cvdm_rhs_sym": "dynamics",
    "truth_rhs": "dynamics",
    "truth_rhs_sym": "dynamics",
    "rk4": "dynamics",
    "hold_thrust": "dynamics",
    "Reference": "reference",
    "Racetrack": "reference",
    "FigureEight": "reference",
    "Waypoints": "reference",
    "RunResult": "results",
    "wrap_angle": "angles",
}


def __getattr__(name: str):  # lazy: importing the layer does not load CasADi
    if name in _WHERE:
        import importlib

        return getattr(importlib.import_module(f"{__name__}.{_WHERE[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
