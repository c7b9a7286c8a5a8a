"""Layouts of a platform: comparing them, the changes one can undergo, random ones.

A *layout* is the assignment of hull ids to latch-grid cells, up to a common translation
(a :class:`~roboat.model.platform.Platform`'s ``hull_map``). Two layouts are

* **the same** (:func:`same_layout`, "correct" when one is the truth) when every hull id
  has the same offset from the centre of mass in both (same cells up to translation);
* **equivalent** (:func:`equivalent`) when every thruster that can push has the same
  column of ``B`` in both: no measurement of the platform's response to its thrusters can
  tell them apart and control is identical.

For the Roboat hull (four thrusters in a "+") the two coincide: a hull's forward
thrusters' moment arms give its offset across the platform (``y``) and its lateral
thrusters' arms its offset along it (``x``), so equal columns mean equal offsets.
Equivalent but different layouts need a hull whose thrusters do not span both arms
(a hull that lost both forward or both lateral thrusters, or a custom :class:`Hull`);
:func:`equivalent` is the general test.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

from ...model.platform import Platform, PlatformError

__all__ = ["same_layout", "equivalent", "classify", "canonical_cells", "latch_candidates",
           "unlatch_candidates", "random_platform", "free_cells"]

_TOL = 1e-9


def _offsets(p: Platform) -> dict[int, np.ndarray]:
    return {hid: p.hull_offsets[k] for k, hid in enumerate(p.hull_ids)}


def same_layout(a: Platform, b: Platform) -> bool:
    """Every hull id at the same offset from the centre of mass (cells equal up to a
    common translation)."""
    if set(a.hull_ids) != set(b.hull_ids):
        return False
    oa, ob = _offsets(a), _offsets(b)
    return all(np.allclose(oa[h], ob[h], atol=_TOL) for h in oa)


def _columns(p: Platform) -> dict[str, np.ndarray]:
    return dict(zip(p.thruster_names, p.B.T))


def equivalent(a: Platform, b: Platform, working: Iterable[str] | None = None) -> bool:
    """The same ``B`` column for every thruster name in ``working`` (default: all).

    Layouts with different hull-id sets are never equivalent.
    """
    if set(a.hull_ids) != set(b.hull_ids):
        return False
    ca, cb = _columns(a), _columns(b)
    names = ca.keys() if working is None else working
    return all(np.allclose(ca[n], cb[n], atol=_TOL) for n in names)


def classify(found: Platform | None, truth: Platform, working: Iterable[str] | None = None) -> str:
    """``"correct"``, ``"equivalent"``, ``"wrong"`` or ``"undecided"`` (``found`` is None)."""
    if found is None:
        return "undecided"
    if same_layout(found, truth):
        return "correct"
    return "equivalent" if equivalent(found, truth, working) else "wrong"


def canonical_cells(p: Platform) -> dict[int, tuple[int, int]]:
    """``{hull id: cell}`` translated so that the smallest i and j are 0."""
    i0 = min(c[0] for c in p.cells)
    j0 = min(c[1] for c in p.cells)
    return {hid: (c[0] - i0, c[1] - j0) for hid, c in zip(p.hull_ids, p.cells)}


def free_cells(p: Platform) -> list[tuple[int, int]]:
    """Free cells edge-adjacent to the platform, sorted."""
    cells = set(p.cells)
    return sorted({nb for i, j in cells for nb in ((i + 1, j), (i - 1, j), (i, j + 1), (i, j - 1))
                   if nb not in cells})


def latch_candidates(p: Platform, hull_ids: Sequence[int], limit: int = 2000) -> list[Platform]:
    """Every platform with the new hulls ``hull_ids`` latched at free cells (each new hull
    adjacent to the platform or to a new hull placed before it), without duplicates;
    at most ``limit`` (:class:`ValueError` beyond)."""
    layouts = [p]
    for hid in hull_ids:
        nxt: dict[tuple, Platform] = {}
        for q in layouts:
            for c in free_cells(q):
                r = q.with_hull(c, hull_id=int(hid))
                nxt.setdefault(tuple(sorted(r.hull_map().items())), r)
                if len(nxt) > limit:
                    raise ValueError(f"more than {limit} layouts for hulls {list(hull_ids)}")
        layouts = list(nxt.values())
    return layouts


def unlatch_candidates(p: Platform, keep: Iterable[int] = ()) -> list[tuple[int, Platform]]:
    """``(hull id, platform without it)`` for every hull that can leave ``p`` keeping it
    connected, except the ids in ``keep`` (the antenna hull)."""
    out = []
    if p.n_hulls < 2:
        return out
    keep = set(keep)
    for hid in p.hull_ids:
        if hid in keep:
            continue
        try:
            out.append((hid, p.without_hull_id(hid)))
        except PlatformError:
            continue
    return out


def random_platform(n: int, rng: np.random.Generator, name: str | None = None) -> Platform:
    """A random connected platform of ``n`` hulls (grown one free adjacent cell at a
    time, uniformly among the free cells), with ids 0..n-1 shuffled over the cells."""
    if n < 1:
        raise ValueError(f"n must be >= 1 (got {n})")
    cells = [(0, 0)]
    while len(cells) < n:
        occupied = set(cells)
        free = sorted({nb for i, j in cells for nb in ((i + 1, j), (i - 1, j), (i, j + 1), (i, j - 1))
                       if nb not in occupied})
        cells.append(free[int(rng.integers(len(free)))])
    ids = [int(v) for v in rng.permutation(n)]
    order = np.argsort(ids)
    return Platform([cells[k] for k in order], hull_ids=[ids[k] for k in order],
                    name=name or f"random{n}")
