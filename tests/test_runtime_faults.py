"""Faults on the wire, each over a real ``roboat node`` process (docs/runtime.md).

The boat (tests/runtime_helpers.Boat) runs the truth plant in the test process and drives
the node on a /clock it publishes, one controller period at a time.
"""

from __future__ import annotations

import math
import signal
import subprocess
import time

import numpy as np
import pytest

pytest.importorskip("cyclonedds")
pytest.importorskip("rosbags")

from runtime_helpers import L3, SINGLE, Boat, node_process, read_log, roboat, safe, stop  # noqa: E402

SIM = ("--use-sim-time", "--no-enable")


def _run(boat: Boat, n: int) -> list[np.ndarray | None]:
    return [boat.step() for _ in range(n)]


def test_odometry_stops_gives_zero_then_recovers(tmp_path):
    boat = Boat(SINGLE, 151)
    log = tmp_path / "node.json"
    try:
        with node_process(SINGLE, 151, *SIM, log=log):
            cmds = _run(boat, 20)
            assert all(safe(f) for f in cmds) and np.abs(cmds[-1]).max() > 0.1
            gap = [boat.step(odom=False) for _ in range(6)]  # 1.2 s without odometry
            assert all(safe(f) for f in gap)
            assert np.all(gap[-1] == 0.0) and np.all(gap[-2] == 0.0)  # stale -> zero
            after = _run(boat, 25)
            assert all(safe(f) for f in after) and np.abs(after[-1]).max() > 0.1
            assert boat.errors[-1] < 0.3  # tracking again
    finally:
        boat.close()
    c = read_log(log)["counters"]
    assert c["stale"] >= 2 and c["missing"] >= 1 and c["reinits"] == 1
    assert c["overruns"] == 0  # a sample without odometry still publishes on time


def test_nan_out_of_range_and_malformed_are_gated(tmp_path):
    boat = Boat(SINGLE, 152)
    log = tmp_path / "node.json"
    try:
        with node_process(SINGLE, 152, *SIM, log=log):
            _run(boat, 10)
            bad = [np.array([np.nan, 0.0, 0.0, 0.0]), np.array([1e9, 0.0, 0.0, 0.0]),
                   np.array([0.0, 0.0, 0.0, 100.0]), np.array([np.inf, 0.0, 0.0, 0.0])]
            for y in bad:
                # only a bad message in this window: the deadline runs it without a measurement
                f = boat.step(y=y, extra=lambda: boat.clock(boat.t + 0.15 * boat.dt))
                assert safe(f)
            # malformed platform JSON and an echo of the wrong length: rejected, ignored
            boat.pub_platform.write(boat.T("std_msgs/msg/String")(data="{not json"))
            arr = boat.T("std_msgs/msg/Float64MultiArray")(
                layout=boat.T("std_msgs/msg/MultiArrayLayout")(dim=[], data_offset=0), data=[1.0])
            boat.pub_echo.write(arr)
            cmds = _run(boat, 15)
            assert all(safe(f) for f in cmds) and np.abs(cmds[-1]).max() > 0.1
            assert boat.errors[-1] < 0.3
    finally:
        boat.close()
    d = read_log(log)
    assert d["counters"]["rejected"] >= 6
    for s in d["samples"]:  # nothing gated reached the estimator
        assert s["y"] is None or (np.all(np.isfinite(s["y"])) and abs(s["y"][0]) < 1e3)


def test_duplicated_and_out_of_order_odometry(tmp_path):
    boat = Boat(SINGLE, 153)
    log = tmp_path / "node.json"
    try:
        with node_process(SINGLE, 153, *SIM, log=log):
            _run(boat, 8)
            old = boat.t - 3 * boat.dt

            def extra() -> None:
                boat.odom(boat.t)  # the same stamp again
                boat.odom(old)  # an older one after it
            for _ in range(5):
                f = boat.step(extra=extra)
                assert safe(f)
                assert boat.wait_command(0.3) is None  # one command per tick, not three
            _run(boat, 5)
    finally:
        boat.close()
    d = read_log(log)
    assert d["counters"]["duplicates"] >= 5 and d["counters"]["out_of_order"] >= 5
    stamps = [s["stamp"] for s in d["samples"] if s["stamp"] is not None]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)


def test_estop_and_enable(tmp_path):
    boat = Boat(SINGLE, 154)
    log = tmp_path / "node.json"
    try:
        with node_process(SINGLE, 154, "--use-sim-time", log=log):
            boat.clock(boat.t)
            for _ in range(3):  # not enabled: no command, the reference has not started
                boat.odom(boat.t)
                assert boat.wait_command(0.5) is None
                boat.t += boat.dt
                boat.start = boat.t  # the path starts at the enable
            boat.clock(boat.t)
            boat.enable(True)
            time.sleep(0.2)
            cmds = _run(boat, 10)
            assert all(safe(f) for f in cmds) and np.abs(cmds[-1]).max() > 0.1
            boat.enable(False)
            f = boat.wait_command(2.0)  # the e-stop publishes zero at once
            assert f is not None and np.all(f == 0.0)
            stopped = _run(boat, 3)
            assert all(f is not None and np.all(f == 0.0) for f in stopped)
            boat.enable(True)
            time.sleep(0.2)
            again = _run(boat, 10)
            assert all(safe(f) for f in again) and np.abs(again[-1]).max() > 0.1
    finally:
        boat.close()
    c = read_log(log)["counters"]
    assert c["estops"] == 1 and c["disabled"] >= 3 and c["reinits"] == 1


def test_controller_killed_and_restarted(tmp_path):
    boat = Boat(L3, 155)
    try:
        with node_process(L3, 155, *SIM) as p:
            boat.wait_node()
            _run(boat, 25)
            t0 = float(boat.diag.get("reference_t0") or boat.start)
            p.send_signal(signal.SIGKILL)
            p.wait(5)
        for _ in range(3):  # the boat without a controller: its ESC zeroes the thrust
            boat.f = np.zeros_like(boat.f)
            boat.step(odom=False)
        with node_process(L3, 155, *SIM, "--t0", repr(t0)):
            boat.wait_node()
            cmds = _run(boat, 40)
        assert all(safe(f) for f in cmds) and np.abs(cmds[-1]).max() > 0.1
        assert boat.errors[-1] < 0.3 and boat.errors[-1] < max(boat.errors[25:35]), (
            [round(e, 2) for e in boat.errors], [None if f is None else round(float(np.abs(f).max()), 1) for f in cmds])
        assert t0 == pytest.approx(boat.start)
    finally:
        boat.close()


def test_zero_thrust_on_sigterm(tmp_path):
    boat = Boat(SINGLE, 156)
    try:
        with node_process(SINGLE, 156, *SIM) as p:
            cmds = _run(boat, 10)
            assert np.abs(cmds[-1]).max() > 0.1
            stop(p, signal.SIGINT)
            assert p.returncode == 0
            last = None
            for _ in range(10):
                f = boat.wait_command(0.3)
                last = f if f is not None else last
            assert last is not None and np.all(last == 0.0)
    finally:
        boat.close()


@pytest.mark.slow
def test_simulator_restarted(tmp_path):
    """Real sim-node and node processes on wall time: the simulator dies and comes back."""
    log = tmp_path / "node.json"
    sim_cmd = roboat("sim-node", str(SINGLE), "--domain", "157", "--quiet", "--duration", "60")
    with node_process(SINGLE, 157, "--no-enable", log=log) as node:
        sim = subprocess.Popen(sim_cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        try:
            time.sleep(3.0)
            sim.send_signal(signal.SIGKILL)
            sim.wait(5)
            time.sleep(1.5)
            sim = subprocess.Popen(sim_cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
            time.sleep(4.0)
        finally:
            stop(sim)
        stop(node)
    d = read_log(log)
    s = d["samples"]
    assert all(np.all(np.isfinite(x["forces"])) and np.abs(x["forces"]).max() <= 35 for x in s)
    status = [x["status"] for x in s]
    i_stale = next(i for i, v in enumerate(status) if v.startswith("stale"))
    assert all(v == "ok" for v in status[:i_stale - 3])
    assert all(np.all(np.asarray(x["forces"]) == 0) for x in s if x["status"].startswith("stale"))
    i_back = next(i for i in range(i_stale, len(s)) if status[i] == "ok")
    assert i_back - i_stale <= 15 and status[-5:] == ["ok"] * 5
    assert np.abs(s[-1]["forces"]).max() > 0.1
    assert d["counters"]["reinits"] >= 1 and not math.isnan(d["t0"])
