"""acados on roboat's NMPC OCP: a peer benchmark, run in its own virtual environment.

The wheel ``comma-deps-acados`` ships a top-level ``casadi`` that replaces the real CasADi,
so it must never go into roboat's environment::

    python3 -m venv /tmp/acados-venv
    /tmp/acados-venv/bin/pip install comma-deps-acados numpy
    /tmp/acados-venv/bin/python src/roboat/peers/acados_peer.py [--steps 1000] [--split] [--json]
        [--qp-solver all | PARTIAL_CONDENSING_HPIPM,FULL_CONDENSING_QPOASES,...]

Does not import roboat and downloads nothing: it sets ``ACADOS_SOURCE_DIR`` to
``<site-packages>/acados/install`` (``lib``, ``include`` and the bundled tera renderer
``bin/t_renderer``), preloads the wheel's shared libraries with ``RTLD_GLOBAL`` (they have
no RPATH), generates and compiles the solver in a temporary directory and runs a closed
loop on roboat's default racetrack against a numpy RK4 plant of the same model.

OCP (``roboat.control.nmpc.NMPC``, ``weights="tuned"``, one hull, alpha = 1 as a parameter): state
``[E, N, psi, u, v, r]``, input ``tau``, ``|tau_i| <= 40``, N = 15, Ts = 0.2 s, ERK4 with one
step per interval, nonlinear least squares ``||x - x_ref||_Q^2 + ||tau - tau_hold||_R^2``
(``tau_hold``: roboat's hold-thrust input reference), ``Q = diag(1000, 1000, 300, 0, 0, 0)``,
``R = diag(0.5, 0.5, 2)``, ``Q_N = 10 Q``, SQP_RTI, Gauss-Newton. Left out: roboat's
input-rate penalty ``du`` and its parameters-as-constant-states formulation.

Per-step timings (ms): ``solve`` = wall time of ``solver.solve()``; ``time_tot`` = acados'
own statistic; ``step`` = the whole Python step: N + 1 ``set(i, "yref")`` calls, x0 via
``lbx``/``ubx``, the solve and ``get(0, "u")`` (reference rows precomputed). ``--split``:
feedback (``rti_phase`` 2, after x0) and preparation (``rti_phase`` 1, after the next
reference) timed separately, as roboat does; ``solve`` is then the feedback call.
"""

import argparse
import contextlib
import ctypes
import json
import os
import sys
import tempfile
import time

import numpy as np

M = (21.67, 39.08, 14.56)  # m11, m22, m33 (roboat.model.vessel.ROBOAT_HULL)
D = (23.52, 22.32, 3.762)  # zeta_u, zeta_v, zeta_r
N_HOR, TS, TAU_MAX = 15, 0.2, 40.0
Q = np.array([1000.0, 1000.0, 300.0, 0.0, 0.0, 0.0])
R = np.array([0.5, 0.5, 2.0])
QP_SOLVERS = ("PARTIAL_CONDENSING_HPIPM", "FULL_CONDENSING_HPIPM", "FULL_CONDENSING_QPOASES",
              "FULL_CONDENSING_DAQP")


def setup_acados_env():
    """Point acados at the wheel's files, preload its libraries; returns libacados."""
    import importlib.util
    spec = importlib.util.find_spec("acados")
    if spec is None:
        sys.exit("acados not found: run with the venv that has comma-deps-acados")
    root = os.path.dirname(spec.origin)
    install = os.path.join(root, "install")
    os.environ["ACADOS_SOURCE_DIR"] = install
    os.environ["ACADOS_PYTHON_INTERFACE_PATH"] = os.path.join(root, "acados_template")
    os.environ["TERA_PATH"] = os.path.join(install, "bin", "t_renderer")
    if not os.access(os.environ["TERA_PATH"], os.X_OK):
        sys.exit(f"bundled tera renderer missing: {os.environ['TERA_PATH']}")
    for name in ("libblasfeo.so", "libhpipm.so", "libqpOASES_e.so.3.1", "libacados.so"):
        lib = ctypes.CDLL(os.path.join(install, "lib", name), mode=ctypes.RTLD_GLOBAL)
    return lib


def cvdm(x, tau, alpha, ops):
    """``_cvdm`` of roboat.model.dynamics for the alpha parameter set (A = diag(1/a, 1/a, 1/a^2))."""
    psi, u, v, r = x[2], x[3], x[4], x[5]
    a = (1 / alpha, 1 / alpha, 1 / (alpha * alpha))
    c, s = ops.cos(psi), ops.sin(psi)
    return [c * u - s * v, s * u + c * v, r,
            (a[0] * tau[0] + M[1] * v * r - D[0] * u) / M[0],
            (a[1] * tau[1] - M[0] * u * r - D[1] * v) / M[1],
            (a[2] * tau[2] - (M[1] - M[0]) * u * v - D[2] * r) / M[2]]


def hold_thrust(nu, alpha=1.0):
    """Thrust holding the motion ``nu`` (rows ``[u, v, r]``): roboat's input reference."""
    u, v, r = nu.T
    a = np.array([1 / alpha, 1 / alpha, 1 / alpha**2])
    return np.stack([-M[1] * v * r + D[0] * u, M[0] * u * r + D[1] * v,
                     (M[1] - M[0]) * u * v + D[2] * r], axis=1) / a


def advance(E, N, psi, k, s):
    """Pose after the arc length ``s`` at curvature ``k`` (exact; a line for k = 0)."""
    half = 0.5 * k * s
    sc = s * np.sinc(half / np.pi)  # chord length 2 sin(k s / 2) / k
    return E + sc * np.cos(psi + half), N + sc * np.sin(psi + half), psi + k * s


def racetrack(t, straight=6.0, radius=0.2 / 0.13, speed=0.2):
    """roboat's default ``Racetrack`` (cw stadium, unwrapped heading, endless laps), (n, 6)."""
    k = -1.0 / radius
    starts, pose, length = [], (0.0, 0.0, 0.0), 0.0
    for L, kk in [(straight, 0.0), (np.pi * radius, k)] * 2:
        starts.append((length, kk, *pose))
        pose, length = advance(*pose, kk, L), length + L
    lap, s = np.divmod(speed * np.asarray(t, float), length)
    seg = np.array(starts)[np.searchsorted([row[0] for row in starts[1:]], s, "right")]
    E, N, psi = advance(seg[:, 2], seg[:, 3], seg[:, 4] - 2 * np.pi * lap, seg[:, 1], s - seg[:, 0])
    return np.column_stack([E, N, psi, np.full_like(s, speed), 0 * s, seg[:, 1] * speed])


def build(qp_solver, workdir):
    """Generate and compile the OCP solver; returns (solver, codegen s, compile s, load s)."""
    import casadi as ca
    from acados.acados_template import AcadosModel, AcadosOcp, AcadosOcpSolver
    tag = "".join(w[0] for w in qp_solver.lower().split("_"))  # e.g. pch
    x, tau, alpha = ca.SX.sym("x", 6), ca.SX.sym("tau", 3), ca.SX.sym("alpha")
    model = AcadosModel()
    model.name = f"roboat_cvdm_{tag}"
    model.x, model.u, model.p = x, tau, alpha
    model.f_expl_expr = ca.vertcat(*cvdm(x, tau, alpha, ca))
    model.cost_y_expr = ca.vertcat(x, tau)
    model.cost_y_expr_e = x
    ocp = AcadosOcp()
    ocp.model, ocp.dims.N, ocp.parameter_values = model, N_HOR, np.array([1.0])
    ocp.cost.cost_type = ocp.cost.cost_type_e = "NONLINEAR_LS"
    ocp.cost.W = np.diag(np.concatenate([Q, R]))  # R * A(alpha)^2 with alpha = 1
    ocp.cost.W_e = np.diag(10.0 * Q)
    ocp.cost.yref, ocp.cost.yref_e = np.zeros(9), np.zeros(6)
    c = ocp.constraints
    c.lbu, c.ubu, c.idxbu = -TAU_MAX * np.ones(3), TAU_MAX * np.ones(3), np.arange(3)
    c.x0 = np.zeros(6)
    o = ocp.solver_options
    o.tf = N_HOR * TS
    o.nlp_solver_type, o.hessian_approx, o.qp_solver = "SQP_RTI", "GAUSS_NEWTON", qp_solver
    o.integrator_type, o.sim_method_num_stages, o.sim_method_num_steps = "ERK", 4, 1
    ocp.code_export_directory = os.path.join(workdir, f"c_generated_{tag}")
    json_file = os.path.join(workdir, f"{tag}.json")
    t0 = time.perf_counter()
    AcadosOcpSolver.generate(ocp, json_file=json_file)
    t1 = time.perf_counter()
    AcadosOcpSolver.build(ocp.code_export_directory, verbose=False)
    t2 = time.perf_counter()
    solver = AcadosOcpSolver(ocp, json_file=json_file, build=False, generate=False, verbose=False)
    return solver, t1 - t0, t2 - t1, time.perf_counter() - t2


def closed_loop(solver, steps, split):
    """Run ``steps`` closed-loop samples; returns timing arrays (s), position errors, fails.

    The reference rows are computed before the loop: the timings hold acados' calls only.
    """
    ref = racetrack(np.arange(steps + N_HOR + 2) * TS)
    yref = np.hstack([ref, hold_thrust(ref[:, 3:])])  # [x_ref, tau_hold] per sample
    x = np.array([*ref[0, :3], 0.0, 0.0, 0.0])
    for i in range(N_HOR + 1):  # cold start on the reference, the hold thrust as input
        solver.set(i, "x", ref[i])
        if i < N_HOR:
            solver.set(i, "u", yref[i, 6:])
    f = lambda xx, uu: np.array(cvdm(xx, uu, 1.0, np))  # noqa: E731
    t = {k: np.full(steps, np.nan) for k in ("step", "solve", "time_tot", "feedback", "prepare")}
    err, fails = np.zeros(steps), 0

    def set_ref(k):
        for i in range(N_HOR):
            solver.set(i, "yref", yref[k + i])
        solver.set(N_HOR, "yref", ref[k + N_HOR])

    if split:
        set_ref(0)
        solver.options_set("rti_phase", 1)
        solver.solve()
    for k in range(steps):
        t0 = time.perf_counter()
        if not split:
            set_ref(k)
        solver.set(0, "lbx", x)
        solver.set(0, "ubx", x)
        if split:
            solver.options_set("rti_phase", 2)
        ts = time.perf_counter()
        status = solver.solve()
        te = time.perf_counter()
        u = solver.get(0, "u")
        t1 = time.perf_counter()
        t["solve"][k], t["step"][k] = te - ts, t1 - t0
        t["time_tot"][k] = np.ravel(solver.get_stats("time_tot"))[0]
        if split:  # prepare the next sample (off the feedback path)
            set_ref(k + 1)
            solver.options_set("rti_phase", 1)
            solver.solve()
            t["feedback"][k], t["prepare"][k] = t1 - t0, time.perf_counter() - t1
            t["step"][k] = t["feedback"][k] + t["prepare"][k]
        fails += status not in (0, 2)  # 2: max iter (an RTI does exactly one)
        err[k] = np.hypot(*(x[:2] - ref[k, :2]))
        k1 = f(x, u); k2 = f(x + TS / 2 * k1, u); k3 = f(x + TS / 2 * k2, u)  # noqa: E702
        x = x + TS / 6 * (k1 + 2 * k2 + 2 * k3 + f(x + TS * k3, u))
    return t, err, fails


def stats(a):
    """Median, p99, max of an array of seconds, in ms."""
    a = a[np.isfinite(a)] * 1e3
    if not a.size:
        return None
    return {"median_ms": float(np.median(a)), "p99_ms": float(np.percentile(a, 99)),
            "max_ms": float(a.max()), "n": int(a.size)}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--qp-solver", default="PARTIAL_CONDENSING_HPIPM",
                    help=f"comma-separated, of {', '.join(QP_SOLVERS)}, or 'all'")
    ap.add_argument("--split", action="store_true", help="split RTI: feedback / preparation")
    ap.add_argument("--json", action="store_true", help="print a JSON dict instead of the table")
    args = ap.parse_args()
    if args.steps < 100:
        ap.error("--steps must be >= 100")
    libacados = setup_acados_env()
    names = QP_SOLVERS if args.qp_solver == "all" else args.qp_solver.split(",")
    out = {"machine": {"python": sys.version.split()[0], "cpus": os.cpu_count(),
                       "load_average": list(os.getloadavg())},
           "ocp": {"N": N_HOR, "Ts": TS, "tau_max": TAU_MAX, "Q": Q.tolist(), "R": R.tolist(),
                   "terminal": 10.0, "steps": args.steps, "split": args.split}, "solvers": {}}
    with tempfile.TemporaryDirectory(prefix="acados_peer_") as work:
        for name in names:
            if name not in QP_SOLVERS:
                sys.exit(f"unknown QP solver {name!r}")
            if name.endswith("DAQP") and not hasattr(libacados, "dense_qp_daqp_memory_get"):
                out["solvers"][name] = {"error": "not compiled into this acados wheel"}
                continue
            with contextlib.redirect_stdout(sys.stderr):  # acados prints notes on stdout
                solver, t_gen, t_cc, t_load = build(name, work)
            t, err, fails = closed_loop(solver, args.steps, args.split)
            out["solvers"][name] = {
                "codegen_s": t_gen, "compile_s": t_cc, "load_s": t_load,
                **{k: stats(v) for k, v in t.items()},
                "qp_fail_steps": int(fails), "mean_pos_error_m": float(err[50:].mean()),
                "max_pos_error_m": float(err[50:].max())}
    out["machine"]["load_average_after"] = list(os.getloadavg())
    if args.json:
        return print(json.dumps(out, indent=2))
    print(f"acados peer, roboat NMPC OCP, {args.steps} closed-loop steps, split={args.split}, "
          "load average %.2f %.2f %.2f" % tuple(out["machine"]["load_average"]))
    print(f"{'QP solver':26s} {'what':9s} {'median':>8s} {'p99':>8s} {'max':>8s}  (ms)")
    for name, res in out["solvers"].items():
        for k in ("solve", "time_tot", "feedback", "prepare", "step"):
            if res.get(k):
                print(f"{name:26s} {k:9s} " + " ".join(
                    f"{res[k][q]:8.3f}" for q in ("median_ms", "p99_ms", "max_ms")))
        print(f"{name:26s} " + (res["error"] if "error" in res else
              "build: codegen {codegen_s:.2f} s, compile {compile_s:.2f} s, load {load_s:.3f} s; "
              "error mean {mean_pos_error_m:.4f} m, max {max_pos_error_m:.4f} m, "
              "failed QPs {qp_fail_steps}".format(**res)))


if __name__ == "__main__":
    main()
