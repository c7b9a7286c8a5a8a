"""Peer solvers for ``roboat bench``, each run as a standalone script in its own Python
environment (they must not share roboat's: acados' wheel replaces the ``casadi`` package).

``acados_peer.py``: acados SQP_RTI on roboat's NMPC OCP (``roboat bench --acados-python``).
Nothing here is imported by roboat.
"""

from pathlib import Path

__all__ = ["script"]


def script(name: str) -> Path:
    """Path of the peer script ``name`` (e.g. ``"acados_peer.py"``)."""
    path = Path(__file__).with_name(name)
    if not path.is_file():
        raise FileNotFoundError(f"no peer script {name!r} in {path.parent}")
    return path
