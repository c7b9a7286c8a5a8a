"""Compile CasADi functions to native code once, cached by content hash.

The generated C is built with the system C compiler into the user's cache directory
(``$XDG_CACHE_HOME/roboat`` or ``~/.cache/roboat``; nothing needs to be set) and
loaded with ``casadi.external``. Without a working compiler the CasADi virtual machine
is used instead, with a one-line warning; results are identical to rounding.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import warnings
from pathlib import Path

import casadi as ca

__all__ = ["cache_dir", "compile_function"]

_FLAGS = ("-O2", "-fPIC", "-shared")
_warned = False


def cache_dir() -> Path:
    """Where compiled functions are kept."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "roboat"


def _compiler() -> str | None:
    for cc in (os.environ.get("CC"), "gcc", "cc", "clang"):
        if cc and shutil.which(cc):
            return cc
    return None


def compile_function(f: ca.Function, enabled: bool = True) -> tuple[ca.Function, str]:
    """Return a compiled equivalent of ``f`` (or ``f`` itself) and a backend label.

    Parameters
    ----------
    f : casadi.Function
        An SX function.
    enabled : bool
        False skips compilation (the CasADi virtual machine is used).

    Returns
    -------
    (casadi.Function, str)
        The function to call and ``"compiled"`` or ``"casadi-vm"``.
    """
    global _warned
    if not enabled:
        return f, "casadi-vm"
    cc = _compiler()
    if cc is None:
        if not _warned:
            warnings.warn("roboat: no C compiler found; using the CasADi virtual machine (slower)",
                          RuntimeWarning, stacklevel=2)
            _warned = True
        return f, "casadi-vm"
    key = hashlib.sha256((f.serialize() + "|".join(_FLAGS) + ca.__version__).encode()).hexdigest()[:20]
    name = f"{f.name()}_{key}"
    d = cache_dir()
    so = d / f"{name}.so"
    if not so.exists():
        try:
            d.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryDirectory(dir=d) as tmp:
                cg = ca.CodeGenerator(f"{name}.c", {"with_header": False})
                cg.add(f.expand() if isinstance(f, ca.Function) and f.is_a("MXFunction") else f)
                src = cg.generate(tmp + os.sep)
                out = Path(tmp) / f"{name}.so"
                subprocess.run([cc, *_FLAGS, src, "-o", str(out), "-lm"], check=True,
                               capture_output=True, timeout=600)
                os.replace(out, so)  # atomic: concurrent builders never see half a file
        except (OSError, subprocess.SubprocessError) as exc:
            if not _warned:
                msg = getattr(exc, "stderr", b"") or b""
                print(f"roboat: warning: compiling {f.name()} failed ({exc}; "
                      f"{msg.decode(errors='replace')[:200]}); using the CasADi virtual machine",
                      file=sys.stderr)
                _warned = True
            return f, "casadi-vm"
    g = ca.external(f.name(), str(so))
    return g, "compiled"
