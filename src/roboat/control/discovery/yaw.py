"""The yaw response of a platform to its thrusters: the data and the model discovery uses.

At the centre of mass a platform of identical hulls has a diagonal inertia matrix, so its
yaw obeys, exactly for the truth plant of :mod:`roboat.model.platform`,

    I ṙ + d r = Σ_h (X_h F_y,h − Y_h F_x,h) + Σ_h m_h + n (m11 − m22) u v,

with (X_h, Y_h) hull h's offset from the centre of mass, F_x,h, F_y,h the force its
thrusters push with and m_h the moment they make about its own centre (both known from
the thrust echo), I, d the platform's yaw inertia and damping (known once the layout is),
and n (m11 − m22) u v the Munk moment. Its surge and sway at the centre of mass obey
equations that do not depend on the layout either,

    n m11 u̇ = Σ F_x + n m22 v r − n ζu u,     n m22 v̇ = Σ F_y − n m11 u r − n ζv v,

so the filters integrate them from the thrust echo and the yaw rate (their time constants
are about a second: the start value is soon forgotten) rather than trusting the
controller's velocity estimate of a point that may not be the centre of mass. Its thrust rows do not depend on the layout at all
(every hull's thrusters push the same way), so *everything* the layout changes in how
the platform answers its thrusters is in this one equation: discovery fits it. Under a
zero-order hold over a sample ``dt`` it is exactly

    r_k = a r_{k-1} + g (τ_r,k + κ w_k + b_k),    a = exp(-d dt / I),  g = (1 - a) / d,

with ``b`` a slowly varying unmodelled moment (current, drag the model lacks).
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence

import numpy as np

from ...model.platform import Platform
from ...model.vessel import Hull

__all__ = ["YawData", "hull_wrenches", "layout_coefficients", "munk_velocity", "cm_velocity_step", "yaw_physics"]

_NAME = re.compile(r"^h(\d+)_f(\d+)$")


def hull_wrenches(names: Sequence[str], forces: np.ndarray, hull: Hull) -> dict[int, np.ndarray]:
    """Per hull id: ``[F_y, -F_x, m]`` of the named thruster forces (m about the hull's
    own centre). Names not of the form ``h<id>_f<k>`` are ignored; non-finite forces
    count as 0."""
    pos, dirs = hull.thruster_positions, hull.thruster_directions
    arm = pos[:, 0] * dirs[:, 1] - pos[:, 1] * dirs[:, 0]
    out: dict[int, np.ndarray] = {}
    f = np.asarray(forces, dtype=float)
    for n, v in zip(names, f):
        m = _NAME.match(n)
        if m is None or not math.isfinite(v):
            continue
        hid, k = int(m.group(1)), int(m.group(2)) - 1
        if not 0 <= k < pos.shape[0]:
            continue
        w = out.setdefault(hid, np.zeros(3))
        w[0] += dirs[k, 1] * v
        w[1] -= dirs[k, 0] * v
        w[2] += arm[k] * v
    return out


def yaw_physics(p: Platform, dt: float) -> tuple[float, float, float]:
    """``(a, g, kappa)`` of the sampled yaw model of platform ``p``."""
    inertia = float(p.mass_matrix[2, 2])
    damping = float(p.damping_matrix[2, 2])
    a = math.exp(-damping * dt / inertia)
    g = (1.0 - a) / damping
    kappa = p.n_hulls * (p.hull.m11 - p.hull.m22)
    return a, g, kappa


def munk_velocity(w: np.ndarray, offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(u, v)`` (K, H) at the centre of mass of layouts whose antenna hull sits at
    ``offsets`` (H, 2) from their centre of mass, from the stored motion ``w`` (K, 5)."""
    u, v, r, ox, oy = (w[:, i:i + 1] for i in range(5))
    dx = ox - offsets[None, :, 0]  # (cm - tracked point) = antenna offset from the point - o_L
    dy = oy - offsets[None, :, 1]
    return u - r * dy, v + r * dx


def cm_velocity_step(u: np.ndarray, v: np.ndarray, r: np.ndarray, fx: np.ndarray, fy: np.ndarray,
                     n_hulls: np.ndarray, hull: Hull, dt: float, steps: int = 2
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Surge and sway at the centre of mass after ``dt`` (RK4, ``steps`` steps) under the
    total thrust ``fx, fy`` of ``n_hulls`` hulls turning at ``r`` (the layout-free
    translation equations of the module docstring). Works on arrays elementwise."""
    cu, cv = hull.zeta_u / hull.m11, hull.zeta_v / hull.m22
    ruv, rvu = hull.m22 / hull.m11, hull.m11 / hull.m22
    bu, bv = fx / (n_hulls * hull.m11), fy / (n_hulls * hull.m22)
    h = dt / steps

    def f(u_: np.ndarray, v_: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return bu + ruv * v_ * r - cu * u_, bv - rvu * u_ * r - cv * v_

    for _ in range(steps):
        a1, b1 = f(u, v)
        a2, b2 = f(u + 0.5 * h * a1, v + 0.5 * h * b1)
        a3, b3 = f(u + 0.5 * h * a2, v + 0.5 * h * b2)
        a4, b4 = f(u + h * a3, v + h * b3)
        u = u + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
        v = v + h / 6 * (b1 + 2 * b2 + 2 * b3 + b4)
    return u, v


def layout_coefficients(p: Platform, ids: Sequence[int]) -> np.ndarray:
    """``(m, 3)`` coefficients ``[X_h, Y_h, 1]`` over the hull ids ``ids`` (zeros for a
    hull that is not on ``p``): ``τ_r = Σ_h c_h · [F_y, -F_x, m]_h``."""
    c = np.zeros((len(ids), 3))
    col = {h: i for i, h in enumerate(ids)}
    for k, hid in enumerate(p.hull_ids):
        i = col.get(hid)
        if i is None:
            raise ValueError(f"hull {hid} of the layout has no data column (ids {list(ids)})")
        c[i] = (p.hull_offsets[k, 0], p.hull_offsets[k, 1], 1.0)
    return c


class YawData:
    """History of yaw-rate measurements and per-hull thrust wrenches, sample by sample.

    Sample ``k`` holds the yaw rate measured at ``t_k`` (``z``, NaN if none), the
    wrenches of the forces applied over ``(t_{k-1}, t_k]`` (``q``, (m, 3) over
    :attr:`ids`) and the motion over that interval for the Munk moment (``w``: the
    surge, sway and yaw rate estimated at the point the controller tracks, and that
    point's offset (x, y) from the antenna hull's centre, body frame): a layout whose
    centre of mass is elsewhere moves there with ``v + r x (cm - point)``.

    Parameters
    ----------
    antenna : int, optional
        Hull id of the antenna (None: the tracked point is every layout's centre of mass).
    """

    def __init__(self, capacity: int = 4096, antenna: int | None = None):
        self.ids: list[int] = []
        self._col: dict[int, int] = {}
        self._cap = int(capacity)
        self.antenna = antenna
        self.z = np.full(self._cap, np.nan)
        self.w = np.zeros((self._cap, 5))
        self.t = np.full(self._cap, np.nan)
        self.q = np.zeros((self._cap, 0, 3))
        self.n = 0  # samples stored (a ring buffer would lose the start of a long window)
        self.k0 = 0  # index of the first kept sample (older ones were dropped)

    def _ensure(self, hid: int) -> int:
        i = self._col.get(hid)
        if i is None:
            i = len(self.ids)
            self.ids.append(hid)
            self._col[hid] = i
            self.q = np.concatenate([self.q, np.zeros((self._cap, 1, 3))], axis=1)
        return i

    def column(self, hid: int) -> int:
        """The column of hull id ``hid`` (added on first use)."""
        return self._ensure(int(hid))

    def append(self, t: float, z: float, wrenches: dict[int, np.ndarray],
               motion: Sequence[float] = (0.0, 0.0, 0.0, 0.0, 0.0)) -> int:
        """Store one sample (``motion`` = u, v, r at the tracked point and the antenna's
        offset from it); returns its index."""
        if self.n - self.k0 >= self._cap:
            self._drop(self._cap // 2)
        k = self.n - self.k0
        for hid, wr in wrenches.items():
            i = self._ensure(hid)  # (may widen q: index the new array)
            self.q[k, i] = wr
        self.z[k], self.t[k] = z, t
        self.w[k] = motion
        self.n += 1
        return self.n - 1

    def _drop(self, m: int) -> None:
        """Forget the oldest ``m`` samples."""
        for arr in (self.z, self.w, self.t, self.q):
            arr[:-m] = arr[m:].copy()
        self.z[-m:] = np.nan
        self.t[-m:] = np.nan
        self.w[-m:] = 0.0
        self.q[-m:] = 0.0
        self.k0 += m

    def window(self, k_from: int, k_to: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(z, w, q)`` of samples ``k_from .. k_to - 1`` (absolute indices); ``w`` is
        (K, 5) as stored."""
        k_to = self.n if k_to is None else k_to
        a, b = max(k_from, self.k0) - self.k0, k_to - self.k0
        return self.z[a:b], self.w[a:b], self.q[a:b]
