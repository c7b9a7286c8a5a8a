"""Drawing helpers shared by the run figures (:mod:`roboat.viz.plots`) and the paper's
figures (:mod:`roboat.viz.paper_figures`).

Every figure is a :class:`matplotlib.figure.Figure` on an explicit Agg canvas: nothing here
needs a display, touches ``pyplot``'s figure registry or changes the user's backend.
What a figure shows comes from the run itself: the controller's own input bound
(``meta["tau_max"]``, per axis, updated at every platform change), the learned
parameters' bounds (``meta["param_bounds"]``), the events and the detected faults.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..model.platform import Platform
from ..model.reference import Reference
from ..model.results import RunResult

__all__ = ["figure_legend", "DPI", "TAU_LABELS", "figure", "save", "has", "has_estimates", "unwrap", "match_turns",
           "nanmean", "param_names", "model_params", "current_params", "tex", "platform_outline",
           "draw_outlines", "draw_path", "bounds", "draw_heading", "draw_velocity", "tau_bounds",
           "draw_tau", "draw_params", "shape_label", "title", "mark_events"]

DPI = 110
TAU_LABELS = (r"$\tau_u$ (N)", r"$\tau_v$ (N)", r"$\tau_r$ (N m)")
_EVENT_COLORS = {"thruster_failure": "tab:red", "latch": "tab:purple", "unlatch": "tab:purple",
                 "current_change": "tab:cyan", "sensor_dropout": "tab:brown",
                 "outlier": "tab:brown", "nan_measurement": "tab:brown"}
_EVENT_SHORT = {"thruster_failure": "thruster fails", "latch": "latch", "unlatch": "unlatch",
                "current_change": "current", "sensor_dropout": "dropout", "outlier": "outlier",
                "nan_measurement": "NaN meas."}


def figure(nrows: int = 1, ncols: int = 1, size: tuple[float, float] = (7.0, 4.5),
           **kw: Any) -> tuple[Any, np.ndarray]:
    """A new Agg-backed figure (never registered with pyplot) and its axes array."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False, **kw)
    return fig, axes


def figure_legend(fig: Any, axes: Sequence[Any], ncol: int = 3) -> None:
    """One legend below all ``axes`` with every distinct label once."""
    handles: dict[str, Any] = {}
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(lab, h)
    if not handles:
        return
    try:  # matplotlib >= 3.7 places it outside the axes with constrained layout
        fig.legend(list(handles.values()), list(handles), loc="outside lower center", ncol=ncol,
                   fontsize="small")
    except ValueError:
        fig.legend(list(handles.values()), list(handles), loc="lower center", ncol=ncol,
                   fontsize="small")


def save(fig: Any, path: Path, outer: bool = False) -> Path:
    """Write ``fig`` as PNG to ``path`` and release it (``outer``: keep only the outer x
    labels of a stacked, x-shared figure)."""
    if outer:
        for ax in fig.axes:
            ax.label_outer()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI, format="png")
    fig.clear()
    return path


def has(arr: np.ndarray) -> bool:
    """True when ``arr`` is non-empty and holds at least one finite value."""
    a = np.asarray(arr, dtype=float)
    return bool(a.size) and bool(np.isfinite(a).any())


def has_estimates(result: RunResult) -> bool:
    """Whether the run's controller gave state estimates."""
    return result.n_samples > 0 and has(result.x_hat)


def unwrap(a: np.ndarray) -> np.ndarray:
    """Unwrap an angle series across its NaN gaps (NaNs stay NaN)."""
    out = np.array(a, dtype=float)
    ok = np.isfinite(out)
    if ok.any():
        out[ok] = np.unwrap(out[ok])
    return out


def match_turns(a: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Shift the unwrapped angle ``a`` by a multiple of 2 pi to start near ``target``."""
    both = np.isfinite(a) & np.isfinite(target)
    if not both.any():
        return a
    i = int(np.argmax(both))
    return a - 2.0 * np.pi * np.round((a[i] - target[i]) / (2.0 * np.pi))


def nanmean(a: np.ndarray) -> float:
    """Mean of the finite values (NaN if none)."""
    a = np.asarray(a, dtype=float)
    a = a[np.isfinite(a)]
    return float(a.mean()) if a.size else float("nan")


def param_names(result: RunResult) -> list[str]:
    """Names of the learned parameters (columns of ``result.alpha``)."""
    names = list(result.meta.get("alpha_names") or [])
    n_p = result.alpha.shape[1] if result.alpha.ndim == 2 else 0
    return [names[i] if i < len(names) else ("alpha" if n_p == 1 else f"p{i}") for i in range(n_p)]


def current_params(names: Sequence[str]) -> list[int]:
    """Indices of the learned water current (m/s) among ``names``."""
    return [i for i, n in enumerate(names) if n.startswith("current_")]


def model_params(names: Sequence[str]) -> list[int]:
    """Indices of the dimensionless model parameters among ``names``."""
    cur = set(current_params(names))
    return [i for i in range(len(names)) if i not in cur]


def tex(name: str) -> str:
    """A parameter name as a label (Greek names get their symbol and a hat)."""
    greek = {"alpha", "beta", "gamma", "delta", "theta", "kappa", "mu", "sigma"}
    return rf"$\hat\{name}$" if name in greek else name


def platform_outline(result: RunResult, t: float | None = None) -> np.ndarray | None:
    """Body-frame hull corners (n, 4, 2) of the run's platform at time ``t`` (latch and
    unlatch events change it), or None if unknown."""
    cells = result.meta.get("cells") if t is None else result.cells_at(t)
    if not cells:
        return None
    try:
        return Platform.from_cells([tuple(c) for c in cells]).outline()
    except (ValueError, TypeError):
        return None


def draw_outlines(ax: Any, result: RunResult, n_outlines: int) -> None:
    """Hull rectangles at ``n_outlines`` evenly spaced samples of the true pose (and at
    every platform change)."""
    from matplotlib.collections import PolyCollection

    K = result.n_samples
    if platform_outline(result) is None or n_outlines <= 0 or K == 0:
        return
    idx = list(np.unique(np.linspace(0, K - 1, n_outlines).round().astype(int)))
    for ev in result.meta.get("events_applied") or []:
        if ev.get("event") in ("latch", "unlatch"):
            idx.append(int(np.clip(np.searchsorted(result.t, ev.get("t", 0.0)), 0, K - 1)))
    polys = []
    for k in sorted(set(idx)):
        E, N, psi = result.x[k, :3]
        body = platform_outline(result, float(result.t[k]))
        if body is None or not np.all(np.isfinite((E, N, psi))):
            continue
        c, s = np.cos(psi), np.sin(psi)
        R = np.array([[c, -s], [s, c]])
        polys.extend(body @ R.T + np.array([E, N]))
    if polys:
        ax.add_collection(PolyCollection(polys, facecolors="tab:orange", edgecolors="k",
                                         alpha=0.35, linewidths=0.6, zorder=3))


def draw_path(ax: Any, result: RunResult, reference: Reference, n_outlines: int = 6,
              title: str | None = None, legend: bool = True) -> None:
    """Desired path, true path, start marker, event markers and platform outlines on ``ax``."""
    pts = reference.points()
    ax.plot(pts[:, 0], pts[:, 1], "k--", lw=1.2, label="desired")
    if result.n_samples:
        ax.plot(result.x[:, 0], result.x[:, 1], color="tab:blue", lw=1.4, label="actual")
        ax.plot(result.x[0, 0], result.x[0, 1], "o", color="tab:green", ms=7, zorder=4,
                label="start")
        evs = [ev for ev in result.meta.get("events_applied") or [] if "t" in ev]
        for j, ev in enumerate(evs):
            k = int(np.clip(np.searchsorted(result.t, ev["t"]), 0, result.n_samples - 1))
            ax.plot(result.x[k, 0], result.x[k, 1], "X", ms=8, zorder=5,
                    color=_EVENT_COLORS.get(ev.get("event", ""), "k"),
                    label="events" if j == 0 else None)
            ax.annotate(f"{_EVENT_SHORT.get(ev.get('event', ''), ev.get('event', ''))} "
                        f"{ev['t']:g} s", (result.x[k, 0], result.x[k, 1]), fontsize="x-small",
                        xytext=(4, 4), textcoords="offset points")
    draw_outlines(ax, result, n_outlines)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("E (m)")
    ax.set_ylabel("N (m)")
    ax.grid(True, alpha=0.3)
    if title:
        ax.set_title(title)
    if legend:
        ax.legend(loc="best", fontsize="small")


def bounds(ax: Any, lo: float, hi: float, label: str = "bounds") -> None:
    """Dashed horizontal bounds."""
    ax.axhline(lo, color="gray", ls="--", lw=1.0, label=label)
    ax.axhline(hi, color="gray", ls="--", lw=1.0)


def draw_heading(ax_psi: Any, ax_r: Any, result: RunResult) -> None:
    """Fig. 6a: measured (unwrapped) vs estimated heading, measured vs estimated yaw rate."""
    t = result.t
    psi_hat = unwrap(result.x_hat[:, 2])
    psi_meas = match_turns(unwrap(result.y[:, 2]), psi_hat)
    ok = np.isfinite(psi_meas)
    ax_psi.plot(t[ok], psi_meas[ok], ".", ms=2.5, color="tab:gray", label="measured")
    ax_psi.plot(t, psi_hat, color="tab:red", lw=1.3, label="estimated")
    ax_psi.set_ylabel(r"$\psi$ (rad)")
    ax_psi.set_title("Heading")
    ok = np.isfinite(result.y[:, 3])
    ax_r.plot(t[ok], result.y[ok, 3], ".", ms=2.5, color="tab:gray", label="measured")
    ax_r.plot(t, result.x_hat[:, 5], color="tab:red", lw=1.3, label="estimated")
    ax_r.set_ylabel(r"$r$ (rad/s)")
    ax_r.set_title("Yaw rate")
    for ax in (ax_psi, ax_r):
        ax.set_xlabel("t (s)")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize="small")


def draw_velocity(ax_u: Any, ax_v: Any, result: RunResult) -> None:
    """Fig. 6b: estimated surge and sway velocity with their references."""
    t = result.t
    for ax, i, sym in ((ax_u, 3, "u"), (ax_v, 4, "v")):
        ax.plot(t, result.x_ref[:, i], "k--", lw=1.1, label=rf"${sym}_{{ref}}$")
        ax.plot(t, result.x_hat[:, i], color="tab:red", lw=1.3, label=rf"$\hat {sym}$")
        ax.set_ylabel(rf"${sym}$ (m/s)")
        ax.set_xlabel("t (s)")
        ax.set_title("Surge velocity" if sym == "u" else "Sway velocity")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize="small")


def tau_bounds(result: RunResult) -> list[tuple[float, np.ndarray]]:
    """The controller's bound on |tau| per axis as ``[(t_from, bound(3,)), ...]``: the
    recorded bound at the start and after every event that changed it; empty if the run
    did not record one."""
    tm = result.meta.get("tau_max")
    if tm is None:
        return []
    out = [(float(result.t[0]) if result.n_samples else 0.0, np.asarray(tm, dtype=float))]
    for ev in result.meta.get("events_applied") or []:
        if ev.get("tau_max") is not None and not np.allclose(ev["tau_max"], out[-1][1]):
            out.append((float(ev["t"]), np.asarray(ev["tau_max"], dtype=float)))
    return out


def _step_xy(segments: list[tuple[float, np.ndarray]], i: int, t_end: float) -> tuple[list[float], list[float]]:
    xs: list[float] = []
    ys: list[float] = []
    for j, (t0, b) in enumerate(segments):
        t1 = segments[j + 1][0] if j + 1 < len(segments) else t_end
        xs += [t0, t1]
        ys += [float(b[i]), float(b[i])]
    return xs, ys


def _bound_text(segs: list[tuple[float, np.ndarray]], i: int) -> str:
    vals = [(t0, float(b[i])) for t0, b in segs]
    text = f"{vals[0][1]:.3g}"
    for t0, v in vals[1:]:
        text += f" \u2192 {v:.3g} at {t0:g} s"
    return text


def draw_tau(axes: Sequence[Any], result: RunResult, tau_max: float | None = None,
             legend: bool = True) -> None:
    """Fig. 6c: the asked generalised force and the one the thrusters gave (``B f``), one
    axis per component (its own unit and bound) or all on one.

    The bound is the controller's (:func:`tau_bounds`; ``tau_max`` only for runs that did
    not record it). It is drawn when the force comes within 30 % of it; further below, the
    axis follows the force and the legend gives the bound's value, marked "off the axis".
    """
    t = result.t
    colors = ("tab:blue", "tab:orange", "tab:green")
    one = len(axes) == 1
    segs = tau_bounds(result)
    if not segs and tau_max is not None:
        segs = [(float(t[0]) if t.size else 0.0, np.full(3, float(tau_max)))]
    t_end = float(t[-1]) if t.size else 1.0
    comps_of = [list(range(3))] if one else [[0], [1], [2]]
    for ax, comps in zip(axes, comps_of):
        peak = max([float(np.nanmax(np.abs(result.tau[:, c]))) if has(result.tau[:, c]) else 0.0
                    for c in comps] + [1e-3])
        bound = max((float(b[c]) for _, b in segs for c in comps), default=None)
        show = bound is not None and peak >= 0.3 * bound
        for i in comps:
            lab = TAU_LABELS[i].split(" (")[0]
            if not one and has(result.tau_applied[:, i]):
                ax.plot(t, result.tau_applied[:, i], color="0.72", lw=2.6,
                        label=r"applied by the thrusters ($B f$)")
            ax.plot(t, result.tau[:, i], color=colors[i], lw=1.1, label=f"{lab} asked")
        if segs:
            same = all(np.allclose(b[comps], b[comps[0]]) for _, b in segs)
            for i in comps[:1] if same else comps:
                xs, ys = _step_xy(segs, i, t_end)
                sym = TAU_LABELS[i].split(" (")[0]
                label = (rf"controller bound $\pm${_bound_text(segs, i)} (every axis)" if one and same
                         else rf"controller bound on {sym}: $\pm${_bound_text(segs, i)}")
                col = "gray" if (not one or same) else colors[i]
                if show:
                    ax.plot(xs, ys, color=col, ls="--", lw=1.0, label=label)
                    ax.plot(xs, [-y for y in ys], color=col, ls="--", lw=1.0)
                else:
                    ax.plot([], [], color=col, ls="--", lw=1.0, label=label + " (off the axis)")
        top = max(peak, bound) if show and bound is not None else peak
        ax.set_ylim(-1.15 * top, (1.5 if one else 1.15) * top)
        ax.set_ylabel(r"$\tau$ (N, N m)" if one else TAU_LABELS[comps[0]])
        ax.set_xlabel("t (s)")
        ax.grid(True, alpha=0.3)
        if legend:
            ax.legend(loc="upper right", fontsize="small", ncol=2)


def draw_params(ax: Any, result: RunResult, which: Sequence[int], draw_bounds: bool = True,
                label_prefix: str = "", color: Any = None) -> None:
    """The learned parameters ``which`` (indices) over time, with the estimator's bounds
    when they are known and lie near the data (else named in the legend)."""
    names = param_names(result)
    for j, i in enumerate(which):
        lab = tex(names[i]) if not names[i].startswith("current_") else \
            f"current {names[i][8:]} (learned)"
        if label_prefix:
            lab = label_prefix if len(which) == 1 else f"{label_prefix}: {lab}"
        ax.plot(result.t, result.alpha[:, i], lw=1.3, label=lab, color=color if j == 0 else None)
    pb = result.meta.get("param_bounds") or {}
    if not draw_bounds or not which:
        return
    bs = {tuple(pb[names[i]]) for i in which if names[i] in pb}
    if len(bs) != 1:
        return
    lo, hi = next(iter(bs))
    data = result.alpha[:, list(which)]
    data = data[np.isfinite(data)]
    if not data.size:
        return
    dlo, dhi = float(data.min()), float(data.max())
    span = max(dhi - dlo, 1e-6)
    near = [b for b in (lo, hi) if dlo - 0.5 * span <= b <= dhi + 0.5 * span]
    off = [b for b in (lo, hi) if b not in near]
    rng = f"\u00b1{hi:g}" if lo == -hi else f"[{lo:g}, {hi:g}]"
    label = f"estimator bounds {rng}" + (
        " (off the axis)" if len(off) == 2 else f" ({off[0]:g} off the axis)" if off else "")
    if near:
        for j, b in enumerate(near):
            ax.axhline(b, color="gray", ls="--", lw=1.0, label=label if j == 0 else None)
    else:
        ax.plot([], [], color="gray", ls="--", lw=1.0, label=label)


def shape_label(result: RunResult) -> str:
    """The platform and how it changed: ``"L3 -> 4 hulls at 40 s"``."""
    m = result.meta
    base = m.get("shape") or m.get("platform") or m.get("config")
    n0 = int(m.get("n_hulls") or len(m.get("cells") or []) or 0)
    if not base or str(base).startswith("cells"):  # a custom shape: say how many hulls
        base = f"{n0} hull{'s' * (n0 != 1)}" if n0 else ""
    steps = []
    prev = [list(c) for c in m.get("cells") or []]
    for ev in m.get("events_applied") or []:
        cells = ev.get("cells")
        if cells and cells != prev:
            steps.append(f"{len(cells)} hull{'s' * (len(cells) != 1)} at {ev.get('t', 0):g} s")
            prev = cells
    return " \u2192 ".join([b for b in [base] if b] + steps)


def title(result: RunResult, what: str, seed: bool = False) -> str:
    """``what (platform and its changes, controller[, seed s])``."""
    bits = [shape_label(result), result.meta.get("controller")]
    if seed and result.meta.get("seed") is not None:
        bits.append(f"seed {result.meta['seed']}")
    bits = [str(b) for b in bits if b]
    return f"{what} ({', '.join(bits)})" if bits else what


def mark_events(ax: Any, result: RunResult, text: bool = True) -> None:
    """Dotted vertical lines at the run's events and dashed red ones where the controller
    found a failed thruster (with short labels when ``text``)."""
    from matplotlib.transforms import blended_transform_factory

    tr = blended_transform_factory(ax.transData, ax.transAxes)
    seen: set[str] = set()
    for ev in result.meta.get("events_applied") or []:
        kind = ev.get("event", "")
        lab = "events" if "events" not in seen else None
        seen.add("events")
        ax.axvline(ev.get("t", 0.0), color=_EVENT_COLORS.get(kind, "k"), ls=":", lw=1.2, label=lab)
        if text:
            ax.text(ev.get("t", 0.0), 0.99, " " + _EVENT_SHORT.get(kind, kind), transform=tr,
                    rotation=90, va="top", ha="right", fontsize="x-small",
                    color=_EVENT_COLORS.get(kind, "k"))
    for f in result.meta.get("detected_faults") or []:
        lab = "fault found" if "found" not in seen else None
        seen.add("found")
        ax.axvline(f["t_found"], color="tab:red", ls="--", lw=1.2, label=lab)
        if text:
            ax.text(f["t_found"], 0.01, f" found {f['thruster']}", transform=tr, rotation=90,
                    va="bottom", ha="left", fontsize="x-small", color="tab:red")
