"""Truth plant of a latched platform, integrated with a fixed fine step.

The controller never sees this model: it has the platform's true inertia and damping
(the sum over hulls of each hull's inertia and damping, moved to the CM), which one
alpha cannot represent exactly.
"""

from __future__ import annotations

import math

import numpy as np

from ..model.platform import Platform
from .disturbance import Waves

__all__ = ["Plant"]


class Plant:
    """Rigid-body truth plant under zero-order hold of thruster commands.

    Parameters
    ----------
    platform : Platform
        The latched platform (``B``, ``M_p``, ``D_p``, thruster limits).
    x0 : ndarray (6,)
        Initial state [E, N, psi, u, v, r].
    dt : float
        Integration step (s), at most 0.02 (RK4).
    current : ndarray (2,)
        Water current [E, N] (m/s); hydrodynamic forces act on the relative velocity.
    waves : Waves, optional
        Wave force model.
    thruster_lag : float
        Time constant (s) of a first-order lag between command and thrust; 0 = none.
    reverse_efficiency : float
        Fraction of the commanded force a thruster gives in reverse (1 = symmetric).
    quadratic_drag : ndarray (3,), optional
        Per-hull quadratic drag coefficients, see :func:`roboat.model.dynamics.truth_rhs`.
    """

    def __init__(self, platform: Platform, x0: np.ndarray | None = None, dt: float = 0.01,
                 current: np.ndarray | tuple[float, float] = (0.0, 0.0),
                 waves: Waves | None = None, thruster_lag: float = 0.0,
                 reverse_efficiency: float = 1.0,
                 quadratic_drag: np.ndarray | None = None):
        if not (0 < dt <= 0.02):
            raise ValueError(f"plant dt must be in (0, 0.02] s (got {dt!r})")
        if thruster_lag < 0 or not np.isfinite(thruster_lag):
            raise ValueError(f"thruster_lag must be >= 0 s (got {thruster_lag!r})")
        if not (0 < reverse_efficiency <= 1):
            raise ValueError(f"reverse_efficiency must be in (0, 1] (got {reverse_efficiency!r})")
        self.dt = float(dt)
        self.waves = waves
        self.thruster_lag = float(thruster_lag)
        self.reverse_efficiency = float(reverse_efficiency)
        self.quadratic_drag = None if quadratic_drag is None else np.asarray(quadratic_drag, float)
        self.x = np.zeros(6) if x0 is None else np.array(x0, dtype=float).reshape(6)
        self.t = 0.0
        self.current = np.asarray(current, dtype=float).reshape(2)
        self.set_platform(platform)

    # ------------------------------------------------------------------ configuration
    def set_platform(self, platform: Platform) -> None:
        """Change the platform (latch / unlatch); the state of the CM is kept and every
        thruster of the new platform starts working."""
        self.platform = platform
        self._B = np.array(platform.B)
        self._M = np.array(platform.mass_matrix)
        self._Minv = np.linalg.inv(self._M)
        self._D = np.array(platform.damping_matrix)
        self._Ml = [float(v) for v in self._M.ravel()]
        self._Dl = [float(v) for v in self._D.ravel()]
        self._Mil = [float(v) for v in self._Minv.ravel()]
        self.f_max = platform.f_max.copy()
        self.working = np.ones(platform.n_thrusters, dtype=bool)
        self.f_actual = np.zeros(platform.n_thrusters)

    def fail_thruster(self, index: int) -> None:
        """Thruster ``index`` (0-based over the platform) gives no force from now on."""
        if not 0 <= index < self.platform.n_thrusters:
            raise ValueError(f"thruster index must be in [0, {self.platform.n_thrusters - 1}] (got {index})")
        self.working[index] = False

    # ------------------------------------------------------------------ dynamics
    def limit(self, f_cmd: np.ndarray) -> np.ndarray:
        """What the thrusters can produce for a command: finite, clipped, failures zero."""
        f = np.asarray(f_cmd, dtype=float).reshape(-1)
        if f.shape[0] != self.platform.n_thrusters:
            raise ValueError(
                f"force command must have {self.platform.n_thrusters} entries (got {f.shape[0]})")
        f = np.where(np.isfinite(f), f, 0.0)
        f = np.clip(f, -self.f_max, self.f_max)
        f = np.where(f < 0, self.reverse_efficiency * f, f)
        return np.where(self.working, f, 0.0)

    def _rhs_scalar(self, x: list[float], t0: float, t1: float, t2: float) -> list[float]:
        """The same right-hand side on Python floats (no drag list): ~5x faster for 3x3."""
        c, s = math.cos(x[2]), math.sin(x[2])
        ce, cn = self._cur
        uc = c * ce + s * cn
        vc = -s * ce + c * cn
        u, v, r = x[3] - uc, x[4] - vc, x[5]
        M, D, Mi = self._Ml, self._Dl, self._Mil
        a1 = M[0] * u + M[1] * v + M[2] * r
        a2 = M[3] * u + M[4] * v + M[5] * r
        q0 = t0 + a2 * r - (D[0] * u + D[1] * v + D[2] * r)
        q1 = t1 - a1 * r - (D[3] * u + D[4] * v + D[5] * r)
        q2 = t2 - (a2 * u - a1 * v) - (D[6] * u + D[7] * v + D[8] * r)
        return [c * x[3] - s * x[4], s * x[3] + c * x[4], r,
                Mi[0] * q0 + Mi[1] * q1 + Mi[2] * q2 + r * vc,
                Mi[3] * q0 + Mi[4] * q1 + Mi[5] * q2 - r * uc,
                Mi[6] * q0 + Mi[7] * q1 + Mi[8] * q2]

    def _rhs(self, x: np.ndarray, tau: np.ndarray) -> np.ndarray:
        c, s = np.cos(x[2]), np.sin(x[2])
        uc = c * self.current[0] + s * self.current[1]
        vc = -s * self.current[0] + c * self.current[1]
        nur = np.array([x[3] - uc, x[4] - vc, x[5]])
        a1 = self._M[0] @ nur
        a2 = self._M[1] @ nur
        rhs = tau - np.array([-a2 * nur[2], a1 * nur[2], a2 * nur[0] - a1 * nur[1]]) - self._D @ nur
        if self.quadratic_drag is not None:
            cq = self.quadratic_drag
            for xk, yk in self.platform.hull_offsets:
                vk = np.array([nur[0] - yk * nur[2], nur[1] + xk * nur[2], nur[2]])
                fk = cq * np.abs(vk) * vk
                rhs -= np.array([fk[0], fk[1], -yk * fk[0] + xk * fk[1] + fk[2]])
        acc = self._Minv @ rhs
        return np.array([c * x[3] - s * x[4], s * x[3] + c * x[4], x[5],
                         acc[0] + x[5] * vc, acc[1] - x[5] * uc, acc[2]])

    def advance(self, f_cmd: np.ndarray, duration: float) -> np.ndarray:
        """Hold ``f_cmd`` for ``duration`` seconds; return the forces produced (mean).

        The command is sanitised by :meth:`limit` (the plant enforces thruster limits).
        """
        target = self.limit(f_cmd)
        n = max(1, int(round(duration / self.dt)))
        h = duration / n
        f_sum = np.zeros_like(target)
        lag = self.thruster_lag
        if lag == 0 and self.waves is None and self.quadratic_drag is None:
            return self._advance_fast(target, n, h)
        for _ in range(n):
            if lag > 0:
                self.f_actual = target + (self.f_actual - target) * np.exp(-h / lag)
            else:
                self.f_actual = target
            f_sum += self.f_actual
            tau = self._B @ self.f_actual
            if self.waves is not None:
                tau = tau + self.waves.force(self.t, self.x[2], self.platform.n_hulls)
            x = self.x
            k1 = self._rhs(x, tau)
            k2 = self._rhs(x + h / 2 * k1, tau)
            k3 = self._rhs(x + h / 2 * k2, tau)
            k4 = self._rhs(x + h * k3, tau)
            self.x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            self.t += h
        return f_sum / n

    def _advance_fast(self, f: np.ndarray, n: int, h: float) -> np.ndarray:
        """Constant thrust, no waves or drag terms: RK4 on Python floats."""
        self.f_actual = f
        t0, t1, t2 = (float(v) for v in self._B @ f)
        self._cur = (float(self.current[0]), float(self.current[1]))
        x = [float(v) for v in self.x]
        rhs = self._rhs_scalar
        h2, h6 = h / 2, h / 6
        for _ in range(n):
            k1 = rhs(x, t0, t1, t2)
            k2 = rhs([x[i] + h2 * k1[i] for i in range(6)], t0, t1, t2)
            k3 = rhs([x[i] + h2 * k2[i] for i in range(6)], t0, t1, t2)
            k4 = rhs([x[i] + h * k3[i] for i in range(6)], t0, t1, t2)
            x = [x[i] + h6 * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i]) for i in range(6)]
        self.x = np.array(x)
        self.t += n * h
        return f.copy()
