"""Tests for the honest simulation of discovery runs (roboat.sim): the antenna fix, the
thruster bus (per-thruster echo, unannounced latch and unlatch), failed latches, hull ids
in events, and the runner handling controllers that were not told."""

from __future__ import annotations

import math

import numpy as np
import pytest

from roboat.control import Command
from roboat.control.lbnmpc import LBNMPC
from roboat.model.platform import Platform
from roboat.model.reference import Racetrack
from roboat.sim import Plant, Sensors, run_closed_loop
from roboat.sim.bus import ThrusterBus
from roboat.sim.events import FloatFree, Latch, ThrusterFailure, Unlatch, expand_events


def test_antenna_fix_is_at_the_hull_centre() -> None:
    p = Platform([(0, 0), (1, 0), (1, 1)], hull_ids=[3, 5, 8])
    x = np.array([2.0, -1.0, 0.7, 0.1, 0.0, 0.05])
    s = Sensors(0, 0, 0, antenna=8)
    y = s.measure(x, p)
    o = p.hull_offsets[p.index_of(8)]
    c, si = math.cos(0.7), math.sin(0.7)
    np.testing.assert_allclose(y, [2.0 + c * o[0] - si * o[1], -1.0 + si * o[0] + c * o[1], 0.7, 0.05])
    np.testing.assert_allclose(Sensors(0, 0, 0).measure(x), [2.0, -1.0, 0.7, 0.05])  # the CM
    with pytest.raises(ValueError, match="antenna hull 9 is not on the platform"):
        Sensors(antenna=9).measure(x, p)
    with pytest.raises(ValueError, match="sensors.antenna must be a hull id"):
        Sensors(antenna=-1)


def test_bus_routes_by_name_and_detached_hulls_only_echo() -> None:
    plant = Plant(Platform.from_shape("side_by_side"))
    bus = ThrusterBus(plant)
    names = ("h1_f2", "h0_f1", "h9_f1")  # any order, unknown names ignored
    f_plant, f_det = bus.route(names, np.array([3.0, -2.0, 7.0]))
    np.testing.assert_array_equal(f_plant, [-2.0, 0, 0, 0, 0, 3.0, 0, 0])
    assert f_det.size == 0
    bus.detach(1)
    plant.set_platform(plant.platform.without_hull_id(1))
    assert bus.names == ("h0_f1", "h0_f2", "h0_f3", "h0_f4", "h1_f1", "h1_f2", "h1_f3", "h1_f4")
    f_plant, f_det = bus.route(bus.names, np.arange(8.0) * 10)
    np.testing.assert_array_equal(f_plant, [0, 10, 20, 30])
    np.testing.assert_array_equal(bus.echo(f_plant, f_det), [0, 10, 20, 30, 35, 35, 35, 35])
    bus.attach(1)
    assert bus.take_announced() == (1,) and bus.take_announced() == ()


class Recorder:
    """Drives whatever thrusters it is told about; records what the runner gives it."""

    def __init__(self, platform: Platform):
        self.platform = platform
        self.ys: list[np.ndarray] = []
        self.echoes: list[tuple] = []
        self.names = platform.thruster_names

    @property
    def thruster_names(self) -> tuple[str, ...]:
        return self.names

    def set_platform(self, platform: Platform) -> None:
        self.platform = platform

    def observe_thrusters(self, names, forces, announced=()) -> None:
        self.echoes.append((tuple(names), np.array(forces), tuple(announced)))
        self.names = tuple(names)

    def step(self, t: float, y: np.ndarray) -> Command:
        self.ys.append(np.array(y))
        return Command(forces=np.full(len(self.names), 5.0))


def test_honest_run_gives_no_tau_and_a_per_thruster_echo_through_changes() -> None:
    p = Platform.from_shape("side_by_side")
    ctrl = Recorder(p)
    res = run_closed_loop(Plant(p), Sensors(seed=0, antenna=0), ctrl, Racetrack(), 3.0,
                          events=[Latch(1.0, (1, 0), known=False), Unlatch(2.0, 1, known=False)])
    assert res.completed and res.meta["honest"]
    assert all(y.shape == (4,) for y in ctrl.ys)
    names_at = {round(0.2 * (k + 1), 1): e[0] for k, e in enumerate(ctrl.echoes)}  # observed at
    assert len(names_at[1.0]) == 8 and "h2_f1" in names_at[1.2]  # hull 2 joined the bus at 1.0
    assert [e[2] for e in ctrl.echoes if e[2]] == [(2,)]  # announced once, by id only
    # after the unannounced unlatch hull 1 still echoes (12 thrusters) but the plant has 8
    assert len(ctrl.echoes[-1][0]) == 12 and res.forces_applied.shape[1] >= 12
    assert np.all(ctrl.echoes[-1][1] == 5.0)
    assert res.meta["events_applied"][-1]["cells"] == [[0, 0], [1, 0]]


def test_a_plain_controller_not_told_keeps_running() -> None:
    """The force count no longer matches: the runner routes by name (it used to raise)."""
    p = Platform.from_shape("L3")
    ref = Racetrack()
    ctrl = LBNMPC(p, ref)
    res = run_closed_loop(Plant(p, x0=np.r_[ref.start_pose, 0, 0, 0]), Sensors(seed=1), ctrl, ref,
                          12.0, events=[Latch(3.0, (1, 1), known=False), Unlatch(7.0, 2, known=False)])
    assert res.completed, res.meta.get("error")
    assert ctrl.platform.n_hulls == 3  # never told
    assert np.all(np.isfinite(res.forces_applied[:, :12][np.isfinite(res.forces_applied[:, :12])]))


def test_failed_latch_expands_to_an_unannounced_float_free() -> None:
    p = Platform.from_shape("L3")
    ev = expand_events([Unlatch(30.0, 2), Latch(10.0, (1, 1), fails_after=5.0, hull_id=7)], p)
    assert [type(e).__name__ for e in ev] == ["Latch", "FloatFree", "Unlatch"]
    assert ev[1] == FloatFree(15.0, 7) and not ev[1].known
    res = run_closed_loop(Plant(p), Sensors(seed=0), Recorder(p), Racetrack(), 17.0,
                          events=[Latch(10.0, (1, 1), fails_after=5.0)])
    assert res.counters["failed_latches"] == 1
    assert [e["event"] for e in res.meta["events_applied"]] == ["latch", "float_free"]
    assert res.meta["events_applied"][-1]["cells"] == [[0, 0], [1, 0], [0, 1]]


def test_events_address_hulls_by_id_after_earlier_changes() -> None:
    p = Platform.from_shape("line3")  # ids 0 1 2 along x
    ev = [Latch(1.0, (0, 1)), Unlatch(2.0, 0, known=True), ThrusterFailure(3.0, 3, "f2")]
    # after hull 0 leaves, hull 3 (latched at (0, 1)) would disconnect... so check the errors
    from roboat.sim.events import EventError, check_sequence
    with pytest.raises(EventError, match="unlatching hull 0"):
        check_sequence(ev, p)
    ok = [Latch(1.0, (2, 1)), Unlatch(2.0, 0), ThrusterFailure(3.0, 3, "f2")]
    after = check_sequence(ok, p)
    assert after[-1].hull_ids == (1, 2, 3)
