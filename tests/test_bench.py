"""`roboat bench` runs end to end and reports every section (no timing assertions:
speed targets are benchmarks, not tests)."""

import json

from roboat.bench import format_bench, run_bench
from roboat.cli import main


def test_bench_reports_every_section():
    b = run_bench(steps=60, sizes=(1, 4), ipopt_samples=2, progress=False)
    for key in ("build", "lbnmpc_L3", "ipopt", "sizes", "simulation", "peak_rss_MB", "peers"):
        assert key in b
    for phase in ("feedback", "prepare", "total", "mhe", "nmpc", "allocation", "step_wall"):
        s = b["lbnmpc_L3"][phase]
        assert 0 < s["median_ms"] <= s["p99_ms"] <= s["max_ms"]
    assert [r["n_hulls"] for r in b["sizes"]] == [1, 4]
    assert b["ipopt"]["speedup_total"] > 1.0  # RTI beats a converged NLP solve
    assert "IPOPT" in format_bench(b)


def test_bench_cli_json(capsys):
    assert main(["bench", "--steps", "50", "--ipopt-samples", "0", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["lbnmpc_L3"]["total"]["n"] == 50


def test_acados_peer_failure_is_reported_not_raised():
    """An interpreter without acados gives a one-line reason in the report."""
    import sys

    from roboat.bench import _acados_peer
    from roboat.bench.peers import script

    assert script("acados_peer.py").is_file()  # installed with the package
    msg = _acados_peer(sys.executable, 100)
    assert isinstance(msg, str) and msg.startswith("failed")


def test_bench_cli_rejects_a_missing_acados_interpreter(capsys):
    assert main(["bench", "--steps", "50", "--acados-python", "/no/such/python"]) == 2
    assert "--acados-python" in capsys.readouterr().err


def test_acados_available_says_why_not():
    import sys

    from roboat.bench import acados_available

    msg = acados_available(sys.executable)  # roboat's own environment has no acados
    assert msg is not None and "acados" in msg


def test_dompc_peer_solves_the_same_ocp():
    """do-mpc (``pip install ".[peers]"``) on the NMPC OCP from two states: its first input
    equals roboat's RTI iterated to convergence on the same problem."""
    import numpy as np
    import pytest

    pytest.importorskip("do_mpc")
    from roboat.bench.peers.dompc_peer import run_dompc
    from roboat.control.nmpc import NMPC
    from roboat.model.reference import Racetrack

    ref = Racetrack()
    xs = np.array([[*ref.start_pose, 0.2, 0.0, 0.0], [*ref.state(31.0)[:3] + 0.1, 0.18, 0.01, -0.1]])
    times, alphas = np.array([0.0, 31.0]), np.array([1.0, 1.7])
    r = run_dompc(xs[:1], times[:1], alphas[:1], ref, np.full(3, 40.0))
    r2 = run_dompc(xs[1:], times[1:], alphas[1:], ref, np.full(3, 40.0))
    for k, first in enumerate((r["first_tau"][0], r2["first_tau"][0])):
        mpc = NMPC(weights="tuned", tau_max=40.0)
        mpc.initialize(xs[k], np.array([alphas[k]]), ref.sample(times[k], mpc.N, mpc.Ts))
        mpc.solver.u_prev = np.zeros(3)  # do-mpc's first step: the previous input is 0
        res = mpc.solver.solve(x0=xs[k], max_iter=200, tol=1e-10)
        assert res.converged
        np.testing.assert_allclose(first, mpc.solver.u[0], atol=2e-3)
    # the default controller's OCP (the gains and the current, the default weights), as
    # roboat bench compares it
    from roboat.model.dynamics import parameter_set

    pset = parameter_set("gains").with_current()
    p = np.array([0.33, 0.21, 1.4, 0.02, -0.01])
    r3 = run_dompc(xs[1:], times[1:], p[None, :], ref, np.full(3, 40.0), learn=pset, weights="default")
    mpc = NMPC(learn=pset, weights="default", tau_max=40.0)
    mpc.initialize(xs[1], p, ref.sample(times[1], mpc.N, mpc.Ts))
    mpc.solver.u_prev = np.zeros(3)
    res = mpc.solver.solve(x0=xs[1], max_iter=200, tol=1e-10)
    assert res.converged
    np.testing.assert_allclose(r3["first_tau"][0], mpc.solver.u[0], atol=2e-3)
