"""``roboat sim-node``: the scenario's truth plant, sensors, disturbances and events as a
free-running process on a clock it publishes.

The simulated clock starts at the wall time of the start (seconds since the epoch) and
runs ``rate`` times faster than wall time (``rate = 1``: real time, so a controller on
wall time and one on ``/clock`` see the same stamps). Every plant step (``[plant] dt``)
it applies the newest ``<ns>/thrust`` command (matched to its thrusters by the names in
the array's label), or zero when no command came for ``esc_timeout`` seconds of its own
clock (an ESC-style timeout). Odometry (``<ns>/odom``, stamped with the time of the
measurement) at ``odom_rate``; ``/clock`` every ``clock_period``; the applied thrust on
``<ns>/thrust_applied`` with the odometry when ``echo``; the platform (JSON hull id ->
cell, transient local) at the start and after each latch/unlatch event.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from . import codec
from .codec import Rejected
from .transport import Qos, Transport, ros_topic

__all__ = ["SimNode"]


class _Announcer:
    """Stands in for the controller in the simulator's events: a platform change is
    announced on ``<ns>/platform``; a thruster failure is not told (the plant has it)."""

    def __init__(self, sim: "SimNode") -> None:
        self.sim = sim

    def set_platform(self, platform: Any) -> None:
        self.sim.announce(platform)

    def fail_thruster(self, index: int) -> None:
        pass


class SimNode:
    """The simulator process (see the module docstring).

    Parameters
    ----------
    scenario : Scenario
    transport : Transport
    namespace : str
    rate : float
        Simulated seconds per wall second (> 0).
    odom_rate : float, optional
        Odometry rate (Hz); default the controller rate ``1 / [controller] dt``.
    esc_timeout : float
        Seconds (simulated) without a command after which thrust is zero.
    clock_period : float
        Simulated seconds between ``/clock`` messages.
    echo : bool
        Publish the applied thrust on ``<ns>/thrust_applied``.
    duration : float, optional
        Simulated seconds to run (default: the scenario's duration + 1 s).
    """

    def __init__(self, scenario: Any, transport: Transport, namespace: str = "roboat",
                 rate: float = 1.0, odom_rate: float | None = None, esc_timeout: float = 0.5,
                 clock_period: float = 0.01, echo: bool = False,
                 duration: float | None = None) -> None:
        from ..sim import Plant, Sensors, Waves

        for name, v in (("rate", rate), ("esc_timeout", esc_timeout), ("clock_period", clock_period)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a number > 0 (got {v!r})")
        self.sc = sc = scenario
        self.tr = transport
        self.T = transport.message_type
        self.rate = float(rate)
        self.esc_timeout = float(esc_timeout)
        ref = sc.build_reference()
        self.platform = sc.build_platform()
        x0 = np.concatenate([ref.start_pose + np.asarray(sc.initial.offset), np.zeros(3)])
        d, w = sc.disturbance, sc.disturbance.waves
        waves = None if w is None else Waves(**asdict(w), seed=sc.seed + 1)
        self.plant = Plant(self.platform, x0, dt=sc.plant.dt, current=d.current, waves=waves,
                           thruster_lag=d.thruster_lag, reverse_efficiency=d.reverse_efficiency,
                           quadratic_drag=None if d.quadratic_drag is None else np.array(d.quadratic_drag))
        self.sensors = Sensors(**asdict(sc.sensors), seed=sc.seed)
        h = self.plant.dt
        period = sc.controller.dt if odom_rate is None else 1.0 / odom_rate
        if not (math.isfinite(period) and period >= h - 1e-12):
            raise ValueError(f"odom_rate must be > 0 and at most 1 / plant.dt = {1 / h:g} Hz "
                             f"(got {odom_rate!r})")
        self.odom_every = max(1, int(round(period / h)))
        self.clock_every = max(1, int(round(clock_period / h)))
        dur = (sc.duration if sc.duration is not None else ref.end_time) + 1.0
        self.n_steps = int(math.ceil((dur if duration is None else duration) / h))
        self.echo = echo
        ns = namespace
        self._pub_odom = transport.publisher(ros_topic(ns, "odom"), "nav_msgs/msg/Odometry", Qos.COMMAND)
        self._pub_clock = transport.publisher("/clock", "rosgraph_msgs/msg/Clock", Qos.CLOCK)
        self._pub_plat = transport.publisher(ros_topic(ns, "platform"), "std_msgs/msg/String", Qos.LATCHED)
        self._pub_echo = transport.publisher(ros_topic(ns, "thrust_applied"),
                                             "std_msgs/msg/Float64MultiArray", Qos.SENSOR)
        self._sub_thrust = transport.subscriber(ros_topic(ns, "thrust"),
                                                "std_msgs/msg/Float64MultiArray", Qos.COMMAND, 10)
        self.events = sorted(sc.events, key=lambda e: e.t)
        self.corrupting: list[Any] = []
        self.state: dict[str, Any] = {"counters": {}, "platform_log": []}
        self.loop = {"plant": self.plant, "sensors": self.sensors, "controller": _Announcer(self),
                     "state": self.state}
        self.f_cmd = np.zeros(self.platform.n_thrusters)
        self.t_cmd = -math.inf
        self.counters = {"commands_received": 0, "commands_rejected": 0, "esc_timeouts": 0,
                         "odometry_published": 0, "late_steps": 0}
        self.odom_log: list[dict[str, Any]] = []
        self.cmd_log: list[dict[str, Any]] = []
        self.start: float | None = None
        self._stop = False
        self._esc_active = True

    def stop(self) -> None:
        """Ask :meth:`run` to return."""
        self._stop = True

    def announce(self, platform: Any) -> None:
        """Publish ``platform`` on ``<ns>/platform`` (and apply it to the command map)."""
        self.platform = platform
        self.f_cmd = np.zeros(platform.n_thrusters)
        self._pub_plat.write(self.T("std_msgs/msg/String")(data=codec.platform_json(platform)))

    def _take_commands(self, t_rel: float) -> None:
        for rec in self._sub_thrust.take():
            try:
                f = codec.thrust_values(rec.msg, self.plant.platform.thruster_names)
            except Rejected:
                self.counters["commands_rejected"] += 1
                continue
            self.f_cmd, self.t_cmd = f, t_rel
            self.counters["commands_received"] += 1
            self._esc_active = False
            self.cmd_log.append({"t": t_rel, "wall": rec.t_received, "forces": f.tolist()})

    def run(self) -> None:
        """Run until the duration is simulated or :meth:`stop`."""
        h, T = self.plant.dt, self.T
        self.announce(self.platform)
        start = round(time.time(), 3)
        self.start = start
        wall0 = time.time()
        Clock = T("rosgraph_msgs/msg/Clock")
        f_applied = np.zeros(self.platform.n_thrusters)
        std = (self.sensors.std[0], self.sensors.std[2], self.sensors.std[3])
        for n in range(self.n_steps):
            if self._stop:
                break
            t_rel = n * h
            target = wall0 + t_rel / self.rate
            late = True
            while True:  # wait for the step's wall time, taking commands as they come
                rem = target - time.time()
                if rem <= 0:
                    break
                late = False
                self.tr.wait(rem)
                self._take_commands(t_rel)
            if late and n and time.time() - target > h / self.rate:
                self.counters["late_steps"] += 1
            self._take_commands(t_rel)
            stamp = start + t_rel
            while self.events and self.events[0].t <= t_rel + 1e-9:
                ev = self.events.pop(0)
                ev.apply(self.loop)
                self.state["platform_log"].append(
                    {"t": t_rel, "event": ev.kind, "description": ev.describe(),
                     "cells": [list(c) for c in self.plant.platform.cells]})
                if callable(getattr(ev, "corrupt", None)):
                    self.corrupting.append(ev)
            if t_rel - self.t_cmd > self.esc_timeout and not self._esc_active:
                self._esc_active = True
                self.counters["esc_timeouts"] += 1
            if self._esc_active or self.f_cmd.shape[0] != self.plant.platform.n_thrusters:
                self.f_cmd = np.zeros(self.plant.platform.n_thrusters)
            if n % self.clock_every == 0:
                self._pub_clock.write(Clock(clock=codec.time_msg(T, stamp)))
            if n % self.odom_every == 0:
                x = self.plant.x.copy()
                y = self.sensors.measure(x)
                for ev in self.corrupting:
                    y = np.asarray(ev.corrupt(t_rel, y), dtype=float)
                self.corrupting = [e for e in self.corrupting
                                   if t_rel + self.odom_every * h < e.t + float(getattr(e, "duration", 0.0) or 0.0) - 1e-9]
                msg = codec.odometry_msg(T, stamp, y, (x[3], x[4]), std)
                wall = time.time()
                self._pub_odom.write(msg)
                self.counters["odometry_published"] += 1
                self.odom_log.append({"t": t_rel, "stamp": stamp, "wall": wall, "x": x.tolist(),
                                      "y": y.tolist(), "f_cmd": self.f_cmd.tolist(),
                                      "f_applied": f_applied.tolist(),
                                      "names": list(self.plant.platform.thruster_names)})
                if self.echo:
                    arr = codec.thrust_array(T, self.plant.platform.thruster_names)
                    arr.data = f_applied.tolist()
                    self._pub_echo.write(arr)
            f_applied = self.plant.advance(self.f_cmd, h)

    def write_log(self, path: Path) -> Path:
        """Everything the simulator saw, as JSON (what ``roboat sitl`` merges)."""
        path = Path(path)
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps({"start": self.start, "rate": self.rate, "dt_plant": self.plant.dt,
                                   "counters": {**self.counters, **self.state["counters"]},
                                   "events_applied": self.state["platform_log"],
                                   "odom": self.odom_log, "commands": self.cmd_log}))
        tmp.replace(path)
        return path
