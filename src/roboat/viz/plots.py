"""Figures of closed-loop runs: one run (:func:`plot_run`) and the paper's set (:func:`plot_paper`).

Every figure is a :class:`matplotlib.figure.Figure` drawn on an explicit Agg canvas, so
nothing here needs a display, touches ``pyplot``'s global figure registry or changes the
user's matplotlib backend; each figure is released as soon as its PNG is written.

The figures follow Kayacan et al. (learning-based NMPC of reconfigurable Roboat
platforms): Fig. 5 (paths, errors and alpha-hat of the four configurations), Fig. 6
(estimates and inputs of the L3 platform) and Fig. 7 (the mean errors of every run).
Bounds are the run's own (the controller's tau bound, which scales with the platform and
changes when hulls latch; the estimator's parameter bounds); every quantity is drawn on an
axis of its unit (a learned current in m/s gets its own panel); events and detected faults
are marked on every time axis; titles name the platform as it changed.
"""

from __future__ import annotations

from pathlib import Path

from ..model.reference import Reference
from ..model.results import RunResult
from .drawing import (current_params, figure_legend, draw_heading, draw_params, draw_path, draw_tau,
                      draw_velocity, figure, has, has_estimates, mark_events, model_params,
                      nanmean, param_names, save, title)
from .paper_figures import PAPER_MEANS, plot_paper

__all__ = ["plot_run", "plot_paper", "ALPHA_BOUNDS", "TAU_MAX", "PAPER_MEANS"]

ALPHA_BOUNDS: tuple[float, float] = (0.25, 10.0)
"""Bounds of the learned parameter alpha in the paper's NMHE (eq. 23); the figures draw the
bounds the run's estimator recorded (``meta["param_bounds"]``) instead when it did."""

TAU_MAX: float = 40.0
"""The paper's NMPC bound on each component of tau (N, N, N m), eq. (27); the figures draw
the bound the run's controller recorded (``meta["tau_max"]``, scaled with the platform)."""


def _true_current(result: RunResult) -> list[tuple[float, tuple[float, float]]]:
    """The simulated water current over time, if the run's scenario says it."""
    sc = result.meta.get("scenario") or {}
    cur = (sc.get("disturbance") or {}).get("current")
    if cur is None:
        return []
    out = [(float(result.t[0]) if result.n_samples else 0.0, (float(cur[0]), float(cur[1])))]
    for ev in sc.get("events") or []:
        if ev.get("kind") == "current_change":
            out.append((float(ev["t"]), (float(ev["current"][0]), float(ev["current"][1]))))
    return sorted(out)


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
        Platform outlines drawn along the true path (plus one at every platform change).
    alpha_bounds : (float, float)
        Bounds drawn on the learned-parameter plot for runs that did not record their
        estimator's bounds.
    tau_max : float
        Bound drawn on the input plot for runs that did not record their controller's.

    Returns
    -------
    list of Path
        ``path.png`` and ``error.png``; with state estimates also ``heading.png``,
        ``velocity.png``, ``tau.png``, and ``alpha.png`` when parameters were learned (with
        a second panel, in m/s, for a learned water current).
    """
    out = Path(out_dir)
    written: list[Path] = []

    fig, ax = figure(size=(7.0, 6.0))
    draw_path(ax[0, 0], result, reference, n_outlines, title=title(result, "Desired vs actual path"))
    written.append(save(fig, out / f"{prefix}path.png"))

    fig, ax = figure()
    e = result.error
    ax[0, 0].plot(result.t, e, lw=1.2, label=f"Euclidean error (mean {nanmean(e):.3f} m)")
    ax[0, 0].plot(result.t, result.cross_track, lw=1.2,
                  label=f"cross-track (mean {nanmean(result.cross_track):.3f} m)")
    mark_events(ax[0, 0], result)
    ax[0, 0].set_xlabel("t (s)")
    ax[0, 0].set_ylabel("error (m)")
    ax[0, 0].set_title(title(result, "Tracking error"))
    ax[0, 0].grid(True, alpha=0.3)
    ax[0, 0].legend(loc="best", fontsize="small")
    written.append(save(fig, out / f"{prefix}error.png"))

    if not has_estimates(result):
        return written

    if has(result.alpha):
        written.append(_plot_params(result, out / f"{prefix}alpha.png", alpha_bounds))

    fig, ax = figure(2, 1, size=(7.0, 6.0), sharex=True)
    draw_heading(ax[0, 0], ax[1, 0], result)
    mark_events(ax[0, 0], result)
    mark_events(ax[1, 0], result, text=False)
    fig.suptitle(title(result, "Measured vs estimated heading and yaw rate"))
    written.append(save(fig, out / f"{prefix}heading.png", outer=True))

    fig, ax = figure(2, 1, size=(7.0, 6.0), sharex=True)
    draw_velocity(ax[0, 0], ax[1, 0], result)
    mark_events(ax[0, 0], result)
    mark_events(ax[1, 0], result, text=False)
    fig.suptitle(title(result, "Estimated velocities"))
    written.append(save(fig, out / f"{prefix}velocity.png", outer=True))

    fig, ax = figure(3, 1, size=(7.5, 8.0), sharex=True)
    draw_tau(list(ax[:, 0]), result, tau_max, legend=False)
    for i in range(3):
        mark_events(ax[i, 0], result, text=(i == 0))
    figure_legend(fig, list(ax[:, 0]), ncol=2)
    fig.suptitle(title(result, "Generalised force"))
    written.append(save(fig, out / f"{prefix}tau.png", outer=True))
    return written


def _plot_params(result: RunResult, path: Path, alpha_bounds: tuple[float, float]) -> Path:
    """alpha.png: dimensionless parameters on one panel, a learned current (m/s) on another."""
    names = param_names(result)
    model, cur = model_params(names), current_params(names)
    panels = [p for p in (model, cur) if p]
    fig, ax = figure(len(panels), 1, size=(7.0, 5.0 if len(panels) == 1 else 7.5), sharex=True)
    for row, which in enumerate(panels):
        a = ax[row, 0]
        recorded = bool(result.meta.get("param_bounds"))
        draw_params(a, result, which, draw_bounds=recorded)
        if which is model and not recorded and names[which[0]] == "alpha":
            a.axhline(alpha_bounds[0], color="gray", ls="--", lw=1.0,
                      label=f"bounds {alpha_bounds[0]:g}, {alpha_bounds[1]:g} (the paper's)")
            a.axhline(alpha_bounds[1], color="gray", ls="--", lw=1.0)
        if which is cur:
            for k, c in enumerate(("E", "N")):
                truth = _true_current(result)
                if truth:
                    ts = [t for t, _ in truth] + [float(result.t[-1])]
                    vs = [v[k] for _, v in truth]
                    a.step(ts, vs + [vs[-1]], where="post", ls="--", lw=1.0,
                           color=f"C{k}", label=f"current {c} (true, simulated)")
            a.set_ylabel("water current (m/s)")
            a.set_title("Learned water current")
        else:
            a.set_ylabel("learned parameter (-)")
            a.set_title("Learned model parameters (dimensionless)")
        mark_events(a, result, text=(row == 0))
        a.set_xlabel("t (s)")
        a.grid(True, alpha=0.3)
    figure_legend(fig, list(ax[:, 0]), ncol=2)
    fig.suptitle(title(result, "Learned parameters"))
    return save(fig, path, outer=True)

