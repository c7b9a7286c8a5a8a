"""The paper's figures (Kayacan et al., Fig. 5-7) from several runs: :func:`plot_paper`.

Figures of one repetition (Fig. 5a, Fig. 6) say which seed they show; Fig. 5b and 5c show
every repetition given (their mean and range), so that their numbers match the summary
table; Fig. 7 shows every run's mean error, one panel per configuration.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
import numpy as np

from ..model.reference import Reference
from ..model.results import RunResult
from .drawing import (draw_heading, draw_path, draw_tau, draw_velocity, figure, has,
                      has_estimates, nanmean, save)

__all__ = ["plot_paper", "PAPER_MEANS"]

PAPER_MEANS: dict[str, float] = {
    "single": 0.0950, "side_by_side": 0.1115, "back_to_front": 0.1259, "L3": 0.1191,
}
"""Mean Euclidean errors (m) reported in the paper's Fig. 7, for ``paper_means``."""



_PARAM_SYMBOL = {"alpha": r"$\hat\alpha$", "alpha_t": r"$\hat\alpha_t$",
                 "g_trans": r"$\hat g_{trans} = 1/\hat k$", "k_trans": r"$\hat k$"}
"""How Fig. 5c names the first learned parameter (the parameter set's own name otherwise)."""

def _config_of(label: str) -> str:
    """``"L3 / lbnmpc"`` -> ``"L3"``: the configuration part of a box-plot key."""
    return label.split("/")[0].strip()


def _controller_of(label: str) -> str:
    return label.split("/", 1)[1].strip() if "/" in label else ""


def _seed_note(res: RunResult, n_reps: int | None) -> str:
    seed = res.meta.get("seed")
    if seed is None:
        return "one repetition"
    return f"seed {seed}" + (f", one of {n_reps} repetitions" if n_reps and n_reps > 1 else "")


def _stack(series: Sequence[Mapping[str, np.ndarray]], key: str,
           col: int | None = None) -> tuple[np.ndarray, np.ndarray] | None:
    """``(t, values (n_runs, K))`` of ``key`` over runs, cut to the shortest run."""
    arrs = []
    for s in series:
        if key not in s or "t" not in s:
            continue
        a = np.asarray(s[key], dtype=float)
        if col is not None:
            if a.ndim != 2 or a.shape[1] <= col:
                continue
            a = a[:, col]
        arrs.append((np.asarray(s["t"], dtype=float), a))
    if not arrs:
        return None
    k = min(a.shape[0] for _, a in arrs)
    if k == 0:
        return None
    return arrs[0][0][:k], np.vstack([a[:k] for _, a in arrs])


def plot_paper(results: Mapping[str, RunResult], reference: Reference, out_dir: str | Path,
               boxplot_data: Mapping[str, Sequence[float]] | None = None,
               paper_means: Mapping[str, float] | None = None,
               alpha_bounds: tuple[float, float] = (0.25, 10.0), tau_max: float = 40.0,
               fig6_key: str = "L3",
               repetitions: Mapping[str, Sequence[Mapping[str, np.ndarray]]] | None = None,
               controller: str | None = None) -> list[Path]:
    """Write the paper's Fig. 5, 6 and 7 from several runs.

    Parameters
    ----------
    results : mapping of str to RunResult
        One run per configuration (repetition 0), e.g. ``{"single": r1, "L3": r2}``;
        plotted in mapping order (Fig. 5a, Fig. 6, and Fig. 5b/5c without ``repetitions``).
    reference : Reference
        The path all runs tracked.
    out_dir : str or Path
        Directory for the PNGs (created if missing).
    boxplot_data : mapping of str to sequence of float, optional
        Per-run mean errors (m) per label ``"config / controller"`` (or just a name).
        Without it no ``fig7_boxplot.png`` is written.
    paper_means : mapping of str to float, optional
        The paper's mean errors per configuration (e.g. :data:`PAPER_MEANS`), drawn as a
        line in each configuration's panel of Fig. 7.
    alpha_bounds : (float, float)
        Bounds on Fig. 5c for runs that did not record their estimator's.
    tau_max : float
        Input bound on Fig. 6c for runs that did not record their controller's.
    fig6_key : str
        Which result Fig. 6 shows (written only if present and with estimates).
    repetitions : mapping of str to sequence of mapping, optional
        Per configuration, every repetition's arrays ``t``, ``error`` and ``alpha``
        (``RunStore.series``): Fig. 5b and 5c then show the mean and range over them.
    controller : str, optional
        The controller the runs of ``results`` and ``repetitions`` used (for titles).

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
    reps = {k: list(v) for k, v in (repetitions or {}).items() if v}
    n_reps = max((len(v) for v in reps.values()), default=None)
    names = list(dict.fromkeys([k for k, _ in items] + list(reps)))
    colors = {name: f"C{i % 10}" for i, name in enumerate(names)}
    who = f"{controller}, " if controller else ""

    if items:
        n = len(items)
        ncols = min(n, 2)
        nrows = int(np.ceil(n / ncols))
        fig, axes = figure(nrows, ncols, size=(5.2 * ncols, 4.6 * nrows))
        for k, (name, res) in enumerate(items):
            draw_path(axes.flat[k], res, reference, title=f"{name} ({_seed_note(res, n_reps)})",
                      legend=(k == 0))
        for ax in list(axes.flat)[n:]:
            ax.set_visible(False)
        fig.suptitle(f"Fig. 5a: desired vs actual path ({who}one repetition per platform)")
        written.append(save(fig, out / "fig5a_paths.png"))

    if reps or items:
        fig, ax = figure(size=(8.0, 4.5))
        a = ax[0, 0]
        for name in names:
            st = _stack(reps.get(name, ()), "error")
            if st is not None and st[1].shape[0] > 1:
                t, E = st
                means = np.nanmean(E, axis=1)
                a.fill_between(t, np.nanmin(E, axis=0), np.nanmax(E, axis=0), color=colors[name],
                               alpha=0.18, lw=0)
                a.plot(t, np.nanmean(E, axis=0), color=colors[name], lw=1.2,
                       label=f"{name}: {float(np.mean(means)):.3f} m (mean of {E.shape[0]} runs)")
            elif name in results:
                res = results[name]
                a.plot(res.t, res.error, color=colors[name], lw=1.1,
                       label=f"{name}: {nanmean(res.error):.3f} m ({_seed_note(res, None)})")
        many = any(len(v) > 1 for v in reps.values())
        a.set_title("Fig. 5b: Euclidean tracking error" + (
            f" ({who}mean over the repetitions; band: min to max)" if many else
            f" ({who}one repetition)"))
        a.set_xlabel("t (s)")
        a.set_ylabel("Euclidean error (m)")
        a.grid(True, alpha=0.3)
        a.legend(loc="best", fontsize="small", title="per-run mean error, averaged")
        written.append(save(fig, out / "fig5b_errors.png"))

    learned = [(nm, r) for nm, r in items if has(r.alpha)]
    if learned or any(_stack(v, "alpha", 0) is not None for v in reps.values()):
        fig, ax = figure(size=(8.0, 4.5))
        a = ax[0, 0]
        pb = next((r.meta.get("param_bounds") for _, r in items if r.meta.get("param_bounds")), None)
        pname = next((r.meta["alpha_names"][0] for _, r in items if r.meta.get("alpha_names")), "alpha")
        lo, hi = (pb.get(pname) if pb and pname in pb else alpha_bounds)
        sym = _PARAM_SYMBOL.get(pname, pname.replace("_", r"\_"))
        many = False
        for name in names:
            st = _stack(reps.get(name, ()), "alpha", 0)
            if st is not None and st[1].shape[0] > 1:
                many = True
                t, A = st
                a.fill_between(t, np.nanmin(A, axis=0), np.nanmax(A, axis=0), color=colors[name],
                               alpha=0.18, lw=0)
                a.plot(t, np.nanmean(A, axis=0), color=colors[name], lw=1.3, label=name)
            elif name in results and has(results[name].alpha):
                res = results[name]
                a.plot(res.t, res.alpha[:, 0], color=colors[name], lw=1.3,
                       label=f"{name} ({_seed_note(res, None)})")
        a.axhline(lo, color="gray", ls="--", lw=1.0, label=f"estimator bounds {lo:g}, {hi:g}")
        a.axhline(hi, color="gray", ls="--", lw=1.0)
        a.set_yscale("log")
        ticks = sorted({v for v in (0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1, 2, 5, 10, 20, 50)
                        if lo <= v <= hi} | {lo, hi})
        a.set_yticks(ticks, [f"{v:g}" for v in ticks])
        a.yaxis.set_minor_formatter(NullFormatter())
        a.set_xlabel("t (s)")
        a.set_ylabel(f"{sym} (-)")
        a.set_title(f"Fig. 5c: learned {sym}" + ("" if pname == "alpha" else r" ($1/\hat\alpha$ in the paper's terms)")
                    + (f"\n{who}mean over the repetitions; band: min to max" if many
                       else f"\n{who}one repetition"), fontsize="medium")
        a.grid(True, which="both", alpha=0.3)
        a.legend(loc="best", fontsize="small")
        written.append(save(fig, out / "fig5c_alpha.png"))

    res6 = results.get(fig6_key)
    if res6 is not None and has_estimates(res6):
        fig, axes = figure(3, 2, size=(10.0, 9.0))
        draw_heading(axes[0, 0], axes[0, 1], res6)
        draw_velocity(axes[1, 0], axes[1, 1], res6)
        gs = axes[2, 0].get_subplotspec().get_gridspec()
        axes[2, 0].remove()
        axes[2, 1].remove()
        ax_tau = fig.add_subplot(gs[2, :])
        draw_tau([ax_tau], res6, tau_max)
        ax_tau.set_title("Generalised force asked (dashed: the controller's bound per axis)")
        fig.suptitle(f"Fig. 6: estimates and inputs, {fig6_key} platform ({who}"
                     f"{_seed_note(res6, n_reps)})")
        written.append(save(fig, out / f"fig6_{fig6_key}.png"))

    if boxplot_data:
        written.append(_fig7(boxplot_data, paper_means, out / "fig7_boxplot.png"))
    return written


def _fig7(boxplot_data: Mapping[str, Sequence[float]], paper_means: Mapping[str, float] | None,
          path: Path) -> Path:
    """One panel per configuration, one horizontal box per controller (names readable
    without rotation), every run as a dot, the paper's pool mean as a line."""
    groups: dict[str, list[tuple[str, np.ndarray]]] = {}
    for lab, vals in boxplot_data.items():
        d = np.asarray(vals, dtype=float)
        groups.setdefault(_config_of(lab) if "/" in lab else "", []).append(
            (_controller_of(lab) or lab, d[np.isfinite(d)]))
    cfgs = list(groups)
    n = len(cfgs)
    ncols = 1 if n == 1 else 2
    nrows = int(np.ceil(n / ncols))
    n_ctl = max(len(v) for v in groups.values())
    fig, axes = figure(nrows, ncols, size=(6.0 * ncols, (0.42 * n_ctl + 1.4) * nrows), sharex=True)
    finite = np.concatenate([d for v in groups.values() for _, d in v if d.size] or [np.ones(1)])
    log = bool(finite.size and finite.min() > 0 and finite.max() / finite.min() > 20)
    n_runs = max((d.size for v in groups.values() for _, d in v), default=0)
    for k, cfg in enumerate(cfgs):
        a = axes.flat[k]
        entries = groups[cfg][::-1]  # first controller on top
        data = [d for _, d in entries]
        pos = np.arange(1, len(entries) + 1)
        kw = dict(positions=pos, widths=0.6, showmeans=True, showfliers=False,
                  meanprops={"marker": "^", "markerfacecolor": "tab:green",
                             "markeredgecolor": "tab:green", "markersize": 6})
        boxes = [d if d.size else np.full(1, np.nan) for d in data]
        try:  # matplotlib >= 3.10 (vert= is deprecated there)
            a.boxplot(boxes, orientation="horizontal", **kw)
        except TypeError:
            a.boxplot(boxes, vert=False, **kw)
        rng = np.random.default_rng(0)
        for p, d in zip(pos, data):
            a.plot(d, p + rng.uniform(-0.15, 0.15, d.size), ".", color="0.35", ms=3.5, zorder=3)
            if d.size:
                a.annotate(f"{d.mean():.3f}", (float(d.max()), p), xytext=(6, 0),
                           textcoords="offset points", va="center", fontsize="small")
        a.set_yticks(pos, [c for c, _ in entries])
        if paper_means and cfg in paper_means:
            a.axvline(paper_means[cfg], color="tab:red", ls="--", lw=1.4,
                      label=f"paper, LB-NMPC in the pool: {paper_means[cfg]:.3f} m")
            a.legend(loc="lower right", fontsize="small")
        a.set_title(cfg or "mean error per run")
        a.grid(True, axis="x", which="both", alpha=0.3)
        if log:
            from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

            a.set_xscale("log")
            a.xaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
            a.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
            a.xaxis.set_minor_formatter(NullFormatter())
        a.margins(x=0.12)
    for a in list(axes.flat)[n:]:
        a.set_visible(False)
    for a in axes[-1, :]:
        a.set_xlabel("mean Euclidean error of a run (m)" + (", log scale" if log else ""))
    fig.suptitle(f"Fig. 7: mean tracking error of every run ({n_runs} repetitions; dots: runs, "
                 "box: quartiles, whiskers: 1.5 IQR, green triangle: mean)")
    return save(fig, path)
