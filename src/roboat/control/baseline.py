"""Baseline: line-of-sight guidance with PID surge, sway and heading control.

A conventional comparison for LB-NMPC. It knows the number of hulls (gains and
feed-forward scale with it) but learns nothing. Allocation is the bounded
minimum-energy allocation of :mod:`roboat.control.allocation`.
"""

from __future__ import annotations

import time

import numpy as np

from .allocation import Allocator
from .command import Command
from ..model.angles import wrap_angle
from ..model.platform import Platform
from ..model.reference import Reference

__all__ = ["BaselineController"]


class BaselineController:
    """LOS guidance + PID, time-indexed like the LB-NMPC.

    The along-track error drives surge (PI + speed feed-forward); the cross-track error
    sets, through a line-of-sight angle, the desired heading, held by a PID that uses
    the gyro for the derivative (and, with ``sway=True``, also drives sway by PI).

    Parameters
    ----------
    platform : Platform
        The platform (for ``B``, hull count and thruster limits).
    reference : Reference
        The time-parametrised path.
    lookahead : float
        LOS look-ahead distance (m).
    bandwidth : tuple of float
        Closed-loop natural frequencies (rad/s) of surge, sway and heading loops.
    integral : float
        Integral gain as a fraction of the proportional gain (1/s).
    sway : bool
        Also close a PI loop on the cross-track error with the sway thrusters. The
        classic LOS controller (default, False) steers with heading only.
    """

    def __init__(self, platform: Platform, reference: Reference, lookahead: float = 0.5,
                 bandwidth: tuple[float, float, float] = (0.8, 0.6, 1.0), integral: float = 0.05,
                 sway: bool = False):
        if lookahead <= 0:
            raise ValueError(f"baseline lookahead must be > 0 m (got {lookahead})")
        self.platform = platform
        self.reference = reference
        self.lookahead = float(lookahead)
        self.sway = bool(sway)
        self._options = {"lookahead": lookahead, "bandwidth": bandwidth, "integral": integral, "sway": sway}
        n = platform.n_hulls
        h = platform.hull
        self._m = np.array([h.m11, h.m22, h.m33]) * n
        self._d = np.array([h.zeta_u, h.zeta_v, h.zeta_r]) * n
        w = np.asarray(bandwidth, dtype=float)
        self._kp = self._m * w**2
        self._kd_yaw = max(0.0, 2 * 0.8 * self._m[2] * w[2] - self._d[2])
        self._ki = integral * self._kp
        self.allocator = Allocator(platform.B, -platform.f_max, platform.f_max)
        self._integ = np.zeros(3)
        self._psi: float | None = None
        self._t_prev: float | None = None

    def set_platform(self, platform: Platform) -> None:
        """Switch to a new platform (after latch/unlatch); integrators are kept."""
        integ, psi, t_prev = self._integ.copy(), self._psi, self._t_prev
        self.__init__(platform, self.reference, **self._options)  # type: ignore[misc]
        self._integ, self._psi, self._t_prev = integ, psi, t_prev

    def fail_thruster(self, index: int) -> None:
        """Thruster ``index`` is known to have failed: allocate around it."""
        self.allocator = self.allocator.without_thruster(index)

    def step(self, t: float, y: np.ndarray) -> Command:
        """One sample: measurement ``y`` (eq. 10c) -> thruster forces."""
        t0 = time.perf_counter()
        y = np.asarray(y, dtype=float)
        xr = self.reference.state(t)
        dt = 0.0 if self._t_prev is None else max(0.0, t - self._t_prev)
        self._t_prev = t
        if np.all(np.isfinite(y[:4])):
            psi_m = float(y[2])
            self._psi = psi_m if self._psi is None else self._psi + float(wrap_angle(psi_m - self._psi))
            pos, r = y[:2], float(y[3])
        elif self._psi is None:
            self._psi, pos, r = float(xr[2]), xr[:2], 0.0
        else:  # no measurement: hold the last command's logic on the reference
            pos, r = xr[:2], float(xr[5])
        psi = float(self._psi)
        c, s = np.cos(xr[2]), np.sin(xr[2])
        d = pos - xr[:2]
        e_along, e_cross = c * d[0] + s * d[1], -s * d[0] + c * d[1]
        self._integ[0] = np.clip(self._integ[0] + e_along * dt, -2.0, 2.0)
        self._integ[1] = np.clip(self._integ[1] + e_cross * dt, -2.0, 2.0)
        psi_d = xr[2] - np.arctan2(e_cross, self.lookahead)
        e_psi = float(wrap_angle(psi_d - psi))
        self._integ[2] = np.clip(self._integ[2] + e_psi * dt, -1.0, 1.0)
        # errors expressed in the body frame for surge/sway
        ca, sa = np.cos(psi - xr[2]), np.sin(psi - xr[2])
        f_along = -self._kp[0] * e_along - self._ki[0] * self._integ[0] + self._d[0] * xr[3]
        f_cross = (-self._kp[1] * e_cross - self._ki[1] * self._integ[1]) if self.sway else 0.0
        yaw = (self._kp[2] * e_psi + self._ki[2] * self._integ[2] + self._kd_yaw * (xr[5] - r)
               + self._d[2] * xr[5])
        if self.sway:  # fully actuated: push along and across the path in the body frame
            tau = np.array([ca * f_along + sa * f_cross, -sa * f_along + ca * f_cross, yaw])
        else:  # classic LOS: surge along the hull, steer with heading
            tau = np.array([f_along, 0.0, yaw])
        tau = np.clip(tau, -40.0, 40.0)
        res = self.allocator.allocate(tau)
        elapsed = time.perf_counter() - t0
        return Command(forces=res.forces, tau=tau, saturated=res.saturated,
                       timing={"total": elapsed})
