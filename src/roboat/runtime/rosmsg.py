"""ROS 2 message types as Cyclone DDS types, generated from their published definitions.

The definitions are the ones ``rosbags`` ships for ROS 2 Humble (the same for every type
used here in Humble, Iron and Jazzy). Each ROS 2 type ``pkg/msg/Type`` becomes a Cyclone
DDS ``IdlStruct`` named ``pkg::msg::dds_::Type_`` (the name rmw_cyclonedds_cpp registers),
*final* (not appendable), without keys, so it is written as plain CDR (XCDR1) exactly as a
ROS 2 node on Cyclone DDS writes it. Nested types are generated on demand; every type is
generated once per process.

``rosbags``' own CDR serializer is the byte-exact reference for these types in the tests.
"""

from __future__ import annotations

import keyword
import threading
from typing import Any

__all__ = ["ROS_DISTRO_STORE", "ros_type", "dds_type_name", "typestore", "TYPES"]

ROS_DISTRO_STORE = "ros2_humble"
"""The rosbags type store the definitions come from."""

TYPES = (
    "nav_msgs/msg/Odometry", "nav_msgs/msg/Path", "std_msgs/msg/Float64",
    "std_msgs/msg/Float64MultiArray", "std_msgs/msg/String", "std_msgs/msg/Bool",
    "diagnostic_msgs/msg/DiagnosticArray", "tf2_msgs/msg/TFMessage", "rosgraph_msgs/msg/Clock",
)
"""The ROS 2 message types that roboat's nodes use."""

_lock = threading.Lock()
_cache: dict[str, type] = {}
_store: Any = None


def typestore() -> Any:
    """The rosbags type store of :data:`ROS_DISTRO_STORE` (for CDR reference and bags)."""
    global _store
    if _store is None:
        from rosbags.typesys import Stores, get_typestore

        _store = get_typestore(Stores(ROS_DISTRO_STORE))
    return _store


def dds_type_name(ros_name: str) -> str:
    """``pkg/msg/Type`` -> ``pkg::msg::dds_::Type_`` (the DDS type name ROS 2 uses)."""
    pkg, kind, name = _split(ros_name)
    return f"{pkg}::{kind}::dds_::{name}_"


def _split(ros_name: str) -> tuple[str, str, str]:
    parts = ros_name.split("/")
    if len(parts) != 3 or not all(parts):
        raise ValueError(f"a ROS 2 type name is 'package/msg/Type' (got {ros_name!r})")
    return parts[0], parts[1], parts[2]


def _base(tname: str, bound: int) -> Any:
    from cyclonedds.idl import types as t

    table = {"bool": bool, "byte": t.uint8, "octet": t.uint8, "char": t.uint8,
             "int8": t.int8, "uint8": t.uint8, "int16": t.int16, "uint16": t.uint16,
             "int32": t.int32, "uint32": t.uint32, "int64": t.int64, "uint64": t.uint64,
             "float32": t.float32, "float64": t.float64}
    if tname in ("string", "wstring"):
        return t.bounded_str[bound] if bound else str
    if tname not in table:
        raise TypeError(f"ROS 2 base type {tname!r} is not supported")
    return table[tname]


def _field_type(desc: Any) -> Any:
    from cyclonedds.idl import types as t
    from rosbags.typesys.store import Nodetype

    node, detail = desc
    if node == Nodetype.BASE:
        return _base(detail[0], detail[1])
    if node == Nodetype.NAME:
        return _generate(detail)
    if node == Nodetype.ARRAY:
        sub, n = detail
        return t.array[_field_type(sub), n]
    if node == Nodetype.SEQUENCE:
        sub, bound = detail
        return t.sequence[_field_type(sub), bound] if bound else t.sequence[_field_type(sub)]
    raise TypeError(f"unsupported ROS 2 field kind {node!r}")


def _generate(ros_name: str) -> type:
    cached = _cache.get(ros_name)
    if cached is not None:
        return cached
    from cyclonedds.idl import make_idl_struct
    from cyclonedds.idl.annotations import final

    store = typestore()
    try:
        _consts, fields = store.fielddefs[ros_name]
    except KeyError:
        raise ValueError(f"unknown ROS 2 message type {ros_name!r} (not in the {ROS_DISTRO_STORE} "
                         "definitions)") from None
    members: dict[str, Any] = {}
    for name, desc in fields:
        if keyword.iskeyword(name):  # pragma: no cover - no such field in the types used
            raise TypeError(f"{ros_name}: field {name!r} is a Python keyword")
        members[name] = _field_type(desc)
    if not members:  # an empty ROS message has one uint8 placeholder on the wire
        from cyclonedds.idl import types as t

        members["structure_needs_at_least_one_member"] = t.uint8
    cls = final(make_idl_struct(_split(ros_name)[2], dds_type_name(ros_name), members))
    cls.ros_name = ros_name  # type: ignore[attr-defined]
    _cache[ros_name] = cls
    return cls


def ros_type(ros_name: str) -> type:
    """The Cyclone DDS type of the ROS 2 message ``pkg/msg/Type`` (generated once).

    Instances are dataclasses with the ROS field names; nested messages are instances of
    the nested generated types (``ros_type("std_msgs/msg/Header")`` etc.).
    """
    with _lock:
        return _generate(ros_name)
