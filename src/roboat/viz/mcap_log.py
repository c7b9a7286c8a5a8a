"""MCAP logs of a run that Foxglove opens with its well-known schemas.

Topics (log time = simulation time from t = 0):

* ``/tf`` (``foxglove.FrameTransform``): the platform pose, ``world`` -> ``base_link``
  (E, N and yaw psi; ENU, so Foxglove's 3D panel shows the pool from above).
* ``/reference`` (``foxglove.SceneUpdate``): the reference path as a line in ``world``.
* ``/platform`` (``foxglove.SceneUpdate``): every hull as a box and every thruster's force
  as an arrow (length proportional to force) in ``base_link``; it follows latch/unlatch.
* ``/alpha``, ``/timing``, ``/tracking`` (JSON): learned parameters, compute per phase (ms),
  tracking error and cross-track distance, as plottable series.
* ``/events`` (JSON, one message at each event's time): kind, description, the platform's
  cells and hull count after it and the controller's tau bound; ``/faults`` (JSON, at the
  time found): each thruster the controller's fault monitor found failed, with the fault's
  time and the detection delay.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from ..model.platform import Platform
from ..model.results import RunResult

__all__ = ["write_mcap"]


def _quat_yaw(psi: float) -> tuple[float, float, float, float]:
    return 0.0, 0.0, math.sin(psi / 2.0), math.cos(psi / 2.0)


def write_mcap(run: str | Path | RunResult, path: str | Path, arrow_scale: float = 0.05) -> Path:
    """Write ``path`` (.mcap) from a run (a directory written by ``RunResult.save`` or the
    result itself). Needs the ``mcap``, ``mcap-protobuf-support`` and
    ``foxglove-schemas-protobuf`` packages (``pip install "roboat[mcap]"``)."""
    try:
        from foxglove_schemas_protobuf.ArrowPrimitive_pb2 import ArrowPrimitive
        from foxglove_schemas_protobuf.CubePrimitive_pb2 import CubePrimitive
        from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
        from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
        from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
        from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
        from mcap.writer import CompressionType, Writer
        from mcap_protobuf.schema import register_schema
    except ImportError as exc:
        from .._extras import MissingExtra

        raise MissingExtra("MCAP logs need mcap, mcap-protobuf-support and "
                           "foxglove-schemas-protobuf: pip install \"roboat[mcap]\"") from exc
    result = run if isinstance(run, RunResult) else RunResult.load(run)
    path = Path(path)
    if path.suffix.lower() != ".mcap":
        raise ValueError(f"the MCAP file name must end in .mcap (got {path.name!r})")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".part.mcap")
    ns = lambda t: int(round(float(t) * 1e9))  # noqa: E731
    with open(tmp, "wb") as fh:
        w = Writer(fh, compression=CompressionType.NONE)
        w.start(profile="", library="roboat")
        channels: dict[str, int] = {}

        def proto_channel(topic: str, cls: Any) -> int:
            if topic not in channels:
                sid = register_schema(w, cls)
                channels[topic] = w.register_channel(topic=topic, message_encoding="protobuf", schema_id=sid)
            return channels[topic]

        def json_channel(topic: str) -> int:
            if topic not in channels:
                sid = w.register_schema(name=f"roboat{topic.replace('/', '.')}", encoding="jsonschema",
                                        data=json.dumps({"type": "object"}).encode())
                channels[topic] = w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
            return channels[topic]

        t0 = float(result.t[0]) if result.n_samples else 0.0
        # reference path, once
        ref = SceneUpdate()
        ent = ref.entities.add(frame_id="world", id="reference")
        ent.timestamp.FromNanoseconds(0)
        line = ent.lines.add(type=LinePrimitive.LINE_STRIP, thickness=0.03)
        line.color.r, line.color.g, line.color.b, line.color.a = 0.4, 0.4, 0.4, 1.0
        for E, N in result.x_ref[:, :2]:
            if np.isfinite(E) and np.isfinite(N):
                line.points.add(x=float(E), y=float(N), z=0.0)
        w.add_message(proto_channel("/reference", SceneUpdate), log_time=0, publish_time=0,
                      data=ref.SerializeToString())
        names = result.meta.get("alpha_names") or [f"p{i}" for i in range(result.alpha.shape[1])]
        extra = []  # events and detected faults, written in log-time order with the samples
        for ev in result.meta.get("events_applied") or []:
            msg = {"event": ev.get("event"), "t": ev.get("t"), "description": ev.get("description"),
                   "cells": ev.get("cells"), "n_hulls": len(ev.get("cells") or []) or None,
                   "tau_max": ev.get("tau_max")}
            extra.append((max(ns(float(ev.get("t", 0.0)) - t0), 0), "/events", msg))
        for f in result.meta.get("detected_faults") or []:
            extra.append((max(ns(float(f["t_found"]) - t0), 0), "/faults", dict(f)))
        extra.sort(key=lambda e: e[0])

        def flush_extra(until: int | None) -> None:
            while extra and (until is None or extra[0][0] <= until):
                st, topic, msg = extra.pop(0)
                w.add_message(json_channel(topic), log_time=st, publish_time=st,
                              data=json.dumps(msg).encode())

        platforms: dict[str, Platform] = {}
        for k in range(result.n_samples):
            t = float(result.t[k]) - t0
            stamp = ns(t)
            flush_extra(stamp)
            E, N, psi = (float(v) for v in result.x[k, :3])
            tf = FrameTransform(parent_frame_id="world", child_frame_id="base_link")
            tf.timestamp.FromNanoseconds(stamp)
            tf.translation.x, tf.translation.y = E, N
            qx, qy, qz, qw = _quat_yaw(psi)
            tf.rotation.x, tf.rotation.y, tf.rotation.z, tf.rotation.w = qx, qy, qz, qw
            w.add_message(proto_channel("/tf", FrameTransform), log_time=stamp, publish_time=stamp,
                          data=tf.SerializeToString())
            cells = result.cells_at(float(result.t[k]))
            key = str(cells)
            if key not in platforms:
                platforms[key] = Platform.from_cells([tuple(c) for c in cells])
            pf = platforms[key]
            upd = SceneUpdate()
            ent = upd.entities.add(frame_id="base_link", id="platform")
            ent.timestamp.FromNanoseconds(stamp)
            for (x, y) in pf.hull_offsets:
                cube = ent.cubes.add()
                cube.pose.position.x, cube.pose.position.y = float(x), float(y)
                cube.pose.orientation.w = 1.0
                cube.size.x, cube.size.y, cube.size.z = pf.hull.length, pf.hull.width, 0.15
                cube.color.r, cube.color.g, cube.color.b, cube.color.a = 1.0, 0.6, 0.2, 0.8
            f = result.forces_applied[k, : pf.n_thrusters]
            for (px, py), (dx, dy), fi in zip(pf.thruster_positions, pf.thruster_directions, f):
                if not np.isfinite(fi) or fi == 0.0:
                    continue
                a = ent.arrows.add(shaft_diameter=0.03, head_diameter=0.07, head_length=0.06)
                a.shaft_length = float(abs(fi) * arrow_scale)
                sgn = 1.0 if fi > 0 else -1.0
                yaw = math.atan2(sgn * dy, sgn * dx)
                a.pose.position.x, a.pose.position.y, a.pose.position.z = float(px), float(py), 0.1
                _, _, a.pose.orientation.z, a.pose.orientation.w = _quat_yaw(yaw)
                a.color.r, a.color.g, a.color.b, a.color.a = 0.9, 0.1, 0.1, 1.0
            w.add_message(proto_channel("/platform", SceneUpdate), log_time=stamp, publish_time=stamp,
                          data=upd.SerializeToString())
            if result.alpha.size and k < result.alpha.shape[0]:
                vals = {n: float(v) for n, v in zip(names, result.alpha[k]) if np.isfinite(v)}
                if vals:
                    w.add_message(json_channel("/alpha"), log_time=stamp, publish_time=stamp,
                                  data=json.dumps(vals).encode())
            tm = {key: float(v[k]) * 1e3 for key, v in result.timing.items() if np.isfinite(v[k])}
            w.add_message(json_channel("/timing"), log_time=stamp, publish_time=stamp,
                          data=json.dumps(tm).encode())
            w.add_message(json_channel("/tracking"), log_time=stamp, publish_time=stamp,
                          data=json.dumps({"error_m": float(result.error[k]),
                                           "cross_track_m": float(result.cross_track[k])}).encode())
        flush_extra(None)
        w.finish()
    tmp.replace(path)
    return path
