"""Timed events of a closed-loop run: faults, reconfiguration and disturbance changes.

Every event is a small frozen dataclass with ``t`` (s, >= 0), ``kind``, ``apply(loop)``
(called once by :func:`roboat.sim.run_closed_loop` at the first sample with time >= ``t``;
``loop`` is the dict ``{"plant", "sensors", "controller", "state"}``) and
``describe()``. Measurement faults also have ``duration`` and ``corrupt(t, y) -> y``:
the runner passes them the measurement ``[E, N, psi, r]`` of the sample at which they
are applied and of every later sample with time < ``t + duration`` (one sample when the
duration is 0). Events hold no run state (the same objects can be reused for any number
of runs): what a run must remember (failed thrusters) lives in ``loop["state"]``.

=================  ===============================  =========================================
kind               keys                             effect
=================  ===============================  =========================================
thruster_failure   hull (id), thruster ("f1".."f4"), that thruster gives no force from ``t``
                   known (default true)             on; if known, ``controller.fail_thruster``
sensor_dropout     duration (s > 0)                 E, N, psi are NaN for [t, t + duration);
                                                    the IMU yaw rate still arrives
outlier            size (m > 0), direction (rad,    one position measurement jumps by size
                   default 0, from east, CCW)       in that direction
nan_measurement    (none)                           the whole measurement is NaN, one sample
latch              cell [i, j], hull_id (default    a hull latches at the free, edge-adjacent
                   largest id + 1), known (default  cell (plant; if known,
                   true), fails_after (s > 0,       ``controller.set_platform``); with
                   default never)                   fails_after it floats free that much later
unlatch            hull (id), known (default true)  that hull leaves (platform stays connected)
current_change     current [E, N] (m/s)             the water current changes
=================  ===============================  =========================================

Thrusters ``f1``..``f4`` of a hull are its port and starboard forward thrusters and its
bow and stern lateral thrusters (:mod:`roboat.model.vessel`). Hulls are addressed by their
stable id (:attr:`roboat.model.platform.Platform.hull_ids`: 0 .. n-1 in the initial cell
order, a latched hull gets the largest id so far + 1 unless ``hull_id`` says otherwise), so
an event means the same hull whatever latched or left before it. Thruster ``h<id>_f<k>``
is platform thruster ``4 * platform.index_of(id) + k - 1``.

**Unannounced changes** (``known = false``) are what a real platform meets: the
controller is not told. A hull that latches unannounced announces only its id (its
thrusters become commandable and echo their force: the runner's thruster bus); a hull that
leaves unannounced keeps receiving commands and echoing them but no longer moves the
platform. A failed latch (``fails_after = T``) is a told latch whose hull floats free,
unannounced, T s later. Runs with unannounced changes are honest runs
(:func:`roboat.sim.run_closed_loop`): per-thruster echo, never tau.

When the platform changes, the body frame's origin (the centre of mass) moves: the
plant's position is shifted by ``R(psi) (cm_new - cm_old)`` and its body velocity is that
of the rigid body at the new origin, so the hulls do not jump. Failed thrusters stay
failed through a latch or unlatch (they are tracked by hull id; a hull that unlatches
takes its failures with it).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..model.platform import Platform, PlatformError

__all__ = ["Event", "EventError", "ThrusterFailure", "SensorDropout", "Outlier",
           "NanMeasurement", "Latch", "Unlatch", "FloatFree", "CurrentChange", "EVENT_KINDS",
           "THRUSTERS", "event_from_table", "check_sequence", "events_from_tables", "expand_events"]

THRUSTERS = ("f1", "f2", "f3", "f4")
"""Names of a hull's thrusters, in platform order (port, starboard, bow, stern)."""


class EventError(ValueError):
    """An event that is malformed or cannot happen to the platform at its time."""


def _cells(p: Platform) -> list[list[int]]:
    return [list(c) for c in p.cells]


def _count(loop: Mapping[str, Any], key: str, n: int = 1) -> None:
    counters = loop["state"].setdefault("counters", {})
    counters[key] = counters.get(key, 0) + n


def _failures(loop: Mapping[str, Any]) -> dict[int, dict[int, bool]]:
    """Failed thrusters of this run by hull id: ``{hull id: {k: known}}``."""
    return loop["state"].setdefault("failed_thrusters", {})


def _check_hull(hull: int, p: Platform) -> int:
    """The index of hull id ``hull`` in ``p``; :class:`EventError` if it is not there."""
    if hull not in p.hull_ids:
        raise EventError(f"no hull with id {hull} on the platform at that time (hull ids "
                         f"{list(p.hull_ids)}, cells {_cells(p)})")
    return p.index_of(hull)


def _bus(loop: Mapping[str, Any], what: str) -> Any:
    bus = loop.get("bus")
    if bus is None:
        raise EventError(f"{what} needs an honest run (per-thruster echo): run_closed_loop "
                         "with honest=True (automatic when an event is unannounced)")
    return bus


@dataclass(frozen=True)
class Event:
    """Base of all events: the time ``t`` (s) at which it happens."""

    t: float

    @property
    def label(self) -> str:
        return f"{getattr(self, 'kind', type(self).__name__)} at t={float(self.t)}"

    def check(self, platform: Platform) -> Platform:
        """The platform after this event; raises :class:`EventError` if it cannot happen."""
        return platform

    def apply(self, loop: Mapping[str, Any]) -> None:
        """Make the event happen in a running loop."""
        self.check(loop["plant"].platform)
        _count(loop, "events_applied")

    def describe(self) -> str:
        """One line for logs and reports."""
        return self.label


@dataclass(frozen=True)
class ThrusterFailure(Event):
    """Thruster ``thruster`` of the hull with id ``hull`` gives no force from ``t`` on."""

    hull: int
    thruster: str
    known: bool = True
    kind: str = field(default="thruster_failure", init=False)

    @property
    def k(self) -> int:
        """Index of the thruster within its hull (0..3)."""
        return THRUSTERS.index(self.thruster)

    def check(self, platform: Platform) -> Platform:
        _check_hull(self.hull, platform)
        if self.thruster not in THRUSTERS[: platform.hull.n_thrusters]:
            raise EventError(f"thruster {self.thruster!r} is not one of {', '.join(THRUSTERS)}")
        return platform

    def apply(self, loop: Mapping[str, Any]) -> None:
        super().apply(loop)
        plant, ctrl = loop["plant"], loop["controller"]
        index = plant.platform.hull.n_thrusters * plant.platform.index_of(self.hull) + self.k
        plant.fail_thruster(index)
        per_hull = _failures(loop).setdefault(self.hull, {})
        per_hull[self.k] = per_hull.get(self.k, False) or self.known
        if self.known and hasattr(ctrl, "fail_thruster"):
            ctrl.fail_thruster(_controller_index(ctrl, plant.platform, index))
        _count(loop, "thruster_failures")

    def describe(self) -> str:
        told = "controller told" if self.known else "controller not told"
        return f"{self.label}: hull {self.hull} thruster {self.thruster} fails ({told})"


@dataclass(frozen=True)
class SensorDropout(Event):
    """No position or heading measurement for ``t <= time < t + duration``."""

    duration: float
    kind: str = field(default="sensor_dropout", init=False)

    def corrupt(self, t: float, y: np.ndarray) -> np.ndarray:
        """E, N and psi are NaN; the IMU yaw rate still arrives."""
        y = np.array(y, dtype=float)
        y[:3] = np.nan
        return y

    def describe(self) -> str:
        return f"{self.label}: no position/heading for {self.duration:g} s"


@dataclass(frozen=True)
class Outlier(Event):
    """One position measurement jumps by ``size`` (m) towards ``direction`` (rad)."""

    size: float
    direction: float = 0.0
    kind: str = field(default="outlier", init=False)

    @property
    def duration(self) -> float:
        return 0.0

    def corrupt(self, t: float, y: np.ndarray) -> np.ndarray:
        y = np.array(y, dtype=float)
        y[0] += self.size * math.cos(self.direction)
        y[1] += self.size * math.sin(self.direction)
        return y

    def describe(self) -> str:
        return f"{self.label}: position jumps {self.size:g} m towards {self.direction:g} rad"


@dataclass(frozen=True)
class NanMeasurement(Event):
    """The whole measurement ``[E, N, psi, r]`` is NaN for one sample."""

    kind: str = field(default="nan_measurement", init=False)

    @property
    def duration(self) -> float:
        return 0.0

    def corrupt(self, t: float, y: np.ndarray) -> np.ndarray:
        return np.full(np.shape(y), np.nan)

    def describe(self) -> str:
        return f"{self.label}: one all-NaN measurement"


def _controller_index(ctrl: Any, platform: Platform, index: int) -> int:
    """A plant thruster index in the controller's own order (by name when it has one)."""
    names = getattr(ctrl, "thruster_names", None)
    if names is None:
        return index
    return list(names).index(platform.thruster_names[index])


def _switch_platform(loop: Mapping[str, Any], new: Platform, tell: bool = True) -> None:
    """Give the plant (and, if ``tell``, the controller) the new platform, keeping the
    hulls' motion and failures."""
    plant, ctrl = loop["plant"], loop["controller"]
    if tell and not hasattr(ctrl, "set_platform"):
        raise EventError(f"the controller ({type(ctrl).__name__}) has no set_platform(platform): "
                         "it cannot follow a platform change")
    old = plant.platform
    d = new.cm - old.cm  # body frame (the grid is aligned with the body axes)
    x = plant.x
    c, s = math.cos(x[2]), math.sin(x[2])
    x[0] += c * d[0] - s * d[1]
    x[1] += s * d[0] + c * d[1]
    x[3] -= x[5] * d[1]  # rigid-body velocity at the new origin
    x[4] += x[5] * d[0]
    plant.set_platform(new)  # resets every thruster to working
    if tell:
        ctrl.set_platform(new)
    failures = _failures(loop)
    for hid in [h for h in failures if h not in new.hull_ids]:
        del failures[hid]  # the hull left with its broken thrusters
    n = new.hull.n_thrusters
    for hid, per_hull in failures.items():
        h = new.index_of(hid)
        for k, known in per_hull.items():
            plant.fail_thruster(n * h + k)
            if tell and known and hasattr(ctrl, "fail_thruster"):
                ctrl.fail_thruster(_controller_index(ctrl, new, n * h + k))
    _count(loop, "platform_changes")


@dataclass(frozen=True)
class Latch(Event):
    """A hull latches at ``cell`` [i, j] (free and edge-adjacent to the platform).

    ``hull_id`` is its id (default: the largest id so far + 1). ``known = False``: the
    controller is not told (the hull announces only its id). ``fails_after``: the latch
    does not hold; the hull floats free, unannounced, that many seconds later
    (:class:`FloatFree`, added by :func:`expand_events`).
    """

    cell: tuple[int, int]
    known: bool = True
    fails_after: float | None = None
    hull_id: int | None = None
    kind: str = field(default="latch", init=False)

    def check(self, platform: Platform) -> Platform:
        cell = tuple(self.cell)
        cells = platform.cells
        free = sorted({nb for i, j in cells for nb in ((i + 1, j), (i - 1, j), (i, j + 1),
                                                        (i, j - 1)) if nb not in cells})
        hint = f"free adjacent cells: {[list(c) for c in free]}"
        if cell in cells:
            raise EventError(f"cell {list(cell)} is occupied (hull {platform.hull_ids[cells.index(cell)]} "
                             f"of the platform {_cells(platform)} at that time); {hint}")
        if cell not in free:
            raise EventError(f"cell {list(cell)} is not edge-adjacent to the platform "
                             f"{_cells(platform)} at that time; {hint}")
        if self.hull_id is not None and self.hull_id in platform.hull_ids:
            raise EventError(f"hull_id {self.hull_id} is already on the platform (hull ids "
                             f"{list(platform.hull_ids)})")
        return platform.with_hull(cell, hull_id=self.hull_id)

    def apply(self, loop: Mapping[str, Any]) -> None:
        super().apply(loop)
        new = self.check(loop["plant"].platform)
        if not self.known:
            _bus(loop, "an unannounced latch").attach(new.hull_ids[-1])
        _switch_platform(loop, new, tell=self.known)
        _count(loop, "latches")

    def describe(self) -> str:
        who = "a hull" if self.hull_id is None else f"hull {self.hull_id}"
        told = "" if self.known else " (unannounced: only its id)"
        fails = "" if self.fails_after is None else f"; the latch fails after {self.fails_after:g} s"
        return f"{self.label}: {who} latches at cell {list(self.cell)}{told}{fails}"


@dataclass(frozen=True)
class Unlatch(Event):
    """The hull with id ``hull`` leaves the platform (which must stay connected).

    ``known = False``: the controller is not told; the hull keeps receiving commands
    and echoing them, but no longer moves the platform.
    """

    hull: int
    known: bool = True
    kind: str = field(default="unlatch", init=False)

    def check(self, platform: Platform) -> Platform:
        index = _check_hull(self.hull, platform)
        cell = list(platform.cells[index])
        if platform.n_hulls == 1:
            raise EventError(f"hull {self.hull} (cell {cell}) is the last hull: "
                             "a platform cannot lose its only hull")
        try:
            return platform.without_hull(index)
        except PlatformError as exc:
            raise EventError(f"unlatching hull {self.hull} (cell {cell}) of the platform "
                             f"{_cells(platform)} would disconnect it: {exc}") from None

    def apply(self, loop: Mapping[str, Any]) -> None:
        super().apply(loop)
        new = self.check(loop["plant"].platform)
        if not self.known:
            _bus(loop, "an unannounced unlatch").detach(self.hull)
        _switch_platform(loop, new, tell=self.known)
        _count(loop, "unlatches")

    def describe(self) -> str:
        told = "" if self.known else " (unannounced)"
        return f"{self.label}: hull {self.hull} unlatches{told}"


@dataclass(frozen=True)
class FloatFree(Unlatch):
    """A failed latch: hull ``hull`` floats free, unannounced (from ``Latch.fails_after``)."""

    known: bool = field(default=False, init=False)
    kind: str = field(default="float_free", init=False)
    latch: str = field(default="", compare=False, repr=False)  # the latch event, for messages

    def apply(self, loop: Mapping[str, Any]) -> None:
        super().apply(loop)
        _count(loop, "failed_latches")

    def describe(self) -> str:
        return f"{self.label}: the latch of hull {self.hull} fails, it floats free (unannounced)"


@dataclass(frozen=True)
class CurrentChange(Event):
    """The water current becomes ``current`` [E, N] (m/s)."""

    current: tuple[float, float]
    kind: str = field(default="current_change", init=False)

    def apply(self, loop: Mapping[str, Any]) -> None:
        super().apply(loop)
        loop["plant"].current = np.array(self.current, dtype=float).reshape(2)

    def describe(self) -> str:
        return f"{self.label}: current becomes [{self.current[0]:g}, {self.current[1]:g}] m/s"


EVENT_KINDS: dict[str, type[Event]] = {
    "thruster_failure": ThrusterFailure, "sensor_dropout": SensorDropout, "outlier": Outlier,
    "nan_measurement": NanMeasurement, "latch": Latch, "unlatch": Unlatch,
    "current_change": CurrentChange,
}
"""Event classes by ``kind``."""


# ----------------------------------------------------------------------------- parsing
class _Bad(Exception):
    pass


def _isnum(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _isint(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _spec(ok: Callable[[Any], bool], what: str, conv: Callable[[Any], Any]) -> Any:
    def check(v: Any) -> Any:
        if not ok(v):
            raise _Bad(what)
        return conv(v)
    check.what = what  # type: ignore[attr-defined]
    return check


_HULL = _spec(lambda v: _isint(v) and v >= 0, "an integer >= 0 (a hull id)", int)
_KNOWN = _spec(lambda v: isinstance(v, bool), "true or false", bool)
_KEYS: dict[str, dict[str, tuple[bool, Any]]] = {  # kind -> key -> (required, check)
    "thruster_failure": {
        "hull": (True, _HULL),
        "thruster": (True, _spec(lambda v: v in THRUSTERS, "one of " + ", ".join(
            f'"{n}"' for n in THRUSTERS) + " (port, starboard, bow, stern)", str)),
        "known": (False, _KNOWN)},
    "sensor_dropout": {"duration": (True, _spec(lambda v: _isnum(v) and v > 0,
                                                "a finite number > 0 (s)", float))},
    "outlier": {"size": (True, _spec(lambda v: _isnum(v) and v > 0, "a finite number > 0 (m)", float)),
                "direction": (False, _spec(_isnum, "a finite number (rad from east, CCW)", float))},
    "nan_measurement": {},
    "latch": {"cell": (True, _spec(lambda v: isinstance(v, list) and len(v) == 2 and all(
        _isint(c) for c in v), "[i, j], two integers (a free cell edge-adjacent to the platform)",
        lambda v: (int(v[0]), int(v[1])))),
        "known": (False, _KNOWN),
        "fails_after": (False, _spec(lambda v: _isnum(v) and v > 0,
                                     "a finite number > 0 (s after the latch)", float)),
        "hull_id": (False, _spec(lambda v: _isint(v) and v >= 0,
                                 "an integer >= 0 (a hull id not on the platform)", int))},
    "unlatch": {"hull": (True, _HULL), "known": (False, _KNOWN)},
    "current_change": {"current": (True, _spec(lambda v: isinstance(v, list) and len(v) == 2 and all(
        _isnum(c) for c in v), "[E, N], two finite numbers (m/s)", lambda v: (float(v[0]), float(v[1]))))},
}


def _show(v: Any) -> str:
    import json

    return json.dumps(v, default=repr)


def event_from_table(data: Any, index: int = 0, duration: float | None = None) -> Event:
    """One ``[[events]]`` table -> an event; :class:`EventError` names it (``events[i]``)."""
    name = f"events[{index}]"
    kinds = ", ".join(f'"{k}"' for k in EVENT_KINDS)
    if not isinstance(data, Mapping):
        raise EventError(f"{name} must be a table [[events]] with t, kind and the kind's keys "
                         f"(got {_show(data)})")
    kind = data.get("kind")
    where = f"{name} ({kind})" if isinstance(kind, str) and kind in EVENT_KINDS else name
    if "t" not in data:
        raise EventError(f"{where}: missing key t (the event time, s >= 0)")
    t, hi = data["t"], duration
    if not (_isnum(t) and t >= 0 and (hi is None or t <= hi + 1e-9)):
        rng = ">= 0" if hi is None else f"in [0, {hi:g}] (the run's duration)"
        raise EventError(f"{where}: t must be a finite number {rng} (got {_show(t)})")
    if "kind" not in data:
        raise EventError(f"{name} (at t={float(t)}): missing key kind; allowed kinds: {kinds}")
    if not (isinstance(kind, str) and kind in EVENT_KINDS):
        raise EventError(f"{name} (at t={float(t)}): kind must be one of {kinds} (got {_show(kind)})")
    where = f"{name} ({kind} at t={float(t)})"
    spec = _KEYS[kind]
    for k in data:
        if k not in ("t", "kind", *spec):
            raise EventError(f"{where}: unknown key {k}; allowed keys for kind \"{kind}\": "
                             f"{', '.join(('t', 'kind', *spec))}")
    kw = {}
    for k, (required, check) in spec.items():
        if k not in data:
            if required:
                raise EventError(f"{where}: missing key {k} ({check.what})")
            continue
        try:
            kw[k] = check(data[k])
        except _Bad as bad:
            raise EventError(f"{where}: {k} must be {bad.args[0]} (got {_show(data[k])})") from None
    return EVENT_KINDS[kind](float(t), **kw)


def _play(events: Sequence[Event], platform: Platform,
          names: Sequence[str] | None = None) -> tuple[list[Event], list[Platform], list[Platform]]:
    """Play ``events`` in time order (stable, like the runner), adding the
    :class:`FloatFree` of every latch with ``fails_after``. Returns the played events,
    the platform after each of them, and the platform after each given event."""
    import heapq

    order = sorted(range(len(events)), key=lambda i: events[i].t)
    queue = [(events[i].t, 0, n, i, events[i]) for n, i in enumerate(order)]
    heapq.heapify(queue)
    seq = len(queue)
    played: list[Event] = []
    states: list[Platform] = []
    after: list[Platform] = [platform] * len(events)
    while queue:
        _, _, _, i, ev = heapq.heappop(queue)
        name = (names[i] if names is not None else f"events[{i}]") if i >= 0 else None
        try:
            platform = ev.check(platform)
        except EventError as exc:
            if name is None:
                raise EventError(f"{ev.latch}: its latch fails at t={float(ev.t)}: "  # type: ignore[attr-defined]
                                 f"{exc}") from None
            raise EventError(f"{name} ({ev.label}): {exc}") from None
        played.append(ev)
        states.append(platform)
        if i >= 0:
            after[i] = platform
        if isinstance(ev, Latch) and ev.fails_after is not None:
            ff = FloatFree(ev.t + ev.fails_after, platform.hull_ids[-1], latch=f"{name} ({ev.label})")
            heapq.heappush(queue, (ff.t, 1, seq, -1, ff))
            seq += 1
    return played, states, after


def expand_events(events: Sequence[Event], platform: Platform) -> list[Event]:
    """The events in the order the runner applies them, with a :class:`FloatFree` after
    every latch that has ``fails_after``. Raises :class:`EventError` naming the first
    event that cannot happen."""
    return _play(events, platform)[0]


def check_sequence(events: Sequence[Event], platform: Platform,
                   names: Sequence[str] | None = None) -> list[Platform]:
    """Play the events in time order against ``platform`` (as the runner will).

    Returns the platform after each event (in the given order). Raises
    :class:`EventError` naming the first event that cannot happen (a failed latch's
    floating free is named by its latch event).
    """
    return _play(events, platform, names)[2]


def events_from_tables(tables: Any, platform: Platform,
                       duration: float | None = None) -> tuple[Event, ...]:
    """The ``[[events]]`` array of a scenario -> validated events (see the module doc)."""
    if not isinstance(tables, (list, tuple)):
        raise EventError(f"events must be an array of tables [[events]] (got {_show(tables)})")
    events = [event_from_table(d, i, duration) for i, d in enumerate(tables)]
    check_sequence(events, platform)
    return tuple(events)
