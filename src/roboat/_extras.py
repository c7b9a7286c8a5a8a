"""Optional features and the extras that provide them: checked before any work is done."""

from __future__ import annotations

import importlib

__all__ = ["MissingExtra", "require", "EXTRAS"]

EXTRAS: dict[str, tuple[str, ...]] = {
    "campaign": ("dask.distributed",),
    "mcap": ("mcap.writer", "mcap_protobuf.schema", "foxglove_schemas_protobuf.SceneUpdate_pb2"),
    "parquet": ("pyarrow.parquet", "pandas"),
}
"""The modules each extra of ``pip install "roboat[extra]"`` installs (pyproject.toml)."""

_PACKAGES = {"dask": "dask[distributed]", "mcap_protobuf": "mcap-protobuf-support",
             "foxglove_schemas_protobuf": "foxglove-schemas-protobuf"}


class MissingExtra(ImportError):
    """An optional feature was asked for without the packages it needs; the message names
    the ``pip install "roboat[...]"`` that provides them."""


def require(extra: str, feature: str, modules: tuple[str, ...] | None = None) -> None:
    """Raise :class:`MissingExtra` unless the modules of ``extra`` import.

    Parameters
    ----------
    extra : str
        A key of :data:`EXTRAS` (an extra of the ``roboat`` package).
    feature : str
        What the user asked for, e.g. ``"campaign --scheduler"`` (named in the message).
    modules : tuple of str, optional
        The modules needed (default: all of the extra's).
    """
    missing = []
    for name in modules if modules is not None else EXTRAS[extra]:
        try:
            importlib.import_module(name)
        except ImportError:
            top = name.split(".")[0]
            missing.append(_PACKAGES.get(top, top))
    if missing:
        names = list(dict.fromkeys(missing))
        raise MissingExtra(f"{feature} needs {', '.join(names)}, which "
                           f"{'is' if len(names) == 1 else 'are'} not installed: "
                           f"pip install \"roboat[{extra}]\"")
