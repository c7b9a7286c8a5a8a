"""The OCP layer: the declarative nonlinear least-squares OCP, its symbolic stage
functions, the real-time-iteration solver (native kernel or CasADi VM), the native build
and kernel cache, and the IPOPT transcription of the same problem."""

from __future__ import annotations

__all__ = ["IpoptOcp", "KernelUnavailable", "LsqOcp", "QpInfo", "RtiSolver", "cache_dir"]

_WHERE = {
    "LsqOcp": "problem",
    "RtiSolver": "rti",
    "QpInfo": "rti",
    "KernelUnavailable": "build",
    "cache_dir": "build",
    "IpoptOcp": "nlp",
}


def __getattr__(name: str):  # lazy: importing the layer does not load CasADi
    if name in _WHERE:
        import importlib

        return getattr(importlib.import_module(f"{__name__}.{_WHERE[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
