"""The one small interface between roboat's nodes and a middleware.

A node needs four things from a middleware: publish a ROS 2 message on a topic, take the
messages that arrived on a topic, wait until something arrived (or a timeout), and the
message classes of the ROS 2 types. :class:`Transport` is that interface; the Cyclone DDS
backend (:mod:`roboat.runtime.cyclone`) implements it speaking ROS 2's wire conventions.
Another backend (rmw_zenoh's conventions, for instance) implements the same four calls.

Topic names are ROS 2 names (``/roboat/odom``); the backend maps them to its wire names
(``rt/roboat/odom`` on DDS). Quality of service is one of the few :class:`Qos` profiles of
DESIGN.md section 13, not a free-form setting.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Any, Protocol

__all__ = ["Qos", "Received", "Publisher", "Subscriber", "Transport", "ros_topic"]


class Qos(enum.Enum):
    """The quality-of-service profiles of DESIGN.md section 13.

    ``SENSOR``: best effort, volatile, keep last (readers of sensor streams; a best-effort
    reader matches both reliable and sensor-data publishers). ``COMMAND``: reliable,
    volatile, keep last 10 (thrust commands, enable, path, diagnostics). ``LATCHED``:
    reliable, transient local, keep last 1 (the platform: a restarted node gets the current
    one). ``CLOCK``: best effort, keep last 1 (``/clock``, as ROS 2's ClockQoS).
    """

    SENSOR = "sensor"
    COMMAND = "command"
    LATCHED = "latched"
    CLOCK = "clock"


@dataclass(frozen=True)
class Received:
    """One message taken from a subscriber and when it was received (``time.time()``)."""

    msg: Any
    t_received: float


class Publisher(Protocol):
    """Writes messages of one type on one topic."""

    topic: str

    def write(self, msg: Any) -> None: ...


class Subscriber(Protocol):
    """Holds the messages of one topic until they are taken."""

    topic: str

    def take(self) -> list[Received]: ...


class Transport(Protocol):
    """A middleware connection (one participant)."""

    def message_type(self, ros_type: str) -> type:
        """The class of ROS 2 message ``pkg/msg/Type`` (keyword fields as in ROS)."""
        ...

    def publisher(self, topic: str, ros_type: str, qos: Qos) -> Publisher: ...

    def subscriber(self, topic: str, ros_type: str, qos: Qos, depth: int = 10) -> Subscriber: ...

    def wait(self, timeout: float) -> bool:
        """Block until a subscriber has data or ``timeout`` seconds passed; True if data."""
        ...

    def close(self) -> None: ...


def ros_topic(namespace: str, name: str) -> str:
    """The absolute ROS 2 topic ``/<namespace>/<name>`` (``name`` starting with ``/`` is
    absolute already). Raises ValueError naming the bad part."""
    import re

    ok = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")
    if name.startswith("/"):
        parts, full = name.strip("/").split("/"), name
    else:
        ns = namespace.strip("/")
        for p in ns.split("/") if ns else []:
            if not ok.match(p):
                raise ValueError(f"namespace {namespace!r}: each part must start with a letter and "
                                 "hold only letters, digits and _ (ROS 2 names)")
        full = "/" + "/".join(x for x in (ns, name) if x)
        parts = name.split("/")
    for p in parts:
        if not ok.match(p):
            raise ValueError(f"topic {name!r}: each part must start with a letter and hold only "
                             "letters, digits and _ (ROS 2 names)")
    return full
