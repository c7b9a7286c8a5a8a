"""A bank of yaw Kalman filters, one per candidate layout: which layout explains the data.

Every hypothesis is a :class:`~roboat.model.platform.Platform` (its hull ids, cells, and
through them the moment arms, yaw inertia and damping of :mod:`.yaw`). Each runs a Kalman
filter on ``[r, b]`` (yaw rate and an unmodelled moment that drifts as a random walk)
driven by the thrust echo, and scores the yaw-rate measurements by their innovations'
log-likelihood. The posterior over the bank (equal priors) is the confidence; the
normalised innovation squared (NIS, mean 1 for the right model) says whether the best
hypothesis explains the data at all or only better than the others.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from ...model.platform import Platform
from .yaw import YawData, cm_velocity_step, layout_coefficients, munk_velocity, yaw_physics

__all__ = ["HypothesisBank", "layout_key"]

_LOG2PI = math.log(2.0 * math.pi)
_FILTER = ("r", "b", "P00", "P01", "P11", "u", "v")  # a filter's state
_ALL = ("a", "g", "kappa", "nh", *_FILTER, "ll", "nis", "cnt", "nisw", "cntw", "start")


def layout_key(p: Platform) -> tuple:
    """A hashable key of a layout up to translation (hull id -> cell minus the minimum)."""
    i0 = min(c[0] for c in p.cells)
    j0 = min(c[1] for c in p.cells)
    return tuple(sorted((h, (c[0] - i0, c[1] - j0)) for h, c in zip(p.hull_ids, p.cells)))


class HypothesisBank:
    """Kalman filters of the yaw rate under candidate layouts, run on one :class:`YawData`.

    Parameters
    ----------
    data : YawData
        The shared history.
    dt : float
        Sample time (s).
    yaw_rate_std : float
        Measurement sigma of the yaw rate (rad/s).
    model_std : float
        Per-sample process sigma on the yaw rate (rad/s): what the model misses.
    bias_std : float
        Per-sample random-walk sigma of the unmodelled moment (N m).
    bias0 : float
        Initial sigma of the unmodelled moment (N m).
    forget : float
        Time constant (s) over which the log-likelihood forgets (``inf``: never).
    settle : int
        Samples after a filter starts before its innovations count in the NIS.
    nis_window : float
        Time constant (s) of the recent NIS (:meth:`recent_nis`): a model that fitted
        badly for a moment (a transient no model has) fits again once it passes.
    """

    def __init__(self, data: YawData, dt: float, yaw_rate_std: float = 0.01,
                 model_std: float = 0.002, bias_std: float = 0.05, bias0: float = 2.0,
                 forget: float = math.inf, settle: int = 5, nis_window: float = 5.0):
        self.data = data
        self.dt = float(dt)
        self.R = max(float(yaw_rate_std), 1e-4) ** 2
        self.q_r = float(model_std) ** 2
        self.q_b = float(bias_std) ** 2
        self.p_b0 = float(bias0) ** 2
        self.lam = 0.0 if forget == 0 else math.exp(-self.dt / forget) if math.isfinite(forget) else 1.0
        self.settle = int(settle)
        self.lam_nis = math.exp(-self.dt / nis_window)
        self.layouts: list[Platform] = []
        self._keys: dict[tuple, int] = {}
        self._ncol = 0
        self.C = np.zeros((0, 0, 3))
        self.oa = np.zeros((0, 2))  # each layout's antenna offset from its centre of mass
        self._hull: object = None
        self._cache: dict[tuple[int, int], tuple] = {}
        for name in _ALL:
            setattr(self, name, np.zeros(0))
        self.k_next = data.n  # the next sample index the filters have not seen

    # ------------------------------------------------------------------ membership
    def __len__(self) -> int:
        return len(self.layouts)

    def has_key(self, key: tuple) -> bool:
        """Whether the layout with :func:`layout_key` ``key`` is in the bank."""
        return key in self._keys

    def index(self, p: Platform) -> int | None:
        """Index of layout ``p`` in the bank (same layout up to translation), or None."""
        return self._keys.get(layout_key(p))

    def add(self, layouts: Sequence[Platform], k_from: int | None = None,
            state: dict[str, float] | None = None, dedupe: bool = True,
            velocity: tuple[float, float] | None = None) -> list[int]:
        """Add the layouts that are not in the bank yet, each filtered over the history
        from sample ``k_from`` (default: where the bank's filters started) to now; returns
        the indices of all given layouts. ``state`` (``r, b, P00, P01, P11`` at sample
        ``k_from``, e.g. :meth:`state` of a filter that ran until then) starts the new
        filters instead of the measurement and the broad prior on the unmodelled moment.
        ``velocity`` (surge, sway of the centre of mass at ``k_from``) starts their
        translation instead of the stored estimate. ``dedupe=False`` adds them even if they are there (filters of one layout from
        several starts; they are then not found by :meth:`index`)."""
        for p in layouts:
            for h in p.hull_ids:
                self.data.column(h)
        self._sync_columns()
        fresh: list[Platform] = []
        for p in layouts:
            if not dedupe:
                fresh.append(p)
                continue
            key = layout_key(p)
            if key not in self._keys:
                self._keys[key] = len(self.layouts) + len(fresh)
                fresh.append(p)
        if fresh:
            start = self.k_next if k_from is None else int(k_from)
            if k_from is None and len(self.start):
                start = int(self.start.min())
            start = max(start, self.data.k0)
            h = len(fresh)
            C, phys = self._models(fresh)
            cols = {"a": phys[:, 0], "g": phys[:, 1], "kappa": phys[:, 2],
                    "nh": np.array([float(p.n_hulls) for p in fresh])}
            self._hull = fresh[0].hull
            init = self._initial(start, h)
            if state is not None:
                for name in _FILTER:
                    init[name] = np.full(h, float(state[name]))
            sub = {**cols, **init}
            a = self.data.antenna
            oa = np.array([p.hull_offsets[p.index_of(a)] if a in p.hull_ids else (0.0, 0.0)
                           for p in fresh]).reshape(h, 2)
            if velocity is not None:
                sub["u"], sub["v"] = np.full(h, float(velocity[0])), np.full(h, float(velocity[1]))
            elif state is None:  # the controller's velocity estimate, moved to each layout's CM
                m0 = self.data.window(start, start + 1)[1]
                if m0.shape[0]:
                    uv = munk_velocity(m0, oa)
                    sub["u"], sub["v"] = uv[0][0], uv[1][0]
            self._run(sub, C, oa, start, self.k_next)
            self.layouts.extend(fresh)
            self.C = np.concatenate([self.C, C], axis=0) if self.C.size else C
            self.oa = np.concatenate([self.oa, oa], axis=0)
            for name, v in sub.items():
                setattr(self, name, np.concatenate([getattr(self, name), v]))
        if not dedupe:
            return list(range(len(self.layouts) - len(fresh), len(self.layouts)))
        return [self._keys[layout_key(p)] for p in layouts]

    def _models(self, layouts: Sequence[Platform]) -> tuple[np.ndarray, np.ndarray]:
        """Coefficients (H, m, 3) and ``(a, g, kappa)`` (H, 3) of ``layouts`` (cached per
        layout object while the data's columns stay)."""
        m = len(self.data.ids)
        out_c, out_p = [], []
        for p in layouts:
            key = (id(p), m)
            got = self._cache.get(key)
            if got is None or got[0] is not p:
                got = (p, layout_coefficients(p, self.data.ids), yaw_physics(p, self.dt))
                if len(self._cache) > 4096:
                    self._cache.clear()
                self._cache[key] = got
            out_c.append(got[1])
            out_p.append(got[2])
        return np.stack(out_c), np.array(out_p).reshape(len(layouts), 3)

    def keep(self, indices: Sequence[int]) -> None:
        """Drop every hypothesis but ``indices``."""
        idx = np.array(sorted(set(int(i) for i in indices)), dtype=int)
        self.layouts = [self.layouts[i] for i in idx]
        new = {int(old): k for k, old in enumerate(idx)}
        self._keys = {key: new[i] for key, i in self._keys.items() if i in new}
        self.C = self.C[idx]
        self.oa = self.oa[idx]
        for name in _ALL:
            setattr(self, name, getattr(self, name)[idx])

    def _sync_columns(self) -> None:
        m = len(self.data.ids)
        if self.C.shape[1:2] != (m,):
            C = np.zeros((len(self.layouts), m, 3))
            C[:, : self.C.shape[1]] = self.C
            self.C = C

    def _initial(self, start: int, h: int) -> dict[str, np.ndarray]:
        z = self.data.window(start, start + 1)[0]
        r0 = float(z[0]) if z.size and math.isfinite(z[0]) else 0.0
        return {"r": np.full(h, r0), "b": np.zeros(h), "P00": np.full(h, self.R if z.size else 1.0),
                "P01": np.zeros(h), "P11": np.full(h, self.p_b0), "ll": np.zeros(h),
                "nis": np.zeros(h), "cnt": np.zeros(h), "nisw": np.zeros(h), "cntw": np.zeros(h),
                "start": np.full(h, float(start)), "u": np.zeros(h), "v": np.zeros(h)}

    # ------------------------------------------------------------------ filtering
    def _run(self, s: dict[str, np.ndarray], C: np.ndarray, oa: np.ndarray, k_from: int,
             k_to: int) -> None:
        """Filter samples ``k_from + 1 .. k_to - 1`` (the first one initialised the state)."""
        if k_to - k_from <= 1:
            return
        z, motion, q = self.data.window(k_from + 1, k_to)
        tau = np.einsum("hmj,kmj->kh", C, q)  # (K, H)
        incl = C[:, :, 2]  # 1 for the hulls a layout has
        fx = -np.einsum("hm,km->kh", incl, q[:, :, 1])  # thrust of those hulls
        fy = np.einsum("hm,km->kh", incl, q[:, :, 0])
        hp, nh, dt = self._hull, s["nh"], self.dt
        a, g, kap = s["a"], s["g"], s["kappa"]
        r, b, P00, P01, P11 = s["r"], s["b"], s["P00"], s["P01"], s["P11"]
        u, v = s["u"], s["v"]
        ll, nis, cnt, nisw, cntw = s["ll"], s["nis"], s["cnt"], s["nisw"], s["cntw"]
        lam, R, qr, qb, lw = self.lam, self.R, self.q_r, self.q_b, self.lam_nis
        k_abs = (k_from + 1 + np.arange(z.shape[0]))[:, None]
        counts = k_abs >= s["start"][None, :] + self.settle
        late = bool(np.any(s["start"] > k_from))  # some filters start inside the window
        act = k_abs > s["start"][None, :]
        for k in range(z.shape[0]):
            if late:  # filters not started yet keep their initial state
                keep = ~act[k]
                old = (r, b, P00, P01, P11, ll, nis, cnt, nisw, cntw, u, v)
            # the centre of mass's surge and sway over the interval, from the thrust and
            # the yaw rate (two RK4 steps): the same equations for any layout of nh hulls
            uv0 = u * v
            u, v = cm_velocity_step(u, v, r, fx[k], fy[k], nh, hp, dt)  # type: ignore[arg-type]
            w = 0.5 * (uv0 + u * v)
            r = a * r + g * (tau[k] + kap * w + b)
            P00, P01 = a * a * P00 + 2.0 * a * g * P01 + g * g * P11 + qr, a * P01 + g * P11
            P11 = P11 + qb
            zk = z[k]
            if math.isfinite(zk):
                S = P00 + R
                nu = zk - r
                K0, K1 = P00 / S, P01 / S
                r = r + K0 * nu
                b = b + K1 * nu
                P11 = P11 - K1 * P01
                P00, P01 = P00 - K0 * P00, P01 - K0 * P01
                e = nu * nu / S
                ll = lam * ll - 0.5 * (_LOG2PI + np.log(S) + e)
                c = counts[k]
                nis = np.where(c, lam * nis + e, nis)
                cnt = np.where(c, lam * cnt + 1.0, cnt)
                nisw = np.where(c, lw * nisw + e, nisw)
                cntw = np.where(c, lw * cntw + 1.0, cntw)
            if late:
                r, b, P00, P01, P11, ll, nis, cnt, nisw, cntw, u, v = (
                    np.where(keep, o, x) for o, x in zip(
                        old, (r, b, P00, P01, P11, ll, nis, cnt, nisw, cntw, u, v)))
        s.update(r=r, b=b, P00=P00, P01=P01, P11=P11, ll=ll, nis=nis, cnt=cnt, nisw=nisw,
                 cntw=cntw, u=u, v=v)

    def update(self) -> None:
        """Filter every sample of the data the bank has not seen yet."""
        if self.data.n <= self.k_next:
            return
        self._sync_columns()
        if self.layouts:
            s = {n: getattr(self, n) for n in _ALL}
            self._run(s, self.C, self.oa, self.k_next - 1, self.data.n)
            for n, v in s.items():
                setattr(self, n, v)
        self.k_next = self.data.n

    def scores_from(self, layouts: Sequence[Platform], starts: Sequence[int],
                    states: Sequence[dict[str, float]]) -> dict[str, np.ndarray]:
        """Log-likelihood, NIS sum and count of every layout filtered from each start
        (sample index, with that start's filter state) to now: arrays (starts, layouts).
        The bank itself is not changed."""
        L, S = len(layouts), len(starts)
        if not L or not S:
            z = np.zeros((S, L))
            return {"ll": z, "nis": z, "cnt": z}
        for p in layouts:
            for h in p.hull_ids:
                self.data.column(h)
        C1 = np.stack([layout_coefficients(p, self.data.ids) for p in layouts])
        phys = np.array([yaw_physics(p, self.dt) for p in layouts]).reshape(L, 3)
        a_ = self.data.antenna
        oa1 = np.array([p.hull_offsets[p.index_of(a_)] if a_ in p.hull_ids else (0.0, 0.0)
                        for p in layouts]).reshape(L, 2)
        tile = lambda v: np.tile(v, (S,) + (1,) * (v.ndim - 1))  # noqa: E731
        sub = {"a": tile(phys[:, 0]), "g": tile(phys[:, 1]), "kappa": tile(phys[:, 2]),
               "start": np.repeat(np.asarray(starts, dtype=float), L)}
        sub["nh"] = tile(np.array([float(p.n_hulls) for p in layouts]))
        self._hull = layouts[0].hull
        for name in _FILTER:
            sub[name] = np.repeat([float(st[name]) for st in states], L)
        for name in ("ll", "nis", "cnt", "nisw", "cntw"):
            sub[name] = np.zeros(S * L)
        self._run(sub, tile(C1), tile(oa1), int(min(starts)), self.data.n)
        return {n: sub[n].reshape(S, L) for n in ("ll", "nis", "cnt")}

    def state(self, i: int) -> dict[str, float]:
        """The filter state of hypothesis ``i`` after the last sample it saw."""
        return {n: float(getattr(self, n)[i]) for n in _FILTER}

    # ------------------------------------------------------------------ results
    def posterior(self) -> np.ndarray:
        """Posterior probability of each hypothesis (equal priors)."""
        if not self.layouts:
            return np.zeros(0)
        x = self.ll - self.ll.max()
        p = np.exp(x)
        return p / p.sum()

    def mean_nis(self) -> np.ndarray:
        """Mean normalised innovation squared of each hypothesis (1 for the right model)."""
        return self.nis / np.maximum(self.cnt, 1.0)

    def recent_nis(self) -> tuple[np.ndarray, np.ndarray]:
        """(mean NIS, effective sample count) over the last ``nis_window`` seconds."""
        return self.nisw / np.maximum(self.cntw, 1e-9), self.cntw

    def best(self) -> tuple[int, float]:
        """(index, posterior) of the most likely hypothesis."""
        p = self.posterior()
        i = int(np.argmax(p))
        return i, float(p[i])
