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


def _real(name: str, v: object, lo: float, hi: float | None = None, strict: bool = True,
          what: str = "") -> float:
    ok = isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) \
        and math.isfinite(float(v)) and (float(v) > lo if strict else float(v) >= lo) \
        and (hi is None or float(v) <= hi)
    if not ok:
        raise ValueError(f"Plant: {name} must be a finite number {what} (got {v!r})")
    return float(v)


def _vector(name: str, v: object, n: int, what: str, lo: float | None = None) -> np.ndarray:
    try:
        a = np.array(v, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"Plant: {name} must be {n} finite numbers {what} (got {v!r})") from None
    if a.shape != (n,) or not np.all(np.isfinite(a)) or (lo is not None and np.any(a < lo)):
        got = f"shape {a.shape}" if a.shape != (n,) else repr(v)
        raise ValueError(f"Plant: {name} must be {n} finite numbers {what} (got {got})")
    return a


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
        if not isinstance(platform, Platform):
            raise TypeError(f"Plant: platform must be a roboat Platform, e.g. "
                            f"Platform.from_shape('L3') (got {type(platform).__name__})")
        self.dt = _real("dt", dt, lo=0.0, hi=0.02, what="in (0, 0.02] s")
        self.thruster_lag = _real("thruster_lag", thruster_lag, lo=0.0, strict=False,
                                  what=">= 0 s")
        self.reverse_efficiency = _real("reverse_efficiency", reverse_efficiency, lo=0.0, hi=1.0,
                                        what="in (0, 1]")
        if waves is not None and not callable(getattr(waves, "force", None)):
            raise TypeError(f"Plant: waves must be a roboat.sim.Waves or None (got {type(waves).__name__})")
        self.waves = waves
        self.quadratic_drag = None if quadratic_drag is None else _vector(
            "quadratic_drag", quadratic_drag, 3, "(surge, sway, yaw) coefficients >= 0", lo=0.0)
        self.x = np.zeros(6) if x0 is None else _vector(
            "x0", x0, 6, "[E, N, psi, u, v, r] (m, m, rad, m/s, m/s, rad/s)")
        self.t = 0.0
        self.current = _vector("current", current, 2, "[E, N] (m/s)")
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
        lag = self.thruster_lag
        if lag == 0 and self.waves is None and self.quadratic_drag is None:
            return self._advance_fast(target, n, h)
        with np.errstate(over="ignore", invalid="ignore"):  # a diverging state becomes inf/NaN
            return self._advance_general(target, n, h, lag)

    def _advance_general(self, target: np.ndarray, n: int, h: float, lag: float) -> np.ndarray:
        f_sum = np.zeros_like(target)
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
            if not np.all(np.isfinite(self.x)):
                self.t += (n - 1 - _) * h  # diverged: the runner ends the run
                break
        return f_sum / n

    def _advance_fast(self, f: np.ndarray, n: int, h: float) -> np.ndarray:
        """Constant thrust, no waves or drag terms: RK4 on Python floats."""
        self.f_actual = f
        t0, t1, t2 = (float(v) for v in self._B @ f)
        self._cur = (float(self.current[0]), float(self.current[1]))
        x = [float(v) for v in self.x]
        rhs = self._rhs_scalar
        h2, h6 = h / 2, h / 6
        try:
            for _ in range(n):
                k1 = rhs(x, t0, t1, t2)
                k2 = rhs([x[i] + h2 * k1[i] for i in range(6)], t0, t1, t2)
                k3 = rhs([x[i] + h2 * k2[i] for i in range(6)], t0, t1, t2)
                k4 = rhs([x[i] + h * k3[i] for i in range(6)], t0, t1, t2)
                x = [x[i] + h6 * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i]) for i in range(6)]
        except (OverflowError, ValueError):  # math.cos(inf): the state diverged
            x = [math.nan] * 6
        self.x = np.array(x)
        self.t += n * h
        return f.copy()
