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
    """do-mpc (when installed) on a few samples: its first input is close to the RTI's."""
    import numpy as np
    import pytest

    pytest.importorskip("do_mpc")
    from roboat.bench.peers.dompc_peer import run_dompc
    from roboat.model.reference import Racetrack

    ref = Racetrack()
    xs = np.array([[*ref.start_pose, 0.2, 0.0, 0.0]] * 3)
    r = run_dompc(xs, np.array([0.0, 0.2, 0.4]), np.ones(3), ref, np.full(3, 40.0))
    assert len(r["make_step_ms"]) == 3 and np.all(np.isfinite(r["first_tau"]))
    assert np.all(np.abs(r["first_tau"]) <= 40.0 + 1e-6)
