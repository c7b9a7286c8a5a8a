"""The control layer: controller and command types, the NMHE, the NMPC, thrust
allocation, the thruster fault monitor, the baseline and LB-NMPC (Algorithm 1)."""

from .._lazy import lazy_exports

_WHERE = {
    "Command": "command", "Controller": "command",
    "NMHE": "mhe",
    "NMPC": "nmpc", "Weights": "nmpc", "WEIGHT_PRESETS": "nmpc",
    "Allocator": "allocation", "AllocationResult": "allocation", "pseudo_inverse": "allocation",
    "ThrusterMonitor": "fdi",
    "BaselineController": "baseline",
    "LBNMPC": "lbnmpc",
}
__all__ = sorted(_WHERE)
__getattr__, __dir__ = lazy_exports(__name__, _WHERE)
