"""Scenario files: one TOML file describes one closed-loop run.

:func:`load_scenario` reads and validates a file (or a dict of the same shape) into a
frozen :class:`Scenario`; :func:`simulate` runs it. Every key is optional; the example
lists every key with its default. An unknown key, a value of the wrong type (a bool is
not a number; an integer is) or out of range raises :class:`ScenarioError` naming the
key path, the value given and what is allowed; a key of another path or controller kind
is unknown (the message lists the keys of the kind).

.. code-block:: toml

    name = "run"             # label of the run (non-empty string)
    seed = 0                 # integer >= 0: sensor noise uses seed, wave phases seed + 1
    # duration = 108.3       # simulated seconds (> 0); default: the path's end time

    [platform]               # shape OR cells, not both
    shape = "single"         # single | side_by_side | back_to_front | L3 | square4 | line3
    # cells = [[0, 0], [1, 0], [0, 1]]  # hull cells [i forward, j to port]: connected, distinct

    [path]
    kind = "racetrack"       # racetrack | figure8 | waypoints
    speed = 0.2              # path speed (m/s), > 0
    straight = 6.0           # racetrack: length of each straight (m), >= 0
    radius = 1.5384615384615385  # racetrack (0.2 / 0.13) and figure8 (1.5): radius (m), > 0
    direction = "cw"         # racetrack: "cw" | "ccw"
    laps = 1                 # racetrack, figure8: integer >= 1
    start = [0.0, 0.0, 0.0]  # racetrack, figure8: start pose [E, N, psi] (m, m, rad)
    # points = [[0.0, 0.0], [6.0, 0.0], [6.0, 3.0], [0.0, 3.0]]  # waypoints: >= 2 [E, N]
    # corner_radius = 0.5    # waypoints: fillet radius (m), > 0, must fit every corner

    [sensors]                # Gaussian noise sigmas, each >= 0
    position_std = 0.05      # m
    heading_std = 0.07       # rad
    yaw_rate_std = 0.01      # rad/s
    # antenna = 0            # hull id carrying the position fix (its centre is measured);
    #                          absent: the centre of mass (no real platform can); with
    #                          [discovery] the default is the smallest hull id

    [disturbance]
    current = [0.0, 0.0]     # water current [E, N] (m/s)
    thruster_lag = 0.0       # first-order thrust lag time constant (s), >= 0
    reverse_efficiency = 1.0 # fraction of the force a thruster gives in reverse, in (0, 1]
    # quadratic_drag = [5.0, 10.0, 0.5]  # per-hull quadratic drag, 3 numbers >= 0; absent: none
    # [disturbance.waves]    # present: waves on, with these defaults
    # amplitude = 1.0        # peak force per hull (N), >= 0
    # period = 2.0           # dominant period (s), > 0
    # direction = 0.0        # direction of travel (rad from east, CCW)
    # components = 5         # number of sinusoids, integer >= 1
    # yaw_arm = 0.1          # yaw moment arm (m), >= 0

    [controller]
    kind = "lbnmpc"          # lbnmpc | baseline
    dt = 0.2                 # control period (s), > 0 and >= plant.dt
    horizon = 15             # integer >= 1 (baseline: unused)
    alpha0 = 1.0             # initial learned parameter(s): number or list, with estimate_current
    #                          optionally followed by the current's initial [E, N] (baseline: unused)
    learn = "gains"          # lbnmpc: gains | mass_damping | alpha | alpha_trans_yaw
    weights = "default"      # lbnmpc: default | tuned | paper
    input_reference = "hold" # lbnmpc: hold | zero
    freeze_alpha = false     # lbnmpc: true keeps the parameters at alpha0 (no learning)
    # tau_max = 40.0         # lbnmpc: bound on |tau_i| (N, N, N m), > 0; omitted: 40 for one
    #                          hull, scaled per axis by the platform's thrust capacity
    integrator_steps = 1     # lbnmpc: RK4 steps per sample, integer >= 1
    # mhe_horizon = 10       # lbnmpc: NMHE window (intervals), integer >= 2; omitted: 10 with
    #                          the propagated arrival cost, else horizon
    estimate_current = true  # lbnmpc: learn the water current too (offset-free in a current)
    estimator = "nmhe"       # lbnmpc: nmhe | ekf (the extended Kalman filter peer)
    detect_failures = true   # lbnmpc: find thrusters that give no force from the input stream
    param_filter = 0.0       # lbnmpc: time constant (s) smoothing alpha-hat for the NMPC, >= 0
    # process_noise = [0.0, 0.0, 0.0, 0.001, 0.001, 0.001]  # lbnmpc: NMHE per-sample process sigma
    #                          of (E, N, psi, u, v, r), >= 0 (this is the default; all zeros =
    #                          the paper's exact-model NMHE)
    # sigma = [0.05, 0.05, 0.07, 0.01]    # lbnmpc: NMHE measurement sigma, > 0 (the paper's)
    # area = [-10.0, 10.0, -10.0, 10.0]   # lbnmpc: soft area [E_min, E_max, N_min, N_max]
    # speed_limits = [0.5, 0.3, 0.5]      # lbnmpc: soft limits on |u|, |v|, |r|, each > 0
    # lookahead = 0.5        # baseline only: line-of-sight look-ahead (m), > 0
    # sway = false           # baseline only: also steer the cross-track error with sway

    [initial]
    offset = [0.0, 0.0, 0.0] # [dE, dN, dpsi] of the initial pose from the path's start pose

    [plant]
    dt = 0.01                # truth-plant RK4 step (s), in (0, 0.02]

    # [discovery]            # present: configuration discovery (roboat.control.discovery):
    #                          an honest run (antenna fix, per-thruster echo, never tau) with
    #                          the controller wrapped by a LayoutSupervisor
    # start = "motion"       # motion (identify the layout while tracking) | reports (build it
    #                          from latch reports, then check it) | told (the true layout)
    # reports = [{hull = 0, bow = 1}, {hull = 1, stern = 0}]  # start = "reports": what each
    #                          hull's latches sense, sides bow | stern | port | starboard ->
    #                          hull id (default: what the simulated latches sense)
    # excitation = 15.0      # N RMS per thruster while the layout is unknown, in [0, 35]
    # latch_excitation = 0.3   # rad/s^2 by which the excitation locating a hull that latched
    #                          unannounced makes the candidate cells' yaw differ, in [0, 5]
    # watch = 0.2            # rad/s^2 a null-space probe would leave uncancelled if a hull
    #                          left (moves nothing while the layout is right; 0: off), [0, 5]
    # max_force = 30.0       # N, the most any excitation asks of one thruster, in [0, 35]
    # hold = 2               # samples each excitation value is held, integer >= 1
    # confidence = 0.999     # posterior at which a layout is reported, in (0.5, 1)
    # persist = 5            # samples a layout must stay above it, integer >= 1
    # min_time = 2.0         # s of data before a layout is reported from motion, >= 0
    # gain_rel_std = 0.15    # ... and only once the free offset fit knows the yaw gain to
    #                          this relative sigma (the scale of the moment arms), > 0

    # [[events]]             # any number of faults / reconfigurations: roboat.sim.events
    # t = 40.0               # time (s), in [0, duration]; then the kind and its keys:
    # kind = "latch"         # thruster_failure (hull id, thruster, known) | sensor_dropout
    # cell = [1, 1]          # (duration) | outlier (size, direction) | nan_measurement |
    #                        # latch (cell, known, fails_after, hull_id) | unlatch (hull id,
    #                        # known) | current_change (current); known = false: the
    #                        # controller is not told (an honest run)

**Size caps** (fixed; checked when the file is loaded, before anything is allocated; the
message names the key and the cap):

=====================================  ===============================================
``duration``                           at most 86,400 s (one simulated day)
samples x logged numbers               at most 50,000,000 (400 MB): ``duration /
                                       controller.dt`` samples of ~40 + 2 per thruster
                                       numbers; a day at 5 Hz fits up to ~45 hulls
``controller.horizon``, ``mhe_horizon`` at most 200 samples
``controller.integrator_steps``        at most 50
``path.laps``                          at most 1,000
``platform.cells``                     at most 256 hulls
``disturbance.waves.components``       at most 1,000
a campaign sweep                       at most 100,000 runs (:mod:`roboat.study.campaign`)
=====================================  ===============================================

**Values that cannot be simulated meaningfully** are rejected at load too:
``controller.dt`` longer than the run (the duration, or the path's end time when no
duration is given); a controller model step ``controller.dt / integrator_steps`` above
2 s (the hull's surge time constant m11 / zeta_u is 0.92 s: explicit RK4 is unstable
beyond 2.57 s); and ``path.speed`` plus the current's magnitude (``disturbance.current``
and every ``current_change`` event) at or above the platform's top speed through the
water (:func:`top_speed`: all forward thrust against the surge drag, 2.98 m/s for any
platform of Roboat hulls with linear drag). A run whose plant state still becomes non-finite or
unphysical (speed above 50 m/s or yaw rate above 50 rad/s, :mod:`roboat.sim.limits`)
ends as failed (``completed = false``, the reason in ``error``), its samples kept.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

from ..model.platform import SHAPES, Platform, PlatformError
from ..model.reference import FigureEight, Racetrack, Reference, Waypoints
from ..model.results import RunResult
from ..sim.events import Event, EventError, events_from_tables
from ..sim.limits import MAX_DURATION_S, check_run_size

__all__ = ["Scenario", "ScenarioError", "load_scenario", "simulate", "override", "top_speed",
           "PlatformConfig", "PathConfig", "SensorsConfig", "WavesConfig", "DisturbanceConfig",
           "ControllerConfig", "InitialConfig", "PlantConfig", "MAX_HORIZON", "MAX_INTEGRATOR_STEPS",
           "MAX_MODEL_STEP", "MAX_LAPS", "MAX_WAVE_COMPONENTS", "MAX_HULLS", "MAX_DURATION_S",
           "DiscoveryConfig"]

MAX_HORIZON = 200
"""Largest ``controller.horizon`` and ``controller.mhe_horizon`` (samples; 40 s at 5 Hz)."""
MAX_INTEGRATOR_STEPS = 50
"""Largest ``controller.integrator_steps`` (RK4 steps per sample in the controller's model)."""
MAX_MODEL_STEP = 2.0
"""Longest step (s) of the controller's RK4 model, ``controller.dt / integrator_steps``: the
hull's fastest mode (surge, m11 / zeta_u = 0.92 s) makes explicit RK4 unstable beyond 2.57 s."""
MAX_LAPS = 1000
"""Largest ``path.laps``."""
MAX_WAVE_COMPONENTS = 1000
"""Largest ``disturbance.waves.components``."""
MAX_HULLS = 256
"""Largest platform (``platform.cells``), in hulls."""

_Vec = tuple[float, ...]
_Check = Callable[[Any], Any]
_PATH_KEYS = {"racetrack": ("straight", "radius", "direction", "laps", "start"),
              "figure8": ("radius", "laps", "start"), "waypoints": ("points", "corner_radius")}
_CTRL_KEYS = {"lbnmpc": ("learn", "weights", "input_reference", "freeze_alpha", "tau_max",
                         "integrator_steps", "process_noise", "sigma", "area", "speed_limits",
                         "mhe_horizon", "estimate_current", "detect_failures", "param_filter",
                         "estimator"),
              "baseline": ("lookahead", "sway")}


class ScenarioError(ValueError):
    """An invalid scenario; the message names the file, key path, value and what is allowed."""


class _Bad(Exception):  # a value failed a check; args[0] says what is allowed
    pass


def _show(v: Any) -> str:
    return json.dumps(v, default=repr)


def _isnum(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _check(ok: Callable[[Any], bool], what: str,
           conv: Callable[[Any], Any] = lambda v: v) -> _Check:
    def check(v: Any) -> Any:
        if not ok(v):
            raise _Bad(what)
        return conv(v)
    return check


def _num(gt: float | None = None, ge: float | None = None, le: float | None = None) -> _Check:
    if le is not None and (gt is not None or ge is not None):
        rng = f" in {'(' if gt is not None else '['}{gt if gt is not None else ge:g}, {le:g}]"
    else:
        rng = f" > {gt:g}" if gt is not None else f" >= {ge:g}" if ge is not None else ""
    return _check(lambda v: _isnum(v) and (gt is None or v > gt) and (ge is None or v >= ge)
                  and (le is None or v <= le), "a finite number" + rng, float)


def _int(ge: int, le: int | None = None) -> _Check:
    return _check(lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= ge
                  and (le is None or v <= le),
                  f"an integer >= {ge}" if le is None else f"an integer in [{ge}, {le:,}]")


def _choice(*choices: str) -> _Check:
    return _check(lambda v: isinstance(v, str) and v in choices,
                  "one of " + ", ".join(f'"{c}"' for c in choices))


def _vec(n: int | None, what: str, lo: float | None = None, strict: bool = True) -> _Check:
    cond = "" if lo is None else f" {'>' if strict else '>='} {lo:g}"
    return _check(lambda v: isinstance(v, list) and len(v) >= 1 and (n is None or len(v) == n)
                  and all(_isnum(x) and (lo is None or x > lo or (not strict and x == lo))
                          for x in v),
                  f"a list of {'' if n is None else f'{n} '}finite numbers{cond} {what}".rstrip(),
                  lambda v: tuple(float(x) for x in v))


def _learn(v: Any) -> str:
    from ..model.dynamics import PARAMETER_SETS  # imports CasADi: only when the key is given
    return _choice(*PARAMETER_SETS)(v)


def _alpha0(v: Any) -> float | _Vec:
    # a list's entries are checked against the parameter set's bounds (a current may be < 0)
    return (_vec(None, "") if isinstance(v, list) else _num(gt=0))(v)


_any = _check(lambda v: True, "")
_bool = _check(lambda v: isinstance(v, bool), "true or false")
_text = _check(lambda v: isinstance(v, str) and bool(v.strip()), "a non-empty string")
_cells = _check(lambda v: isinstance(v, list) and bool(v), "a non-empty list of [i, j] pairs",
                lambda v: tuple(tuple(c) if isinstance(c, list) else c for c in v))
_points = _check(lambda v: isinstance(v, list) and len(v) >= 2 and all(
    isinstance(p, list) and len(p) == 2 and all(_isnum(x) for x in p) for p in v),
    "a list of at least 2 [E, N] pairs of finite numbers",
    lambda v: tuple((float(p[0]), float(p[1])) for p in v))


def _f(default: Any, check: _Check) -> Any:
    """A config field with its default and the check of a given value."""
    return field(default=default, metadata={"check": check})


@dataclass(frozen=True)
class PlatformConfig:
    """``[platform]``: a named ``shape`` or explicit latch-grid ``cells`` (the other is None)."""
    shape: str | None = _f("single", _choice(*SHAPES))
    cells: tuple[tuple[int, int], ...] | None = _f(None, _cells)


@dataclass(frozen=True)
class PathConfig:
    """``[path]``: the reference; parameters that the kind does not take are None."""
    kind: str = _f("racetrack", _choice(*_PATH_KEYS))
    speed: float = _f(0.2, _num(gt=0))
    straight: float | None = _f(6.0, _num(ge=0))
    radius: float | None = _f(0.2 / 0.13, _num(gt=0))
    direction: str | None = _f("cw", _choice("cw", "ccw"))
    laps: int | None = _f(1, _int(1, MAX_LAPS))
    start: _Vec | None = _f((0.0, 0.0, 0.0), _vec(3, "[E, N, psi]"))
    points: tuple[tuple[float, float], ...] | None = _f(None, _points)
    corner_radius: float | None = _f(None, _num(gt=0))


@dataclass(frozen=True)
class SensorsConfig:
    """``[sensors]``: noise sigmas of position (m), heading (rad) and yaw rate (rad/s)."""
    position_std: float = _f(0.05, _num(ge=0))
    heading_std: float = _f(0.07, _num(ge=0))
    yaw_rate_std: float = _f(0.01, _num(ge=0))
    antenna: int | None = _f(None, _int(0))


_START = ("motion", "reports", "told")


@dataclass(frozen=True)
class DiscoveryConfig:
    """``[discovery]``: what configuration discovery starts from, and its settings
    (:class:`roboat.control.discovery.DiscoveryOptions`)."""
    start: str = _f("motion", _choice(*_START))
    reports: tuple[dict[str, int], ...] | None = _f(None, _check(
        lambda v: isinstance(v, list) and bool(v) and all(isinstance(r, dict) for r in v),
        "a non-empty list of tables {hull = id, bow | stern | port | starboard = id}",
        lambda v: tuple(dict(r) for r in v)))
    # the settings of roboat.control.discovery.DiscoveryOptions (None: its default),
    # checked there (study.discovery.check_discovery)
    excitation: float | None = _f(None, _any)
    latch_excitation: float | None = _f(None, _any)
    watch: float | None = _f(None, _any)
    max_force: float | None = _f(None, _any)
    hold: int | None = _f(None, _any)
    confidence: float | None = _f(None, _any)
    persist: int | None = _f(None, _any)
    min_time: float | None = _f(None, _any)
    gain_rel_std: float | None = _f(None, _any)


@dataclass(frozen=True)
class WavesConfig:
    """``[disturbance.waves]``: see :class:`roboat.sim.Waves`."""
    amplitude: float = _f(1.0, _num(ge=0))
    period: float = _f(2.0, _num(gt=0))
    direction: float = _f(0.0, _num())
    components: int = _f(5, _int(1, MAX_WAVE_COMPONENTS))
    yaw_arm: float = _f(0.1, _num(ge=0))


@dataclass(frozen=True)
class DisturbanceConfig:
    """``[disturbance]``: current, optional waves and actuator imperfections."""
    current: _Vec = _f((0.0, 0.0), _vec(2, "[E, N] (m/s)"))
    waves: WavesConfig | None = _f(None, _any)
    thruster_lag: float = _f(0.0, _num(ge=0))
    reverse_efficiency: float = _f(1.0, _num(gt=0, le=1))
    quadratic_drag: _Vec | None = _f(None, _vec(3, "(surge, sway, yaw)", 0, strict=False))


@dataclass(frozen=True)
class ControllerConfig:
    """``[controller]``: keys that the kind does not take are None."""
    kind: str = _f("lbnmpc", _choice(*_CTRL_KEYS))
    dt: float = _f(0.2, _num(gt=0))
    horizon: int = _f(15, _int(1, MAX_HORIZON))
    alpha0: float | _Vec = _f(1.0, _alpha0)
    learn: str | None = _f(None, _learn)
    weights: str | None = _f(None, _choice("default", "tuned", "paper"))
    input_reference: str | None = _f("hold", _choice("hold", "zero"))
    freeze_alpha: bool | None = _f(False, _bool)
    tau_max: float | None = _f(None, _num(gt=0))
    integrator_steps: int | None = _f(1, _int(1, MAX_INTEGRATOR_STEPS))
    mhe_horizon: int | None = _f(None, _int(2, MAX_HORIZON))
    estimate_current: bool | None = _f(None, _bool)
    estimator: str | None = _f(None, _choice("nmhe", "ekf"))
    detect_failures: bool | None = _f(True, _bool)
    param_filter: float | None = _f(0.0, _num(ge=0))
    process_noise: _Vec | None = _f(None, _vec(6, "(E, N, psi, u, v, r)", 0, strict=False))
    sigma: _Vec | None = _f(None, _vec(4, "(E, N, psi, r)", 0))
    area: _Vec | None = _f(None, _vec(4, "[E_min, E_max, N_min, N_max]"))
    speed_limits: _Vec | None = _f(None, _vec(3, "[u, v, r]", 0))
    lookahead: float | None = _f(None, _num(gt=0))
    sway: bool | None = _f(None, _bool)


@dataclass(frozen=True)
class InitialConfig:
    """``[initial]``: offset ``[dE, dN, dpsi]`` of the initial pose from the path start."""
    offset: _Vec = _f((0.0, 0.0, 0.0), _vec(3, "[dE, dN, dpsi]"))


@dataclass(frozen=True)
class PlantConfig:
    """``[plant]``: truth-plant integration step (s)."""
    dt: float = _f(0.01, _num(gt=0, le=0.02))


@dataclass(frozen=True)
class Scenario:
    """One validated run (see the module docstring); ``source`` names it in messages."""
    name: str = _f("run", _text)
    seed: int = _f(0, _int(0))
    duration: float | None = _f(None, _num(gt=0, le=MAX_DURATION_S))
    platform: PlatformConfig = field(default_factory=PlatformConfig)
    path: PathConfig = field(default_factory=PathConfig)
    sensors: SensorsConfig = field(default_factory=SensorsConfig)
    disturbance: DisturbanceConfig = field(default_factory=DisturbanceConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    initial: InitialConfig = field(default_factory=InitialConfig)
    plant: PlantConfig = field(default_factory=PlantConfig)
    events: tuple[Event, ...] = _f((), _any)  # checked against the platform in _from_dict
    discovery: DiscoveryConfig | None = _f(None, _any)  # read in _from_dict
    source: str = field(default="scenario", compare=False, repr=False)

    def to_dict(self) -> dict[str, Any]:
        """TOML-shaped plain data (no None) that round-trips through :func:`load_scenario`."""
        def clean(v: Any) -> Any:
            if isinstance(v, dict):
                return {k: clean(x) for k, x in v.items() if x is not None}
            return [clean(x) for x in v] if isinstance(v, (list, tuple)) else v
        return clean({k: v for k, v in asdict(self).items()
                      if k != "source" and (k != "events" or self.events)})

    def build_platform(self) -> Platform:
        """The :class:`~roboat.model.platform.Platform` of ``[platform]``."""
        shape, cells = self.platform.shape, self.platform.cells
        try:
            if shape is not None:
                return Platform.from_shape(shape)
            return Platform.from_cells(cells or ())
        except PlatformError as exc:
            key = "platform.shape" if shape is not None else "platform.cells"
            raise ScenarioError(f"{self.source}: {key}: {exc}") from None

    def build_reference(self) -> Reference:
        """The reference path of ``[path]`` (without the initial offset)."""
        p = self.path
        kw = {k: getattr(p, k) for k in ("speed", *_PATH_KEYS[p.kind])}
        cls = {"racetrack": Racetrack, "figure8": FigureEight, "waypoints": Waypoints}[p.kind]
        try:
            return cls(**kw)  # type: ignore[abstract, arg-type]
        except ValueError as exc:
            msg = str(exc)
            key = next((k for k in ("corner_radius", "points", *kw) if k in msg),
                       "points" if p.kind == "waypoints" else "")
            raise ScenarioError(f"{self.source}: path{'.' * bool(key)}{key}: {msg}") from None

    def build_controller(self, platform: Platform, reference: Reference) -> Any:
        """A new controller of ``[controller]`` for ``platform`` tracking ``reference``."""
        c = self.controller
        try:
            if c.kind == "baseline":
                from ..control.baseline import BaselineController
                return BaselineController(platform, reference, lookahead=c.lookahead or 0.5,
                                          sway=bool(c.sway))
            from ..model.dynamics import PARAMETER_SETS
            from ..control.lbnmpc import DEFAULT_LEARN, LBNMPC
            n = PARAMETER_SETS[c.learn or DEFAULT_LEARN].n
            alpha0 = np.atleast_1d(np.asarray(c.alpha0, dtype=float))
            if alpha0.size == 1:  # one value for every model parameter (a current starts at 0)
                alpha0 = np.broadcast_to(alpha0, (n,))
            kw = {k: getattr(c, k) for k in _CTRL_KEYS["lbnmpc"] if getattr(c, k) is not None}
            return LBNMPC(platform, reference, dt=c.dt, horizon=c.horizon, alpha0=alpha0.copy(),
                          **kw)
        except ValueError as exc:
            raise ScenarioError(f"{self.source}: controller: {exc}") from None


def _table(src: str, data: Any, prefix: str, cls: type, keys: Sequence[str] | None = None,
           context: str = "", defaults: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Check ``data`` against the fields of ``cls`` (only ``keys``); the values or defaults."""
    if not isinstance(data, Mapping):
        raise ScenarioError(f"{src}: {prefix} must be a table [{prefix}] (got {_show(data)})")
    fs = {f.name: f for f in fields(cls) if f.name != "source"}
    allowed = tuple(keys if keys is not None else fs)
    dot = prefix + "." if prefix else ""
    for k in data:
        if k not in allowed:
            where = context or (f"in [{prefix}]" if prefix else "at the top level")
            raise ScenarioError(f"{src}: unknown key {dot}{k} {where}; allowed keys: "
                                f"{', '.join(allowed)}")
    out = {}
    for k in allowed:
        check = fs[k].metadata.get("check")
        if check is None:
            continue
        try:
            out[k] = check(data[k]) if k in data else (defaults or {}).get(k, fs[k].default)
        except _Bad as bad:
            got = _show(data[k])
            raise ScenarioError(f"{src}: {dot}{k} must be {bad.args[0]} (got {got})") from None
    return out


def _kind(src: str, data: Any, prefix: str, cls: type) -> str:
    return _table(src, {k: v for k, v in data.items() if k == "kind"} if isinstance(data, Mapping)
                  else data, prefix, cls, ("kind",))["kind"]


def _read_platform(src: str, data: Any) -> PlatformConfig:
    if isinstance(data, Mapping) and isinstance(data.get("cells"), list) \
            and len(data["cells"]) > MAX_HULLS:
        raise ScenarioError(f"{src}: platform.cells has {len(data['cells']):,} hulls, more than the "
                            f"cap of {MAX_HULLS}")
    v = _table(src, data, "platform", PlatformConfig, defaults={"shape": None})
    if v["shape"] is not None and v["cells"] is not None:
        raise ScenarioError(f"{src}: platform.shape and platform.cells are both given "
                            f"({_show(v['shape'])} and {_show(data['cells'])}); give only one")
    if v["cells"] is None:
        return PlatformConfig(shape=v["shape"] or "single")
    try:
        return PlatformConfig(shape=None, cells=Platform.from_cells(v["cells"]).cells)
    except PlatformError as exc:
        raise ScenarioError(f"{src}: platform.cells: {exc}") from None


def _read_path(src: str, data: Any) -> PathConfig:
    kind = _kind(src, data, "path", PathConfig)
    defaults = {"radius": 1.5, "corner_radius": 0.5,
                "points": ((0.0, 0.0), (6.0, 0.0), (6.0, 3.0), (0.0, 3.0))}
    v = _table(src, data, "path", PathConfig, ("kind", "speed", *_PATH_KEYS[kind]),
               f'for path kind "{kind}"', defaults if kind != "racetrack" else None)
    return PathConfig(**{**{f.name: None for f in fields(PathConfig)}, **v})


def _read_controller(src: str, data: Any) -> ControllerConfig:
    kind = _kind(src, data, "controller", ControllerConfig)
    v = _table(src, data, "controller", ControllerConfig, ("kind", "dt", "horizon", "alpha0",
               *_CTRL_KEYS[kind]), f'for controller kind "{kind}"', {"lookahead": 0.5, "sway": False})
    if kind == "baseline":
        return ControllerConfig(**{**dict.fromkeys(_CTRL_KEYS["lbnmpc"]), **v})
    from ..model.dynamics import PARAMETER_SETS
    from ..control.lbnmpc import DEFAULT_LEARN

    pset = PARAMETER_SETS[v["learn"] or DEFAULT_LEARN]
    full = pset.with_current() if v["estimate_current"] is not False else pset
    a = np.atleast_1d(np.asarray(v["alpha0"], dtype=float))
    n_ok = (1, pset.n, full.n)  # one value for all, the model's, or (learning the current) with its E, N
    lo, hi = np.asarray(full.lower[:a.size]), np.asarray(full.upper[:a.size])
    if a.size not in n_ok or (a.size == 1 and not pset.lower[0] <= a[0] <= pset.upper[0]) \
            or (a.size > 1 and (np.any(a < lo) or np.any(a > hi))):
        lims = ", ".join(f"{n} in [{lo:g}, {hi:g}]" for n, lo, hi in
                         zip(full.names, full.lower, full.upper))
        sizes = f"{pset.n}" + (f" or {full.n} (with the current's initial E, N)" if full.n != pset.n else "")
        raise ScenarioError(f"{src}: controller.alpha0 must be a number or a list of {sizes} "
                            f"for learn = \"{pset.name}\" ({lims}) (got {_show(data['alpha0'])})")
    area = v["area"]
    if area is not None and not (area[0] < area[1] and area[2] < area[3]):
        raise ScenarioError(f"{src}: controller.area must be [E_min, E_max, N_min, N_max] with "
                            f"E_min < E_max and N_min < N_max (got {_show(data['area'])})")
    return ControllerConfig(**v)


def _from_dict(data: Any, src: str) -> Scenario:
    top = _table(src, data, "", Scenario)
    sub = {f.name: data.get(f.name, {}) for f in fields(Scenario) if "check" not in f.metadata}
    dist = _table(src, sub["disturbance"], "disturbance", DisturbanceConfig)
    if dist["waves"] is not None:
        dist["waves"] = WavesConfig(**_table(src, dist["waves"], "disturbance.waves", WavesConfig))
    sc = Scenario(
        **top, platform=_read_platform(src, sub["platform"]), path=_read_path(src, sub["path"]),
        sensors=SensorsConfig(**_table(src, sub["sensors"], "sensors", SensorsConfig)),
        disturbance=DisturbanceConfig(**dist), controller=_read_controller(src, sub["controller"]),
        initial=InitialConfig(**_table(src, sub["initial"], "initial", InitialConfig)),
        plant=PlantConfig(**_table(src, sub["plant"], "plant", PlantConfig)), source=src)
    if sc.controller.dt < sc.plant.dt:
        raise ScenarioError(f"{src}: controller.dt must be >= plant.dt = {sc.plant.dt:g} "
                            f"(got {sc.controller.dt:g})")
    end = sc.build_reference().end_time  # waypoint fillets etc. are checked by the reference
    platform = sc.build_platform()
    _check_feasible(sc, platform, end)
    try:
        events = events_from_tables(data.get("events", []), platform,
                                    sc.duration if sc.duration is not None else end)
    except EventError as exc:
        raise ScenarioError(f"{src}: {exc}") from None
    for i, ev in enumerate(events):
        if getattr(ev, "kind", None) == "current_change":
            _check_speed(sc, platform, ev.current, f"events[{i}].current")
    sc = replace(sc, events=events)
    if top["discovery"] is not None:
        sc = replace(sc, discovery=DiscoveryConfig(**_table(src, top["discovery"], "discovery",
                                                           DiscoveryConfig)))
    from .discovery import check_discovery  # the antenna stays on; reports are consistent

    check_discovery(sc)
    return sc


def top_speed(platform: Platform, quadratic_drag: Sequence[float] | None = None) -> float:
    """The fastest steady surge through the water (m/s): every thruster's forward force
    against the platform's surge damping (and quadratic drag, if given)."""
    tau_u = float(np.abs(platform.B[0]) @ platform.f_max)
    d = float(platform.damping_matrix[0, 0])
    q = 0.0 if quadratic_drag is None else platform.n_hulls * float(quadratic_drag[0])
    return tau_u / d if q <= 0 else (-d + math.sqrt(d * d + 4 * q * tau_u)) / (2 * q)


def _check_speed(sc: Scenario, platform: Platform, current: Sequence[float], where: str) -> None:
    u_max = top_speed(platform, sc.disturbance.quadratic_drag)
    c = math.hypot(*current)
    need = sc.path.speed + c
    if need >= u_max:
        what = (f"path.speed {sc.path.speed:g} m/s" if c == 0 else
                f"path.speed {sc.path.speed:g} m/s plus the current ({where}) {c:g} m/s")
        raise ScenarioError(
            f"{sc.source}: {what} is at or above the top speed of this platform through the water, "
            f"{u_max:.2f} m/s (all forward thrust against its surge drag): no thruster set can "
            f"follow the path; the sum must stay below it")


def _check_feasible(sc: Scenario, platform: Platform, path_end: float) -> None:
    """Values that pass every key's own check but cannot be simulated meaningfully."""
    src, c = sc.source, sc.controller
    _check_speed(sc, platform, sc.disturbance.current, "disturbance.current")
    duration = sc.duration if sc.duration is not None else path_end
    what = "duration" if sc.duration is not None else \
        "duration (none given, so the path's end time: its length / path.speed)"
    try:
        check_run_size(duration, c.dt, platform.n_thrusters, what=what)
    except ValueError as exc:
        raise ScenarioError(f"{src}: {exc}") from None
    if c.dt > duration:
        raise ScenarioError(f"{src}: controller.dt = {c.dt:g} s is longer than the run ({what} = "
                            f"{duration:g} s): the controller would act once")
    steps = c.integrator_steps or 1
    if c.dt / steps > MAX_MODEL_STEP:
        hint = ("raise controller.integrator_steps or shorten controller.dt"
                if c.kind == "lbnmpc" else "shorten controller.dt")
        raise ScenarioError(f"{src}: controller.dt = {c.dt:g} s is too long a control period"
                            + (f" for {steps} integrator step(s)" if c.kind == "lbnmpc" else "")
                            + f": at most {MAX_MODEL_STEP:g} s per model step (the hull's surge "
                            f"time constant is 0.92 s); {hint}")


def load_scenario(scenario: str | Path | Mapping[str, Any] | Scenario) -> Scenario:
    """Read and validate a scenario.

    Parameters
    ----------
    scenario : str, Path, mapping or Scenario
        A path to a ``.toml`` file, or a dict shaped like the TOML (e.g. from
        :meth:`Scenario.to_dict`). A :class:`Scenario` is returned as is.

    Returns
    -------
    Scenario
        The validated scenario.

    Raises
    ------
    ScenarioError
        If the file is missing or unreadable, is not valid TOML (the message gives the
        line) or any value is invalid (the message names the key path).
    """
    if isinstance(scenario, Scenario):
        return scenario
    if isinstance(scenario, Mapping):
        return _from_dict(scenario, "scenario")
    path = Path(scenario)
    if not path.is_file():
        what = ("is a directory, not a file" if path.is_dir()
                else "is not a regular file" if path.exists() else "does not exist")
        raise ScenarioError(f"scenario file {str(path)!r} {what}")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"cannot read scenario file {str(path)!r}: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: TOML syntax error: {exc}") from None
    return _from_dict(data, str(path))


def override(scenario: Scenario, **changes: Any) -> Scenario:
    """``scenario`` with top-level keys (``seed``, ``duration``, ``name``) replaced and every
    check of :func:`load_scenario` run again (caps and feasibility included).

    Raises
    ------
    ScenarioError
        As :func:`load_scenario`, naming the key.
    """
    data = scenario.to_dict()
    data.update({k: v for k, v in changes.items() if v is not None})
    return _from_dict(data, scenario.source)


def simulate(scenario: Scenario | str | Path | Mapping[str, Any],
             progress: Callable[[float], None] | None = None,
             events: Sequence[Any] = ()) -> RunResult:
    """Run a scenario in closed loop.

    Parameters
    ----------
    scenario : Scenario, path or mapping
        The run (anything :func:`load_scenario` accepts).
    progress : callable, optional
        Called with the fraction done after each control sample.
    events : sequence
        More events for :func:`roboat.sim.run_closed_loop` (latching, faults, ...), run
        with the scenario's ``[[events]]``.

    Returns
    -------
    RunResult
        ``meta`` holds the scenario (:meth:`Scenario.to_dict`), controller kind, seed,
        name and learned-parameter names. A failure inside the loop (or Ctrl-C) ends the
        run early with ``completed = False``; the samples so far are kept.
    """
    from ..sim import Plant, Sensors, Waves, run_closed_loop

    sc = load_scenario(scenario)
    platform, reference = sc.build_platform(), sc.build_reference()
    x0 = np.concatenate([reference.start_pose + np.asarray(sc.initial.offset), np.zeros(3)])
    d, s, w = sc.disturbance, sc.sensors, sc.disturbance.waves
    waves = None if w is None else Waves(**asdict(w), seed=sc.seed + 1)
    plant = Plant(platform, x0, dt=sc.plant.dt, current=d.current, waves=waves,
                  thruster_lag=d.thruster_lag, reverse_efficiency=d.reverse_efficiency,
                  quadratic_drag=None if d.quadratic_drag is None else np.array(d.quadratic_drag))
    duration = reference.end_time if sc.duration is None else sc.duration
    if sc.discovery is not None:
        from .discovery import build_supervisor

        controller = build_supervisor(sc, platform, reference)
        sensors = Sensors(**{**asdict(s), "antenna": controller.antenna}, seed=sc.seed)
    else:
        sensors = Sensors(**asdict(s), seed=sc.seed)
        controller = sc.build_controller(platform, reference)
    meta = {"scenario": sc.to_dict(), "controller": sc.controller.kind, "seed": sc.seed,
            "name": sc.name, "platform": platform.name,
            "alpha_names": list(getattr(controller, "param_names", None) or [])}
    result = run_closed_loop(plant, sensors, controller, reference, duration, dt=sc.controller.dt,
                             events=(*sc.events, *events), progress=progress, meta=meta)
    if sc.discovery is not None:
        result.meta["discovery"] = controller.report()
    return result
