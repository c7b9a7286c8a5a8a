"""Cyclone DDS backend of :class:`~roboat.runtime.transport.Transport`, on ROS 2's wire.

What a ROS 2 node on ``rmw_cyclonedds_cpp`` does, and so what this does: a ROS topic
``/ns/name`` is the DDS topic ``rt/ns/name``; a ROS type ``pkg/msg/Type`` is the DDS type
``pkg::msg::dds_::Type_`` (final, keyless, plain CDR: :mod:`roboat.runtime.rosmsg`).

Configuration: if ``CYCLONEDDS_URI`` is set, Cyclone DDS reads it as usual; otherwise
roboat's loopback-only configuration shipped in the package (``config/cyclonedds-loopback.xml``:
unicast discovery on 127.0.0.1, no multicast) is used, so two roboat processes find each
other in a container or on CI. To talk to a ROS 2 system on another machine, set
``CYCLONEDDS_URI`` to a configuration with that network interface.
"""

from __future__ import annotations

import os
import time
from importlib import resources
from typing import Any

from cyclonedds.internal import InvalidSample

from .rosmsg import ros_type
from .transport import Qos, Received

__all__ = ["CycloneTransport", "loopback_config", "dds_topic"]

_domains: dict[int, Any] = {}  # one Domain object per id and process (kept alive)


def loopback_config() -> str:
    """Path of the loopback-only Cyclone DDS configuration shipped with roboat."""
    return str(resources.files("roboat.runtime") / "config" / "cyclonedds-loopback.xml")


def dds_topic(ros_name: str) -> str:
    """``/ns/name`` -> ``rt/ns/name`` (ROS 2's DDS topic prefix for topics)."""
    return "rt/" + ros_name.lstrip("/")


def _qos(profile: Qos, depth: int, reader: bool) -> Any:
    from cyclonedds.qos import Policy, Qos as DdsQos

    if profile is Qos.SENSOR:
        return DdsQos(Policy.Reliability.BestEffort, Policy.Durability.Volatile,
                      Policy.History.KeepLast(depth))
    if profile is Qos.COMMAND:
        return DdsQos(Policy.Reliability.Reliable(max_blocking_time=100_000_000),
                      Policy.Durability.Volatile, Policy.History.KeepLast(10))
    if profile is Qos.LATCHED:
        return DdsQos(Policy.Reliability.Reliable(max_blocking_time=100_000_000),
                      Policy.Durability.TransientLocal, Policy.History.KeepLast(1))
    if profile is Qos.CLOCK:
        return DdsQos(Policy.Reliability.BestEffort, Policy.Durability.Volatile,
                      Policy.History.KeepLast(1))
    raise ValueError(f"unknown QoS profile {profile!r}")


class _Pub:
    def __init__(self, writer: Any, topic: str) -> None:
        self._w = writer
        self.topic = topic
        self.write = writer.write  # the latency path: no extra Python frame

    def wait_for_acks(self, timeout: float) -> bool:
        from cyclonedds.util import duration

        try:
            return bool(self._w.wait_for_acks(duration(seconds=timeout)))
        except Exception:  # noqa: BLE001 - best effort at shutdown
            return False


class _Sub:
    def __init__(self, reader: Any, topic: str, depth: int) -> None:
        self._r = reader
        self.topic = topic
        self._n = max(1, depth)

    def take(self) -> list[Received]:
        try:
            got = self._r.take(self._n)
        except Exception:  # noqa: BLE001 - a sample Cyclone cannot decode is dropped
            return []
        if not got:
            return []
        now = time.time()
        # a writer that left shows up as an "invalid sample" (no data): not a message
        return [Received(m, now) for m in got if not isinstance(m, InvalidSample)]


class CycloneTransport:
    """One Cyclone DDS participant on ``domain`` speaking ROS 2's conventions.

    Parameters
    ----------
    domain : int
        DDS domain id = ROS_DOMAIN_ID (0..232).
    config : str, optional
        A Cyclone DDS XML configuration (text or file URI/path). Default: ``CYCLONEDDS_URI``
        if set, else roboat's loopback-only configuration.
    """

    def __init__(self, domain: int = 0, config: str | None = None) -> None:
        if isinstance(domain, bool) or not isinstance(domain, int) or not 0 <= domain <= 232:
            raise ValueError(f"domain must be an integer in [0, 232] (ROS_DOMAIN_ID) (got {domain!r})")
        from cyclonedds.core import WaitSet
        from cyclonedds.domain import Domain, DomainParticipant

        if config is None and not os.environ.get("CYCLONEDDS_URI"):
            config = "file://" + loopback_config()
        if config is not None and domain not in _domains:
            _domains[domain] = Domain(domain, config)
        self.domain = domain
        self._dp = DomainParticipant(domain)
        self._ws = WaitSet(self._dp)
        self._topics: dict[str, Any] = {}
        self._conds: list[Any] = []
        self._closed = False

    def message_type(self, ros_type_name: str) -> type:
        return ros_type(ros_type_name)

    def _topic(self, topic: str, type_name: str) -> Any:
        from cyclonedds.topic import Topic

        key = dds_topic(topic)
        t = self._topics.get(key)
        if t is None:
            t = Topic(self._dp, key, ros_type(type_name))
            self._topics[key] = t
        elif t.data_type is not ros_type(type_name):
            raise ValueError(f"topic {topic!r} is already used with another type")
        return t

    def publisher(self, topic: str, ros_type_name: str, qos: Qos) -> _Pub:
        from cyclonedds.pub import DataWriter

        return _Pub(DataWriter(self._dp, self._topic(topic, ros_type_name), qos=_qos(qos, 10, False)),
                    topic)

    def subscriber(self, topic: str, ros_type_name: str, qos: Qos, depth: int = 10) -> _Sub:
        from cyclonedds.core import InstanceState, ReadCondition, SampleState, ViewState
        from cyclonedds.sub import DataReader

        r = DataReader(self._dp, self._topic(topic, ros_type_name), qos=_qos(qos, depth, True))
        cond = ReadCondition(r, SampleState.NotRead | ViewState.Any | InstanceState.Any)
        self._ws.attach(cond)
        self._conds.append(cond)
        return _Sub(r, topic, depth)

    def wait(self, timeout: float) -> bool:
        return self._ws.wait(max(0, int(timeout * 1e9))) > 0

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for c in self._conds:
            try:
                self._ws.detach(c)
            except Exception:  # noqa: BLE001
                pass
        self._conds.clear()
        self._topics.clear()
        self._ws = None
        self._dp = None
