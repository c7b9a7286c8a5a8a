"""The model layer: hulls and thruster layout, platforms (cells -> CM, B, truth M_p, D_p),
the controller model CVDM and the truth plant (numeric and symbolic, one formula),
reference paths and the run-result data object. Imports nothing else of roboat."""

from .._lazy import lazy_exports

_WHERE = {
    "Hull": "vessel", "ROBOAT_HULL": "vessel",
    "Platform": "platform", "PlatformError": "platform", "SHAPES": "platform",
    "ParameterSet": "dynamics", "PARAMETER_SETS": "dynamics", "parameter_set": "dynamics", "cvdm_rhs": "dynamics", "cvdm_rhs_sym": "dynamics", "truth_rhs": "dynamics", "truth_rhs_sym": "dynamics", "rk4": "dynamics", "hold_thrust": "dynamics",
    "Reference": "reference", "Racetrack": "reference", "FigureEight": "reference", "Waypoints": "reference",
    "RunResult": "results",
    "wrap_angle": "angles",
}
__all__ = sorted(_WHERE)
__getattr__, __dir__ = lazy_exports(__name__, _WHERE)
