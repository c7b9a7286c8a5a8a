"""Helpers of the runtime tests: start a real ``roboat node`` process and play its boat.

Every test uses its own DDS domain id on the loopback-only configuration, and every
process started here is stopped (also when the test fails) by :func:`node_process`.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Iterator

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
L3 = ROOT / "examples" / "racetrack_L3.toml"
SINGLE = ROOT / "examples" / "racetrack_single.toml"


def roboat(*args: str) -> list[str]:
    return [sys.executable, "-m", "roboat.cli", *args]


@contextlib.contextmanager
def node_process(scenario: Path, domain: int, *extra: str, log: Path | None = None
                 ) -> Iterator[subprocess.Popen]:
    """A running ``roboat node`` (ready to serve); SIGTERM then kill at the end."""
    cmd = roboat("node", str(scenario), "--domain", str(domain), "--quiet", *extra)
    if log is not None:
        cmd += ["--log", str(log)]
    env = {k: v for k, v in os.environ.items() if k != "CYCLONEDDS_URI"}
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        line = p.stdout.readline() if p.stdout else ""
        if "ready" not in line:
            p.kill()
            raise RuntimeError(f"node did not start: {line} {p.stderr.read() if p.stderr else ''}")
        time.sleep(0.3)
        yield p
    finally:
        stop(p)


def stop(p: subprocess.Popen, sig: int = signal.SIGTERM) -> None:
    if p.poll() is None:
        p.send_signal(sig)
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


class Boat:
    """The test's boat: the scenario's truth plant in this process, stepped in lock step
    with the node on a /clock the boat publishes (so a test runs faster than real time)."""

    def __init__(self, scenario: Path, domain: int, ns: str = "roboat", start: float = 1000.0) -> None:
        from roboat.runtime.cyclone import CycloneTransport
        from roboat.runtime.transport import Qos
        from roboat.sim import Plant
        from roboat.study.scenario import load_scenario

        self.sc = load_scenario(scenario)
        self.platform = self.sc.build_platform()
        self.ref = self.sc.build_reference()
        self.dt = self.sc.controller.dt
        self.plant = Plant(self.platform, np.concatenate([self.ref.start_pose, np.zeros(3)]))
        self.tr = CycloneTransport(domain)
        self.T = self.tr.message_type
        tp = lambda n: f"/{ns}/{n}"  # noqa: E731
        self.pub_odom = self.tr.publisher(tp("odom"), "nav_msgs/msg/Odometry", Qos.COMMAND)
        self.pub_clock = self.tr.publisher("/clock", "rosgraph_msgs/msg/Clock", Qos.COMMAND)
        self.pub_enable = self.tr.publisher(tp("enable"), "std_msgs/msg/Bool", Qos.COMMAND)
        self.pub_platform = self.tr.publisher(tp("platform"), "std_msgs/msg/String", Qos.LATCHED)
        self.pub_echo = self.tr.publisher(tp("thrust_applied"), "std_msgs/msg/Float64MultiArray", Qos.COMMAND)
        self.sub_thrust = self.tr.subscriber(tp("thrust"), "std_msgs/msg/Float64MultiArray", Qos.COMMAND, 10)
        self.sub_diag = self.tr.subscriber(tp("diagnostics"), "diagnostic_msgs/msg/DiagnosticArray",
                                           Qos.COMMAND, 10)
        self.start = start
        self.t = start
        self.commands: list[np.ndarray] = []
        self.errors: list[float] = []
        self.diag: dict[str, str] = {}
        self.f = np.zeros(self.platform.n_thrusters)

    def clock(self, t: float) -> None:
        from roboat.runtime.codec import time_msg

        self.pub_clock.write(self.T("rosgraph_msgs/msg/Clock")(clock=time_msg(self.T, t)))

    def odom(self, t: float, y: np.ndarray | None = None) -> None:
        from roboat.runtime.codec import odometry_msg

        x = self.plant.x
        if y is None:
            y = np.array([x[0], x[1], x[2], x[5]])
        self.pub_odom.write(odometry_msg(self.T, t, y, (x[3], x[4])))

    def enable(self, on: bool) -> None:
        self.pub_enable.write(self.T("std_msgs/msg/Bool")(data=on))

    def wait_command(self, timeout: float = 3.0) -> np.ndarray | None:
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            self.tr.wait(0.05)
            got = self.sub_thrust.take()
            self._diag()
            if got:
                f = np.array(got[-1].msg.data, dtype=float)
                self.commands.append(f)
                return f
        return None

    def wait_node(self, timeout: float = 10.0) -> None:
        """Until the node's diagnostics arrive (it and this boat have discovered each other)."""
        self.diag = {}
        t_end = time.monotonic() + timeout
        while not self.diag and time.monotonic() < t_end:
            self.tr.wait(0.05)
            self._diag()
        assert self.diag, "the node's diagnostics never arrived"

    def _diag(self) -> None:
        for rec in self.sub_diag.take():
            self.diag = {kv.key: kv.value for kv in rec.msg.status[0].values}

    def step(self, odom: bool = True, y: np.ndarray | None = None, extra: Any = None) -> np.ndarray | None:
        """One controller period: clock + odometry at t, wait for the command, advance."""
        t = self.t
        self.clock(t)
        if odom:
            self.odom(t, y)
            if extra is not None:
                extra()
            f = self.wait_command()
        else:  # no odometry: the node's deadline (t + 0.25 dt) gives the command
            self.clock(t + 0.15 * self.dt)
            f = self.wait_command()
        if f is not None and f.shape == self.f.shape:
            self.f = f
        self.plant.advance(self.f, self.dt)
        self.t = t + self.dt
        xr = self.ref.state(self.t - self.start)
        self.errors.append(math.hypot(self.plant.x[0] - xr[0], self.plant.x[1] - xr[1]))
        return f

    def close(self) -> None:
        self.tr.close()


def safe(f: np.ndarray | None, f_max: float = 35.0) -> bool:
    """A command that a thruster may be sent."""
    return f is not None and bool(np.all(np.isfinite(f))) and bool(np.all(np.abs(f) <= f_max + 1e-9))


def read_log(path: Path) -> dict[str, Any]:
    return json.loads(path.read_text())
