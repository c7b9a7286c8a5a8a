"""C structures shared by Python and the native code, declared once.

A structure is a list of ``(name, C type)`` fields. From it come the ``ctypes`` mirror that
Python fills, the C ``typedef`` that the native sources are compiled with, and a C
function that reports ``sizeof`` and every ``offsetof`` so that Python checks, when it
loads a library, that both sides see the same layout (a stale or foreign binary is then
refused instead of read past its buffers).
"""

from __future__ import annotations

import ctypes
import re
from collections.abc import Sequence

__all__ = ["CStruct"]

_SCALARS = {"long long": ctypes.c_longlong, "double": ctypes.c_double, "int": ctypes.c_int}
_ARRAY = re.compile(r"^(long long|double|int) *\[(\d+)\]$")


def _ctype(decl: str):  # noqa: ANN202 - a ctypes type
    if decl.endswith(("*", "_fn")):  # data or function pointers
        return ctypes.c_void_p
    if decl in _SCALARS:
        return _SCALARS[decl]
    m = _ARRAY.match(decl)
    if m:
        return _SCALARS[m.group(1)] * int(m.group(2))
    raise ValueError(f"unsupported C field type {decl!r}")


class CStruct:
    """One structure, seen from both sides.

    Parameters
    ----------
    name : str
        The C type name (``typedef struct name { ... } name;``).
    fields : sequence of (str, str)
        Field names and C declarations: ``"long long"``, ``"double"``, ``"int"``, a fixed
        array such as ``"double[4]"``, or any pointer (``"double*"``, ``"const int*"``,
        ``"rb_ocp*"``, or a function pointer type whose name ends in ``_fn``).
    """

    def __init__(self, name: str, fields: Sequence[tuple[str, str]]):
        self.name = name
        self.fields = tuple(fields)
        self.ctype = type(name, (ctypes.Structure,),
                          {"_fields_": [(f, _ctype(t)) for f, t in self.fields]})

    def c_definition(self) -> str:
        """The C typedef."""
        lines = []
        for f, t in self.fields:
            m = _ARRAY.match(t)
            lines.append(f"  {m.group(1)} {f}[{m.group(2)}];" if m else f"  {t} {f};")
        return f"typedef struct {self.name} {{\n" + "\n".join(lines) + f"\n}} {self.name};\n"

    def c_layout_function(self) -> str:
        """C of ``long long <name>_layout(long long* out, long long n)``: writes sizeof and the
        offset of every field (in declaration order) and returns how many values it has."""
        items = [f"sizeof({self.name})"] + [f"offsetof({self.name}, {f})" for f, _ in self.fields]
        body = "".join(f"  if (n > {i}) out[{i}] = (long long){v};\n" for i, v in enumerate(items))
        return (f"long long {self.name}_layout(long long* out, long long n) {{\n{body}"
                f"  return {len(items)};\n}}\n")

    def expected_layout(self) -> list[int]:
        """What :meth:`c_layout_function` must report for this ctypes mirror."""
        c = self.ctype
        return [ctypes.sizeof(c)] + [getattr(c, f).offset for f, _ in self.fields]

    def check(self, lib: ctypes.CDLL) -> str | None:
        """Compare the library's layout with the mirror; returns what differs, or None."""
        fn = getattr(lib, f"{self.name}_layout", None)
        if fn is None:
            return f"the library does not export {self.name}_layout"
        fn.restype = ctypes.c_longlong
        fn.argtypes = [ctypes.c_void_p, ctypes.c_longlong]
        want = self.expected_layout()
        buf = (ctypes.c_longlong * len(want))()
        count = int(fn(buf, len(want)))
        got = list(buf)
        if count != len(want):
            return f"{self.name} has {count - 1} fields in the library, {len(want) - 1} in Python"
        if got != want:
            names = ["sizeof"] + [f for f, _ in self.fields]
            diff = [f"{n}: C {g} vs Python {w}" for n, g, w in zip(names, got, want) if g != w]
            return f"{self.name} layout differs ({'; '.join(diff[:4])})"
        return None
