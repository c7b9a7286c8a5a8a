"""Continuous estimate of every hull's offset from the centre of mass, and the layouts
near it.

Before any layout is known, fit the yaw equation of :mod:`.yaw` with free offsets:
for a fixed pole ``a`` the sampled response is linear in ``g X_h``, ``g Y_h``, ``g``,
``g kappa``, ``g b`` and the initial yaw rate (an output-error model: the measurement
noise is white, so least squares is its maximum likelihood), and the pole of a platform of
identical hulls lies in a narrow band (``I / d`` is a weighted mean of the hull's
``m11/zeta_u``, ``m22/zeta_v`` and ``m33/zeta_r``), so a short grid of poles covers it.
The constraint ``Σ X_h = Σ Y_h = 0`` (offsets from the centre of mass) is built in.
Only the products ``g X_h`` are sharp (``g`` rests on the intrinsic moments the thrusters
happen to make), so :func:`propose` snaps the offsets to the latch grid over a range of
scales and lets the physical models of :mod:`.bank` pick.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from ...model.platform import Platform, PlatformError
from ...model.vessel import Hull
from .bank import layout_key

__all__ = ["OffsetLS", "propose", "neighbours", "neighbour_cells", "cells_key"]


class OffsetLS:
    """Recursive output-error least squares of the yaw response with free hull offsets.

    Parameters
    ----------
    ids : sequence of int
        Hull ids (the first is the reference whose offset follows from the others).
    hull : Hull
        Hull type (its ``m/zeta`` ratios bound the pole grid).
    dt : float
        Sample time (s).
    n_poles : int
        Poles on the grid.
    """

    def __init__(self, ids: Sequence[int], hull: Hull, dt: float, n_poles: int = 7):
        self.ids = [int(h) for h in ids]
        m = len(self.ids)
        self.p = 2 * (m - 1) + 3  # offsets, g, g kappa, g b
        ratios = np.array([hull.m11 / hull.zeta_u, hull.m22 / hull.zeta_v, hull.m33 / hull.zeta_r])
        T = np.geomspace(0.9 * ratios.min(), 1.1 * ratios.max(), n_poles)
        self.a = np.exp(-dt / T)
        A = self.a.shape[0]
        self.psi = np.zeros((A, self.p))
        self.ak = np.ones(A)  # a^k
        self.S = np.zeros((A, self.p + 1, self.p + 1))
        self.v = np.zeros((A, self.p + 1))
        self.zz = 0.0
        self.K = 0
        self._first = True

    def update(self, q: np.ndarray, w: float, z: float) -> None:
        """One sample: wrenches ``q`` (m, 3) over the ids, Munk regressor ``w``, yaw rate ``z``."""
        if self._first:  # the first sample only fixes r_0's time
            self._first = False
            if math.isfinite(z):
                self._add_row(z)
            return
        d = q[1:] - q[0]
        phi = np.concatenate([d[:, 0], d[:, 1], [q[:, 2].sum(), w, 1.0]])
        self.psi = self.a[:, None] * self.psi + phi[None, :]
        self.ak = self.ak * self.a
        if math.isfinite(z):
            self._add_row(z)

    def _add_row(self, z: float) -> None:
        row = np.concatenate([self.ak[:, None], self.psi], axis=1)  # (A, p+1)
        self.S += row[:, :, None] * row[:, None, :]
        self.v += row * z
        self.zz += z * z
        self.K += 1

    def estimate(self) -> dict[str, object] | None:
        """The best pole's estimate: ``beta_x``, ``beta_y`` (g X_h, g Y_h over the ids,
        summing to 0), ``g`` and its sigma, ``a``, ``sigma`` (residual) and ``cov`` of
        ``[beta_x[1:], beta_y[1:], g]``; None while there are too few samples."""
        m = len(self.ids)
        if self.K < self.p + 6:
            return None
        best = None
        ridge = 1e-9 * np.eye(self.p + 1)
        for i in range(self.a.shape[0]):
            S = self.S[i] + ridge * (1.0 + np.trace(self.S[i]) / (self.p + 1))
            try:
                theta = np.linalg.solve(S, self.v[i])
            except np.linalg.LinAlgError:
                continue
            rss = max(self.zz - float(self.v[i] @ theta), 0.0)
            if best is None or rss < best[0]:
                best = (rss, i, theta, S)
        if best is None:
            return None
        rss, i, theta, S = best
        dof = max(self.K - self.p - 1, 1)
        s2 = rss / dof
        cov = s2 * np.linalg.inv(S)
        bx = theta[1:m]
        by = theta[m:2 * m - 1]
        beta_x = np.concatenate([[-bx.sum()], bx])
        beta_y = np.concatenate([[-by.sum()], by])
        idx = list(range(1, 2 * m - 1)) + [2 * m - 1]
        return {"beta_x": beta_x, "beta_y": beta_y, "g": float(theta[2 * m - 1]),
                "g_std": float(math.sqrt(max(cov[2 * m - 1, 2 * m - 1], 0.0))),
                "a": float(self.a[i]), "sigma": math.sqrt(s2), "cov": cov[np.ix_(idx, idx)],
                "K": self.K}


def _snap(u: np.ndarray, keep: int = 2) -> list[np.ndarray]:
    """Integer patterns ``round(u + t)`` over translations ``t``, the ``keep`` that fit
    ``u`` best (up to a common shift), lowest first."""
    fr = np.mod(0.5 - u, 1.0)
    ts = np.unique(np.concatenate([fr, [0.0]]))
    mids = (ts + np.roll(ts, -1)) / 2
    mids[-1] = (ts[-1] + 1.0) / 2
    seen: dict[tuple, float] = {}
    for t in mids:
        i = np.round(u + t).astype(int)
        i -= i.min()
        key = tuple(i)
        if key in seen:
            continue
        r = i - u
        seen[key] = float(np.sum((r - r.mean()) ** 2))
    order = sorted(seen, key=seen.get)[:keep]
    return [np.array(k) for k in order]


def _layout(ids: Sequence[int], i: np.ndarray, j: np.ndarray, hull: Hull) -> Platform | None:
    try:
        return Platform([(int(a), int(b)) for a, b in zip(i, j)], hull=hull, hull_ids=list(ids))
    except PlatformError:
        return None


Cells = tuple[tuple[int, int], ...]


def _valid(cells: Sequence[tuple[int, int]]) -> bool:
    """Distinct and edge-connected (what :class:`Platform` requires of its cells), checked
    without building one: the searches below look at hundreds of thousands of layouts."""
    occupied = set(cells)
    if len(occupied) != len(cells):
        return False
    stack = [cells[0]]
    seen = {cells[0]}
    while stack:
        i, j = stack.pop()
        for nb in ((i + 1, j), (i - 1, j), (i, j + 1), (i, j - 1)):
            if nb in occupied and nb not in seen:
                seen.add(nb)
                stack.append(nb)
    return len(seen) == len(occupied)


def cells_key(ids: Sequence[int], cells: Sequence[tuple[int, int]]) -> tuple:
    """:func:`~.bank.layout_key` of the layout with these ``ids`` in these ``cells``."""
    i0 = min(c[0] for c in cells)
    j0 = min(c[1] for c in cells)
    return tuple(sorted((h, (c[0] - i0, c[1] - j0)) for h, c in zip(ids, cells)))


def _shear_cells(cells: Cells) -> list[Cells]:
    """Every hull on one side of a grid line moved one cell along it (the errors of a
    continuous fit are correlated: a group of hulls ends up one cell off together)."""
    out = []
    for axis in (0, 1):
        vals = sorted({c[axis] for c in cells})
        for cut in vals[1:]:
            for side in (1, -1):
                group = [k for k, c in enumerate(cells) if (c[axis] >= cut) == (side > 0)]
                for step in (1, -1):
                    moved = list(cells)
                    for k in group:
                        c = list(moved[k])
                        c[1 - axis] += step
                        moved[k] = (c[0], c[1])
                    if _valid(moved):
                        out.append(tuple(moved))
    return out


def neighbour_cells(cells: Sequence[tuple[int, int]]) -> list[Cells]:
    """The cells of the layouts one move away (see :func:`neighbours`), hull order kept."""
    cells = tuple((int(c[0]), int(c[1])) for c in cells)
    out: list[Cells] = _shear_cells(cells)
    occupied = set(cells)
    n = len(cells)
    for k in range(n):
        others = cells[:k] + cells[k + 1:]
        if not others:
            continue
        for i, j in sorted({nb for c in others for nb in ((c[0] + 1, c[1]), (c[0] - 1, c[1]),
                                                         (c[0], c[1] + 1), (c[0], c[1] - 1))}):
            if (i, j) in occupied:
                continue
            moved = list(cells)
            moved[k] = (i, j)
            if _valid(moved):  # the moved layout must be connected (the rest alone need not be)
                out.append(tuple(moved))
    for a in range(n):
        for b in range(a + 1, n):
            sw = list(cells)
            sw[a], sw[b] = sw[b], sw[a]
            out.append(tuple(sw))
    return out


def neighbours(p: Platform) -> list[Platform]:
    """Layouts one move away from ``p``: one hull moved to another free cell next to the
    others, two hulls swapped, or the hulls on one side of a grid line shifted by a cell
    along it."""
    ids = list(p.hull_ids)
    return [Platform(c, hull=p.hull, hull_ids=ids) for c in neighbour_cells(p.cells)]


def propose(est: dict[str, object], ids: Sequence[int], hull: Hull, around: Sequence[Platform] = (),
            n_scales: int = 24, samples: int = 0,
            rng: np.random.Generator | None = None) -> list[Platform]:
    """Valid layouts near the continuous estimate ``est`` (from :meth:`OffsetLS.estimate`)
    over a range of scales, plus the :func:`neighbours` of the layouts in ``around``,
    plus ``samples`` layouts snapped from draws of the estimate's own distribution (so
    the candidates cover what the data still allows, not only its centre)."""
    bx = np.asarray(est["beta_x"], dtype=float)
    by = np.asarray(est["beta_y"], dtype=float)
    n = len(ids)
    out: dict[tuple, Platform] = {}

    def put(p: Platform | None) -> None:
        if p is not None:
            out.setdefault(layout_key(p), p)

    for p in around:
        put(p)
        for q in neighbours(p):
            put(q)
    if n == 1:
        put(Platform([(0, 0)], hull=hull, hull_ids=list(ids)))
        return list(out.values())
    spread_x = float(bx.max() - bx.min())
    spread_y = float(by.max() - by.min())
    # scales at which the spread fits in a connected layout (span <= n - 1 pitches)
    g_lo = max(spread_x / (hull.length * (n - 1)), spread_y / (hull.width * (n - 1)), 1e-12)
    g_hi = max(spread_x / (0.6 * hull.length), spread_y / (0.6 * hull.width), g_lo * 1.01)
    scales = list(np.geomspace(g_lo, g_hi, n_scales))
    g, g_std = float(est["g"]), float(est["g_std"])  # type: ignore[arg-type]
    if g > 0 and g_std < 0.3 * g:
        scales += list(g * np.linspace(0.8, 1.25, 7))
    for s in scales:
        for i in _snap(bx / (s * hull.length)):
            for j in _snap(by / (s * hull.width)):
                put(_layout(ids, i, j, hull))
    if samples and rng is not None:
        cov = np.asarray(est["cov"], dtype=float)
        mean = np.concatenate([bx[1:], by[1:], [g]])
        try:  # half from the estimate's distribution, half from a 3x wider one (its model
            # is rougher than its covariance says)
            draws = np.vstack([
                rng.multivariate_normal(mean, cov, size=samples - samples // 2, method="cholesky"),
                rng.multivariate_normal(mean, 9.0 * cov, size=samples // 2, method="cholesky")])
        except (np.linalg.LinAlgError, ValueError):
            draws = np.zeros((0, mean.size))
        sharp = g > 0 and g_std < 0.3 * g
        for d in draws:
            dx, dy = d[: n - 1], d[n - 1: 2 * n - 2]
            sc = d[-1] if sharp and d[-1] > 0 else float(np.exp(rng.uniform(np.log(g_lo), np.log(g_hi))))
            ux = np.concatenate([[-dx.sum()], dx]) / (sc * hull.length)
            uy = np.concatenate([[-dy.sum()], dy]) / (sc * hull.width)
            put(_layout(ids, _snap(ux, keep=1)[0], _snap(uy, keep=1)[0], hull))
    return list(out.values())
