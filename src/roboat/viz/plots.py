"""Figures of closed-loop runs: one run (:func:`plot_run`) and the paper's set (:func:`plot_paper`).

Every figure is a :class:`matplotlib.figure.Figure` drawn on an explicit Agg canvas, so
nothing here needs a display, touches ``pyplot``'s global figure registry or changes the
user's matplotlib backend; each figure is released as soon as its PNG is written.

The figures follow Kayacan et al. (learning-based NMPC of reconfigurable Roboat
platforms): Fig. 5 (paths, errors and alpha-hat of the four configurations), Fig. 6
(estimates and inputs of the L3 platform) and Fig. 7 (box plot of the mean errors).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..model.platform import Platform
from ..model.reference import Reference
from ..model.results import RunResult

__all__ = ["plot_run", "plot_paper", "ALPHA_BOUNDS", "TAU_MAX", "PAPER_MEANS"]

ALPHA_BOUNDS: tuple[float, float] = (0.25, 10.0)
"""Bounds of the learned parameter alpha in the NMHE (eq. 21 of the paper)."""

TAU_MAX: float = 40.0
"""NMPC bound on each component of tau (N, N, N m)."""

PAPER_MEANS: dict[str, float] = {
    "single": 0.0950, "side_by_side": 0.1115, "back_to_front": 0.1259, "L3": 0.1191,
}
"""Mean Euclidean errors (m) reported in the paper's Fig. 7, for ``paper_means``."""

DPI = 110
_TAU_LABELS = (r"$\tau_u$ (N)", r"$\tau_v$ (N)", r"$\tau_r$ (N m)")


# --------------------------------------------------------------------------- helpers
def _figure(nrows: int = 1, ncols: int = 1, size: tuple[float, float] = (7.0, 4.5),
            **kw: Any) -> tuple[Any, np.ndarray]:
    """A new Agg-backed figure (never registered with pyplot) and its axes array."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False, **kw)
    return fig, axes


def _save(fig: Any, path: Path, outer: bool = False) -> Path:
    """Write ``fig`` as PNG to ``path`` and release it (``outer``: keep only the
    outer x labels of a stacked, x-shared figure)."""
    if outer:
        for ax in fig.axes:
            ax.label_outer()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI, format="png")
    fig.clear()
    return path


def _has(arr: np.ndarray) -> bool:
    """True when ``arr`` is non-empty and holds at least one finite value."""
    a = np.asarray(arr, dtype=float)
    return bool(a.size) and bool(np.isfinite(a).any())


def _has_estimates(result: RunResult) -> bool:
    return result.n_samples > 0 and _has(result.x_hat)


def _unwrap(a: np.ndarray) -> np.ndarray:
    """Unwrap an angle series across its NaN gaps (NaNs stay NaN)."""
    out = np.array(a, dtype=float)
    ok = np.isfinite(out)
    if ok.any():
        out[ok] = np.unwrap(out[ok])
    return out


def _match_turns(a: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Shift the unwrapped angle ``a`` by a multiple of 2 pi to start near ``target``."""
    both = np.isfinite(a) & np.isfinite(target)
    if not both.any():
        return a
    i = int(np.argmax(both))
    return a - 2.0 * np.pi * np.round((a[i] - target[i]) / (2.0 * np.pi))


def _nanmean(a: np.ndarray) -> float:
    a = np.asarray(a, dtype=float)
    a = a[np.isfinite(a)]
    return float(a.mean()) if a.size else float("nan")


def _alpha_names(result: RunResult) -> list[str]:
    names = list(result.meta.get("alpha_names") or [])
    n_p = result.alpha.shape[1] if result.alpha.ndim == 2 else 0
    return [names[i] if i < len(names) else ("alpha" if n_p == 1 else f"p{i}") for i in range(n_p)]


def _tex(name: str) -> str:
    """A parameter name as a label (Greek names get their symbol and a hat)."""
    greek = {"alpha", "beta", "gamma", "delta", "theta", "kappa", "mu", "sigma"}
    return rf"$\hat\{name}$" if name in greek else name


def _platform_outline(result: RunResult, t: float | None = None) -> np.ndarray | None:
    """Body-frame hull corners (n, 4, 2) of the run's platform at time ``t`` (latch and
    unlatch events change it), or None if unknown."""
    cells = result.meta.get("cells") if t is None else result.cells_at(t)
    if not cells:
        return None
    try:
        return Platform.from_cells([tuple(c) for c in cells]).outline()
    except (ValueError, TypeError):
        return None


def _draw_outlines(ax: Any, result: RunResult, n_outlines: int) -> None:
    """Hull rectangles at ``n_outlines`` evenly spaced samples of the true pose."""
    from matplotlib.collections import PolyCollection

    K = result.n_samples
    if _platform_outline(result) is None or n_outlines <= 0 or K == 0:
        return
    idx = np.unique(np.linspace(0, K - 1, n_outlines).round().astype(int))
    polys = []
    for k in idx:
        E, N, psi = result.x[k, :3]
        body = _platform_outline(result, float(result.t[k]))
        if body is None or not np.all(np.isfinite((E, N, psi))):
            continue
        c, s = np.cos(psi), np.sin(psi)
        R = np.array([[c, -s], [s, c]])
        polys.extend(body @ R.T + np.array([E, N]))
    if polys:
        ax.add_collection(PolyCollection(polys, facecolors="tab:orange", edgecolors="k",
                                         alpha=0.35, linewidths=0.6, zorder=3))


def _draw_path(ax: Any, result: RunResult, reference: Reference, n_outlines: int = 6,
               title: str | None = None, legend: bool = True) -> None:
    """Desired path, true path, start marker and platform outlines on ``ax``."""
    pts = reference.points()
    ax.plot(pts[:, 0], pts[:, 1], "k--", lw=1.2, label="desired")
    if result.n_samples:
        ax.plot(result.x[:, 0], result.x[:, 1], color="tab:blue", lw=1.4, label="actual")
        ax.plot(result.x[0, 0], result.x[0, 1], "o", color="tab:green", ms=7, zorder=4,
                label="start")
    _draw_outlines(ax, result, n_outlines)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("E (m)")
    ax.set_ylabel("N (m)")
    ax.grid(True, alpha=0.3)
    if title:
        ax.set_title(title)
    if legend:
        ax.legend(loc="best", fontsize="small")


def _bounds(ax: Any, lo: float, hi: float, label: str = "bounds") -> None:
    ax.axhline(lo, color="gray", ls="--", lw=1.0, label=label)
    ax.axhline(hi, color="gray", ls="--", lw=1.0)


def _draw_heading(ax_psi: Any, ax_r: Any, result: RunResult) -> None:
    """Fig. 6a: measured (unwrapped) vs estimated heading, measured vs estimated yaw rate."""
    t = result.t
    psi_hat = _unwrap(result.x_hat[:, 2])
    psi_meas = _match_turns(_unwrap(result.y[:, 2]), psi_hat)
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


def _draw_velocity(ax_u: Any, ax_v: Any, result: RunResult) -> None:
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


def _draw_tau(axes: Sequence[Any], result: RunResult, tau_max: float) -> None:
    """Fig. 6c: the asked generalised force, one axis per component or all on one."""
    t = result.t
    colors = ("tab:blue", "tab:orange", "tab:green")
    one = len(axes) == 1
    for i in range(3):
        ax = axes[0] if one else axes[i]
        lab = _TAU_LABELS[i].split(" (")[0]
        ax.plot(t, result.tau[:, i], color=colors[i], lw=1.1, label=lab)
        if not one:
            ax.set_ylabel(_TAU_LABELS[i])
    for ax in axes:
        _bounds(ax, -tau_max, tau_max, label=rf"$\pm${tau_max:g} bound")
        if one:
            ax.set_ylabel(r"$\tau$ (N, N m)")
        ax.set_xlabel("t (s)")
        ax.set_ylim(-1.15 * tau_max, 1.15 * tau_max)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize="small", ncol=4 if one else 2)


def _draw_alpha(ax: Any, result: RunResult, bounds: tuple[float, float] | None,
                label_prefix: str = "", color: Any = None) -> None:
    names = _alpha_names(result)
    for i, name in enumerate(names):
        lab = _tex(name)
        if label_prefix:
            lab = label_prefix if len(names) == 1 else f"{label_prefix}: {lab}"
        ax.plot(result.t, result.alpha[:, i], lw=1.3, label=lab,
                color=color if i == 0 else None)
    if bounds is not None:
        _bounds(ax, *bounds, label=f"bounds {bounds[0]:g}, {bounds[1]:g}")


def _title(result: RunResult, what: str) -> str:
    ctrl = result.meta.get("controller")
    shape = result.meta.get("shape") or result.meta.get("platform")
    bits = [b for b in (shape, ctrl) if b]
    return f"{what} ({', '.join(map(str, bits))})" if bits else what


# --------------------------------------------------------------------------- one run
def plot_run(result: RunResult, reference: Reference, out_dir: str | Path, prefix: str = "",
             n_outlines: int = 6, alpha_bounds: tuple[float, float] = ALPHA_BOUNDS,
             tau_max: float = TAU_MAX) -> list[Path]:
    """Write the figures of one closed-loop run.

    Parameters
    ----------
    result : RunResult
        The run.
    reference : Reference
        The path it tracked (its dense polyline is the desired path).
    out_dir : str or Path
        Directory for the PNGs (created if missing).
    prefix : str
        Prepended to every file name, e.g. ``"L3_"``.
    n_outlines : int
        Platform outlines drawn along the true path.
    alpha_bounds : (float, float)
        Dashed bounds on the learned-parameter plot.
    tau_max : float
        Dashed ``+-tau_max`` bounds on the input plot.

    Returns
    -------
    list of Path
        ``path.png`` and ``error.png``; with state estimates also ``heading.png``,
        ``velocity.png``, ``tau.png``, and ``alpha.png`` when parameters were learned.
    """
    out = Path(out_dir)
    written: list[Path] = []

    fig, ax = _figure(size=(7.0, 6.0))
    _draw_path(ax[0, 0], result, reference, n_outlines, title=_title(result, "Desired vs actual path"))
    written.append(_save(fig, out / f"{prefix}path.png"))

    fig, ax = _figure()
    e = result.error
    ax[0, 0].plot(result.t, e, lw=1.2, label=f"Euclidean error (mean {_nanmean(e):.3f} m)")
    ax[0, 0].plot(result.t, result.cross_track, lw=1.2,
                  label=f"cross-track (mean {_nanmean(result.cross_track):.3f} m)")
    ax[0, 0].set_xlabel("t (s)")
    ax[0, 0].set_ylabel("error (m)")
    ax[0, 0].set_title(_title(result, "Tracking error"))
    ax[0, 0].grid(True, alpha=0.3)
    ax[0, 0].legend(loc="best", fontsize="small")
    written.append(_save(fig, out / f"{prefix}error.png"))

    if not _has_estimates(result):
        return written

    if _has(result.alpha):
        fig, ax = _figure()
        _draw_alpha(ax[0, 0], result, alpha_bounds)
        ax[0, 0].set_xlabel("t (s)")
        ax[0, 0].set_ylabel("learned parameter (-)")
        ax[0, 0].set_title(_title(result, "Learned parameters"))
        ax[0, 0].grid(True, alpha=0.3)
        ax[0, 0].legend(loc="best", fontsize="small")
        written.append(_save(fig, out / f"{prefix}alpha.png"))

    fig, ax = _figure(2, 1, size=(7.0, 6.0), sharex=True)
    _draw_heading(ax[0, 0], ax[1, 0], result)
    fig.suptitle(_title(result, "Measured vs estimated heading and yaw rate"))
    written.append(_save(fig, out / f"{prefix}heading.png", outer=True))

    fig, ax = _figure(2, 1, size=(7.0, 6.0), sharex=True)
    _draw_velocity(ax[0, 0], ax[1, 0], result)
    fig.suptitle(_title(result, "Estimated velocities"))
    written.append(_save(fig, out / f"{prefix}velocity.png", outer=True))

    fig, ax = _figure(3, 1, size=(7.0, 7.0), sharex=True)
    _draw_tau(list(ax[:, 0]), result, tau_max)
    fig.suptitle(_title(result, "Generalised force"))
    written.append(_save(fig, out / f"{prefix}tau.png", outer=True))
    return written


# --------------------------------------------------------------------------- paper set
def _config_of(label: str) -> str:
    """``"L3 / lbnmpc"`` -> ``"L3"``: the configuration part of a box-plot key."""
    return label.split("/")[0].strip()


def plot_paper(results: Mapping[str, RunResult], reference: Reference, out_dir: str | Path,
               boxplot_data: Mapping[str, Sequence[float]] | None = None,
               paper_means: Mapping[str, float] | None = None,
               alpha_bounds: tuple[float, float] = ALPHA_BOUNDS, tau_max: float = TAU_MAX,
               fig6_key: str = "L3") -> list[Path]:
    """Write the paper's Fig. 5, 6 and 7 from several runs.

    Parameters
    ----------
    results : mapping of str to RunResult
        One run per configuration, e.g. ``{"single": r1, "side_by_side": r2, ...}``;
        plotted in mapping order.
    reference : Reference
        The path all runs tracked.
    out_dir : str or Path
        Directory for the PNGs (created if missing).
    boxplot_data : mapping of str to sequence of float, optional
        Per-repetition mean errors (m) per label; labels may name configuration and
        controller, ``"L3 / lbnmpc"``. Without it no ``fig7_boxplot.png`` is written.
    paper_means : mapping of str to float, optional
        Paper's mean errors per configuration (e.g. :data:`PAPER_MEANS`), drawn as
        markers over the boxes whose configuration (label before ``/``) matches.
    alpha_bounds : (float, float)
        Dashed bounds on Fig. 5c.
    tau_max : float
        Dashed input bounds on Fig. 6c.
    fig6_key : str
        Which result Fig. 6 shows (written only if present and with estimates).

    Returns
    -------
    list of Path
        The files written: ``fig5a_paths.png``, ``fig5b_errors.png``,
        ``fig5c_alpha.png`` (if any run learned parameters), ``fig6_L3.png`` and
        ``fig7_boxplot.png`` when their data are there.
    """
    from matplotlib.ticker import NullFormatter

    out = Path(out_dir)
    written: list[Path] = []
    items = list(results.items())
    colors = [f"C{i % 10}" for i in range(len(items))]

    if items:
        n = len(items)
        ncols = min(n, 2)
        nrows = int(np.ceil(n / ncols))
        fig, axes = _figure(nrows, ncols, size=(5.2 * ncols, 4.6 * nrows))
        for k, (name, res) in enumerate(items):
            _draw_path(axes.flat[k], res, reference, title=name, legend=(k == 0))
        for ax in list(axes.flat)[n:]:
            ax.set_visible(False)
        fig.suptitle("Fig. 5a: desired vs actual path")
        written.append(_save(fig, out / "fig5a_paths.png"))

        fig, ax = _figure(size=(8.0, 4.5))
        for (name, res), c in zip(items, colors):
            e = res.error
            ax[0, 0].plot(res.t, e, color=c, lw=1.1, label=f"{name} (mean {_nanmean(e):.3f} m)")
        ax[0, 0].set_xlabel("t (s)")
        ax[0, 0].set_ylabel("Euclidean error (m)")
        ax[0, 0].set_title("Fig. 5b: Euclidean tracking error")
        ax[0, 0].grid(True, alpha=0.3)
        ax[0, 0].legend(loc="best", fontsize="small")
        written.append(_save(fig, out / "fig5b_errors.png"))

        learned = [(nm, r, c) for (nm, r), c in zip(items, colors) if _has(r.alpha)]
        if learned:
            fig, ax = _figure(size=(8.0, 4.5))
            for name, res, c in learned:
                _draw_alpha(ax[0, 0], res, None, label_prefix=name, color=c)
            _bounds(ax[0, 0], *alpha_bounds,
                    label=f"bounds {alpha_bounds[0]:g}, {alpha_bounds[1]:g}")
            ax[0, 0].set_yscale("log")
            ax[0, 0].set_yticks([0.25, 0.5, 1, 2, 5, 10], ["0.25", "0.5", "1", "2", "5", "10"])
            ax[0, 0].yaxis.set_minor_formatter(NullFormatter())
            ax[0, 0].set_xlabel("t (s)")
            ax[0, 0].set_ylabel(r"$\hat\alpha$ (-)")
            ax[0, 0].set_title(r"Fig. 5c: learned parameter $\hat\alpha$")
            ax[0, 0].grid(True, which="both", alpha=0.3)
            ax[0, 0].legend(loc="best", fontsize="small")
            written.append(_save(fig, out / "fig5c_alpha.png"))

    res6 = results.get(fig6_key)
    if res6 is not None and _has_estimates(res6):
        fig, axes = _figure(3, 2, size=(10.0, 9.0))
        _draw_heading(axes[0, 0], axes[0, 1], res6)
        _draw_velocity(axes[1, 0], axes[1, 1], res6)
        gs = axes[2, 0].get_subplotspec().get_gridspec()
        axes[2, 0].remove()
        axes[2, 1].remove()
        ax_tau = fig.add_subplot(gs[2, :])
        _draw_tau([ax_tau], res6, tau_max)
        ax_tau.set_title("Generalised force")
        fig.suptitle(f"Fig. 6: estimates and inputs, {fig6_key} platform")
        written.append(_save(fig, out / f"fig6_{fig6_key}.png"))

    if boxplot_data:
        labels = list(boxplot_data)
        data = [np.asarray(boxplot_data[k], dtype=float) for k in labels]
        data = [d[np.isfinite(d)] for d in data]
        fig, ax = _figure(size=(max(6.0, 0.9 * len(labels) + 2.0), 5.0))
        a = ax[0, 0]
        pos = np.arange(1, len(labels) + 1)
        a.boxplot(data, positions=pos, widths=0.6, showmeans=True,
                  meanprops={"marker": "^", "markerfacecolor": "tab:green",
                             "markeredgecolor": "tab:green", "markersize": 6})
        a.plot([], [], "^", color="tab:green", label="mean of repetitions")
        if paper_means:
            # the paper's numbers belong beside the paper's controller only
            def _is_main(lab: str) -> bool:
                ctl = lab.split("/")[1].strip() if "/" in lab else ""
                return ctl in ("", "lbnmpc") and (lab in paper_means or _config_of(lab) in paper_means)

            px = [p for p, lab in zip(pos, labels) if _is_main(lab)]
            py = [paper_means.get(lab, paper_means.get(_config_of(lab))) for lab in labels if _is_main(lab)]
            if px:
                a.plot(px, py, "D", color="tab:red", ms=7, mfc="none", mew=1.8, zorder=4,
                       label="paper mean")
        a.set_xticks(pos)
        a.set_xticklabels(labels, rotation=30 if len(labels) > 4 else 0, ha="right"
                          if len(labels) > 4 else "center")
        a.set_ylabel("mean Euclidean error (m)")
        finite = np.concatenate([d for d in data if d.size]) if any(d.size for d in data) else np.ones(1)
        if finite.size and finite.min() > 0 and finite.max() / finite.min() > 20:
            a.set_yscale("log")  # one variant metres off must not flatten the others
        a.set_title("Fig. 7: mean tracking error per repetition")
        a.grid(True, axis="y", alpha=0.3)
        a.legend(loc="best", fontsize="small")
        written.append(_save(fig, out / "fig7_boxplot.png"))
    return written
