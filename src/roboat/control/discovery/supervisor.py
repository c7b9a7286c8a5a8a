"""LayoutSupervisor: configuration discovery between the loop and a controller.

It sits where the sensors and thrusters meet the controller (an :class:`~roboat.control.LBNMPC`
or anything with ``platform``, ``set_platform``, ``step`` and an ``allocator``) and
keeps the controller's platform true without being told:

* it converts the position fix of the antenna hull to the centre of mass of the layout
  it believes (the controller tracks the centre of mass);
* while the layout is unknown it has the controller allocate with every hull pushing the
  same share (exact for any layout: the hulls' offsets from the centre of mass sum to
  zero) and adds an excitation in the null space of the best layout so far;
* it identifies the layout from the yaw response (:mod:`.identify`), finds where a hull
  that announced itself latched, and watches for hulls that leave or a layout that stops
  fitting; every finding goes to the controller as ``set_platform(layout)``, described
  with the antenna hull where it was, so the controller's estimate moves with the centre
  of mass.

The runner gives it the thrust echo through :meth:`observe_thrusters` (an honest run,
:func:`roboat.sim.run_closed_loop`); without an echo it can only convert the position fix.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from ...model.platform import Platform
from ..allocation import Allocator
from ..command import Command
from .identify import DiscoveryOptions, Finding, FromMotion, NewHulls, Watch
from .layout import canonical_cells
from .yaw import YawData, cm_velocity_step, hull_wrenches, layout_coefficients, munk_velocity

__all__ = ["LayoutSupervisor", "guess_platform"]


def guess_platform(hull_ids: Sequence[int], hull: Any = None) -> Platform:
    """A compact placeholder layout of ``hull_ids`` (rows of ceil(sqrt(n)) hulls) for a
    controller that must be built before the layout is known."""
    ids = sorted(int(h) for h in hull_ids)
    w = max(1, math.ceil(math.sqrt(len(ids))))
    cells = [(k // w, k % w) for k in range(len(ids))]
    kw = {} if hull is None else {"hull": hull}
    return Platform(cells, hull_ids=ids, name="unknown layout", **kw)


def _hull_of(name: str) -> int:
    return int(name[1:].split("_")[0])


def _columns(p: Platform, names: Sequence[str]) -> np.ndarray:
    """Columns of ``p.B`` for the thruster ``names`` (zero for names not on ``p``)."""
    col = dict(zip(p.thruster_names, p.B.T))
    zero = np.zeros(3)
    return np.array([col.get(n, zero) for n in names]).T.reshape(3, len(names))


def _agnostic_columns(names: Sequence[str], hull: Any) -> np.ndarray:
    """Columns of :func:`_agnostic_B` for the thruster ``names``."""
    pos, d = hull.thruster_positions, hull.thruster_directions
    one = np.vstack([d[:, 0], d[:, 1], pos[:, 0] * d[:, 1] - pos[:, 1] * d[:, 0]])
    k = [int(n.rsplit("_f", 1)[1]) - 1 for n in names]
    return one[:, k].reshape(3, len(names))


def _agnostic_B(p: Platform) -> np.ndarray:
    """``B`` with every hull at the centre of mass: exact for any layout when every hull
    applies the same forces (the offsets sum to zero)."""
    pos, d = p.hull.thruster_positions, p.hull.thruster_directions
    one = np.vstack([d[:, 0], d[:, 1], pos[:, 0] * d[:, 1] - pos[:, 1] * d[:, 0]])
    return np.tile(one, (1, p.n_hulls))


class LayoutSupervisor:
    """Configuration discovery around a controller (see the module docstring).

    Parameters
    ----------
    controller
        The controller of the platform (built for any platform of the right hulls, e.g.
        :func:`guess_platform`); it is told every layout found.
    antenna : int
        Hull id that carries the position fix.
    layout : Platform, optional
        A layout to start from (told or from latch reports); it is checked against the
        data like any belief. ``None``: unknown, identified from motion at start-up
        (then ``hull_ids`` is required).
    hull_ids : sequence of int, optional
        Ids of the hulls on the platform when the layout is unknown.
    options : DiscoveryOptions, optional
        Excitation, thresholds, noise.
    seed : int
        Seed of the excitation signals.
    """

    def __init__(self, controller: Any, antenna: int, layout: Platform | None = None,
                 hull_ids: Sequence[int] | None = None, options: DiscoveryOptions | None = None,
                 seed: int = 0):
        self.inner = controller
        self.opt = options or DiscoveryOptions()
        self.dt = float(getattr(controller, "dt", 0.2))
        self.hull = controller.platform.hull
        self.antenna = int(antenna)
        self._rng = np.random.default_rng(seed)
        self.data = YawData(antenna=self.antenna)
        self.log: list[dict[str, Any]] = []
        self.findings: list[Finding] = []
        self._echo: tuple[tuple[str, ...], np.ndarray] | None = None
        self._announced: list[int] = []
        self._detached: set[int] = set()
        self._failed: set[str] = set()
        self._last_cmd: Command | None = None
        self._exc_g: np.ndarray | None = None
        self._exc_age = 0
        self._t = 0.0
        self._hedge = np.zeros(2)  # the tracked point's offset from the belief's CM
        self._told_entry: dict[str, Any] | None = None
        self._params: list[tuple[float, np.ndarray]] = []
        self.phase = "confident"
        self._task: Any = None
        if layout is None:
            if hull_ids is None:
                raise ValueError("LayoutSupervisor needs the hull_ids when the layout is unknown")
            start = guess_platform(hull_ids, self.hull)
            if self.antenna not in start.hull_ids:
                raise ValueError(f"the antenna hull {self.antenna} is not one of the hull ids "
                                 f"{list(start.hull_ids)}")
            self.belief: Platform = start
            self._ant_frame = np.array(start.cm)
            self._o = np.zeros(2)  # the controller tracks the antenna until a layout is known
            controller.set_platform(start)
            self._begin_identify(0.0, start.hull_ids, reason="start-up: no layout given")
        else:
            if self.antenna not in layout.hull_ids:
                raise ValueError(f"the antenna hull {self.antenna} is not on the layout "
                                 f"(hull ids {list(layout.hull_ids)})")
            self.belief = layout
            k = layout.index_of(self.antenna)
            self._ant_frame = np.array(layout.hull_centres[k])
            self._o = np.array(layout.hull_offsets[k])
            controller.set_platform(layout)
            self._begin_watch(0.0)

    # ------------------------------------------------------------------ runner interface
    @property
    def platform(self) -> Platform:
        """The layout the controller is using."""
        return self.belief

    @property
    def param_names(self) -> Any:
        return getattr(self.inner, "param_names", None)

    @property
    def thruster_names(self) -> tuple[str, ...]:
        """Names of the thrusters :meth:`step`'s forces are for."""
        if self._echo is not None:
            return self._echo[0]
        return self.belief.thruster_names

    @property
    def confidence(self) -> float:
        """Posterior of the layout being right (1 for a told one not yet contradicted)."""
        task = self._task
        if isinstance(task, FromMotion):
            return task.best[1]
        if isinstance(task, NewHulls):
            return task.bank.best()[1]
        return 1.0

    def candidates(self, top: int = 5) -> list[tuple[Platform, float]]:
        """The most likely layouts of the current question with their posterior (the
        believed layout with 1.0 when there is no open question)."""
        task = self._task
        bank = getattr(task, "bank", None)
        if isinstance(task, Watch) or bank is None or not len(bank):
            return [(self.belief, 1.0)]
        p = bank.posterior()
        return [(bank.layouts[i], float(p[i])) for i in np.argsort(-p)[:top]]

    def observe_thrusters(self, names: Sequence[str], forces: np.ndarray,
                          announced: Sequence[int] = ()) -> None:
        """The echo of the last sample: what each named thruster applied, and the hull ids
        that announced a latch since."""
        self._echo = (tuple(names), np.asarray(forces, dtype=float).reshape(-1))
        self._announced.extend(int(h) for h in announced)

    def set_platform(self, platform: Platform) -> None:
        """Told: the platform is ``platform`` (a known latch or unlatch)."""
        gone = set(self.belief.hull_ids) - set(platform.hull_ids)
        self._detached |= gone  # their names may still be in the last echo
        self._detached -= set(platform.hull_ids)
        self._adopt(platform, {"kind": "told", "confidence": 1.0}, told=True)
        self._told_entry = self.log[-1]  # stamped with the next sample's time

    def fail_thruster(self, index: int) -> None:
        """Told: thruster ``index`` of :attr:`thruster_names` has failed."""
        name = self.thruster_names[int(index)]
        self._failed.add(name)
        names = self.belief.thruster_names
        if name in names and hasattr(self.inner, "fail_thruster"):
            self.inner.fail_thruster(names.index(name))

    def __getattr__(self, name: str) -> Any:  # counters etc. of the controller
        if name.startswith("_") or name == "inner":
            raise AttributeError(name)
        return getattr(self.inner, name)

    # ------------------------------------------------------------------ phases
    def _begin_identify(self, t: float, ids: Sequence[int], reason: str,
                        may_leave: bool = False) -> None:
        self.phase = "identify"
        self._task = FromMotion(self.data, ids, self.hull, self.dt, self.opt, t,
                                may_leave=may_leave, keep=[self.antenna],
                                velocity=self._uv_now(self.belief))
        if hasattr(self.inner, "allocator"):
            a = self.inner.allocator
            self.inner.allocator = Allocator(_agnostic_B(self.belief), a.f_min, a.f_max)
        self._note(t, "identify", reason)

    def _begin_watch(self, t: float, told: bool = False,
                     velocity: tuple[float, float] | None = None) -> None:
        self.phase = "confident"
        self._task = Watch(self.data, self.belief, [self.antenna], self.dt, self.opt, t,
                           k_from=self.data.n if told else None, velocity=velocity)

    def _note(self, t: float, kind: str, text: str, **extra: Any) -> None:
        self.log.append({"t": float(t), "kind": kind, "description": text, **extra})

    def _tell(self, platform: Platform, parameters: np.ndarray | None = None) -> None:
        """``controller.set_platform(platform)`` (continuing from learned ``parameters``
        when given and the controller takes them), then the failed thrusters again."""
        try:
            if parameters is not None:
                try:
                    self.inner.set_platform(platform, parameters=parameters)
                except TypeError:  # a controller without the argument
                    self.inner.set_platform(platform)
            else:
                self.inner.set_platform(platform)
        except np.linalg.LinAlgError as exc:  # the estimator's state is broken: start it again
            self._note(self._t, "restart", f"the controller's estimator failed ({exc}): restarted")
            if callable(getattr(self.inner, "reset", None)):
                self.inner.reset(keep_learned=False)
            self.inner.set_platform(platform)
        names = platform.thruster_names
        if hasattr(self.inner, "fail_thruster"):
            for n in sorted(self._failed & set(names)):
                self.inner.fail_thruster(names.index(n))

    def _adopt(self, layout: Platform, why: dict[str, Any], told: bool = False,
               since: float | None = None, restart: bool = False) -> None:
        """Tell the controller ``layout``, placed with the antenna hull where it was; a
        change found late (``since`` its start) restores the parameters learned before it
        (since then the estimator has been fitting the wrong platform), and ``restart``
        also restarts the controller's estimator from the next measurement (its window
        holds thrust that moved a hull no longer there)."""
        k = layout.index_of(self.antenna)
        shift = self._ant_frame - (layout.hull_centres[k] - np.array(layout.origin))
        placed = layout.placed(shift)
        before = None
        if why.get("kind") == "identified":  # the layout gives the model's parameters
            before = self._oracle(placed)
        elif since is not None and why.get("kind") in ("unlatched", "latched"):
            before = self._oracle(placed, since)  # (the layout is known again)
        if before is None and since is not None:
            older = [p for t_, p in self._params if t_ < since - 0.5 * self.dt]
            before = older[-1] if older else (self._params[0][1] if self._params else None)
        self._tell(placed, before)
        if restart and callable(getattr(self.inner, "reset", None)):
            nu = self._cm_velocity(placed, window=40)
            pv = self._implied_variance(placed, before) if why.get("kind") == "unlatched" else None
            try:
                self.inner.reset(keep_learned=True, velocity=nu, parameter_variance=pv)
            except TypeError:  # a controller that restarts at rest only
                self.inner.reset(keep_learned=True)
        self.belief = placed
        self._hedge = np.zeros(2)
        self._o = np.array(placed.hull_offsets[k])
        cells = {h: list(c) for h, c in sorted(canonical_cells(placed).items())}
        self._note(self._t, why.get("kind", "adopt"), why.get("description", f"layout {cells}"),
                   cells=cells, confidence=float(why.get("confidence", 1.0)))
        self._begin_watch(self._t, told=told, velocity=None if told else self._uv_now(placed))

    def _cm_velocity(self, layout: Platform, window: int = 40) -> list[float] | None:
        """Surge, sway and yaw rate of ``layout``'s centre of mass now: the layout-free
        translation equations (:mod:`.yaw`) integrated over the last ``window`` samples of
        its hulls' thrust, from the controller's estimate moved to that centre (forgotten
        in a second or two), and the measured yaw rate."""
        data = self.data
        k0 = max(data.k0, data.n - window)
        z, w, q = data.window(k0, data.n)
        if z.shape[0] < 2:
            return None
        k = layout.index_of(self.antenna)
        u0, v0 = munk_velocity(w[:1], np.array([layout.hull_offsets[k]]))
        u, v = float(u0[0, 0]), float(v0[0, 0])
        C = layout_coefficients(layout, data.ids)
        incl = C[:, 2]
        fx, fy = -(q[:, :, 1] @ incl), q[:, :, 0] @ incl
        for i in range(1, z.shape[0]):
            rr = float(z[i - 1]) if math.isfinite(z[i - 1]) else 0.0
            u1, v1 = cm_velocity_step(np.float64(u), np.float64(v), np.float64(rr), fx[i], fy[i],
                                      np.float64(layout.n_hulls), layout.hull, self.dt)  # type: ignore[arg-type]
            u, v = float(u1), float(v1)
        r = float(z[-1]) if math.isfinite(z[-1]) else 0.0
        return [u, v, r] if math.isfinite(u) and math.isfinite(v) else None

    def _uv_now(self, layout: Platform) -> tuple[float, float] | None:
        """(surge, sway) of ``layout``'s centre of mass now, if there is data."""
        nu = self._cm_velocity(layout) if self.data.n > 2 else None
        return None if nu is None else (nu[0], nu[1])

    def _implied_variance(self, layout: Platform, p: np.ndarray | None) -> np.ndarray | None:
        """The prior variance of parameters ``p`` that ``layout`` implies (:meth:`_oracle`):
        ``implied_rel_std`` relative on the model's (what the hull model may be off by), the
        learned current's as the estimator has it. None when ``p`` is not such values."""
        m = getattr(self.inner, "mhe", None)
        if p is None or m is None or not hasattr(m, "pset") or not hasattr(m, "arrival_covariance"):
            return None
        nm = int(m.pset.n_model)
        var = np.diag(m.arrival_covariance)[6:].astype(float).copy()
        if var.shape[0] != p.shape[0]:
            return None
        var[:nm] = (self.opt.implied_rel_std * np.abs(p[:nm])) ** 2
        return np.maximum(var, 1e-12)

    def _oracle(self, layout: Platform, since: float | None = None) -> np.ndarray | None:
        """The controller's learned parameters that ``layout`` implies, when its model has
        such values (``learn = "gains"`` or ``"mass_damping"``: exact for identical hulls);
        a learned current is kept as estimated before the question (or before ``since``).
        None otherwise."""
        pset = getattr(getattr(self.inner, "mhe", None), "pset", None)
        last = self._params[-1][1] if self._params else None
        if pset is None or last is None:
            return None
        from ..lbnmpc import oracle_parameters

        try:
            p = oracle_parameters(layout, pset.name)
        except (ValueError, KeyError):
            return None
        if last.shape[0] == p.shape[0] + 2:  # the learned current: as before the question
            # (learning it through the excitation, unknown to the model, spoils it)
            task = self._task
            t0 = getattr(task, "t0", self._t) if since is None else since
            older = [q for t_, q in self._params if t_ < t0 - 0.5 * self.dt]
            p = np.concatenate([p, (older[-1] if older else self._params[0][1])[-2:]])
        return p if last.shape[0] == p.shape[0] else None

    def _hedge_cm(self) -> None:
        """Track the expected centre of mass while a change is being confirmed: the
        controller is told the believed layout moved there (same B), so it moves its
        estimate as it will when the change is found."""
        task = self._task
        if not isinstance(task, (Watch, NewHulls)):
            return
        want = task.expected_cm() - np.array(self.belief.cm)
        if float(np.hypot(*(want - self._hedge))) < 0.01:
            return
        b = self.belief
        self._tell(Platform(b.cells, hull=b.hull, name=b.name, hull_ids=b.hull_ids,
                            origin=np.array(b.origin) + want))
        self._hedge = want
        k = b.index_of(self.antenna)
        self._o = np.array(b.hull_offsets[k]) - want

    # ------------------------------------------------------------------ one sample
    def step(self, t: float, y: np.ndarray) -> Command:
        """Measurement ``y = [E, N, psi, r, ...]`` (the antenna's fix) -> forces for
        :attr:`thruster_names`."""
        t0 = time.perf_counter()
        self._t = float(t)
        if self._told_entry is not None:
            self._told_entry["t"] = self._t
            self._told_entry = None
        y = np.asarray(y, dtype=float).reshape(-1)
        last = self._last_cmd
        motion = [0.0, 0.0, 0.0, float(self._o[0]), float(self._o[1])]
        if last is not None and last.x_hat is not None and np.all(np.isfinite(last.x_hat)):
            motion[:3] = (float(last.x_hat[3]), float(last.x_hat[4]), float(last.x_hat[5]))
        if self._echo is not None:
            names, forces = self._echo
            wr = hull_wrenches(names, forces, self.hull)  # (a layout without a hull ignores its)
            self.data.append(t, float(y[3]), wr, motion)
            self._discover(t, names)
            if self.opt.hedge:
                self._hedge_cm()
        y_in = self._to_cm(y, last)
        if self.phase == "confident" and self._echo is not None:
            y_in = np.concatenate([y_in, self._tau_echo()])
        cmd = self.inner.step(t, y_in)
        if not isinstance(cmd, Command):
            cmd = Command(forces=np.asarray(cmd, dtype=float))
        self._last_cmd = cmd
        if cmd.alpha is not None:  # what was learned, by time (to restore after a late find)
            self._params.append((self._t, np.array(cmd.alpha, dtype=float)))
            if len(self._params) > 200:
                del self._params[:100]
        forces = self._forces(cmd)
        timing = dict(cmd.timing)
        timing["discovery"] = time.perf_counter() - t0 - timing.get("total", 0.0)
        return Command(forces=forces, tau=cmd.tau, alpha=cmd.alpha, x_hat=cmd.x_hat,
                       timing=timing, saturated=cmd.saturated)

    def _tau_echo(self) -> np.ndarray:
        """The generalised force of the echoed thrust under the believed layout (what the
        controller's input stream carries when it believes the layout)."""
        names, forces = self._echo  # type: ignore[misc]
        pos = {n: i for i, n in enumerate(names)}
        mine = self.belief.thruster_names
        idx = [pos.get(n, -1) for n in mine]
        if min(idx) < 0:
            return np.full(3, np.nan)[:0]
        return self.belief.B @ forces[idx]

    def _to_cm(self, y: np.ndarray, last: Command | None) -> np.ndarray:
        """The antenna fix moved to the believed centre of mass (heading predicted from
        the controller's estimate: the measured one is ten times noisier)."""
        out = y[:4].copy()
        if not (self._o[0] or self._o[1]):
            return out
        if last is not None and last.x_hat is not None and math.isfinite(last.x_hat[2]):
            psi = float(last.x_hat[2] + self.dt * last.x_hat[5])
        else:
            psi = float(y[2])
        if not math.isfinite(psi):
            return out
        c, s = math.cos(psi), math.sin(psi)
        out[0] -= c * self._o[0] - s * self._o[1]
        out[1] -= s * self._o[0] + c * self._o[1]
        return out

    def _discover(self, t: float, names: tuple[str, ...]) -> None:
        present = {_hull_of(n) for n in names}
        known = set(self.belief.hull_ids) | self._detached
        new = sorted((present - known) | (set(self._announced) - set(self.belief.hull_ids)))
        self._announced.clear()
        task = self._task
        if new and not (isinstance(task, NewHulls) and set(new) <= set(task.new_ids)) \
                and not (isinstance(task, FromMotion) and set(new) <= set(task.ids)):
            for h in new:
                self._detached.discard(h)
            if isinstance(task, FromMotion):
                ids = sorted(set(task.ids) | set(new))
                self._begin_identify(t, ids, reason=f"hulls {new} announced while identifying")
            else:
                try:
                    # the filter of the believed layout ran until the previous sample
                    state = task.state() if isinstance(task, Watch) and self.data.n >= 2 else None
                    self._task = NewHulls(self.data, self.belief, new, self.dt, self.opt, t, state)
                    self.phase = "latch"
                    self._note(t, "announced", f"hull{'s' * (len(new) > 1)} {new} announced a latch")
                except ValueError:
                    self._begin_identify(t, sorted(set(self.belief.hull_ids) | set(new)),
                                         reason=f"too many places for hulls {new}")
            task = self._task
        if isinstance(task, NewHulls) and not set(task.new_ids) <= present \
                and t - task.t0 > 2.5 * self.dt:  # (the echo of the sample it latched in lacks it)
            self._note(t, "lost", f"hulls {task.new_ids} announced a latch but do not echo")
            self._begin_watch(t)
            return
        found = task.update(t)
        if found is None:
            return
        if found == "misfit":  # every hull on the bus is a suspect, in or out
            self._note(t, "misfit", "the believed layout no longer explains the yaw response")
            self._begin_identify(t, sorted(present), reason="layout stopped fitting",
                                 may_leave=True)
            return
        assert isinstance(found, Finding)
        if found.kind == "unlatched" and found.hull is not None:
            self._detached.add(found.hull)
        if isinstance(task, FromMotion):  # hulls that echo but are not in the layout left
            self._detached |= set(task.ids) - set(found.layout.hull_ids)
            self._detached -= set(found.layout.hull_ids)
        self.findings.append(found)
        alts = [{h: list(c) for h, c in sorted(canonical_cells(p).items())} for p, _ in found.alternatives]
        self._adopt(found.layout, {"kind": found.kind, "confidence": found.confidence,
                                   "description": found.describe()},
                    since=found.since, restart=found.kind in ("unlatched", "identified"))
        self.log[-1].update(since=found.since, hull=found.hull, alternatives=alts)

    # ------------------------------------------------------------------ forces
    def _forces(self, cmd: Command) -> np.ndarray:
        """The controller's forces on :attr:`thruster_names`, plus the excitation."""
        out_names = self.thruster_names
        f = np.zeros(len(out_names))
        col = {n: i for i, n in enumerate(out_names)}
        inner_names = self.belief.thruster_names
        fi = np.asarray(cmd.forces, dtype=float).reshape(-1)
        idx = np.array([col.get(n, -1) for n in inner_names])
        ok = idx >= 0
        f[idx[ok]] = fi[: len(inner_names)][ok]
        if self._echo is None:
            return f
        amp, names, B = self._excitation_target(out_names)
        if amp <= 0 or not names:
            return f
        sel = np.array([col[n] for n in names])
        fmax = self.hull.f_max
        lim = np.full(len(names), fmax)
        if hasattr(self.inner, "allocator"):
            a = self.inner.allocator
            hi = dict(zip(inner_names, np.minimum(a.f_max, -a.f_min)))
            lim = np.array([hi.get(n, fmax) for n in names])
        live = lim > 1e-9
        if live.sum() < 4:
            return f
        if self._exc_g is None or self._exc_g.shape[0] != len(out_names) or self._exc_age >= self.opt.hold:
            self._exc_g = self._rng.standard_normal(len(out_names))
            self._exc_age = 0
        self._exc_age += 1
        g = np.zeros(len(names))
        g[live] = self._exc_g[sel][live]
        S = None
        if isinstance(self._task, (NewHulls, Watch)):  # patterns that tell the candidates apart
            U, S = self._task.directions(names)
            if U.shape[1] == 0:
                return f
            g = U @ np.sign(self._exc_g[: U.shape[1]])
            g[~live] = 0.0
        elif isinstance(self._task, FromMotion):  # explore, and tell the best from the next
            U, _ = self._task.directions(names)
            if U.shape[1]:
                gt = U @ np.sign(self._exc_g[: U.shape[1]])
                gt[~live] = 0.0
                nt, nr = float(np.linalg.norm(gt)), float(np.linalg.norm(g))
                if nt > 1e-12 and nr > 1e-12:
                    g = g / nr + gt / nt
        Bl = B[:, live]
        v = np.zeros(len(names))
        try:
            v[live] = g[live] - Bl.T @ np.linalg.solve(Bl @ Bl.T, Bl @ g[live])
        except np.linalg.LinAlgError:
            return f
        if S is not None:  # amp is the yaw acceleration the candidates' predictions differ by
            size = math.sqrt(float(np.mean((S.T @ v) ** 2)))
        else:
            size = math.sqrt(float(np.mean(v[live] ** 2)))
        if size < 1e-12:
            return f
        v *= amp / size
        peak = float(np.max(np.abs(v)))
        if peak > self.opt.max_force:
            v *= self.opt.max_force / peak
        base = f[sel]
        room = np.where(v > 0, 0.98 * lim - base, -0.98 * lim - base)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(np.abs(v) > 1e-12, room / v, np.inf)
        scale = float(np.clip(np.min(ratio), 0.0, 1.0))
        f[sel] = base + scale * v
        return f

    def _excitation_target(self, out_names: tuple[str, ...]) -> tuple[float, list[str], np.ndarray]:
        """(amplitude, thrusters to excite, the ``B`` whose null space to stay in)."""
        task = self._task
        attached = [n for n in out_names if _hull_of(n) not in self._detached]
        if isinstance(task, FromMotion):  # (a suspect that may have left is excited too)
            names = [n for n in out_names if _hull_of(n) in task.ids]
            best, _ = task.best
            cols = _agnostic_columns(names, self.hull) if best is None else _columns(best, names)
            return self.opt.excitation, names, cols
        if isinstance(task, NewHulls):
            return self.opt.latch_excitation, attached, task.mean_B(attached)
        mine = set(self.belief.thruster_names)
        names = [n for n in attached if n in mine]
        return self.opt.watch, names, _columns(self.belief, names)

    # ------------------------------------------------------------------ reporting
    def report(self) -> dict[str, Any]:
        """What discovery found: the layout (cells per hull id), its confidence, the
        phase, findings with their times and the candidates it could not tell apart."""
        return {"phase": self.phase, "confidence": self.confidence,
                "cells": {h: list(c) for h, c in sorted(canonical_cells(self.belief).items())},
                "detached": sorted(self._detached), "log": list(self.log)}
