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
from .layout import equivalent, latch_candidates, unlatch_candidates
from .offsets import OffsetLS, neighbours, propose
from .yaw import YawData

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
        Peak force (N) per thruster of the excitation that tells apart the cells where a
        hull that latched unannounced may be, until it is found.
    watch : float
        RMS force (N) per thruster of the null-space probe while the layout is believed
        (0: off). It moves nothing while the layout is right; without it a hull that
        leaves during steady motion changes nothing measurable (every hull pushes its
        own drag) until the path turns.
    hold : int
        Samples each excitation value is held.
    confidence : float
        Posterior probability at which a layout is reported, in (0.5, 1).
    persist : int
        Consecutive samples the same layout must stay above ``confidence`` and fit.
    min_time : float
        Seconds of data before a layout is reported from motion.
    yaw_rate_std : float
        Yaw-rate measurement sigma (rad/s) the models assume (the sensor's).
    model_std : float
        Per-sample process sigma on the yaw rate (rad/s): what the yaw model misses.
    """

    excitation: float = 15.0
    latch_excitation: float = 20.0
    watch: float = 6.0
    hold: int = 2
    confidence: float = 0.999
    persist: int = 5
    min_time: float = 2.0
    yaw_rate_std: float = 0.01
    model_std: float = 0.002

    def __post_init__(self) -> None:
        for name in ("excitation", "latch_excitation", "watch"):
            _number(name, getattr(self, name), 0.0, 35.0)
        _number("confidence", self.confidence, 0.5, 1.0 - 1e-12, lo_open=True)
        _number("min_time", self.min_time, 0.0)
        _number("yaw_rate_std", self.yaw_rate_std, 0.0, lo_open=True)
        _number("model_std", self.model_std, 0.0)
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
        hm = {h: list(c) for h, c in sorted(self.layout.hull_map().items())}
        what = {"identified": "layout identified", "latched": f"hull {self.hull} latched",
                "unlatched": f"hull {self.hull} left"}.get(self.kind, self.kind)
        return (f"{what} after {self.t - self.since:.1f} s (confidence {self.confidence:.4f}): "
                f"cells {hm}")


def _fits(bank: HypothesisBank, i: int) -> bool:
    """The NIS of hypothesis ``i`` is what the right model gives (2 sigma of chi^2 + 0.1)."""
    K = float(bank.cnt[i])
    if K < 3:
        return False
    return float(bank.mean_nis()[i]) < 1.0 + 2.0 * math.sqrt(2.0 / K) + 0.1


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
                 keep: Sequence[int] = ()):
        self.data, self.opt, self.dt, self.t0 = data, options, float(dt), float(t0)
        self.may_leave, self.keep = bool(may_leave), tuple(keep)
        self.ids = sorted(int(h) for h in ids)
        self.hull = hull
        self.k0 = data.n  # the first sample this identification uses
        self.cols = [data.column(h) for h in self.ids]
        self.ls = OffsetLS(self.ids, hull, dt)  # type: ignore[arg-type]
        self.bank = options.bank(data, dt)
        self._persist = _Persist()
        self._since_propose = 0
        if len(self.ids) == 1:
            self.bank.add([Platform([(0, 0)], hull=hull, hull_ids=self.ids)], k_from=self.k0)  # type: ignore[arg-type]

    @property
    def best(self) -> tuple[Platform | None, float]:
        """The most likely layout so far and its posterior."""
        if not len(self.bank):
            return None, 0.0
        i, p = self.bank.best()
        return self.bank.layouts[i], p

    def _closure(self, rounds: int = 6) -> tuple[int, float]:
        for _ in range(rounds):
            i, pb = self.bank.best()
            missing = [q for q in neighbours(self.bank.layouts[i]) if self.bank.index(q) is None]
            if not missing:
                break
            self.bank.add(missing, k_from=self.k0)
        return self.bank.best()

    def update(self, t: float) -> Finding | None:
        """Take the newest sample; a :class:`Finding` once the layout is settled."""
        k = self.data.n - 1
        if k < self.k0:
            return None
        z, w, q = self.data.window(k, k + 1)
        self.ls.update(q[0][self.cols], float(w[0]), float(z[0]))
        self.bank.update()
        self._since_propose += 1
        if self._since_propose >= 5 and len(self.ids) > 1:
            self._since_propose = 0
            est = self.ls.estimate()
            if est is not None:
                top: list[Platform] = []
                if len(self.bank):
                    post = self.bank.posterior()
                    top = [self.bank.layouts[i] for i in np.argsort(-post)[:3]]
                cands = propose(est, self.ids, self.hull, top)  # type: ignore[arg-type]
                if self.may_leave:  # the echoing hulls need not all be attached
                    cands += [q for p in top for _, q in unlatch_candidates(p, self.keep)]
                self.bank.add(cands, k_from=self.k0)
        if not len(self.bank):
            return None
        i, pb = self._closure()
        ok = pb >= self.opt.confidence and _fits(self.bank, i) and t - self.t0 >= self.opt.min_time
        n = self._persist(layout_key(self.bank.layouts[i]) if ok else None)
        if n < self.opt.persist:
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

    def directions(self, names: Sequence[str], top: int = 3) -> np.ndarray:
        """Force patterns (columns, over ``names``) that best tell the most likely
        candidates apart: their yaw rows' differences from the posterior mean."""
        p = self.bank.posterior()
        mean = self.mean_B(names)[2]
        out = []
        for i in np.argsort(-p)[:top]:
            col = dict(zip(self.bank.layouts[i].thruster_names, self.bank.layouts[i].B[2]))
            out.append(np.array([col.get(n, 0.0) for n in names]) - mean)
        return np.array(out).T.reshape(len(names), len(out))

    def update(self, t: float) -> Finding | None:
        self.bank.update()
        i, pb = self.bank.best()
        ok = pb >= self.opt.confidence and _fits(self.bank, i)
        n = self._persist(layout_key(self.bank.layouts[i]) if ok else None)
        if n < 2:
            return None
        hid = self.new_ids[0] if len(self.new_ids) == 1 else None
        return Finding("latched", self.bank.layouts[i], pb, t, self.t0, hull=hid,
                       alternatives=_alternatives(self.bank, i))


class Watch:
    """Check a believed layout: has a hull left (CUSUM per hull), does it still fit?

    Parameters
    ----------
    keep : sequence of int
        Hull ids that cannot leave unnoticed by other means (the antenna hull: its
        position fix would follow it).
    """

    def __init__(self, data: YawData, belief: Platform, keep: Sequence[int], dt: float,
                 options: DiscoveryOptions, t0: float, misfit_window: float = 6.0):
        self.data, self.opt, self.dt, self.t0 = data, options, float(dt), float(t0)
        self.belief = belief
        self.leaving = unlatch_candidates(belief, keep)
        self.bank = options.bank(data, dt, forget=misfit_window)
        self.bank.add([belief] + [p for _, p in self.leaving], k_from=data.n - 1 if data.n else 0)
        self.cusum = np.zeros(len(self.leaving))
        self.reset_k = np.full(len(self.leaving), data.n - 1 if data.n else 0)
        self._ll_prev = self.bank.ll.copy()
        self._misfit = 0
        self._persist = _Persist()
        self.lam = self.bank.lam

    def directions(self, names: Sequence[str], top: int = 4) -> np.ndarray:
        """Null-space force patterns (columns over ``names``) that make the departure of
        any hull most visible: the leading eigenvectors of ``Σ_h a_h a_h'`` on the null
        space of ``B``, where ``a_h · f`` is the yaw moment hull h's share of ``f`` would
        stop cancelling about the centre of mass of the hulls that stay."""
        if not self.leaving:
            return np.zeros((len(names), 0))
        pos = {n: i for i, n in enumerate(names)}
        hull = self.belief.hull
        arm_p, dirs = hull.thruster_positions, hull.thruster_directions
        A = np.zeros((len(names), len(self.leaving)))
        for j, (hid, rest) in enumerate(self.leaving):
            k = self.belief.index_of(hid)
            centre = self.belief.hull_centres[k] - rest.cm
            for t in range(hull.n_thrusters):
                i = pos.get(f"h{hid}_f{t + 1}")
                if i is not None:
                    px, py = centre + arm_p[t]
                    A[i, j] = px * dirs[t, 1] - py * dirs[t, 0]
        col = dict(zip(self.belief.thruster_names, self.belief.B.T))
        B = np.array([col.get(n, np.zeros(3)) for n in names]).T
        Q, _ = np.linalg.qr(B.T)  # range of B' (full rank 3 on a real platform)
        An = A - Q @ (Q.T @ A)  # each column's null-space part
        U, sv, _ = np.linalg.svd(An, full_matrices=False)
        k = int(min(top, int(np.sum(sv > 1e-9 * max(sv.max(), 1e-12)))))
        return U[:, :k]

    def state(self) -> dict[str, float]:
        """The believed layout's filter state (to start the next question from)."""
        return self.bank.state(0)

    def update(self, t: float) -> Finding | str | None:
        """A :class:`Finding` for a hull that left, ``"misfit"`` if the layout explains
        the data no more and no departure does, else None."""
        self.bank.update()
        ll = self.bank.ll
        inc = ll - self.lam * self._ll_prev  # this sample's log-likelihood per hypothesis
        self._ll_prev = ll.copy()
        k = self.data.n - 1
        if self.leaving:
            step = inc[1:] - inc[0]
            self.cusum += step
            low = self.cusum <= 0.0
            self.cusum[low] = 0.0
            self.reset_k[low] = k
            j = int(np.argmax(self.cusum))
            logit = math.log(self.opt.confidence / (1.0 - self.opt.confidence))
            if self.cusum[j] >= logit:
                found = self._confirm(t, j)
                if found is not None:
                    return found
            else:
                self._persist(None)
        # misfit: the believed layout's recent innovations are too large
        K = 1.0 / max(1.0 - self.lam, 1e-9)
        nis = float(self.bank.mean_nis()[0]) if self.bank.cnt[0] >= 0.5 * K else 1.0
        bad = nis > 1.0 + 4.0 * math.sqrt(2.0 / K) + 0.3
        self._misfit = self._misfit + 1 if bad else 0
        if self._misfit >= 3 * self.opt.persist:
            return "misfit"
        return None

    def _confirm(self, t: float, j: int) -> Finding | None:
        """Re-score every hypothesis on the data since the change: the CUSUM of hull
        ``j`` left zero at most a sample or two before it (the sample the hull left in
        is still the old platform's), so the first start that passes is taken."""
        k_now = self.data.n - 1
        for k_from in range(int(self.reset_k[j]), min(int(self.reset_k[j]) + 3, k_now - 3) + 1):
            bank = self.opt.bank(self.data, self.dt, settle=1)
            bank.add([self.belief] + [p for _, p in self.leaving], k_from=k_from)
            i, pb = bank.best()
            if i == j + 1 and pb >= self.opt.confidence and _fits(bank, i):
                hid, lay = self.leaving[j]
                since = float(self.data.t[k_from - self.data.k0]) if k_from >= self.data.k0 else self.t0
                return Finding("unlatched", lay, pb, t, since, hull=hid,
                               alternatives=_alternatives(bank, i))
        return None
