"""Old module paths of the flat package, kept for one release.

``import roboat.lbnmpc`` (and the like) still works and gives the module at its new place
(the same module object), with a :class:`DeprecationWarning` naming the new path.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
import warnings

__all__ = ["MOVED"]

MOVED: dict[str, str] = {
    f"roboat.{old}": f"roboat.{new}" for old, new in {
        "vessel": "model.vessel", "platform": "model.platform", "dynamics": "model.dynamics",
        "reference": "model.reference", "results": "model.results",
        "rti": "ocp.rti", "rti_functions": "ocp.rti_functions", "codegen": "ocp.build",
        "nlp": "ocp.nlp",
        "allocation": "control.allocation", "fdi": "control.fdi", "baseline": "control.baseline",
        "lbnmpc": "control.lbnmpc", "native_step": "control.native_sample", "mhe": "control.mhe",
        "nmpc": "control.nmpc",
        "plots": "viz.plots", "animate": "viz.animate", "mcap_log": "viz.mcap_log",
        "scenario": "study.scenario", "experiments": "study.experiments",
        "campaign": "study.campaign", "peers": "bench.peers",
        "peers.dompc_peer": "bench.peers.dompc_peer", "peers.acados_peer": "bench.peers.acados_peer",
    }.items()
}
MOVED_TOP = frozenset(k.split(".")[1] for k in MOVED if k.count(".") == 1)


class _AliasFinder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Resolves an old path to the module at its new place (one module object)."""

    def find_spec(self, fullname, path=None, target=None):  # noqa: ANN001, ANN201
        if fullname in MOVED:
            return importlib.util.spec_from_loader(fullname, self)
        return None

    def create_module(self, spec):  # noqa: ANN001, ANN201
        new = MOVED[spec.name]
        warnings.warn(f"{spec.name} has moved to {new}; the old path will be removed in the "
                      "next release", DeprecationWarning, stacklevel=2)
        return importlib.import_module(new)

    def exec_module(self, module):  # noqa: ANN001, ANN201
        return None


if not any(isinstance(f, _AliasFinder) for f in sys.meta_path):
    sys.meta_path.append(_AliasFinder())
