"""Building, caching and loading native libraries (the RTI kernels, the native sample).

A library is compiled once per content (the generated and hand-written C, the flags) and
per *target*: by default the instruction set of this CPU (``-march=native``), keyed by what
the compiler resolves that to (its ``-###`` output: the concrete ``-march``/``-target-cpu``
and feature flags), so a cache shared between machines never hands a binary to a CPU it
was not built for, on any OS. Each library has a JSON sidecar that records its target and
the hosts that may load it; the cache is looked up *before* a compiler is needed, so a
filled cache keeps working on a machine without one. Every failure to build or load
becomes :class:`KernelUnavailable`, and the caller falls back to the CasADi virtual
machine with one warning (:func:`warn_fallback`).

The cache lives in ``$XDG_CACHE_HOME/roboat`` or ``~/.cache/roboat`` (nothing needs
setting); ``roboat cache`` lists it and ``roboat cache --clear`` empties it.
"""

from __future__ import annotations

import ctypes
import hashlib
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

__all__ = ["KernelUnavailable", "cache_dir", "compiler", "native_target", "host_signature",
           "cached_library", "load_library", "load_cached", "warn_fallback", "CacheEntry",
           "cache_entries", "clear_cache", "native_available"]

FLAGS = ("-O3", "-funroll-loops", "-fopenmp-simd", "-fPIC", "-shared")
"""Compiler flags of every library (measured fastest here)."""
NATIVE = ("-march=native",)
"""Added for this CPU's instruction set (FMA/AVX where present: kernel prepare 48 -> 36 us)."""

_warned = False
builds = 0
"""Native libraries compiled by this process (cache misses)."""


class KernelUnavailable(RuntimeError):
    """A native library could not be built or loaded (no compiler, a failed build, an
    incompatible or damaged binary)."""


def warn_fallback(reason: str) -> None:
    """Print the one-line fallback warning once per process."""
    global _warned
    if not _warned:
        print(f"roboat: warning: {reason}; using the CasADi virtual machine (slower, same results)",
              file=sys.stderr)
        _warned = True


def cache_dir() -> Path:
    """Where compiled libraries are kept."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "roboat"


_memo: dict[str, object] = {}


def compiler() -> str | None:
    """The C compiler to use (``$CC``, ``gcc``, ``cc`` or ``clang`` on the PATH), or None."""
    for cc in (os.environ.get("CC"), "gcc", "cc", "clang"):
        if cc and shutil.which(cc):
            return cc
    return None


def _run(cmd: list[str], timeout: float = 60.0) -> str:
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout,
                             stdin=subprocess.DEVNULL)
        return (out.stdout or "") + (out.stderr or "")
    except (OSError, subprocess.SubprocessError):
        return ""


def _compiler_id(cc: str) -> str:
    key = f"id:{cc}"
    if key not in _memo:
        _memo[key] = (_run([cc, "--version"]).splitlines() or [""])[0]
    return str(_memo[key])


def native_target(cc: str) -> str:
    """What ``-march=native`` means for this compiler on this CPU: the resolved target
    flags from the compiler's ``-###`` dry run (gcc: ``-march=<cpu> -m<feature>...``;
    clang: ``-target-cpu``/``-target-feature``), with the OS and architecture. Falls back
    to :func:`host_signature` when the output cannot be read."""
    key = f"target:{cc}"
    if key not in _memo:
        text = _run([cc, *NATIVE, "-###", "-x", "c", "-c", os.devnull, "-o", os.devnull])
        toks: list[str] = []
        for line in text.splitlines():
            if "cc1" not in line and "-cc1" not in line:
                continue
            parts = [p.strip('"') for p in line.split()]
            for i, p in enumerate(parts):
                if p.startswith(("-march=", "-mtune=", "-mcpu=")) or (
                        p.startswith(("-m", "+")) and not p.startswith(("-mllvm", "-main"))):
                    toks.append(p)
                elif p in ("-target-cpu", "-target-feature", "-triple") and i + 1 < len(parts):
                    toks.append(f"{p}={parts[i + 1].strip(chr(34))}")
        resolved = " ".join(sorted(set(toks)))
        if not any(t.startswith(("-march=", "-target-cpu=", "-mcpu=")) for t in toks):
            resolved = "host:" + host_signature()
        _memo[key] = f"{sys.platform}|{platform.machine()}|{resolved}"
    return str(_memo[key])


def host_signature() -> str:
    """An identity of this CPU that needs no compiler: its model and feature flags (Linux
    ``/proc/cpuinfo``, macOS ``sysctl``, Windows ``PROCESSOR_IDENTIFIER``), the OS and
    architecture; the host name where nothing better is available."""
    if "host" in _memo:
        return str(_memo["host"])
    sig = [sys.platform, platform.machine()]
    found = False
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith(("flags", "model name", "Features", "CPU part", "CPU implementer")):
                    sig.append(" ".join(line.split()))
                    found = True
                elif not line.strip() and found:
                    break  # the first processor describes them all
    except OSError:
        pass
    if not found and sys.platform == "darwin":
        text = _run(["sysctl", "-n", "machdep.cpu.brand_string", "machdep.cpu.features",
                     "machdep.cpu.leaf7_features", "hw.cpufamily"], timeout=10)
        if text.strip():
            sig.append(" ".join(text.split()))
            found = True
    if not found and os.environ.get("PROCESSOR_IDENTIFIER"):
        sig.append(os.environ["PROCESSOR_IDENTIFIER"])
        found = True
    if not found:
        sig += [platform.processor(), platform.node()]
    _memo["host"] = hashlib.sha256("|".join(sig).encode()).hexdigest()[:16]
    return str(_memo["host"])


def _sidecar(so: Path) -> Path:
    return so.with_name(so.name + ".json")


def _read_sidecar(so: Path) -> dict:
    try:
        return json.loads(_sidecar(so).read_text())
    except (OSError, ValueError):
        return {}


def _write_sidecar(so: Path, meta: dict) -> None:
    tmp = _sidecar(so).with_suffix(f".{os.getpid()}.tmp")
    try:
        tmp.write_text(json.dumps(meta, indent=1))
        os.replace(tmp, _sidecar(so))
    except OSError:
        pass


_noted: list[bool] = []


def _note_build(d: Path) -> None:
    """Say once per process that native code is being compiled (seconds, first use only)."""
    if not _noted:
        _noted.append(True)
        print(f"roboat: compiling native code for this CPU (first use of a configuration: a few "
              f"seconds; cached in {d})", file=sys.stderr, flush=True)


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _intact(so: Path) -> bool:
    """Whether a cached library is the file that was built (a truncated or overwritten
    binary would crash the process inside ``dlopen``)."""
    meta = _read_sidecar(so)
    try:
        return meta.get("size") == so.stat().st_size and meta.get("sha256") == _digest(so)
    except OSError:
        return False


def _evict(so: Path) -> None:
    for f in (so, _sidecar(so)):
        try:
            f.unlink()
        except OSError:
            pass


def cached_library(tag: str, key_text: str, write_source: Callable[[Path], Path],
                   timeout: float = 900.0) -> Path:
    """The library for ``key_text`` (the full source and its settings): from the cache when
    one was built for this CPU, else compiled (native target first, then portable).

    Raises
    ------
    KernelUnavailable
        No cached library for this CPU and no working compiler.
    """
    from .._version import __version__

    content = hashlib.sha256((key_text + "|".join(FLAGS)).encode()).hexdigest()[:20]
    d = cache_dir()
    host = host_signature()
    # 1. a library already known to run on this host (no compiler needed)
    for so in sorted(d.glob(f"roboat_{tag}_{content}_*.so"), key=lambda p: "_portable" in p.name):
        if host in _read_sidecar(so).get("hosts", ()):
            if _intact(so):
                return so
            _evict(so)  # damaged: rebuilt below if a compiler is here
    cc = compiler()
    if cc is None:
        raise KernelUnavailable(f"no C compiler found, and the kernel cache has no {tag} library "
                                "of this configuration built for this CPU")
    errors = []
    for flags, target in ((FLAGS + NATIVE, native_target(cc) + "|" + _compiler_id(cc)),
                          (FLAGS, "portable|" + sys.platform + "|" + platform.machine())):
        tkey = "portable" if flags == FLAGS else hashlib.sha256(target.encode()).hexdigest()[:12]
        so = d / f"roboat_{tag}_{content}_{tkey}.so"
        meta = _read_sidecar(so)
        if so.exists() and meta.get("target") == target and _intact(so):
            # built elsewhere for the same resolved target: safe here too
            meta["hosts"] = sorted(set(meta.get("hosts", [])) | {host})
            _write_sidecar(so, meta)
            return so
        try:
            d.mkdir(parents=True, exist_ok=True)
            _note_build(d)
            with tempfile.TemporaryDirectory(dir=d) as tmp:
                src = write_source(Path(tmp))
                out = Path(tmp) / so.name
                subprocess.run([cc, *flags, str(src), "-o", str(out), "-lm"], check=True,
                               capture_output=True, timeout=timeout)
                os.replace(out, so)  # atomic: concurrent builders never see half a file
            _write_sidecar(so, {"tag": tag, "target": target, "hosts": [host],
                                "compiler": _compiler_id(cc), "roboat": __version__,
                                "built": time.strftime("%Y-%m-%dT%H:%M:%S"),
                                "size": so.stat().st_size, "sha256": _digest(so)})
            global builds
            builds += 1
            return so
        except (OSError, subprocess.SubprocessError) as exc:
            err = getattr(exc, "stderr", b"") or b""
            errors.append(f"{exc} {err.decode(errors='replace')[:300]}")
    raise KernelUnavailable(f"compiling the {tag} library failed: {errors[-1]}")


def load_library(path: Path, structs: tuple = ()) -> ctypes.CDLL:  # noqa: ANN001
    """Load a library and check that it sees the given :class:`~roboat.ocp.cstruct.CStruct`
    layouts as Python does; any failure is :class:`KernelUnavailable`."""
    try:
        lib = ctypes.CDLL(str(path))
    except OSError as exc:
        raise KernelUnavailable(f"cannot load {path}: {exc}") from exc
    for st in structs:
        problem = st.check(lib)
        if problem:
            raise KernelUnavailable(f"{path.name}: {problem}")
    return lib


def load_cached(tag: str, key_text: str, write_source: Callable[[Path], Path],
                structs: tuple = (), timeout: float = 900.0) -> ctypes.CDLL:  # noqa: ANN001
    """:func:`cached_library` then :func:`load_library`; a cached library that does not load
    or does not have the expected layout is removed and built again once."""
    path = cached_library(tag, key_text, write_source, timeout)
    try:
        return load_library(path, structs)
    except KernelUnavailable:
        if compiler() is None:
            raise
        _evict(path)
        return load_library(cached_library(tag, key_text, write_source, timeout), structs)


_probe: list[bool] = []


def native_available() -> bool:
    """Whether native libraries can be had here (built now, or found in the cache)."""
    if not _probe:
        def write(tmp: Path) -> Path:
            src = tmp / "probe.c"
            src.write_text("int roboat_probe(void) { return 42; }\n")
            return src

        try:
            lib = load_cached("probe", "int roboat_probe(void) { return 42; }", write, timeout=120)
            _probe.append(int(lib.roboat_probe()) == 42)
        except KernelUnavailable:
            _probe.append(False)
    return _probe[0]


@dataclass(frozen=True)
class CacheEntry:
    """One library of the kernel cache."""

    path: Path
    tag: str
    size: int
    built: str
    target: str
    hosts: tuple[str, ...]
    usable_here: bool


def cache_entries() -> list[CacheEntry]:
    """The libraries in the cache, newest first."""
    d = cache_dir()
    host = host_signature()
    out = []
    for so in d.glob("roboat_*.so"):
        meta = _read_sidecar(so)
        try:
            st = so.stat()
        except OSError:
            continue
        out.append(CacheEntry(so, str(meta.get("tag", so.name.split("_")[1])), st.st_size,
                              str(meta.get("built", time.strftime("%Y-%m-%dT%H:%M:%S",
                                                                   time.localtime(st.st_mtime)))),
                              str(meta.get("target", "unknown (built by an older roboat)")),
                              tuple(meta.get("hosts", ())), host in meta.get("hosts", ())))
    return sorted(out, key=lambda e: e.built, reverse=True)


def clear_cache(older_than_days: float | None = None) -> tuple[int, int]:
    """Remove cached libraries (all, or those built more than ``older_than_days`` ago) and
    their sidecars; returns ``(files removed, bytes freed)``."""
    d = cache_dir()
    now = time.time()
    n = freed = 0
    for so in d.glob("roboat_*.so"):
        try:
            st = so.stat()
            if older_than_days is not None and now - st.st_mtime < older_than_days * 86400:
                continue
            for f in (so, _sidecar(so)):  # a library and its sidecar go together
                if f.exists():
                    freed += f.stat().st_size
                    f.unlink()
                    n += 1
        except OSError:
            continue
    for f in list(d.glob("roboat_*.so.json")) + list(d.glob("tmp*")):
        try:  # orphaned sidecars; build folders of crashed builds (not of running ones)
            if f.suffix == ".json" and f.with_suffix("").exists():
                continue
            if now - f.stat().st_mtime < 3600:
                continue
            shutil.rmtree(f, ignore_errors=True) if f.is_dir() else f.unlink()
            n += 1
        except OSError:
            continue
    return n, freed
