"""Controller model CVDM(m, zeta, alpha) and the truth plant, numeric and symbolic.

State ``x = [E, N, psi, u, v, r]`` (eq. 10a), input ``tau = [tau_u, tau_v, tau_r]``.

* Controller model (eq. 2-6): ``M nu' + C(nu) nu + D nu = A tau`` with the single-hull
  ``M``, ``D``, ``C`` and a diagonal ``A`` given by a :class:`ParameterSet`
  (the paper's: ``A = diag(1/alpha, 1/alpha, 1/alpha^2)``).
* Truth plant: ``M_p nu_r' + C_p(nu_r) nu_r + D_p nu_r = B f + tau_ext``
  with ``nu_r = nu - nu_current`` the velocity relative to the water. For a constant,
  irrotational current this is exact (Fossen 2011, Property 10.1).

Every function here has a numpy version and a CasADi version that agree to machine
precision; :func:`rk4` works on both.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from .platform import Platform
from .vessel import ROBOAT_HULL, Hull

__all__ = [
    "ParameterSet",
    "PARAMETER_SETS",
    "parameter_set",
    "kinematics",
    "cvdm_rhs",
    "cvdm_rhs_sym",
    "truth_rhs",
    "truth_rhs_sym",
    "rk4",
    "hold_thrust",
    "hold_thrust_sym",
    "kinetic_energy",
    "A_matrix",
]


# --------------------------------------------------------------------------- parameters
DEFAULT_WALK_REL = 3e-5
"""Per-sample random walk of a model parameter relative to its value (propagated arrival
cost): the platform does not change between reconfigurations, which reset the variance, and
a change the model cannot explain raises the walk (the estimator's innovation-driven walk).
Measured (issue 13, 6 seeds, three laps of the paper racetrack): 1e-4 / 3e-5 / 0 give laps
2-3 at 1.04-1.05 / 1.03 / 1.03 x the oracle (the walk keeps the gains' variance from
shrinking: a 0.2 % surge-gain uncertainty is a 0.4 mm/s velocity uncertainty), the first
lap within 1 %; L3 events at 30 s (current change, unlatch, latch, unknown thruster
failure) unchanged."""
CURRENT_WALK = 0.0
"""Per-sample random walk of the water current (m/s) between changes: none (a steady current
is learned ever more precisely, which the still-water test needs); a change is followed by
the estimator's innovation-driven walk. Measured (issue 13, with the still-water test, 10
seeds of the paper shapes and 20 unseen cases): 0 vs 1e-4 vs 3e-4 vs 1e-3: paper ratio to
the oracle 1.19-1.25 / 1.21-1.27 / 1.26-1.32 / 1.43-1.50; unseen mean ratio 1.42 / 1.43 /
1.49 / 1.68; current change of 0.036 m/s at 30 s on L3: recovery 7.2 vs 7.6 s. A current
that drifts continuously (0 -> 0.1 m/s over a lap) is followed with a lag at every setting
below 1e-3 (L3: 0.041 m at 0 and 1e-4, 0.022 m at 1e-3)."""


@dataclass(frozen=True)
class ParameterSet:
    """What the online estimator learns, and how it scales the single-hull model.

    The controller model is ``diag(m * s_m) nu_r' + C(nu_r) nu_r + diag(zeta * s_d) nu_r =
    diag(a) tau`` with per-axis factors ``s_m, s_d, a`` (each of length 3) computed from the
    learned parameter vector ``p`` by :meth:`coefficients`, and ``nu_r`` the velocity
    relative to the water. With ``current=True`` the last two parameters are the water
    current ``[E, N]`` (m/s), learned too.

    Attributes
    ----------
    name : str
        The ``learn=`` option value.
    names : tuple of str
        Parameter names, in order.
    lower, upper : tuple of float
        Bounds of each parameter.
    default : tuple of float
        Initial value (a single hull in still water).
    arrival_var : tuple of float
        Arrival-cost variance of each parameter in the NMHE; its inverse is the arrival
        weight (eq. 22 lists 0.25 for alpha). With the propagated arrival cost (the
        default NMHE) it is the initial variance, before any data.
    current : bool
        Whether the water current is among the parameters.
    walk_rel, walk_abs : tuple of float, optional
        Per-sample standard deviation of each parameter's random walk, relative to its
        value and absolute; what the propagated arrival cost adds each sample (how fast
        the estimate can follow a change). Default: 1e-4 relative, 0 absolute.
    """

    name: str
    names: tuple[str, ...]
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    default: tuple[float, ...]
    arrival_var: tuple[float, ...]
    current: bool = False
    walk_rel: tuple[float, ...] | None = None
    walk_abs: tuple[float, ...] | None = None

    @property
    def walk(self) -> tuple[np.ndarray, np.ndarray]:
        """``(walk_rel, walk_abs)`` as arrays, defaults filled in."""
        rel = np.full(self.n, DEFAULT_WALK_REL) if self.walk_rel is None else np.asarray(self.walk_rel, float)
        ab = np.zeros(self.n) if self.walk_abs is None else np.asarray(self.walk_abs, float)
        return rel, ab

    @property
    def n(self) -> int:
        """Number of learned parameters."""
        return len(self.names)

    @property
    def n_model(self) -> int:
        """Number of model (non-current) parameters."""
        return self.n - (2 if self.current else 0)

    def with_current(self, arrival_var: float = 1e-4, limit: float = 1.0,
                     walk: float = CURRENT_WALK) -> "ParameterSet":
        """The same set plus the water current ``[E, N]`` as two slowly varying parameters.

        ``arrival_var`` ((m/s)^2): with the paper's fixed arrival cost the per-sample
        variance that sets how fast the estimate may follow a change; with the propagated
        arrival cost the initial variance. ``walk`` (m/s per sample): the random walk of
        the propagated arrival cost.
        """
        if self.current:
            return self
        rel, ab = self.walk
        return ParameterSet(self.name, self.names + ("current_E", "current_N"),
                            self.lower + (-limit, -limit), self.upper + (limit, limit),
                            self.default + (0.0, 0.0), self.arrival_var + (arrival_var, arrival_var),
                            current=True, walk_rel=tuple(rel) + (0.0, 0.0),
                            walk_abs=tuple(ab) + (walk, walk))

    def water_current(self, p: Any) -> Any:
        """The current ``(E, N)`` in ``p``, or None."""
        return (p[self.n_model], p[self.n_model + 1]) if self.current else None

    def coefficients(self, p: Any) -> tuple[list[Any], list[Any], list[Any]]:
        """Per-axis (inertia scale, damping scale, input gain) for parameters ``p``.

        Works for numpy arrays and CasADi symbols alike.
        """
        if self.name == "alpha":
            a = p[0]
            return [1.0, 1.0, 1.0], [1.0, 1.0, 1.0], [1.0 / a, 1.0 / a, 1.0 / (a * a)]
        if self.name == "alpha_trans_yaw":
            at, ay = p[0], p[1]
            return [1.0, 1.0, 1.0], [1.0, 1.0, 1.0], [1.0 / at, 1.0 / at, 1.0 / (ay * ay)]
        if self.name == "mass_damping":
            # translation: mass and damping both scale with the hull count (exact for any
            # platform of identical hulls); yaw: inertia and damping scale separately
            kt, kmy, kdy = p[0], p[1], p[2]
            return [kt, kt, kmy], [kt, kt, kdy], [1.0, 1.0, 1.0]
        if self.name == "gains":
            # the mass_damping model by its input gains and yaw damping ratio: translation
            # and the yaw input enter linearly (g_t = 1/k_trans, g_r = 1/k_yaw_inertia,
            # lam = k_yaw_damping / k_yaw_inertia)
            gt, gr, lam = p[0], p[1], p[2]
            return [1.0 / gt, 1.0 / gt, 1.0 / gr], [1.0 / gt, 1.0 / gt, lam / gr], [1.0, 1.0, 1.0]
        raise ValueError(f"unknown parameter set {self.name!r}")

    def input_scale(self, p: Any) -> list[Any]:
        """Per-axis scale of the NMPC input weight: ``R = R_base * diag(scale)^2``.

        For the alpha sets this is ``A`` (eq. 26b); for ``mass_damping`` it is the inverse
        translational mass and yaw inertia factor, which keeps the same aggressiveness.
        """
        if self.name == "mass_damping":
            return [1.0 / p[0], 1.0 / p[0], 1.0 / p[1]]
        if self.name == "gains":
            return [p[0], p[0], p[1]]
        return self.coefficients(p)[2]


PARAMETER_SETS: dict[str, ParameterSet] = {
    "alpha": ParameterSet("alpha", ("alpha",), (0.25,), (10.0,), (1.0,), (0.25,)),
    "alpha_trans_yaw": ParameterSet(
        "alpha_trans_yaw", ("alpha_t", "alpha_psi"), (0.25, 0.25), (10.0, 10.0), (1.0, 1.0),
        (0.05, 0.05),
    ),
    "mass_damping": ParameterSet(
        "mass_damping", ("k_trans", "k_yaw_inertia", "k_yaw_damping"),
        (0.25, 0.25, 0.25), (100.0, 1.0e4, 1.0e4), (1.0, 1.0, 1.0), (0.05, 0.2, 0.2),
    ),
    "gains": ParameterSet(
        "gains", ("g_trans", "g_yaw", "yaw_damping_ratio"),
        (0.01, 1.0e-3, 0.2), (4.0, 4.0, 5.0), (1.0, 1.0, 1.0), (1.0, 0.5, 0.25),
    ),
}
"""The available ``learn=`` options. ``mass_damping`` can represent every platform of
identical hulls exactly: translation mass and damping grow with the hull count, yaw
inertia and damping by their own factors (the parallel-axis terms differ; M_p and D_p
are diagonal about the CM). ``gains`` (the default) is the same model by
``g_trans = 1/k_trans``, ``g_yaw = 1/k_yaw_inertia`` and ``yaw_damping_ratio =
k_yaw_damping/k_yaw_inertia``: the translational dynamics are then linear in the
parameter (u' = g tau/m11 - (zeta_u/m11) u + ...), so one Gauss-Newton step of the
estimator is close to exact and its initial variance (1, 0.5, 0.25) is scale-free (a
single hull is 1, a 3x3 0.11, 0.042, 1.9). The arrival variances of the sets for the
paper's fixed arrival cost were measured in closed loop: 0.25 lets the extra directions of
mass_damping drift (0.12 m mean error, one shape unstable), 0.05/0.2 gives 0.034 m."""


def parameter_set(name: str | ParameterSet) -> ParameterSet:
    """Look up a :class:`ParameterSet` by its ``learn=`` name."""
    if isinstance(name, ParameterSet):
        return name
    if name not in PARAMETER_SETS:
        raise ValueError(f"learn must be one of {', '.join(PARAMETER_SETS)} (got {name!r})")
    return PARAMETER_SETS[name]


def A_matrix(alpha: float) -> np.ndarray:
    """Eq. (6): ``A = diag(1/alpha, 1/alpha, 1/alpha^2)``."""
    return np.diag([1.0 / alpha, 1.0 / alpha, 1.0 / alpha**2])


# --------------------------------------------------------------------------- kinematics
def kinematics(x: Any, ops: Any = np) -> list[Any]:
    """Eq. (1): ``[E', N', psi'] = R(psi) [u, v, r]`` (the standard rotation; the paper prints its transpose)."""
    c, s = ops.cos(x[2]), ops.sin(x[2])
    return [c * x[3] - s * x[4], s * x[3] + c * x[4], x[5]]


def _current_body(psi: Any, current: Any, ops: Any) -> tuple[Any, Any]:
    c, s = ops.cos(psi), ops.sin(psi)
    return c * current[0] + s * current[1], -s * current[0] + c * current[1]


# --------------------------------------------------------------------------- CVDM
def _cvdm_nudot(nu: list[Any], tau: Any, m: list[Any], d: list[Any], a: list[Any]) -> list[Any]:
    u, v, r = nu
    # C(nu) nu of eq. (4) with the (scaled) diagonal inertia
    cu = -m[1] * v * r
    cv = m[0] * u * r
    cr = m[1] * v * u - m[0] * u * v
    return [
        (a[0] * tau[0] - cu - d[0] * u) / m[0],
        (a[1] * tau[1] - cv - d[1] * v) / m[1],
        (a[2] * tau[2] - cr - d[2] * r) / m[2],
    ]


def _cvdm(x: Any, tau: Any, p: Any, hull: Hull, pset: ParameterSet, ops: Any,
          current: Any = None) -> list[Any]:
    if pset.current:
        current = pset.water_current(p)
    sm, sd, a = pset.coefficients(p)
    m = [hull.m11 * sm[0], hull.m22 * sm[1], hull.m33 * sm[2]]
    d = [hull.zeta_u * sd[0], hull.zeta_v * sd[1], hull.zeta_r * sd[2]]
    nu = [x[3], x[4], x[5]]
    if current is None:
        return kinematics(x, ops) + _cvdm_nudot(nu, tau, m, d, a)
    uc, vc = _current_body(x[2], current, ops)
    nur = [x[3] - uc, x[4] - vc, x[5]]
    acc = _cvdm_nudot(nur, tau, m, d, a)
    return kinematics(x, ops) + [acc[0] + x[5] * vc, acc[1] - x[5] * uc, acc[2]]


def cvdm_rhs(x: np.ndarray, tau: np.ndarray, p: np.ndarray | float = 1.0,
             hull: Hull = ROBOAT_HULL, learn: str | ParameterSet = "alpha",
             current: np.ndarray | None = None) -> np.ndarray:
    """Controller model ``x' = f(x, tau, p)`` (eq. 8), numpy.

    Parameters
    ----------
    x : ndarray (6,)
        State [E, N, psi, u, v, r].
    tau : ndarray (3,)
        Generalised force [tau_u, tau_v, tau_r].
    p : float or ndarray
        Learned parameters of the :class:`ParameterSet` (``alpha`` for the paper).
    hull : Hull
        Single-hull parameters ``m``, ``zeta``.
    learn : str or ParameterSet
        Parameterisation; ``"alpha"`` is eq. (6).
    current : ndarray (2,), optional
        Water current [E, N] (m/s); damping acts on the velocity relative to the water.
    """
    pset = parameter_set(learn)
    p = np.atleast_1d(np.asarray(p, dtype=float))
    return np.array(_cvdm(x, tau, p, hull, pset, np, current), dtype=float)


def cvdm_rhs_sym(x: Any, tau: Any, p: Any, hull: Hull = ROBOAT_HULL,
                 learn: str | ParameterSet = "alpha", current: Any = None) -> Any:
    """Controller model, CasADi (SX or MX) expression of shape (6, 1)."""
    pset = parameter_set(learn)
    p = _as_param(p)
    return ca.vertcat(*_cvdm(x, tau, p, hull, pset, ca, current))


def hold_thrust(nu: np.ndarray, p: np.ndarray | float = 1.0, hull: Hull = ROBOAT_HULL,
                learn: str | ParameterSet = "alpha", psi: float | None = None) -> np.ndarray:
    """Thrust that holds the motion ``nu`` in steady state: ``A^-1 [C(nu) nu + D nu]``.

    This is the NMPC's input reference ``tau_ref``. With a learned current
    (and the heading ``psi``) the damping acts on the velocity relative to the water.
    """
    pset = parameter_set(learn)
    p = np.atleast_1d(np.asarray(p, dtype=float))
    return np.array(_hold(list(nu), p, hull, pset, psi, np), dtype=float)


def hold_thrust_sym(nu: Any, p: Any, hull: Hull = ROBOAT_HULL,
                    learn: str | ParameterSet = "alpha", psi: Any = None) -> Any:
    """CasADi version of :func:`hold_thrust`."""
    pset = parameter_set(learn)
    p = _as_param(p)
    return ca.vertcat(*_hold([nu[0], nu[1], nu[2]], p, hull, pset, psi, ca))


def _as_param(p: Any) -> Any:
    if isinstance(p, (ca.SX, ca.MX, ca.DM)):
        return p
    return np.atleast_1d(np.asarray(p, dtype=float))


def _hold(nu: list[Any], p: Any, hull: Hull, pset: ParameterSet, psi: Any = None,
          ops: Any = np) -> list[Any]:
    if pset.current and psi is not None:
        uc, vc = _current_body(psi, pset.water_current(p), ops)
        nu = [nu[0] - uc, nu[1] - vc, nu[2]]
    sm, sd, a = pset.coefficients(p)
    m = [hull.m11 * sm[0], hull.m22 * sm[1], hull.m33 * sm[2]]
    d = [hull.zeta_u * sd[0], hull.zeta_v * sd[1], hull.zeta_r * sd[2]]
    u, v, r = nu
    c = [-m[1] * v * r, m[0] * u * r, (m[1] - m[0]) * u * v]
    return [(c[i] + d[i] * nu[i]) / a[i] for i in range(3)]


# --------------------------------------------------------------------------- truth
def _truth(x: Any, f: Any, platform: Platform, current: Any, tau_ext: Any, ops: Any,
           quadratic_drag: Any = None) -> list[Any]:
    M, D, B = platform.mass_matrix, platform.damping_matrix, platform.B
    if current is None:
        uc, vc = 0.0, 0.0
    else:
        uc, vc = _current_body(x[2], current, ops)
    nur = [x[3] - uc, x[4] - vc, x[5]]
    tau = [sum(B[i, j] * f[j] for j in range(B.shape[1]) if B[i, j] != 0.0) for i in range(3)]
    if tau_ext is not None:
        tau = [tau[i] + tau_ext[i] for i in range(3)]
    a1 = M[0, 0] * nur[0] + M[0, 1] * nur[1] + M[0, 2] * nur[2]
    a2 = M[1, 0] * nur[0] + M[1, 1] * nur[1] + M[1, 2] * nur[2]
    cn = [-a2 * nur[2], a1 * nur[2], a2 * nur[0] - a1 * nur[1]]
    rhs = [tau[i] - cn[i] - sum(D[i, j] * nur[j] for j in range(3)) for i in range(3)]
    if quadratic_drag is not None:
        cq = quadratic_drag
        for xk, yk in platform.hull_offsets:
            vk = [nur[0] - yk * nur[2], nur[1] + xk * nur[2], nur[2]]
            fk = [cq[i] * ops.fabs(vk[i]) * vk[i] if ops is ca else cq[i] * abs(vk[i]) * vk[i]
                  for i in range(3)]
            # transmit through H_k' (force at hull k -> platform CM)
            rhs[0] = rhs[0] - fk[0]
            rhs[1] = rhs[1] - fk[1]
            rhs[2] = rhs[2] - (-yk * fk[0] + xk * fk[1] + fk[2])
    Minv = np.linalg.inv(M)
    acc = [sum(Minv[i, j] * rhs[j] for j in range(3)) for i in range(3)]
    # nu' = nu_r' + nu_c' with nu_c' = [r v_c, -r u_c, 0] for a constant world current
    return kinematics(x, ops) + [acc[0] + x[5] * vc, acc[1] - x[5] * uc, acc[2]]


def truth_rhs(x: np.ndarray, f: np.ndarray, platform: Platform,
              current: np.ndarray | None = None, tau_ext: np.ndarray | None = None,
              quadratic_drag: np.ndarray | None = None) -> np.ndarray:
    """Truth plant ``x' = f_p(x, f)`` of a latched platform, numpy.

    Parameters
    ----------
    x : ndarray (6,)
        State [E, N, psi, u, v, r] (absolute velocities, body frame).
    f : ndarray (4n,)
        Thruster forces actually produced (N).
    platform : Platform
        Supplies ``B``, ``M_p``, ``D_p``.
    current : ndarray (2,), optional
        Water current [E, N] (m/s).
    tau_ext : ndarray (3,), optional
        External generalised force in the body frame (waves, wind).
    quadratic_drag : ndarray (3,), optional
        Per-hull quadratic drag coefficients (kg/m, kg/m, kg m^2) acting on each hull's
        own velocity relative to the water.
    """
    return np.array(_truth(x, f, platform, current, tau_ext, np, quadratic_drag), dtype=float)


def truth_rhs_sym(x: Any, f: Any, platform: Platform, current: Any = None,
                  tau_ext: Any = None, quadratic_drag: Any = None) -> Any:
    """Truth plant, CasADi expression (6, 1)."""
    return ca.vertcat(*_truth(x, f, platform, current, tau_ext, ca, quadratic_drag))


# --------------------------------------------------------------------------- helpers
def rk4(rhs: Callable[[Any, Any], Any], x: Any, u: Any, h: float, steps: int = 1) -> Any:
    """Classic Runge-Kutta 4 of ``x' = rhs(x, u)`` over ``h`` in ``steps`` sub-steps.

    Works unchanged on numpy arrays and CasADi expressions (zero-order hold on ``u``).
    """
    dt = h / steps
    for _ in range(steps):
        k1 = rhs(x, u)
        k2 = rhs(x + dt / 2 * k1, u)
        k3 = rhs(x + dt / 2 * k2, u)
        k4 = rhs(x + dt * k3, u)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def kinetic_energy(nu: np.ndarray, M: np.ndarray) -> float:
    """``0.5 nu' M nu``."""
    nu = np.asarray(nu, dtype=float)
    return 0.5 * float(nu @ M @ nu)
