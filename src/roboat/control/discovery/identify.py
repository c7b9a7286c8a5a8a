"""The three questions discovery asks of the yaw data, each a small state machine.

* :class:`FromMotion` -- *what is the layout?* (start-up without a report, or a layout
  that stopped fitting): a continuous fit of every hull's offset proposes layouts, a bank
  of physical models (:mod:`.bank`) scores them, a local search around the best keeps the
  truth in the bank, and a layout is reported once it is more likely than every
  candidate by the confidence threshold, explains the data (NIS), and stays so.
* :class:`NewHulls` -- *where did the hulls that just announced themselves latch?*: one
  model per free cell.
* :class:`Watch` -- *is the layout still right?*: a CUSUM of the log-likelihood ratio of
  "hull h left" against "nothing changed" for every hull that can leave, confirmed on the
  data since the change; and a misfit test of the believed layout itself.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ...model.platform import Platform
from .bank import HypothesisBank, layout_key
from .layout import canonical_cells, equivalent, latch_candidates, unlatch_candidates
from .offsets import OffsetLS, cells_key, neighbour_cells, neighbours, propose
from .yaw import YawData, cm_velocity_step, layout_coefficients, yaw_physics

__all__ = ["DiscoveryOptions", "Finding", "FromMotion", "NewHulls", "Watch"]


def _number(name: str, v: object, lo: float, hi: float = math.inf, lo_open: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
            or v < lo or (lo_open and v == lo) or v > hi:
        rng = f"{'>' if lo_open else '>='} {lo:g}" + ("" if hi == math.inf else f" and <= {hi:g}")
        raise ValueError(f"discovery.{name} must be a number {rng} (got {v!r})")
    return float(v)


@dataclass(frozen=True)
class DiscoveryOptions:
    """Settings of configuration discovery (:class:`~roboat.control.discovery.LayoutSupervisor`).

    Attributes
    ----------
    excitation : float
        RMS force (N) per thruster of the excitation while the layout is unknown.
    latch_excitation : float
        Yaw acceleration (rad/s^2, RMS over the likeliest candidates) by which the
        excitation that locates a hull that latched unannounced makes the candidates'
        predictions differ, until it is found.
    watch : float
        Yaw acceleration (rad/s^2, RMS over the hulls that can leave) that the null-space
        probe would leave uncancelled if a hull left, while the layout is believed (0: no
        probe). It moves nothing while the layout is right; without it a hull that leaves
        during steady motion changes nothing measurable (every hull pushes its own drag)
        until the path turns.
    max_force : float
        Largest force (N) any excitation or probe asks of one thruster (on top of what
        the controller asks, within the thruster's limit).
    hold : int
        Samples each excitation value is held.
    confidence : float
        Posterior probability at which a layout is reported, in (0.5, 1).
    persist : int
        Consecutive samples the same layout must stay above ``confidence`` and fit.
    min_time : float
        Seconds of data before a layout is reported from motion.
    hedge : bool
        While a change is being confirmed, let the controller track the expected centre
        of mass (told as the believed layout moved there) rather than the old one. Off by
        default: every such call restarts the controller's parameter learning
        (``LBNMPC.set_platform``), which costs more than the hedge gains (measured).
    yaw_rate_std : float
        Yaw-rate measurement sigma (rad/s) the models assume (the sensor's).
    model_std : float
        Per-sample process sigma on the yaw rate (rad/s): what the yaw model misses.
    gain_rel_std : float
        A layout is reported from motion only once the free fit of the hull offsets
        (:class:`~.offsets.OffsetLS`) knows the platform's yaw gain to this relative sigma:
        until then the data fix the moment arms only up to a common scale, and the models
        compared cannot stand for every layout of another scale (measured: the one wrong
        report in 350 random platforms of 2-8 hulls came at 0.27, every correct one at
        0.005-0.11).
    """

    excitation: float = 15.0
    latch_excitation: float = 0.3
    watch: float = 0.2
    max_force: float = 30.0
    hold: int = 2
    confidence: float = 0.999
    persist: int = 5
    min_time: float = 2.0
    hedge: bool = False
    yaw_rate_std: float = 0.01
    model_std: float = 0.002
    gain_rel_std: float = 0.15
    implied_rel_std: float = 0.1

    def __post_init__(self) -> None:
        for name in ("excitation", "max_force"):
            _number(name, getattr(self, name), 0.0, 35.0)
        for name in ("latch_excitation", "watch"):
            _number(name, getattr(self, name), 0.0, 5.0)
        _number("confidence", self.confidence, 0.5, 1.0 - 1e-12, lo_open=True)
        _number("min_time", self.min_time, 0.0)
        _number("yaw_rate_std", self.yaw_rate_std, 0.0, lo_open=True)
        _number("model_std", self.model_std, 0.0)
        _number("gain_rel_std", self.gain_rel_std, 0.0, lo_open=True)
        _number("implied_rel_std", self.implied_rel_std, 0.0, lo_open=True)
        for name in ("hold", "persist"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"discovery.{name} must be an integer >= 1 (got {v!r})")

    def bank(self, data: YawData, dt: float, **kw: object) -> HypothesisBank:
        """A hypothesis bank with these noise settings."""
        return HypothesisBank(data, dt, yaw_rate_std=self.yaw_rate_std,
                              model_std=self.model_std, **kw)  # type: ignore[arg-type]


@dataclass
class Finding:
    """A layout discovery settled on."""

    kind: str  # "identified", "latched", "unlatched"
    layout: Platform
    confidence: float
    t: float
    since: float  # when the question was first asked (s)
    hull: int | None = None
    alternatives: list[tuple[Platform, float]] = field(default_factory=list)
    """Other candidates with a posterior of at least 1e-3, or equivalent to the layout."""

    def describe(self) -> str:
        hm = {h: list(c) for h, c in sorted(canonical_cells(self.layout).items())}
        what = {"identified": "layout identified", "latched": f"hull {self.hull} latched",
                "unlatched": f"hull {self.hull} left"}.get(self.kind, self.kind)
        return (f"{what} after {self.t - self.since:.1f} s (confidence {self.confidence:.4f}): "
                f"cells {hm}")


def _nis_ok(nis: float, K: float, sigmas: float) -> bool:
    """A mean NIS over ``K`` samples that the right model gives: below 1 + ``sigmas``
    standard deviations of chi^2_K / K, + 0.1 for what the model misses."""
    return K >= 3 and nis < 1.0 + sigmas * math.sqrt(2.0 / K) + 0.1


def _fits(bank: HypothesisBank, i: int, sigmas: float = 2.0) -> bool:
    """The recent NIS of hypothesis ``i`` is what the right model gives (see
    :func:`_nis_ok`). A layout found from motion among many candidates must pass 2
    sigma; a change among the few a platform can undergo, 3.5 (they are the whole
    hypothesis set)."""
    nis, K = bank.recent_nis()
    return _nis_ok(float(nis[i]), float(K[i]), sigmas)


def _alternatives(bank: HypothesisBank, i: int) -> list[tuple[Platform, float]]:
    p = bank.posterior()
    best = bank.layouts[i]
    out = []
    for j in np.argsort(-p):
        if j == i:
            continue
        if p[j] >= 1e-3 or equivalent(bank.layouts[j], best):
            out.append((bank.layouts[j], float(p[j])))
        if len(out) >= 8:
            break
    return out


def _discriminating(bank: HypothesisBank, names: Sequence[str],
                    top: int) -> tuple[np.ndarray, np.ndarray]:
    """Force patterns over ``names`` that tell the likeliest layout of ``bank`` from the
    ``top`` next ones: ``(U, S)``, U's columns the yaw rows' differences weighted by the
    runner-ups' posterior relative to the first of them, S's the same unweighted and
    divided by the pair's mean yaw inertia (forces -> rad/s^2)."""
    if len(bank) < 2:
        return np.zeros((len(names), 0)), np.zeros((len(names), 0))
    p = bank.posterior()
    order = np.argsort(-p)[:top + 1]
    rows = []
    for i in order:
        lay = bank.layouts[i]
        col = dict(zip(lay.thruster_names, lay.B[2]))
        rows.append((np.array([col.get(n, 0.0) for n in names]), float(lay.mass_matrix[2, 2])))
    w = p[order[1:]] / max(float(p[order[1]]), 1e-12)
    U = [wj * (rows[0][0] - r) for wj, (r, _) in zip(w, rows[1:])]
    S = [(rows[0][0] - r) / (0.5 * (rows[0][1] + inertia)) for r, inertia in rows[1:]]
    k = len(U)
    return np.array(U).T.reshape(len(names), k), np.array(S).T.reshape(len(names), k)


class _Persist:
    """Counts consecutive samples with the same acceptable answer."""

    def __init__(self) -> None:
        self.key: tuple | None = None
        self.n = 0

    def __call__(self, key: tuple | None) -> int:
        if key is None:
            self.key, self.n = None, 0
        else:
            self.n = self.n + 1 if key == self.key else 1
            self.key = key
        return self.n


class FromMotion:
    """Identify the layout of the hulls ``ids`` from the yaw data from now on.

    ``may_leave``: some of them may have left (a layout that stopped fitting), so layouts
    without one of them (but with every id in ``keep``) are candidates too.
    """

    def __init__(self, data: YawData, ids: Sequence[int], hull: object, dt: float,
                 options: DiscoveryOptions, t0: float, may_leave: bool = False,
                 keep: Sequence[int] = (), velocity: tuple[float, float] | None = None):
        self.data, self.opt, self.dt, self.t0 = data, options, float(dt), float(t0)
        self.may_leave, self.keep = bool(may_leave), tuple(keep)
        self.ids = sorted(int(h) for h in ids)
        self.hull = hull
        self.k0 = data.n  # the first sample this identification uses
        self.cols = [data.column(h) for h in self.ids]
        self.ls = OffsetLS(self.ids, hull, dt)  # type: ignore[arg-type]
        self.bank = options.bank(data, dt, settle=10)  # (the velocity's start value forgotten)
        self._persist = _Persist()
        self._since_propose = 0
        self._rng = np.random.default_rng(len(self.ids) + int(1000 * t0))
        self._uv: tuple[float, float] | None = velocity  # surge, sway of the CM (layout-free)
        self._checked: set[tuple] = set()  # layouts whose two-move neighbourhood was scored
        self._munk: list[float] = []  # u v of the centre of mass per sample (layout-free)
        if len(self.ids) == 1:
            self.bank.add([Platform([(0, 0)], hull=hull, hull_ids=self.ids)], k_from=self.k0)  # type: ignore[arg-type]

    def directions(self, names: Sequence[str], top: int = 4) -> tuple[np.ndarray, np.ndarray]:
        """``(U, S)`` like :meth:`NewHulls.directions`: force patterns that tell the most
        likely layout from the next ones (empty before there are two)."""
        return _discriminating(self.bank, names, top)

    @property
    def velocity(self) -> tuple[float, float] | None:
        """The centre of mass's surge and sway now (all of :attr:`ids` attached)."""
        return self._uv

    @property
    def best(self) -> tuple[Platform | None, float]:
        """The most likely layout so far and its posterior."""
        if not len(self.bank):
            return None, 0.0
        i, p = self.bank.best()
        return self.bank.layouts[i], p

    def _closure(self, rounds: int = 6, top: int = 3) -> tuple[int, float]:
        """Local search: add the neighbours of the ``top`` likeliest layouts until the
        best one's are all in the bank (the truth is rarely far from the best)."""
        checked: set[tuple] = set()
        for _ in range(rounds):
            post = self.bank.posterior()
            order = [int(i) for i in np.argsort(-post)[:top] if post[i] > 1e-6 or i == np.argmax(post)]
            missing: dict[tuple, Platform] = {}
            for i in order:
                key = layout_key(self.bank.layouts[i])
                if key in checked:
                    continue
                checked.add(key)
                for q in neighbours(self.bank.layouts[i]):
                    if self.bank.index(q) is None:
                        missing.setdefault(layout_key(q), q)
            if not missing:
                break
            self.bank.add(list(missing.values()), k_from=self.k0)
        return self.bank.best()

    def _scale_known(self) -> bool:
        """Whether the excitation so far has shown the scale of the moment arms: the free
        offset fit's yaw gain known to ``gain_rel_std`` (always, for one hull)."""
        if len(self.ids) < 2:
            return True
        est = self.ls.estimate()
        if est is None:
            return False
        g, g_std = float(est["g"]), float(est["g_std"])  # type: ignore[arg-type]
        return g != 0.0 and math.isfinite(g_std) and g_std <= self.opt.gain_rel_std * abs(g)

    def open_loop_fits(self, layout: Platform, sigmas: float = 2.5, skip: int = 10) -> bool:
        """Does ``layout`` simulate the yaw rate from the thrust alone (output error: its
        own yaw dynamics from a fitted start value and constant unmodelled moment), over
        all the data so far but the first ``skip`` samples, to within the sensor noise? The
        filters forgive a wrong layout a little at every sample; this does not."""
        z, w, q = self.data.window(self.k0, self.data.n)
        K = z.shape[0]
        if K < 10:
            return False
        C = layout_coefficients(layout, self.data.ids)
        a, g, kap = yaw_physics(layout, self.dt)
        incl = C[:, 2]  # its own hulls' thrust drives its centre of mass
        fx, fy = -(q[:, :, 1] @ incl), q[:, :, 0] @ incl
        uv = np.zeros(K)
        u, v = float(w[0, 0]), float(w[0, 1])
        nh = np.float64(layout.n_hulls)
        for k in range(1, K):
            rr = float(z[k - 1]) if math.isfinite(z[k - 1]) else 0.0
            u1, v1 = cm_velocity_step(np.float64(u), np.float64(v), np.float64(rr), fx[k], fy[k],
                                      nh, layout.hull, self.dt)  # type: ignore[arg-type]
            uv[k] = 0.5 * (u * v + float(u1) * float(v1))
            u, v = float(u1), float(v1)
        drive = g * (np.einsum("mj,kmj->k", C, q) + kap * uv)
        forced, unit, ak = np.zeros(K), np.zeros(K), np.ones(K)
        for k in range(1, K):
            forced[k] = a * forced[k - 1] + drive[k]
            unit[k] = a * unit[k - 1] + g
            ak[k] = ak[k - 1] * a
        ok = np.isfinite(z)
        ok[:min(skip, K - 10)] = False  # (the start value of the velocity is still being forgotten)
        A = np.vstack([ak, unit]).T[ok]
        y = (z - forced)[ok]
        th, *_ = np.linalg.lstsq(A, y, rcond=None)
        n = int(ok.sum()) - 2
        rss = float(np.sum((y - A @ th) ** 2))
        return n > 0 and rss / n < self.opt.yaw_rate_std ** 2 * (1.0 + sigmas * math.sqrt(2.0 / n))

    def _wider_search(self, i: int, margin: float = 3.0, hops: int = 600,
                      climbs: int = 8) -> bool:
        """Before a layout is reported, look beyond the hill the local search stopped on:
        score (in a scratch bank, on the data so far) every layout two moves from it and
        ``hops`` layouts two to five random moves away, climb from the ``climbs`` best of
        those, put whatever is nearly as likely into the bank, and say whether the layout
        is still the best."""
        best = self.bank.layouts[i]
        key = layout_key(best)
        if key in self._checked:
            return True
        self._checked.add(key)
        ll_best = float(self.bank.ll[i])
        # on cell tuples (hull order of ``best``): a Platform is built only for the layouts
        # scored, once each (building one per visited layout cost seconds at 8 hulls)
        ids = list(best.hull_ids)
        memo: dict[tuple, list] = {}

        def around(c: tuple) -> list:
            if c not in memo:
                memo[c] = neighbour_cells(c)
            return memo[c]

        first = {cells_key(ids, c): c for c in around(tuple(best.cells))}
        pool: dict[tuple, tuple] = dict(first)
        for c in first.values():
            for r in around(c):
                pool.setdefault(cells_key(ids, r), r)
        firsts = list(first.values())
        for _ in range(hops if firsts else 0):  # basin hopping
            c = firsts[int(self._rng.integers(len(firsts)))]
            for _ in range(int(self._rng.integers(1, 5))):
                nb = around(c)
                if not nb:
                    break
                c = nb[int(self._rng.integers(len(nb)))]
            pool.setdefault(cells_key(ids, c), c)
        pool.pop(key, None)
        scratch = self.opt.bank(self.data, self.dt)
        scratch.add([Platform(c, hull=best.hull, hull_ids=ids) for k_, c in pool.items()
                     if not self.bank.has_key(k_)], k_from=self.k0)
        for _ in range(2):  # climb from the best hops
            if not len(scratch):
                break
            top = np.argsort(-scratch.ll)[:climbs]
            more = [r for j in top for r in neighbours(scratch.layouts[j])
                    if scratch.index(r) is None and self.bank.index(r) is None
                    and layout_key(r) != key]
            if not more:
                break
            scratch.add(more, k_from=self.k0)
        good = [q for q, ll in zip(scratch.layouts, scratch.ll) if ll >= ll_best - margin]
        if good:
            self.bank.add(good, k_from=self.k0)
        return self.bank.best()[0] == self.bank.index(best)

    def update(self, t: float) -> Finding | None:
        """Take the newest sample; a :class:`Finding` once the layout is settled."""
        k = self.data.n - 1
        if k < self.k0:
            return None
        z, w, q = self.data.window(k, k + 1)
        qk = q[0][self.cols]
        if self._uv is None:  # start from the controller's estimate (forgotten in a second or two)
            self._uv = (float(w[0, 0]), float(w[0, 1]))
        u0, v0 = self._uv
        r = float(z[0]) if math.isfinite(z[0]) else 0.0
        u1, v1 = cm_velocity_step(np.float64(u0), np.float64(v0), np.float64(r), -qk[:, 1].sum(),
                                  qk[:, 0].sum(), np.float64(len(self.ids)), self.hull, self.dt)  # type: ignore[arg-type]
        self._uv = (float(u1), float(v1))
        self._munk.append(0.5 * (u0 * v0 + u1 * v1))
        self.ls.update(qk, self._munk[-1], float(z[0]))
        self.bank.update()
        self._since_propose += 1
        every = 5 if len(self.bank) and self.bank.best()[1] > 0.9 else 2
        if self._since_propose >= every and len(self.ids) > 1:
            self._since_propose = 0
            est = self.ls.estimate()
            if est is not None:
                top: list[Platform] = []
                if len(self.bank):
                    post = self.bank.posterior()
                    top = [self.bank.layouts[i] for i in np.argsort(-post)[:3]]
                cands = propose(est, self.ids, self.hull, top, samples=64,  # type: ignore[arg-type]
                                rng=self._rng)
                if self.may_leave:  # the echoing hulls need not all be attached
                    cands += [q for p in top for _, q in unlatch_candidates(p, self.keep)]
                self.bank.add(cands, k_from=self.k0)
        if not len(self.bank):
            return None
        i, pb = self._closure()
        ok = pb >= self.opt.confidence and _fits(self.bank, i, 3.0) and t - self.t0 >= self.opt.min_time
        n = self._persist(layout_key(self.bank.layouts[i]) if ok else None)
        if n < self.opt.persist:
            return None
        if not self._scale_known():
            self._persist(None)
            return None
        if not self.open_loop_fits(self.bank.layouts[i]):
            self._persist(None)
            return None
        if not self._wider_search(i):  # a better layout further away: keep looking
            self._persist(None)
            return None
        return Finding("identified", self.bank.layouts[i], pb, t, self.t0,
                       alternatives=_alternatives(self.bank, i))


class NewHulls:
    """Find the cells of hulls ``new_ids`` that latched (unannounced) to ``belief``."""

    def __init__(self, data: YawData, belief: Platform, new_ids: Sequence[int], dt: float,
                 options: DiscoveryOptions, t0: float, state: dict[str, float] | None = None):
        self.data, self.opt, self.t0 = data, options, float(t0)
        self.new_ids = sorted(int(h) for h in new_ids)
        for h in self.new_ids:
            data.column(h)
        self.candidates = latch_candidates(belief, self.new_ids, limit=4000)
        self.bank = options.bank(data, dt, settle=1 if state is not None else 5)
        self.bank.add(self.candidates, k_from=data.n - 1 if data.n else 0, state=state)
        self._persist = _Persist()

    def mean_B(self, names: Sequence[str]) -> np.ndarray:
        """Posterior-mean ``B`` over the thruster ``names`` (zero columns for names that
        no candidate has)."""
        p = self.bank.posterior()
        out = np.zeros((3, len(names)))
        for w, lay in zip(p, self.bank.layouts):
            if w < 1e-4:
                continue
            col = dict(zip(lay.thruster_names, lay.B.T))
            for j, n in enumerate(names):
                c = col.get(n)
                if c is not None:
                    out[:, j] += w * c
        return out / max(float(p[p >= 1e-4].sum()), 1e-12)

    def expected_cm(self) -> np.ndarray:
        """Posterior-mean centre of mass (frame of the believed layout)."""
        p = self.bank.posterior()
        return np.sum(p[:, None] * np.array([lay.cm for lay in self.bank.layouts]), axis=0)

    def directions(self, names: Sequence[str], top: int = 3) -> tuple[np.ndarray, np.ndarray]:
        """``(U, S)`` over the thruster ``names``: force patterns (columns of U) that tell
        the most likely candidate from each of the next ones (their yaw rows'
        differences, weighted by how likely they still are), and ``S`` mapping forces to
        the yaw acceleration (rad/s^2) by which those pairs' predictions differ."""
        return _discriminating(self.bank, names, top)

    def update(self, t: float) -> Finding | None:
        self.bank.update()
        i, pb = self.bank.best()
        ok = pb >= self.opt.confidence and _fits(self.bank, i, 3.5)
        n = self._persist(layout_key(self.bank.layouts[i]) if ok else None)
        if n < 2:
            return None
        hid = self.new_ids[0] if len(self.new_ids) == 1 else None
        return Finding("latched", self.bank.layouts[i], pb, t, self.t0, hull=hid,
                       alternatives=_alternatives(self.bank, i))


class Watch:
    """Check a believed layout: has a hull left, does the layout still fit?

    A departure is a change at an unknown time: for every start in the last
    ``window`` seconds, every "hull h left" model and the believed one are filtered from
    the believed layout's own filter state at that start (so the unmodelled moment is
    known there and cannot soak up the change), and the generalised likelihood ratio of
    the best start decides (Willsky and Jones' GLR test).

    Parameters
    ----------
    keep : sequence of int
        Hull ids that cannot leave unnoticed by other means (the antenna hull: its
        position fix would follow it).
    """

    def __init__(self, data: YawData, belief: Platform, keep: Sequence[int], dt: float,
                 options: DiscoveryOptions, t0: float, misfit_window: float = 6.0,
                 window: float = 3.0, k_from: int | None = None,
                 velocity: tuple[float, float] | None = None):
        self.data, self.opt, self.dt, self.t0 = data, options, float(dt), float(t0)
        self.belief = belief
        self.leaving = unlatch_candidates(belief, keep)
        self.bank = options.bank(data, dt, forget=misfit_window, settle=1)
        # the first sample whose yaw rate starts the filter (the next sample for a told
        # change: the one being taken holds the thrust of the old platform)
        self._k_from = max(data.n - 1, 0) if k_from is None else int(k_from)
        self.window = max(3, int(round(window / dt)))
        self.score = np.zeros(len(self.leaving))  # GLR of each departure
        self._misfit = 0
        self.lam = self.bank.lam
        self._states: dict[int, dict[str, float]] = {}  # the believed layout's filter by sample
        self._k_first = self._k_from + 1  # the first sample this watch filters
        self._velocity = velocity  # the centre of mass's surge and sway at the start, if known
        self._glr: HypothesisBank | None = None  # the GLR's filters, one set per start
        self._dir_cache: tuple[tuple[str, ...], tuple[np.ndarray, np.ndarray]] | None = None
        self._persist = _Persist()

    def directions(self, names: Sequence[str], top: int = 4) -> tuple[np.ndarray, np.ndarray]:
        """``(U, S)`` over the thruster ``names``: null-space force patterns (columns of
        U) that make the departure of any hull most visible, and ``S`` (one column per
        hull that can leave) mapping forces to the yaw acceleration (rad/s^2) hull h's
        share would leave uncancelled on the hulls that stay: ``a_h / I_{-h}`` with
        ``a_h · f`` its moment about their centre of mass. U are the leading singular
        vectors of S's null-space part."""
        if not self.leaving:
            return np.zeros((len(names), 0)), np.zeros((len(names), 0))
        key = tuple(names)
        if self._dir_cache is not None and self._dir_cache[0] == key:
            return self._dir_cache[1]
        pos = {n: i for i, n in enumerate(names)}
        hull = self.belief.hull
        arm_p, dirs = hull.thruster_positions, hull.thruster_directions
        S = np.zeros((len(names), len(self.leaving)))
        for j, (hid, rest) in enumerate(self.leaving):
            k = self.belief.index_of(hid)
            centre = self.belief.hull_centres[k] - rest.cm
            inertia = float(rest.mass_matrix[2, 2])
            for t in range(hull.n_thrusters):
                i = pos.get(f"h{hid}_f{t + 1}")
                if i is not None:
                    px, py = centre + arm_p[t]
                    S[i, j] = (px * dirs[t, 1] - py * dirs[t, 0]) / inertia
        col = dict(zip(self.belief.thruster_names, self.belief.B.T))
        B = np.array([col.get(n, np.zeros(3)) for n in names]).T
        Q, _ = np.linalg.qr(B.T)  # range of B' (full rank 3 on a real platform)
        Sn = S - Q @ (Q.T @ S)  # each column's null-space part
        U, sv, _ = np.linalg.svd(Sn, full_matrices=False)
        k = int(min(top, int(np.sum(sv > 1e-9 * max(sv.max(), 1e-12)))))
        self._dir_cache = (key, (U[:, :k], S))
        return U[:, :k], S

    def state(self) -> dict[str, float] | None:
        """The believed layout's filter state (to start the next question from)."""
        return self.bank.state(0) if len(self.bank) else None

    def expected_cm(self, prior: float = 0.01) -> np.ndarray:
        """Centre of mass expected from the departures' GLRs (each with prior odds
        ``prior`` against no change), in the believed layout's frame."""
        cm = np.array(self.belief.cm)
        if not self.leaving:
            return cm
        odds = prior * np.exp(np.minimum(self.score, 50.0))
        p = odds / (1.0 + odds.sum())
        return cm + np.sum(p[:, None] * (np.array([q.cm for _, q in self.leaving]) - cm), axis=0)

    def update(self, t: float) -> Finding | str | None:
        """A :class:`Finding` for a hull that left, ``"misfit"`` if the layout explains
        the data no more and no departure does, else None."""
        k = self.data.n - 1
        if not len(self.bank):
            if k < self._k_from:
                return None
            self.bank.add([self.belief], k_from=self._k_from, velocity=self._velocity)
        self.bank.update()
        self._states[k] = self.bank.state(0)
        self._states.pop(k - self.window - 2, None)
        if self.leaving:
            found = self._departure(t, k)
            if found is not None:
                return found
        # misfit: the believed layout's recent innovations are too large
        K = 1.0 / max(1.0 - self.lam, 1e-9)
        nis = float(self.bank.mean_nis()[0]) if self.bank.cnt[0] >= 0.5 * K else 1.0
        bad = nis > 1.0 + 4.0 * math.sqrt(2.0 / K) + 0.3
        self._misfit = self._misfit + 1 if bad else 0
        if self._misfit >= 3 * self.opt.persist:
            return "misfit"
        return None

    def _departure(self, t: float, k: int) -> Finding | None:
        """One sample of the GLR: the "left" and "stayed" models started from the
        believed layout's state at each of the last ``window`` samples run side by side
        in one bank (a new start each sample, the oldest dropped)."""
        layouts = [self.belief] + [p for _, p in self.leaving]
        L = len(layouts)
        glr = self._glr
        if glr is None:
            glr = self._glr = self.opt.bank(self.data, self.dt, forget=math.inf, settle=1)
        glr.update()
        if len(glr) and glr.start.min() < k - self.window:
            glr.keep(np.flatnonzero(glr.start >= k - self.window))
        glr.add(layouts, k_from=k, state=self._states[k], dedupe=False)
        S = len(glr) // L
        if S < 2:
            return None
        ll = glr.ll.reshape(S, L)
        cnt = glr.cnt.reshape(S, L)
        nis = glr.nis.reshape(S, L)
        starts = glr.start.reshape(S, L)[:, 0].astype(int)
        use = starts <= k - 3  # at least three samples since that start
        if not use.any():
            return None
        ll, cnt, nis, starts = ll[use], cnt[use], nis[use], starts[use]
        llr = ll[:, 1:] - ll[:, :1]  # (starts, departures)
        best = np.argmax(llr, axis=0)
        self.score = llr[best, np.arange(llr.shape[1])]
        j = int(np.argmax(self.score))
        if self.score[j] < math.log(self.opt.confidence / (1.0 - self.opt.confidence)):
            self._persist(None)
            return None
        row = int(best[j])
        post = np.exp(ll[row] - ll[row].max())
        post /= post.sum()
        K = float(cnt[row, j + 1])
        logit = math.log(self.opt.confidence / (1.0 - self.opt.confidence))
        mean_nis = float(nis[row, j + 1]) / max(K, 1.0)
        # a few samples of unlucky noise may spoil the fit of the right model: forgiven
        # when the evidence against every other model is overwhelming
        fits = _nis_ok(mean_nis, K, 3.5) or (self.score[j] >= 3 * logit and _nis_ok(mean_nis, K, 7.0))
        if post[j + 1] < self.opt.confidence or not fits:
            self._persist(None)
            return None
        if self._persist((j,)) < 2:  # the same departure on two samples running
            return None
        hid, lay = self.leaving[j]
        s0 = int(starts[row])
        since = float(self.data.t[s0 - self.data.k0]) if s0 >= self.data.k0 else self.t0
        alts = [(layouts[i], float(post[i])) for i in np.argsort(-post)
                if i != j + 1 and (post[i] >= 1e-3 or equivalent(layouts[i], lay))][:8]
        return Finding("unlatched", lay, float(post[j + 1]), t, since, hull=hid, alternatives=alts)
