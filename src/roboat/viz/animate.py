"""Animations of a saved run: every hull in its true pose, thrust arrows, reference, trail.

``roboat animate RUN_DIR --out FILE.gif`` (GIF needs nothing beyond matplotlib's Pillow;
``.mp4`` needs ``ffmpeg`` on the PATH). Latch and unlatch events change the drawn platform
at the time they happened.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .. import interrupts
from ..model.platform import Platform
from ..model.results import RunResult

__all__ = ["animate_run"]


def animate_run(run: str | Path | RunResult, out: str | Path, fps: float = 10.0,
                speedup: float = 5.0, max_frames: int = 300, arrow_scale: float = 0.08,
                dpi: int = 80) -> Path:
    """Write an animation of a run.

    Parameters
    ----------
    run : path or RunResult
        A directory written by ``RunResult.save`` (``roboat run --out``) or a result.
    out : path
        ``.gif`` or ``.mp4``.
    fps : float
        Frames per second of the animation.
    speedup : float
        Simulated seconds per second of animation.
    max_frames : int
        Upper bound on frames (the time step grows to respect it).
    arrow_scale : float
        Metres of arrow per newton of thrust.
    dpi : int
        Resolution.

    Returns
    -------
    Path
        The file written.
    """
    import matplotlib.animation as manim
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import PolyCollection
    from matplotlib.figure import Figure

    result = run if isinstance(run, RunResult) else RunResult.load(run)
    out = Path(out)
    suffix = out.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise ValueError(f"--out must end in .gif or .mp4 (got {out.name!r})")
    if not (fps > 0 and speedup > 0 and max_frames >= 1):
        raise ValueError("fps and speedup must be > 0 and max_frames >= 1")
    if suffix == ".mp4" and not manim.writers.is_available("ffmpeg"):
        raise ValueError("writing .mp4 needs ffmpeg on the PATH; write a .gif instead")
    K = result.n_samples
    if K == 0:
        raise ValueError("the run has no samples to animate")
    dt = float(result.meta.get("dt", 0.2))
    # one frame every speedup/fps simulated seconds (nearest sample), at most max_frames
    t_frames = np.arange(0.0, float(result.t[-1] - result.t[0]) + 1e-9, speedup / fps)
    if t_frames.size > max_frames:
        t_frames = np.linspace(0.0, float(result.t[-1] - result.t[0]), max_frames)
    frames = list(dict.fromkeys(np.clip(np.round(t_frames / dt).astype(int), 0, K - 1).tolist()))

    fig = Figure(figsize=(7.0, 5.0))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    ref = result.x_ref[:, :2]
    pts = np.vstack([ref, result.x[:, :2]])
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    lo, hi = pts.min(axis=0) - 1.5, pts.max(axis=0) + 1.5
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel("E (m)")
    ax.set_ylabel("N (m)")
    ax.grid(True, alpha=0.3)
    ax.plot(ref[:, 0], ref[:, 1], "--", color="0.4", lw=1.0, label="reference")
    (trail,) = ax.plot([], [], "-", color="tab:blue", lw=1.2, label="trail")
    hulls = PolyCollection([], facecolors="tab:orange", edgecolors="k", alpha=0.6, linewidths=0.8)
    ax.add_collection(hulls)
    quiv = ax.quiver([], [], [], [], angles="xy", scale_units="xy", scale=1.0, color="tab:red",
                     width=0.004)
    clock = ax.text(0.02, 0.97, "", transform=ax.transAxes, va="top", family="monospace")
    ax.legend(loc="lower right", fontsize="small")
    title = result.meta.get("name") or result.meta.get("config") or "run"
    ax.set_title(f"{title} ({result.meta.get('controller', '')})")
    platforms: dict[str, Platform] = {}
    alpha_names = result.meta.get("alpha_names") or []

    def draw(k: int) -> None:
        nonlocal quiv
        t = float(result.t[k])
        cells = result.cells_at(t)
        key = str(cells)
        if key not in platforms:
            platforms[key] = Platform.from_cells([tuple(c) for c in cells])
        pf = platforms[key]
        E, N, psi = result.x[k, :3]
        c, s = np.cos(psi), np.sin(psi)
        R = np.array([[c, -s], [s, c]])
        hulls.set_verts(list(pf.outline() @ R.T + np.array([E, N])))
        pos = pf.thruster_positions @ R.T + np.array([E, N])
        dirs = pf.thruster_directions @ R.T
        f = result.forces_applied[k, : pf.n_thrusters]
        f = np.where(np.isfinite(f), f, 0.0)
        uv = dirs * (f * arrow_scale)[:, None]
        quiv.remove()
        quiv = ax.quiver(pos[:, 0], pos[:, 1], uv[:, 0], uv[:, 1], angles="xy", scale_units="xy",
                         scale=1.0, color="tab:red", width=0.004)
        trail.set_data(result.x[: k + 1, 0], result.x[: k + 1, 1])
        text = f"t = {t:6.1f} s   error {result.error[k]:.3f} m   hulls {pf.n_hulls}"
        if result.alpha.size and k < result.alpha.shape[0] and np.isfinite(result.alpha[k, 0]):
            text += f"\n{alpha_names[0] if alpha_names else 'alpha'} = {result.alpha[k, 0]:.2f}"
        clock.set_text(text)

    writer: Any = manim.PillowWriter(fps=fps) if suffix == ".gif" else manim.FFMpegWriter(fps=fps)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.stem + ".part" + out.suffix)
    try:
        with writer.saving(fig, str(tmp), dpi):
            for k in frames:
                interrupts.check()  # a recorded Ctrl-C / SIGTERM stops between frames
                draw(int(k))
                writer.grab_frame()
        tmp.replace(out)
    except BaseException:  # Ctrl-C, SIGTERM, a full disk: no half-written file stays
        tmp.unlink(missing_ok=True)
        raise
    return out
