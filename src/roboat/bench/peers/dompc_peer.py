"""do-mpc on roboat's NMPC OCP, in roboat's own environment (``roboat bench``, when
do-mpc is installed: ``pip install do-mpc``; it uses the same CasADi).

The OCP of :class:`roboat.control.nmpc.NMPC` (its parameter set and weights; by default the
paper's alpha and ``weights="tuned"``, ``input_reference="hold"``):
discrete-time model (RK4 of the CVDM, one step of Ts = 0.2 s), N = 15,
``sum ||x - x_r||_Q^2 + ||A(alpha) (tau - tau_hold)||_R^2`` plus the input-rate penalty,
terminal ``10 Q``, ``|tau_i| <= tau_max``; the reference and the learned alpha enter as
time-varying parameters. do-mpc solves the whole NLP with IPOPT at each step
(``make_step``, warm-started from its last solution).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

__all__ = ["run_dompc"]


def run_dompc(states: np.ndarray, times: np.ndarray, alphas: np.ndarray, reference: Any,
              tau_max: np.ndarray, horizon: int = 15, dt: float = 0.2,
              learn: Any = "alpha", weights: Any = "tuned") -> dict[str, Any]:
    """Replay consecutive samples of a roboat run through do-mpc; time ``make_step``.

    Parameters
    ----------
    states : ndarray (K, 6)
        Estimated states ``x_hat`` at the samples.
    times : ndarray (K,)
        Sample times (s).
    alphas : ndarray (K,) or (K, npar)
        The learned parameters at the samples (one alpha, or the set ``learn``'s vector).
    reference : Reference
        The path (its ``state(t)``).
    tau_max : ndarray (3,)
        Input bounds.
    learn, weights : str or ParameterSet, str or Weights
        The NMPC's parameter set and weights (default: the paper's alpha, ``tuned``).

    Returns
    -------
    dict
        ``make_step_ms`` (list), ``first_tau`` (K, 3) and the build time.
    """
    import warnings

    import casadi as ca

    with warnings.catch_warnings():  # do-mpc announces its optional features on import
        warnings.simplefilter("ignore", UserWarning)
        import do_mpc

    from ...model.dynamics import cvdm_rhs_sym, hold_thrust_sym, parameter_set, rk4
    from ...control.nmpc import WEIGHT_PRESETS
    from ...model.vessel import ROBOAT_HULL

    w = WEIGHT_PRESETS[weights] if isinstance(weights, str) else weights
    pset = parameter_set(learn)
    npar = pset.n
    P = np.asarray(alphas, dtype=float).reshape(len(states), -1)
    if P.shape[1] != npar:
        raise ValueError(f"alphas must have {npar} values per sample for {pset.names} (got {P.shape[1]})")
    t0 = time.perf_counter()
    model = do_mpc.model.Model("discrete")
    x = model.set_variable("_x", "x", (6, 1))
    names = ("tau_u", "tau_v", "tau_r")
    tau = ca.vertcat(*[model.set_variable("_u", n) for n in names])
    xr = model.set_variable("_tvp", "xr", (6, 1))
    alpha = model.set_variable("_tvp", "alpha", (npar, 1))
    rhs = lambda xx, uu: cvdm_rhs_sym(xx, uu, alpha, ROBOAT_HULL, pset)  # noqa: E731
    model.set_rhs("x", rk4(rhs, x, tau, dt, 1))
    q = np.asarray(w.Q, float)
    a = ca.vertcat(*pset.input_scale(alpha))
    tau_ref = hold_thrust_sym(xr[3:6], alpha, ROBOAT_HULL, pset, psi=xr[2])
    e = x - xr
    track = ca.sum1(ca.DM(q) * e * e)
    effort = ca.sum1(ca.DM(np.asarray(w.R, float)) * (a * (tau - tau_ref)) ** 2)
    model.set_expression("lterm", track + effort)
    model.set_expression("mterm", w.terminal * track)
    model.setup()
    mpc = do_mpc.controller.MPC(model)
    mpc.settings.n_horizon = horizon
    mpc.settings.t_step = dt
    mpc.settings.store_full_solution = False
    mpc.settings.supress_ipopt_output()
    mpc.set_objective(lterm=model.aux["lterm"], mterm=model.aux["mterm"])
    mpc.set_rterm(**{n: d for n, d in zip(names, w.du or (0.0, 0.0, 0.0))})  # cost scale as roboat's
    for i, n in enumerate(names):
        mpc.bounds["lower", "_u", n] = -float(tau_max[i])
        mpc.bounds["upper", "_u", n] = float(tau_max[i])
    tvp = mpc.get_tvp_template()
    now: dict[str, Any] = {"alpha": np.array(pset.default, dtype=float), "psi": None}

    def tvp_fun(t_now: Any) -> Any:
        t_now = float(np.asarray(t_now).ravel()[0])  # do-mpc passes a 1-element array
        xr = np.array([reference.state(t_now + k * dt) for k in range(horizon + 1)], dtype=float)
        if now["psi"] is not None:  # the reference heading on the estimate's branch (as roboat's)
            xr[:, 2] += 2 * np.pi * np.round((now["psi"] - xr[0, 2]) / (2 * np.pi))
        for k in range(horizon + 1):
            tvp["_tvp", k, "xr"] = xr[k]
            tvp["_tvp", k, "alpha"] = now["alpha"]
        return tvp

    mpc.set_tvp_fun(tvp_fun)
    with warnings.catch_warnings():  # do-mpc's own numpy-on-CasADi call (casadi issue 2959)
        warnings.simplefilter("ignore", FutureWarning)
        mpc.setup()
    build = time.perf_counter() - t0
    mpc.t0 = float(times[0])
    mpc.x0 = states[0]
    mpc.set_initial_guess()
    step_ms, taus = [], []
    for xk, tk, ak in zip(states, times, P):
        now["alpha"], now["psi"] = ak, float(np.asarray(xk).ravel()[2])
        mpc.t0 = float(tk)
        t1 = time.perf_counter()
        u0 = mpc.make_step(np.asarray(xk, float).reshape(6, 1))
        step_ms.append((time.perf_counter() - t1) * 1e3)
        taus.append(np.asarray(u0).ravel())
    return {"make_step_ms": step_ms, "first_tau": np.array(taus), "build_s": build}
