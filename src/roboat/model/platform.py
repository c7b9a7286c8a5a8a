"""Latched platforms: cells on the latch grid -> centre of mass, B, truth M_p and D_p.

A platform is a set of identical hulls on a latch grid. Cell ``(i, j)`` puts a hull's
centre at ``(length * i, width * j)`` (0.90 i, 0.45 j for the Roboat) with the same
heading as the platform. The platform's body frame (x forward, y to port) has its
origin at the centre of mass, which for identical hulls is the mean of hull centres.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from functools import cached_property

import numpy as np

from .vessel import ROBOAT_HULL, Hull

__all__ = ["Platform", "PlatformError", "SHAPES", "coriolis_matrix"]

SHAPES: dict[str, tuple[tuple[int, int], ...]] = {
    "single": ((0, 0),),
    "side_by_side": ((0, 0), (0, 1)),
    "back_to_front": ((0, 0), (1, 0)),
    "L3": ((0, 0), (1, 0), (0, 1)),
    "square4": ((0, 0), (1, 0), (0, 1), (1, 1)),
    "line3": ((0, 0), (1, 0), (2, 0)),
}
"""Named shapes: the paper's four configurations plus two common extras."""


class PlatformError(ValueError):
    """An invalid platform description (empty, duplicate, disconnected, bad cells)."""


def coriolis_matrix(M: np.ndarray, nu: np.ndarray) -> np.ndarray:
    """3-DOF Coriolis-centripetal matrix of a symmetric inertia matrix (Fossen's form).

    For a diagonal ``M`` this is eq. (4) of the paper. ``C(nu)`` is skew-symmetric, so
    ``nu' C(nu) nu = 0``.
    """
    a1 = M[0, 0] * nu[0] + M[0, 1] * nu[1] + M[0, 2] * nu[2]
    a2 = M[1, 0] * nu[0] + M[1, 1] * nu[1] + M[1, 2] * nu[2]
    return np.array([[0.0, 0.0, -a2], [0.0, 0.0, a1], [a2, -a1, 0.0]])


def _as_cell(cell: object, index: int) -> tuple[int, int]:
    try:
        items = list(cell)  # type: ignore[call-overload]
    except TypeError:
        raise PlatformError(
            f"cell #{index} {cell!r} is not a pair of integers (i, j)"
        ) from None
    if len(items) != 2:
        raise PlatformError(f"cell #{index} {cell!r} must have exactly two integers (i, j)")
    out = []
    for c in items:
        if isinstance(c, bool) or not isinstance(c, (int, np.integer, float, np.floating)):
            raise PlatformError(f"cell #{index} {cell!r} is not a pair of integers (i, j)")
        if isinstance(c, (float, np.floating)) and (not np.isfinite(c) or c != int(c)):
            raise PlatformError(f"cell #{index} {cell!r} is not on the latch grid (non-integer)")
        out.append(int(c))
    return out[0], out[1]


def _as_ids(ids: Iterable[object] | None, n: int) -> tuple[int, ...]:
    if ids is None:
        return tuple(range(n))
    if isinstance(ids, (str, bytes)):
        raise PlatformError(f"hull_ids must be a list of integers >= 0 (got the string {ids!r})")
    try:
        items = list(ids)  # type: ignore[call-overload]
    except TypeError:
        raise PlatformError(f"hull_ids must be a list of integers >= 0 (got {ids!r})") from None
    out = []
    for v in items:
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 0 <= v < 2**31:
            raise PlatformError(f"hull_ids must be integers in [0, 2^31) (got {v!r} in {items!r})")
        out.append(int(v))
    if len(out) != n:
        raise PlatformError(f"hull_ids must give one id per cell: {n} cells, {len(out)} ids")
    if len(set(out)) != n:
        dup = sorted({v for v in out if out.count(v) > 1})
        raise PlatformError(f"hull_ids must be unique (repeated: {dup})")
    return tuple(out)


def _components(cells: Sequence[tuple[int, int]]) -> list[list[tuple[int, int]]]:
    remaining = set(cells)
    groups = []
    for start in cells:
        if start not in remaining:
            continue
        stack, group = [start], []
        remaining.discard(start)
        while stack:
            i, j = stack.pop()
            group.append((i, j))
            for nb in ((i + 1, j), (i - 1, j), (i, j + 1), (i, j - 1)):
                if nb in remaining:
                    remaining.discard(nb)
                    stack.append(nb)
        groups.append(sorted(group))
    return groups


class Platform:
    """A rigid platform of identical latched hulls.

    Parameters
    ----------
    cells : iterable of (int, int)
        Latch-grid cells, one per hull; the order fixes the column order of ``B``.
    hull : Hull, optional
        Parameters of each hull (default: the identified Roboat hull).
    name : str, optional
        A label for reports.
    hull_ids : iterable of int, optional
        A stable id per hull (same order as ``cells``; integers >= 0, unique). Default
        ``0 .. n-1``. Ids are kept when a hull latches or unlatches, so thruster
        ``h<id>_f<k>`` (:attr:`thruster_names`) is always the same physical thruster while
        its column in ``B`` may move.
    origin : (float, float), optional
        Position (m) of cell (0, 0)'s centre in the frame the platform is described in
        (default (0, 0): the latch grid itself). Only the centre of mass's position in that
        frame depends on it (``B``, the offsets and the truth model do not): two
        descriptions of one rigid body in one frame, e.g. a layout found up to translation
        and placed where a known hull is, differ in :attr:`cm` by the body-frame
        displacement of the centre of mass.

    Raises
    ------
    PlatformError
        If there are no cells, a cell is not a pair of integers, two hulls share a
        cell, the hulls are not edge-connected, or the hull ids are not unique
        integers >= 0, one per cell.
    """

    def __init__(self, cells: Iterable[object], hull: Hull = ROBOAT_HULL, name: str | None = None,
                 hull_ids: Iterable[object] | None = None,
                 origin: "Sequence[float] | np.ndarray" = (0.0, 0.0)):
        if isinstance(cells, (str, bytes)):
            raise PlatformError(f"cells must be a list of (i, j) pairs (got the string {cells!r})")
        if not isinstance(hull, Hull):
            raise PlatformError(f"hull must be a roboat Hull (got {type(hull).__name__} {hull!r:.40})")
        parsed = [_as_cell(c, k) for k, c in enumerate(cells)]
        ids = _as_ids(hull_ids, len(parsed))
        if not parsed:
            raise PlatformError("a platform needs at least one hull (got no cells)")
        seen: dict[tuple[int, int], int] = {}
        dups = []
        for c in parsed:
            if c in seen:
                dups.append(c)
            seen[c] = 1
        if dups:
            raise PlatformError(f"two hulls cannot share a cell: duplicate cells {sorted(set(dups))}")
        groups = _components(parsed)
        if len(groups) > 1:
            desc = "; ".join(str(g) for g in groups)
            raise PlatformError(
                f"hulls must be edge-connected, but the cells form {len(groups)} separate groups: {desc}"
            )
        try:
            org = tuple(float(v) for v in origin)  # type: ignore[union-attr]
        except (TypeError, ValueError):
            org = ()
        if len(org) != 2 or not all(np.isfinite(org)):
            raise PlatformError(f"origin must be two finite numbers (x, y) in metres (got {origin!r})")
        self._cells = tuple(parsed)
        self._ids = ids
        self._origin = (org[0] + 0.0, org[1] + 0.0)
        self.hull = hull
        self.name = name if name is not None else f"cells{list(self._cells)}"

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_shape(cls, name: str, hull: Hull = ROBOAT_HULL) -> "Platform":
        """A named shape: one of :data:`SHAPES` (``single``, ``side_by_side``,
        ``back_to_front``, ``L3``, ``square4``, ``line3``)."""
        if name not in SHAPES:
            raise PlatformError(
                f"unknown shape {name!r}; allowed: {', '.join(SHAPES)} (or give cells)"
            )
        return cls(SHAPES[name], hull=hull, name=name)

    @classmethod
    def from_cells(cls, cells: Iterable[object], hull: Hull = ROBOAT_HULL,
                   name: str | None = None, hull_ids: Iterable[object] | None = None) -> "Platform":
        """Any valid set of latch-grid cells, e.g. ``[(0, 0), (1, 0), (1, 1)]``."""
        return cls(cells, hull=hull, name=name, hull_ids=hull_ids)

    @classmethod
    def from_hull_map(cls, hull_map: "dict[object, object]", hull: Hull = ROBOAT_HULL,
                      name: str | None = None) -> "Platform":
        """A platform from ``{hull id: cell}`` (ids as integers or their decimal strings,
        as in JSON); hulls are ordered by id."""
        if not isinstance(hull_map, dict) or not hull_map:
            raise PlatformError(f"a hull map must be a non-empty {{hull id: [i, j]}} mapping (got {hull_map!r})")
        ids = []
        for k in hull_map:
            if isinstance(k, str) and k.strip().isdigit():
                ids.append(int(k))
            elif isinstance(k, (int, np.integer)) and not isinstance(k, bool):
                ids.append(int(k))
            else:
                raise PlatformError(f"hull ids must be integers >= 0 (got {k!r})")
        order = sorted(range(len(ids)), key=ids.__getitem__)
        cells = list(hull_map.values())
        return cls([cells[k] for k in order], hull=hull, name=name, hull_ids=[ids[k] for k in order])

    def with_hull(self, cell: object, hull_id: int | None = None) -> "Platform":
        """The platform after a hull latches at ``cell`` (free and edge-adjacent); it gets
        ``hull_id`` (default: one more than the largest id so far)."""
        c = _as_cell(cell, len(self._cells))
        if c in self._cells:
            raise PlatformError(f"cannot latch at {c}: the cell is occupied")
        i, j = c
        if not any(nb in self._cells for nb in ((i + 1, j), (i - 1, j), (i, j + 1), (i, j - 1))):
            raise PlatformError(f"cannot latch at {c}: no edge-adjacent hull in {list(self._cells)}")
        new_id = max(self._ids) + 1 if hull_id is None else hull_id
        if new_id in self._ids:
            raise PlatformError(f"cannot latch hull id {new_id}: the platform already has it")
        return Platform(self._cells + (c,), hull=self.hull, hull_ids=self._ids + (new_id,),
                        origin=self._origin)

    def without_hull(self, index: int) -> "Platform":
        """The platform after hull ``index`` (position in ``cells``) unlatches; the other
        hulls keep their ids."""
        if not isinstance(index, (int, np.integer)) or isinstance(index, bool) or not 0 <= index < self.n_hulls:
            raise PlatformError(f"hull index must be an integer in [0, {self.n_hulls - 1}] (got {index!r})")
        if self.n_hulls == 1:
            raise PlatformError("cannot unlatch the only hull of a platform")
        cells = self._cells[:index] + self._cells[index + 1:]
        ids = self._ids[:index] + self._ids[index + 1:]
        return Platform(cells, hull=self.hull, hull_ids=ids, origin=self._origin)

    def without_hull_id(self, hull_id: int) -> "Platform":
        """The platform after the hull with id ``hull_id`` unlatches."""
        return self.without_hull(self.index_of(hull_id))

    def placed(self, origin: "Sequence[float] | np.ndarray") -> "Platform":
        """The same platform described with cell (0, 0)'s centre at ``origin`` (m)."""
        return Platform(self._cells, hull=self.hull, name=self.name, hull_ids=self._ids,
                        origin=origin)

    @property
    def origin(self) -> tuple[float, float]:
        """Position (m) of cell (0, 0)'s centre in the frame of description."""
        return self._origin

    # ------------------------------------------------------------------ geometry
    @property
    def cells(self) -> tuple[tuple[int, int], ...]:
        """Latch-grid cells in the given order."""
        return self._cells

    @property
    def hull_ids(self) -> tuple[int, ...]:
        """Stable hull ids, in the order of :attr:`cells`."""
        return self._ids

    def index_of(self, hull_id: int) -> int:
        """Position of the hull with id ``hull_id`` in :attr:`cells`."""
        try:
            return self._ids.index(int(hull_id))
        except (ValueError, TypeError):
            raise PlatformError(f"no hull with id {hull_id!r} (ids: {list(self._ids)})") from None

    def cell_of(self, hull_id: int) -> tuple[int, int]:
        """The latch-grid cell of the hull with id ``hull_id``."""
        return self._cells[self.index_of(hull_id)]

    def hull_map(self) -> dict[int, tuple[int, int]]:
        """``{hull id: cell}``."""
        return dict(zip(self._ids, self._cells))

    @property
    def thruster_names(self) -> tuple[str, ...]:
        """``h<id>_f<k>`` per column of :attr:`B` (k = 1..4 as in the hull's table)."""
        nt = self.hull.n_thrusters
        return tuple(f"h{i}_f{k + 1}" for i in self._ids for k in range(nt))

    @property
    def n_hulls(self) -> int:
        """Number of hulls."""
        return len(self._cells)

    @property
    def n_thrusters(self) -> int:
        """Number of thrusters (4 per hull)."""
        return self.n_hulls * self.hull.n_thrusters

    @cached_property
    def hull_centres(self) -> np.ndarray:
        """Hull centres in the frame of description (metres), shape (n, 2)."""
        c = np.array(self._cells, dtype=float)
        return c * np.array([self.hull.length, self.hull.width]) + np.array(self._origin)

    @cached_property
    def cm(self) -> np.ndarray:
        """Centre of mass in the frame of description (metres), shape (2,)."""
        return self.hull_centres.mean(axis=0)

    @cached_property
    def hull_offsets(self) -> np.ndarray:
        """Hull centres from the platform CM in the body frame, shape (n, 2) (the same
        for every :attr:`origin`, to the last bit)."""
        c = np.array(self._cells, dtype=float) * np.array([self.hull.length, self.hull.width])
        return c - c.mean(axis=0)

    @cached_property
    def thruster_positions(self) -> np.ndarray:
        """Thruster positions from the CM, body frame, shape (4n, 2), hull by hull."""
        tp = self.hull.thruster_positions
        return (self.hull_offsets[:, None, :] + tp[None, :, :]).reshape(-1, 2)

    @cached_property
    def thruster_directions(self) -> np.ndarray:
        """Unit push directions, body frame, shape (4n, 2), hull by hull."""
        return np.tile(self.hull.thruster_directions, (self.n_hulls, 1))

    @cached_property
    def B(self) -> np.ndarray:
        """Actuator configuration matrix (3, 4n): tau = B f (eq. 7, 15)."""
        p, d = self.thruster_positions, self.thruster_directions
        B = np.vstack([d[:, 0], d[:, 1], p[:, 0] * d[:, 1] - p[:, 1] * d[:, 0]])
        B.setflags(write=False)
        return B

    @property
    def f_max(self) -> np.ndarray:
        """Per-thruster force limit (N), shape (4n,)."""
        return np.full(self.n_thrusters, self.hull.f_max)

    # ------------------------------------------------------------------ truth model
    def _sum_hulls(self, diag: np.ndarray) -> np.ndarray:
        out = np.zeros((3, 3))
        for x, y in self.hull_offsets:
            H = np.array([[1.0, 0.0, -y], [0.0, 1.0, x], [0.0, 0.0, 1.0]])
            out += H.T @ np.diag(diag) @ H
        return out

    @cached_property
    def mass_matrix(self) -> np.ndarray:
        """Truth inertia M_p = sum_k H_k' diag(m11, m22, m33) H_k (3, 3)."""
        M = self._sum_hulls(self.hull.mass)
        M.setflags(write=False)
        return M

    @cached_property
    def damping_matrix(self) -> np.ndarray:
        """Truth linear damping D_p = sum_k H_k' diag(zeta) H_k (3, 3)."""
        D = self._sum_hulls(self.hull.damping)
        D.setflags(write=False)
        return D

    def coriolis(self, nu: np.ndarray) -> np.ndarray:
        """Truth Coriolis-centripetal matrix C_p(nu) of M_p (3, 3)."""
        return coriolis_matrix(self.mass_matrix, np.asarray(nu, dtype=float))

    def outline(self) -> np.ndarray:
        """Hull rectangles' corners from the CM, body frame, shape (n, 4, 2)."""
        hl, hw = self.hull.length / 2, self.hull.width / 2
        corners = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]])
        return self.hull_offsets[:, None, :] + corners[None]

    def __repr__(self) -> str:
        ids = "" if self._ids == tuple(range(self.n_hulls)) else f", hull_ids={list(self._ids)}"
        org = "" if self._origin == (0.0, 0.0) else f", origin={self._origin}"
        return f"Platform(name={self.name!r}, cells={list(self._cells)}{ids}{org})"

    def __eq__(self, other: object) -> bool:
        return (isinstance(other, Platform) and other._cells == self._cells
                and other._ids == self._ids and other.hull is self.hull
                and other._origin == self._origin)

    def __hash__(self) -> int:
        return hash(self._cells)
