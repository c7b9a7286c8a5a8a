"""``roboat node``: LB-NMPC (or the baseline) as a ROS 2-compatible controller process.

Topics (``<ns>`` = ``--ns``, default ``roboat``; QoS of :class:`~roboat.runtime.transport.Qos`):

==============================  ==========================  ========  ====================
topic                           type                        QoS       direction
==============================  ==========================  ========  ====================
``<ns>/odom``                   nav_msgs/Odometry           SENSOR    in
``<ns>/thrust_applied``         std_msgs/Float64MultiArray  SENSOR    in (optional echo)
``<ns>/platform``               std_msgs/String (JSON)      LATCHED   in
``<ns>/path``                   nav_msgs/Path               COMMAND   in
``<ns>/enable``                 std_msgs/Bool               COMMAND   in
``/clock`` (``--use-sim-time``)  rosgraph_msgs/Clock         CLOCK     in
``<ns>/thrust``                 std_msgs/Float64MultiArray  COMMAND   out (first)
``<ns>/thrusters/h<id>_f<k>/thrust``  std_msgs/Float64      COMMAND   out
``<ns>/diagnostics``            diagnostic_msgs/DiagnosticArray  COMMAND  out (1 Hz)
``/tf``                         tf2_msgs/TFMessage          COMMAND   out (odom -> base_link)
``<ns>/reference``              nav_msgs/Path               LATCHED   out
==============================  ==========================  ========  ====================

Timing (DESIGN.md section 13). Sample k is planned at ``t_k = t0 + k dt`` on the node's
clock (wall time, or ``/clock``). Its window is ``|stamp - t_k| <= 0.25 dt``
(:data:`roboat.control.clock.STAMP_TOLERANCE`). The sample runs at once when a valid
odometry stamped in ``[t_k, t_k + 0.25 dt]`` arrives (the newest at or past the tick:
faster odometry is decimated to the first stamp at or past each tick); if none has come
by the deadline ``t_k + 0.125 dt`` (half the tolerance, so that its command is still on
time), it runs then with the newest valid odometry stamped in the window, or with no
measurement (the estimator predicts). The controller gets the odometry's stamp (on the
path's time axis, ``stamp - t0``), or ``t_k`` without one. An *overrun* is a command
published later than ``t_k + 0.25 dt``.

Safe state: no valid odometry stamped within ``--odom-timeout`` (0.5 s), disabled, or a
non-finite command -> zero thrust and a diagnostic, never a held old command. After such an
interruption the controller is re-initialised from the next measurements; alpha-hat is kept
inside a process (not across a process restart). ``t0`` (the reference's time 0) is the
first ``enable = true`` (default), or the first valid odometry with ``--no-enable``, or
``--t0`` (to resume a mission after a restart: the diagnostics report ``reference_t0``).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..control.clock import STAMP_TOLERANCE
from ..model.platform import Platform
from . import codec
from .codec import Rejected
from .transport import Qos, Transport, ros_topic

__all__ = ["NodeOptions", "ControllerNode"]

_F64, _ARR = "std_msgs/msg/Float64", "std_msgs/msg/Float64MultiArray"


@dataclass(frozen=True)
class NodeOptions:
    """Options of :class:`ControllerNode` (the ``roboat node`` flags)."""

    namespace: str = "roboat"
    use_sim_time: bool = False
    require_enable: bool = True
    t0: float | None = None
    odom_timeout: float = 0.5
    diag_period: float = 1.0
    log: Path | None = None
    max_future: float = 1.0  # s: odometry stamped further ahead of the clock is rejected


class ControllerNode:
    """The controller process: odometry in, thrust out, once per controller sample.

    Parameters
    ----------
    scenario : roboat.study.scenario.Scenario
        Platform, path and controller settings (plant/sensor keys are unused here).
    transport : Transport
        The middleware (a :class:`~roboat.runtime.cyclone.CycloneTransport`).
    options : NodeOptions
    recorder : optional
        Something with ``record(topic, ros_type, msg, t)`` (a bag writer), called off the
        latency path for every message in and out.
    live : optional
        Something with ``update(node)`` (the Foxglove live view), called after each sample.
    """

    def __init__(self, scenario: Any, transport: Transport, options: NodeOptions = NodeOptions(),
                 recorder: Any = None, live: Any = None) -> None:
        self.sc = scenario
        self.tr = transport
        self.opt = options
        self.recorder, self.live = recorder, live
        self.platform: Platform = scenario.build_platform()
        self.base_reference = scenario.build_reference()
        self.reference: Any = self.base_reference
        self.dt = float(scenario.controller.dt)
        self.tol = STAMP_TOLERANCE * self.dt
        self.wait_for = 0.5 * self.tol  # how long past its tick a sample waits for odometry
        T = transport.message_type
        self.T = T
        ns = options.namespace
        topic = lambda name: ros_topic(ns, name)  # noqa: E731
        self.topics = {k: topic(k) for k in ("odom", "thrust_applied", "platform", "path", "enable",
                                              "thrust", "diagnostics", "reference")}
        # publishers first: the array, then one per thruster
        self._pub_arr = transport.publisher(self.topics["thrust"], _ARR, Qos.COMMAND)
        self._pub_f: dict[str, Any] = {}
        self._set_thruster_pubs(self.platform)
        self._pub_diag = transport.publisher(self.topics["diagnostics"],
                                             "diagnostic_msgs/msg/DiagnosticArray", Qos.COMMAND)
        self._pub_tf = transport.publisher("/tf", "tf2_msgs/msg/TFMessage", Qos.COMMAND)
        self._pub_ref = transport.publisher(self.topics["reference"], "nav_msgs/msg/Path", Qos.LATCHED)
        self._sub_odom = transport.subscriber(self.topics["odom"], "nav_msgs/msg/Odometry", Qos.SENSOR, 20)
        self._sub_echo = transport.subscriber(self.topics["thrust_applied"], _ARR, Qos.SENSOR, 5)
        self._sub_plat = transport.subscriber(self.topics["platform"], "std_msgs/msg/String", Qos.LATCHED, 1)
        self._sub_path = transport.subscriber(self.topics["path"], "nav_msgs/msg/Path", Qos.COMMAND, 2)
        self._sub_en = transport.subscriber(self.topics["enable"], "std_msgs/msg/Bool", Qos.COMMAND, 10)
        self._sub_clock = (transport.subscriber("/clock", "rosgraph_msgs/msg/Clock", Qos.CLOCK, 1)
                           if options.use_sim_time else None)
        self._F64 = T(_F64)
        # state
        self.sim_now: float | None = None
        self.enabled = not options.require_enable
        self.estopped = False
        self.t0: float | None = options.t0
        self.k = 0  # next sample index
        self._cand: tuple[float, np.ndarray, float] | None = None
        self._last_stamp = -math.inf  # newest odometry stamp used or seen valid
        self._newest_valid = -math.inf
        self._echo: tuple[float, np.ndarray] | None = None
        self.alpha: np.ndarray | None = None
        self.ctrl = self._build_controller()
        self._need_init = False
        self.counters = {"samples": 0, "commands": 0, "overruns": 0, "rejected": 0,
                         "duplicates": 0, "out_of_order": 0, "missing": 0, "stale": 0,
                         "disabled": 0, "nonfinite": 0, "platform_changes": 0, "paths": 0,
                         "estops": 0, "reinits": 0, "skipped": 0}
        self.last_reject = ""
        self.status = "waiting"
        self.last: dict[str, Any] | None = None
        self.samples: list[dict[str, Any]] = []
        self._next_diag = -math.inf
        self._stop = False
        self._ref_pub_pending = True
        self._warm_up()

    # ------------------------------------------------------------------ set-up
    def _set_thruster_pubs(self, platform: Platform) -> None:
        names = platform.thruster_names
        for n in names:
            if n not in self._pub_f:
                self._pub_f[n] = self.tr.publisher(ros_topic(self.opt.namespace, f"thrusters/{n}/thrust"),
                                                   _F64, Qos.COMMAND)
        self.names = names
        self._arr = codec.thrust_array(self.T, names)
        self._pubs_now = [self._pub_f[n].write for n in names]
        self._B = np.array(platform.B)
        self._fmax = np.array(platform.f_max)

    def _build_controller(self) -> Any:
        return self.sc.build_controller(self.platform, self.reference)

    def _warm_up(self) -> None:
        """One throw-away sample so the first real one does not load kernels."""
        try:
            c = self._build_controller()
            y = np.concatenate([self.base_reference.start_pose, [0.0]])
            for k in range(3):
                c.step(k * self.dt, y)
        except Exception:  # noqa: BLE001 - warm-up is an optimisation only
            pass

    # ------------------------------------------------------------------ clock
    def now(self) -> float:
        """The node's clock: ``/clock`` with use_sim_time, else wall time (s since epoch)."""
        if self.opt.use_sim_time:
            return self.sim_now if self.sim_now is not None else -math.inf
        return time.time()

    def stop(self) -> None:
        """Ask :meth:`run` to return (it then publishes zero thrust)."""
        self._stop = True

    # ------------------------------------------------------------------ main loop
    def run(self, duration: float | None = None) -> None:
        """Serve until :meth:`stop` (or ``duration`` wall seconds); zero thrust at the end."""
        t_end = None if duration is None else time.monotonic() + duration
        try:
            while not self._stop and (t_end is None or time.monotonic() < t_end):
                timeout = 0.05
                if self.t0 is not None and not self.opt.use_sim_time:
                    dl = self.t0 + self.k * self.dt + self.wait_for - time.time()
                    timeout = min(timeout, max(dl, 0.0))
                self.tr.wait(timeout)
                self.poll()
        finally:
            self.publish_zero()

    def poll(self) -> None:
        """Take what arrived, run a sample if one is due, then the off-path work."""
        if self._sub_clock is not None:
            for rec in self._sub_clock.take():
                self.sim_now = codec.stamp_of(rec.msg.clock)
        for rec in self._sub_en.take():
            self._on_enable(bool(rec.msg.data))
            self._rec(self.topics["enable"], "std_msgs/msg/Bool", rec.msg)
        for rec in self._sub_odom.take():
            self._on_odom(rec)
        self._check_deadline()
        for rec in self._sub_echo.take():
            try:
                f = codec.thrust_values(rec.msg, self.names)
                self._echo = (rec.t_received, f)
            except Rejected as exc:
                self._reject(exc)
            self._rec(self.topics["thrust_applied"], _ARR, rec.msg)
        for rec in self._sub_plat.take():
            self._on_platform(rec.msg.data)
            self._rec(self.topics["platform"], "std_msgs/msg/String", rec.msg)
        for rec in self._sub_path.take():
            self._on_path(rec.msg)
            self._rec(self.topics["path"], "nav_msgs/msg/Path", rec.msg)
        self._off_path()

    # ------------------------------------------------------------------ inputs
    def _reject(self, exc: Exception) -> None:
        self.counters["rejected"] += 1
        self.last_reject = str(exc)

    def _on_enable(self, on: bool) -> None:
        if on and not self.enabled:
            self.enabled, self.estopped = True, False
            if self.t0 is None:
                now = self.now()
                if math.isfinite(now):
                    self.t0 = now
                    self.k = 0
                    self._ref_pub_pending = True
        elif not on and self.enabled:
            self.enabled, self.estopped = False, True
            self.counters["estops"] += 1
            self._interrupt("e-stop (enable = false)")
            self.publish_zero()

    def _on_odom(self, rec: Any) -> None:
        msg = rec.msg
        self._rec(self.topics["odom"], "nav_msgs/msg/Odometry", msg)
        try:
            stamp, y = codec.odometry_measurement(msg)
        except Rejected as exc:
            self._reject(exc)
            return
        now = self.now()
        if math.isfinite(now) and stamp > now + self.opt.max_future:
            self._reject(Rejected(f"odometry stamped {stamp - now:.3f} s in the future"))
            return
        if stamp == self._last_stamp or stamp == self._newest_valid:
            self.counters["duplicates"] += 1
            return
        if stamp < self._newest_valid:
            self.counters["out_of_order"] += 1
            return
        self._newest_valid = stamp
        if self.t0 is None:
            if not self.enabled:
                return
            self.t0, self.k = stamp, 0
            self._ref_pub_pending = True
        tk = self.t0 + self.k * self.dt
        if stamp < tk - self.tol:
            return  # belongs to a sample already taken
        j = self.k + int(round((stamp - tk) / self.dt))
        self._skip_to(j)
        tj = self.t0 + j * self.dt
        if abs(stamp - tj) <= self.tol + 1e-9:
            if stamp >= tj - 1e-9:
                self._fire((stamp, y, rec.t_received))
            else:
                self._cand = (stamp, y, rec.t_received)

    def _check_deadline(self) -> None:
        if self.t0 is None:
            return
        now = self.now()
        if math.isfinite(now) and now >= self.t0 + self.k * self.dt + self.wait_for:
            self._skip_to(int(math.floor((now - self.t0 - self.wait_for) / self.dt + 1e-9)))
            self._fire(self._cand)

    def _skip_to(self, j: int) -> None:
        """Samples before ``j`` whose time has passed are not run late, one after the other
        (a (re)start part-way along the path, a stalled process): the next one is ``j``."""
        if j > self.k:
            if self.counters["samples"]:
                self.counters["skipped"] += j - self.k
            self.k = j
            if self._cand is not None and self._cand[0] < self.t0 + j * self.dt - self.tol:
                self._cand = None

    def _on_platform(self, text: str) -> None:
        try:
            p = codec.platform_from_json(text, self.platform)
        except Rejected as exc:
            self._reject(exc)
            return
        if p == self.platform:
            return
        self.counters["platform_changes"] += 1
        left = [n for n in self.names if n not in p.thruster_names]
        self.platform = p
        self._set_thruster_pubs(p)
        for n in left:  # a hull that left gets a last zero
            self._pub_f[n].write(self._F64(data=0.0))
        if hasattr(self.ctrl, "set_platform"):
            self.ctrl.set_platform(p)
        self._echo = None

    def _on_path(self, msg: Any) -> None:
        try:
            ref = codec.path_reference(msg, self.sc.path.speed)
        except Rejected as exc:
            self._reject(exc)
            return
        self.counters["paths"] += 1
        offset = self.k * self.dt if self.t0 is not None else 0.0
        self.reference = codec.ShiftedReference(ref, offset)
        self.ctrl.reference = self.reference
        self._ref_pub_pending = True

    # ------------------------------------------------------------------ the sample
    def _interrupt(self, why: str) -> None:
        self.status = why
        if not self._need_init:
            self._need_init = True

    def _fire(self, meas: tuple[float, np.ndarray, float] | None) -> None:
        """Run sample ``self.k`` with ``meas`` = (stamp, y, t_received) or None."""
        k, t_tick = self.k, self.t0 + self.k * self.dt  # type: ignore[operator]
        self.k += 1
        self._cand = None
        self.counters["samples"] += 1
        t_fire = time.time()
        fresh = self._newest_valid >= t_tick - self.opt.odom_timeout
        reason = None
        if not self.enabled:
            reason = "disabled" if not self.estopped else "e-stop"
            self.counters["disabled"] += 1
        elif not fresh:
            reason = f"stale odometry (none valid for {self.opt.odom_timeout:g} s)"
            self.counters["stale"] += 1
        cmd = None
        if reason is None:
            if self._need_init:  # restart from this measurement, keeping what was learned
                if hasattr(self.ctrl, "reset"):
                    self.ctrl.reset(keep_learned=True)
                else:
                    self.ctrl = self._build_controller()
                self._need_init = False
                self.counters["reinits"] += 1
            if meas is None:
                self.counters["missing"] += 1
                y = np.full(4, np.nan)
            else:
                y = meas[1]
            if self._echo is not None and t_fire - self._echo[0] <= 2 * self.dt:
                y = np.concatenate([y, self._B @ self._echo[1]])
            # the stamp places the measurement (the controller keeps its fast path for a stamp
            # within its tolerance of the planned time); no measurement: the planned time
            t = k * self.dt if meas is None else meas[0] - self.t0  # type: ignore[operator]
            try:
                c = self.ctrl
                cmd = c.feedback(t, y) if hasattr(c, "prepare") else c.step(t, y)
                f = np.asarray(cmd.forces, dtype=float)
                if f.shape != self._fmax.shape or not np.all(np.isfinite(f)):
                    raise FloatingPointError("command not finite or of the wrong size")
                forces = np.clip(f, -self._fmax, self._fmax)
                self.status = "tracking"
            except Exception as exc:  # noqa: BLE001 - never send a bad command
                self.counters["nonfinite"] += 1
                reason = f"controller failed: {type(exc).__name__}: {exc}"
                cmd = None
        if reason is not None:
            forces = np.zeros(len(self.names))
            self._interrupt(reason)
        t_pub = self._publish(forces)  # when <ns>/thrust (written first) was on the wire
        t_done = time.time()
        now = self.now()
        late = (now if self.opt.use_sim_time else t_done) - t_tick
        overrun = late > self.tol
        self.counters["commands"] += 1
        self.counters["overruns"] += int(overrun)
        # ---- off the latency path
        if cmd is not None and hasattr(self.ctrl, "prepare"):
            try:
                self.ctrl.prepare()
            except Exception as exc:  # noqa: BLE001
                self._interrupt(f"controller failed in preparation: {exc}")
        if cmd is not None and cmd.alpha is not None:
            self.alpha = np.atleast_1d(np.asarray(cmd.alpha, dtype=float)).copy()
        rec = {"k": k, "t_tick": t_tick, "stamp": None if meas is None else meas[0],
               "t_received": None if meas is None else meas[2], "t_fire": t_fire, "t_pub": t_pub, "t_done": t_done,
               "late": late, "overrun": overrun, "forces": forces.tolist(),
               "status": "ok" if reason is None else reason,
               "y": None if meas is None else meas[1].tolist(),
               "tau": None if cmd is None or cmd.tau is None else np.asarray(cmd.tau).tolist(),
               "alpha": None if cmd is None or cmd.alpha is None else np.atleast_1d(cmd.alpha).tolist(),
               "x_hat": None if cmd is None or cmd.x_hat is None else np.asarray(cmd.x_hat).tolist(),
               "feedback_s": None if cmd is None else cmd.timing.get("feedback"),
               "names": list(self.names)}
        self.last = rec
        self.samples.append(rec)
        if self.recorder is not None:
            a = self._arr
            self._rec(self.topics["thrust"], _ARR, type(a)(layout=a.layout, data=list(a.data)))
        if cmd is not None and cmd.x_hat is not None:
            self._publish_tf(now if self.opt.use_sim_time else t_tick, cmd.x_hat)
        if self.live is not None:
            try:
                self.live.update(self)
            except Exception:  # noqa: BLE001 - a viewer never stops the controller
                self.live = None

    def _publish(self, forces: np.ndarray) -> float:
        """The array first, then one Float64 per thruster; returns the wall time at which
        the array's write returned."""
        vals = forces.tolist()
        arr = self._arr
        arr.data = vals
        self._pub_arr.write(arr)
        t = time.time()
        F = self._F64
        for w, v in zip(self._pubs_now, vals):
            w(F(data=v))
        return t

    def publish_zero(self) -> None:
        """Zero thrust on every thruster topic (shutdown, e-stop)."""
        self._publish(np.zeros(len(self.names)))
        if hasattr(self._pub_arr, "wait_for_acks"):
            self._pub_arr.wait_for_acks(0.2)

    # ------------------------------------------------------------------ off the latency path
    def _rec(self, topic: str, ros_type: str, msg: Any) -> None:
        if self.recorder is not None:
            self.recorder.record(topic, ros_type, msg, time.time())

    def _publish_tf(self, stamp: float, x_hat: np.ndarray) -> None:
        T = self.T
        V, Q = T("geometry_msgs/msg/Vector3"), T("geometry_msgs/msg/Quaternion")
        h = 0.5 * float(x_hat[2])
        ts = T("geometry_msgs/msg/TransformStamped")(
            header=T("std_msgs/msg/Header")(stamp=codec.time_msg(T, stamp), frame_id="odom"),
            child_frame_id="base_link",
            transform=T("geometry_msgs/msg/Transform")(
                translation=V(x=float(x_hat[0]), y=float(x_hat[1]), z=0.0),
                rotation=Q(x=0.0, y=0.0, z=math.sin(h), w=math.cos(h))))
        msg = T("tf2_msgs/msg/TFMessage")(transforms=[ts])
        self._pub_tf.write(msg)
        self._rec("/tf", "tf2_msgs/msg/TFMessage", msg)

    def _off_path(self) -> None:
        now = time.time()
        if self._ref_pub_pending:
            self._ref_pub_pending = False
            msg = codec.path_msg(self.T, self.reference, self.t0 or 0.0)
            self._pub_ref.write(msg)
            self._rec(self.topics["reference"], "nav_msgs/msg/Path", msg)
        if now >= self._next_diag:
            self._next_diag = now + self.opt.diag_period
            msg = self.diagnostics()
            self._pub_diag.write(msg)
            self._rec(self.topics["diagnostics"], "diagnostic_msgs/msg/DiagnosticArray", msg)
        if self.recorder is not None:
            self.recorder.flush()

    def diagnostics(self) -> Any:
        """The ``<ns>/diagnostics`` message of the node's current state."""
        T = self.T
        KV = T("diagnostic_msgs/msg/KeyValue")
        last = self.last or {}
        ok = self.status in ("tracking", "waiting")
        level = 0 if ok else (1 if self.status.startswith(("disabled", "e-stop")) else 2)
        vals = {"status": self.status, "enabled": str(self.enabled),
                "reference_t0": "" if self.t0 is None else repr(self.t0),
                "alpha_hat": "" if self.alpha is None else json.dumps([float(a) for a in self.alpha]),
                "last_rejected": self.last_reject, "thrusters": ",".join(self.names),
                "feedback_ms": "" if last.get("feedback_s") is None else f"{1e3 * last['feedback_s']:.3f}",
                "solver_failures": str(getattr(self.ctrl, "solver_failures", 0))}
        vals.update({k: str(v) for k, v in self.counters.items()})
        st = T("diagnostic_msgs/msg/DiagnosticStatus")(
            level=level, name="roboat/controller", message=self.status,
            hardware_id=self.opt.namespace, values=[KV(key=k, value=v) for k, v in vals.items()])
        hdr = T("std_msgs/msg/Header")(stamp=codec.time_msg(T, max(self.now(), 0.0) if
                                                            math.isfinite(self.now()) else 0.0),
                                       frame_id="")
        return T("diagnostic_msgs/msg/DiagnosticArray")(header=hdr, status=[st])

    def write_log(self, path: Path) -> Path:
        """Write every sample and the counters as JSON (what ``roboat sitl`` merges)."""
        path = Path(path)
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps({"t0": self.t0, "dt": self.dt, "counters": self.counters,
                                   "use_sim_time": self.opt.use_sim_time,
                                   "samples": self.samples}))
        tmp.replace(path)
        return path
