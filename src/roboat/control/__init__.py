"""The control layer: controller and command types, the NMHE, the NMPC, thrust
allocation, the thruster fault monitor, the baseline and LB-NMPC (Algorithm 1)."""

from __future__ import annotations

__all__ = ["AllocationResult", "Allocator", "BaselineController", "Command", "Controller", "LBNMPC", "NMHE", "NMPC", "ThrusterMonitor", "WEIGHT_PRESETS", "Weights", "pseudo_inverse"]

_WHERE = {
    "Command": "command",
    "Controller": "command",
    "NMHE": "mhe",
    "NMPC": "nmpc",
    "Weights": "nmpc",
    "WEIGHT_PRESETS": "nmpc",
    "Allocator": "allocation",
    "AllocationResult": "allocation",
    "pseudo_inverse": "allocation",
    "ThrusterMonitor": "fdi",
    "BaselineController": "baseline",
    "LBNMPC": "lbnmpc",
}


def __getattr__(name: str):  # lazy: importing the layer does not load CasADi
    if name in _WHERE:
        import importlib

        return getattr(importlib.import_module(f"{__name__}.{_WHERE[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
