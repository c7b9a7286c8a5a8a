"""The OCP layer: the declarative nonlinear least-squares OCP, its symbolic stage
functions, the real-time-iteration solver (native kernel or CasADi VM), the native build
and kernel cache, and the IPOPT transcription of the same problem."""

from .._lazy import lazy_exports

_WHERE = {
    "LsqOcp": "problem",
    "RtiSolver": "rti", "QpInfo": "rti",
    "KernelUnavailable": "build", "cache_dir": "build",
    "IpoptOcp": "nlp",
}
__all__ = sorted(_WHERE)
__getattr__, __dir__ = lazy_exports(__name__, _WHERE)
