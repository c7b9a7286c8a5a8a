"""ROS 2 messages <-> roboat's numbers, with every gate on incoming data in one place.

Frames follow REP-103/105 (DESIGN.md sections 2 and 13): odometry's pose is ``base_link``
in the ENU ``odom`` frame (heading = the quaternion's yaw), its twist is in ``base_link``.
An incoming message that cannot be used raises :class:`Rejected` with the reason; the
node counts it, reports it in its diagnostics and never passes it on.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

from ..model.platform import Platform, PlatformError
from ..model.reference import Reference, Waypoints

__all__ = ["Rejected", "stamp_of", "time_msg", "odometry_measurement", "odometry_msg",
           "thrust_array", "thrust_values", "platform_from_json", "platform_json",
           "path_reference", "path_msg", "ShiftedReference", "yaw_of", "LIMITS"]

LIMITS = {"position": 1.0e5, "yaw_rate": 5.0, "quaternion_norm": (0.9, 1.1),
          "thrust": 1.0e4}
"""Plausibility bounds of incoming data: |E|, |N| <= 1e5 m, |r| <= 5 rad/s, quaternion
norm in [0.9, 1.1] (normalised if inside), |thrust echo| <= 1e4 N."""


class Rejected(ValueError):
    """An incoming message that is not used; the message says why."""


def stamp_of(t: Any) -> float:
    """``builtin_interfaces/Time`` -> seconds (float)."""
    return t.sec + 1e-9 * t.nanosec


def time_msg(types: Any, seconds: float) -> Any:
    """Seconds -> ``builtin_interfaces/Time`` of the transport's types."""
    sec = math.floor(seconds)
    ns = int(round((seconds - sec) * 1e9))
    if ns >= 1_000_000_000:
        sec, ns = sec + 1, ns - 1_000_000_000
    return types("builtin_interfaces/msg/Time")(sec=int(sec), nanosec=ns)


def yaw_of(qx: float, qy: float, qz: float, qw: float) -> float:
    """Yaw (rotation about z, ENU, CCW from east) of a unit quaternion."""
    return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


def odometry_measurement(msg: Any) -> tuple[float, np.ndarray]:
    """``nav_msgs/Odometry`` -> (stamp, ``[E, N, psi (wrapped), r]``).

    The yaw rate may be NaN (the pose is then still used); everything else must be
    finite and plausible (:data:`LIMITS`), else :class:`Rejected`.
    """
    st = msg.header.stamp
    if not (st.nanosec < 1_000_000_000):
        raise Rejected(f"odometry stamp nanosec {st.nanosec} >= 1e9")
    stamp = stamp_of(st)
    if stamp <= 0.0:
        raise Rejected("odometry stamp is zero (unset)")
    p = msg.pose.pose.position
    q = msg.pose.pose.orientation
    E, N = p.x, p.y
    lim = LIMITS["position"]
    if not (math.isfinite(E) and math.isfinite(N)) or abs(E) > lim or abs(N) > lim:
        raise Rejected(f"odometry position ({E!r}, {N!r}) is not finite or beyond {lim:g} m")
    n2 = q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w
    lo, hi = LIMITS["quaternion_norm"]
    if not (math.isfinite(n2) and lo * lo <= n2 <= hi * hi):
        raise Rejected(f"odometry orientation is not a unit quaternion (norm^2 {n2!r})")
    psi = yaw_of(q.x, q.y, q.z, q.w)
    r = msg.twist.twist.angular.z
    if math.isfinite(r):
        if abs(r) > LIMITS["yaw_rate"]:
            raise Rejected(f"odometry yaw rate {r!r} rad/s beyond {LIMITS['yaw_rate']:g}")
    elif not math.isnan(r):
        raise Rejected(f"odometry yaw rate {r!r} is infinite")
    return stamp, np.array([E, N, psi, r])


def odometry_msg(types: Any, stamp: float, y: np.ndarray, uv: tuple[float, float],
                 std: tuple[float, float, float] = (0.05, 0.07, 0.01),
                 frame: str = "odom", child: str = "base_link") -> Any:
    """``[E, N, psi, r]`` (+ body velocity ``(u, v)``) -> ``nav_msgs/Odometry``."""
    T = types
    half = 0.5 * float(y[2])
    pcov = [0.0] * 36
    pcov[0] = pcov[7] = std[0] ** 2
    pcov[14] = pcov[21] = pcov[28] = 1e6  # z, roll, pitch: not measured (planar)
    pcov[35] = std[1] ** 2
    tcov = [0.0] * 36
    tcov[0] = tcov[7] = tcov[14] = tcov[21] = tcov[28] = 1e6
    tcov[35] = std[2] ** 2
    V, Pt = T("geometry_msgs/msg/Vector3"), T("geometry_msgs/msg/Point")
    return T("nav_msgs/msg/Odometry")(
        header=T("std_msgs/msg/Header")(stamp=time_msg(T, stamp), frame_id=frame),
        child_frame_id=child,
        pose=T("geometry_msgs/msg/PoseWithCovariance")(
            pose=T("geometry_msgs/msg/Pose")(
                position=Pt(x=float(y[0]), y=float(y[1]), z=0.0),
                orientation=T("geometry_msgs/msg/Quaternion")(x=0.0, y=0.0, z=math.sin(half),
                                                              w=math.cos(half))),
            covariance=pcov),
        twist=T("geometry_msgs/msg/TwistWithCovariance")(
            twist=T("geometry_msgs/msg/Twist")(linear=V(x=float(uv[0]), y=float(uv[1]), z=0.0),
                                               angular=V(x=0.0, y=0.0, z=float(y[3]))),
            covariance=tcov))


def thrust_array(types: Any, names: tuple[str, ...]) -> Any:
    """An empty ``std_msgs/Float64MultiArray`` whose one dimension's label lists the
    thruster names (``h0_f1,h0_f2,...``): fill ``.data`` and write it."""
    T = types
    dim = T("std_msgs/msg/MultiArrayDimension")(label=",".join(names), size=len(names),
                                                  stride=len(names))
    return T("std_msgs/msg/Float64MultiArray")(
        layout=T("std_msgs/msg/MultiArrayLayout")(dim=[dim], data_offset=0), data=[])


def thrust_values(msg: Any, names: tuple[str, ...]) -> np.ndarray:
    """A thrust array (command or echo) -> forces in the order of ``names``.

    Entries are matched by the label of the first dimension when it lists names;
    without labels the array must have one entry per thruster in ``names`` order.
    Raises :class:`Rejected` if lengths or names do not match or a value is not finite
    or beyond :data:`LIMITS` ``["thrust"]``.
    """
    data = list(msg.data)
    if msg.layout.data_offset:
        data = data[msg.layout.data_offset:]
    labels = msg.layout.dim[0].label.split(",") if msg.layout.dim and msg.layout.dim[0].label else []
    if labels and len(labels) == len(data) and all(lb.startswith("h") for lb in labels):
        by = dict(zip(labels, data))
        missing = [n for n in names if n not in by]
        if missing:
            raise Rejected(f"thrust array lacks thrusters {missing[:4]} (has {labels[:4]}...)")
        vals = np.array([by[n] for n in names], dtype=float)
    elif len(data) == len(names):
        vals = np.array(data, dtype=float)
    else:
        raise Rejected(f"thrust array has {len(data)} entries for {len(names)} thrusters")
    if not np.all(np.isfinite(vals)) or np.any(np.abs(vals) > LIMITS["thrust"]):
        raise Rejected("thrust array has a value that is not finite or beyond "
                       f"{LIMITS['thrust']:g} N")
    return vals


def platform_json(platform: Platform) -> str:
    """``{"<hull id>": [i, j], ...}`` (what ``<ns>/platform`` carries)."""
    return json.dumps({str(k): list(v) for k, v in platform.hull_map().items()})


def platform_from_json(text: str, like: Platform) -> Platform:
    """Parse ``<ns>/platform``; :class:`Rejected` names what is wrong."""
    try:
        data = json.loads(text)
    except (ValueError, TypeError) as exc:
        raise Rejected(f"platform is not JSON ({exc})") from None
    try:
        return Platform.from_hull_map(data, hull=like.hull)
    except PlatformError as exc:
        raise Rejected(f"platform: {exc}") from None


def path_reference(msg: Any, speed: float) -> Reference:
    """``nav_msgs/Path`` -> a :class:`~roboat.model.reference.Waypoints` reference timed at
    ``speed`` (fillets of 0.5 m or the largest that fits every corner)."""
    pts = []
    for ps in msg.poses:
        E, N = ps.pose.position.x, ps.pose.position.y
        if not (math.isfinite(E) and math.isfinite(N)):
            raise Rejected("path has a pose that is not finite")
        if not pts or math.hypot(E - pts[-1][0], N - pts[-1][1]) > 1e-6:
            pts.append((E, N))
    if len(pts) < 2:
        raise Rejected(f"path needs at least 2 distinct positions (got {len(pts)})")
    radius, last = 0.5, None
    while radius > 1e-4:
        try:
            return Waypoints(np.array(pts), speed=speed, corner_radius=radius)
        except ValueError as exc:
            last = exc
            if "reverses" in str(exc) or "duplicate" in str(exc):
                break
            radius *= 0.5
    raise Rejected(f"path cannot be followed: {last}")


def path_msg(types: Any, reference: Any, stamp: float, frame: str = "odom",
             ds: float = 0.1) -> Any:
    """A reference -> ``nav_msgs/Path`` of poses every ``ds`` metres (header stamp: the
    reference's time origin)."""
    T = types
    pts = reference.points(ds)
    psi = np.unwrap(np.arctan2(np.gradient(pts[:, 1]), np.gradient(pts[:, 0])))
    H, P = T("std_msgs/msg/Header"), T("geometry_msgs/msg/PoseStamped")
    Pose, Pt, Q = T("geometry_msgs/msg/Pose"), T("geometry_msgs/msg/Point"), T("geometry_msgs/msg/Quaternion")
    hdr = H(stamp=time_msg(T, stamp), frame_id=frame)
    poses = [P(header=hdr, pose=Pose(position=Pt(x=float(e), y=float(n), z=0.0),
                                     orientation=Q(x=0.0, y=0.0, z=math.sin(h / 2), w=math.cos(h / 2))))
             for (e, n), h in zip(pts, psi)]
    return T("nav_msgs/msg/Path")(header=hdr, poses=poses)


class ShiftedReference:
    """A reference whose time 0 is ``offset`` seconds into the controller's time axis
    (a path received mid-run starts where it is received)."""

    def __init__(self, reference: Reference, offset: float) -> None:
        self.base = reference
        self.offset = float(offset)
        self.speed = reference.speed

    @property
    def end_time(self) -> float:
        return self.base.end_time + self.offset

    @property
    def start_pose(self) -> np.ndarray:
        return self.base.start_pose

    def state(self, t: float) -> np.ndarray:
        return self.base.state(t - self.offset)

    def states(self, t: np.ndarray) -> np.ndarray:
        return self.base.states(np.asarray(t, dtype=float) - self.offset)

    def sample(self, t0: float, N: int, Ts: float) -> np.ndarray:
        return self.base.sample(t0 - self.offset, N, Ts)

    def points(self, ds: float = 0.02) -> np.ndarray:
        return self.base.points(ds)

    def cross_track(self, E: np.ndarray, N: np.ndarray) -> np.ndarray:
        return self.base.cross_track(E, N)
