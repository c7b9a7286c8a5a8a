"""Recording: a ROS 2 bag (MCAP storage, via rosbags) and a Foxglove live view.

:class:`BagRecorder` keeps every message handed to :meth:`~BagRecorder.record` and writes
them in :meth:`~BagRecorder.flush` (the node calls it off the latency path) as the CDR
bytes a ROS 2 node sends, into a rosbag2 directory (``metadata.yaml`` + ``.mcap``) that
``ros2 bag info/play`` and Foxglove open. :class:`LiveView` serves pose, reference and
thrusts on a Foxglove WebSocket (``foxglove-sdk``, default ``ws://127.0.0.1:8765``).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from .rosmsg import typestore

__all__ = ["BagRecorder", "LiveView"]


class BagRecorder:
    """Write a ROS 2 bag (MCAP storage) of every recorded topic at ``path`` (a new dir)."""

    def __init__(self, path: str | Path) -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer

        self.path = Path(path)
        if self.path.exists():
            raise ValueError(f"--bag {str(self.path)!r} exists: a bag is written to a new directory")
        self._w = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        self._w.open()
        self._conns: dict[str, Any] = {}
        self._queue: list[tuple[str, str, Any, float]] = []
        self.n_written = 0

    def record(self, topic: str, ros_type: str, msg: Any, t: float) -> None:
        """Keep ``msg`` (a transport message object) received or sent at ``t`` (s)."""
        self._queue.append((topic, ros_type, msg, t))

    def flush(self) -> None:
        """Serialise and write what was recorded since the last flush."""
        q, self._queue = self._queue, []
        for topic, ros_type, msg, t in q:
            conn = self._conns.get(topic)
            if conn is None:
                conn = self._w.add_connection(topic, ros_type, typestore=typestore())
                self._conns[topic] = conn
            self._w.write(conn, int(t * 1e9), bytes(msg.serialize()))
            self.n_written += 1

    def close(self) -> None:
        """Flush and finish the bag (metadata.yaml)."""
        self.flush()
        self._w.close()


class LiveView:
    """A Foxglove live view of a running node: ``/tf`` (odom -> base_link from the
    estimate), ``/reference`` (a line), ``/thrust`` (JSON: newtons per thruster) and
    ``/status`` (JSON: alpha-hat, counters)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 8765) -> None:
        import foxglove
        from foxglove.channels import FrameTransformChannel, SceneUpdateChannel

        self.server = foxglove.start_server(name="roboat", host=host, port=port)
        self._tf = FrameTransformChannel("/tf")
        self._ref = SceneUpdateChannel("/reference")
        self._thrust = foxglove.Channel("/thrust", message_encoding="json")
        self._status = foxglove.Channel("/status", message_encoding="json")
        self._ref_sent: Any = None

    def update(self, node: Any) -> None:
        """Log the node's last sample."""
        try:
            from foxglove import messages as m
        except ImportError:  # foxglove-sdk before the messages module: the same classes
            from foxglove import schemas as m  # type: ignore[no-redef]

        last = node.last or {}
        xh = last.get("x_hat")
        if xh is not None:
            h = 0.5 * xh[2]
            self._tf.log(m.FrameTransform(parent_frame_id="odom", child_frame_id="base_link",
                                          translation=m.Vector3(x=xh[0], y=xh[1], z=0.0),
                                          rotation=m.Quaternion(x=0.0, y=0.0, z=math.sin(h),
                                                                w=math.cos(h))))
        if self._ref_sent is not node.reference:
            self._ref_sent = node.reference
            pts = node.reference.points(0.05)
            line = m.LinePrimitive(type=m.LinePrimitiveLineType.LineStrip, thickness=0.03,
                                   scale_invariant=False,
                                   points=[m.Point3(x=float(e), y=float(n), z=0.0) for e, n in pts],
                                   color=m.Color(r=0.2, g=0.6, b=1.0, a=1.0))
            self._ref.log(m.SceneUpdate(entities=[m.SceneEntity(frame_id="odom", id="reference",
                                                                lines=[line])]))
        self._thrust.log(json.dumps(dict(zip(last.get("names", []), last.get("forces", [])))))
        self._status.log(json.dumps({"status": node.status, "alpha": last.get("alpha"),
                                     **node.counters}))

    def close(self) -> None:
        """Stop the server."""
        try:
            self.server.stop()
        except Exception:  # noqa: BLE001
            pass
