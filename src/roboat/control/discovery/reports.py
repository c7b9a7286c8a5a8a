"""Discovery from latch reports: what each hull's latches sense -> the platform.

Each hull knows which of its four sides is latched and to which hull id (what a latching
mechanism senses): ``{"bow": 1, "port": 4}`` (sides ``bow`` = +x, ``stern`` = -x, ``port``
= +y, ``starboard`` = -y of the hull; a side not named is free). :class:`LatchReports`
builds the platform from such reports in any order and from any subset: the platform is
the hulls connected to the anchor hull through reported latches, and it grows as reports
arrive. A report that contradicts the others (a latch that only one side of it reports
while the other hull says that side is free or latched to someone else, a loop of
latches that does not close, two hulls on one cell) is rejected with a
:class:`LatchReportError` naming the hulls, and the reports before it are kept.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from ...model.platform import Platform, PlatformError
from ...model.vessel import ROBOAT_HULL, Hull

__all__ = ["SIDES", "LatchReportError", "LatchReports", "latch_reports", "platform_from_reports"]

SIDES: dict[str, tuple[int, int]] = {"bow": (1, 0), "stern": (-1, 0), "port": (0, 1),
                                     "starboard": (0, -1)}
"""Cell step from a hull to the hull latched on each of its sides."""

_OPPOSITE = {"bow": "stern", "stern": "bow", "port": "starboard", "starboard": "port"}


class LatchReportError(PlatformError):
    """Latch reports that cannot all be true; the message names the hulls."""


def latch_reports(platform: Platform) -> dict[int, dict[str, int]]:
    """What every hull of ``platform`` senses: ``{hull id: {side: neighbour id}}``
    (every pair of edge-adjacent hulls is latched)."""
    at = {c: hid for hid, c in platform.hull_map().items()}
    out: dict[int, dict[str, int]] = {}
    for hid, (i, j) in platform.hull_map().items():
        out[hid] = {side: at[(i + di, j + dj)] for side, (di, dj) in SIDES.items()
                    if (i + di, j + dj) in at}
    return out


def _as_id(v: Any, what: str) -> int:
    if isinstance(v, str) and v.strip().isdigit():
        return int(v)
    if isinstance(v, bool) or not isinstance(v, int) or v < 0:
        raise LatchReportError(f"{what} must be a hull id (an integer >= 0) (got {v!r})")
    return int(v)


def _parse(hull_id: Any, sides: Any) -> tuple[int, dict[str, int]]:
    hid = _as_id(hull_id, "a report's hull")
    if not isinstance(sides, Mapping):
        raise LatchReportError(f"the report of hull {hid} must map sides ({', '.join(SIDES)}) "
                               f"to hull ids (got {sides!r})")
    out: dict[str, int] = {}
    for side, other in sides.items():
        if side not in SIDES:
            raise LatchReportError(f"the report of hull {hid}: unknown side {side!r}; "
                                   f"sides are {', '.join(SIDES)}")
        if other is None:
            continue
        oid = _as_id(other, f"the report of hull {hid}: {side}")
        if oid == hid:
            raise LatchReportError(f"the report of hull {hid} says its {side} is latched to itself")
        if oid in out.values():
            first = next(s for s, v in out.items() if v == oid)
            raise LatchReportError(f"the report of hull {hid} says both its {first} and its "
                                   f"{side} are latched to hull {oid} (two hulls touch on one side)")
        out[side] = oid
    return hid, out


class LatchReports:
    """The platform that a set of latch reports describes, grown as reports arrive.

    Parameters
    ----------
    anchor : int, optional
        Hull id the platform is built around (the hull the controller sits on). Default:
        the first hull that reports.
    hull : Hull
        The hull type (for the platform's geometry).
    """

    def __init__(self, anchor: int | None = None, hull: Hull = ROBOAT_HULL):
        self.anchor = None if anchor is None else _as_id(anchor, "anchor")
        self.hull = hull
        self._reports: dict[int, dict[str, int]] = {}

    @property
    def reports(self) -> dict[int, dict[str, int]]:
        """The accepted reports ``{hull id: {side: neighbour id}}``."""
        return {h: dict(r) for h, r in self._reports.items()}

    def add(self, hull_id: int, sides: Mapping[str, int | None]) -> Platform:
        """Accept hull ``hull_id``'s report (replacing its previous one) and return the
        platform now known. Raises :class:`LatchReportError` (and keeps the reports as
        they were) if the report contradicts the others."""
        hid, rep = _parse(hull_id, sides)
        old = self._reports.get(hid)
        self._reports[hid] = rep
        try:
            return self.platform()
        except LatchReportError:
            if old is None:
                del self._reports[hid]
            else:
                self._reports[hid] = old
            raise

    def update(self, reports: Mapping[Any, Mapping[str, int | None]]) -> Platform:
        """Add several reports (in the mapping's order); returns the platform."""
        p = None
        for hid, sides in reports.items():
            p = self.add(hid, sides)
        if p is None:
            raise LatchReportError("no latch reports given")
        return p

    def _edges(self) -> dict[tuple[int, int], tuple[tuple[int, int], int]]:
        """``{(a, b): (step from a to b, who reported it)}``, checked for reciprocity."""
        edges: dict[tuple[int, int], tuple[tuple[int, int], int]] = {}
        for a, rep in self._reports.items():
            for side, b in rep.items():
                step = SIDES[side]
                back = self._reports.get(b)
                if back is not None:
                    other = back.get(_OPPOSITE[side])
                    if other != a:
                        says = "free" if other is None else f"latched to hull {other}"
                        raise LatchReportError(
                            f"inconsistent latch reports: hull {a} says its {side} is latched to "
                            f"hull {b}, but hull {b} says its {_OPPOSITE[side]} is {says}")
                edges[(a, b)] = (step, a)
                edges[(b, a)] = ((-step[0], -step[1]), a)
        return edges

    def platform(self) -> Platform:
        """The hulls connected to the anchor through reported latches, as a platform
        (the anchor at cell (0, 0), hulls ordered by id)."""
        if not self._reports:
            raise LatchReportError("no latch reports yet")
        edges = self._edges()
        anchor = self.anchor if self.anchor is not None else next(iter(self._reports))
        nbrs: dict[int, list[int]] = {}
        for a, b in edges:
            nbrs.setdefault(a, []).append(b)
        cell = {anchor: (0, 0)}
        via = {anchor: anchor}
        stack = [anchor]
        while stack:
            a = stack.pop()
            for b in sorted(nbrs.get(a, ())):
                step, _ = edges[(a, b)]
                c = (cell[a][0] + step[0], cell[a][1] + step[1])
                if b in cell:
                    if cell[b] != c:
                        raise LatchReportError(
                            f"inconsistent latch reports: the latches from hull {via[b]} and from "
                            f"hull {a} put hull {b} at two cells ({list(cell[b])} and {list(c)} "
                            f"from hull {anchor}): the loop of latches does not close")
                    continue
                cell[b] = c
                via[b] = a
                stack.append(b)
        at: dict[tuple[int, int], int] = {}
        for h in sorted(cell):
            if cell[h] in at:
                raise LatchReportError(
                    f"inconsistent latch reports: hulls {at[cell[h]]} and {h} would both be at "
                    f"cell {list(cell[h])} (from hull {anchor})")
            at[cell[h]] = h
        ids = sorted(cell)
        return Platform.from_cells([cell[h] for h in ids], hull=self.hull, hull_ids=ids,
                                   name="from latch reports")

    @property
    def unconnected(self) -> tuple[int, ...]:
        """Hull ids that reported or were named but are not (yet) connected to the anchor."""
        try:
            known = set(self.platform().hull_ids)
        except LatchReportError:
            known = set()
        heard = set(self._reports) | {b for r in self._reports.values() for b in r.values()}
        return tuple(sorted(heard - known))


def platform_from_reports(reports: Mapping[Any, Mapping[str, int | None]],
                          anchor: int | None = None, hull: Hull = ROBOAT_HULL) -> Platform:
    """The platform of a set of latch reports ``{hull id: {side: neighbour id}}`` (see
    :class:`LatchReports`)."""
    return LatchReports(anchor=anchor, hull=hull).update(reports)
