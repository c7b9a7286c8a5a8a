"""The native kernel (generated C + rti_kernel.c) equals the CasADi-VM fallback."""

import numpy as np
import pytest

from roboat import Platform, Racetrack
from roboat.control.lbnmpc import LBNMPC
from roboat.control.mhe import NMHE
from roboat.control.nmpc import NMPC

pytestmark = pytest.mark.requires_cc
from roboat.sim import Plant, Sensors, run_closed_loop

CASES = {
    "nmpc": lambda c: NMPC(compiled=c),
    "nmpc_soft_du": lambda c: NMPC(compiled=c, area=(-1, 7, -4, 1), speed_limits=(1, 1, 1)),
    "nmpc_paper_zero": lambda c: NMPC(compiled=c, weights="paper", input_reference="zero"),
    "mhe": lambda c: NMHE(compiled=c),
    "mhe_noise": lambda c: NMHE(compiled=c, process_noise=(0.005, 0, 0, 0.02, 0.02, 0.02)),
    "mhe_mass_damping": lambda c: NMHE(compiled=c, learn="mass_damping"),
}


@pytest.mark.parametrize("name", list(CASES))
def test_prepared_qp_equals_the_vm(name):
    a, b = CASES[name](True).solver, CASES[name](False).solver
    assert a.backend == "compiled" and b.backend == "casadi-vm"
    for s in (a, b):
        rng = np.random.default_rng(1)
        s.x = rng.normal(size=s.x.shape)
        s.x[:, 6:] = 1.5
        s.u = rng.normal(size=s.u.shape)
        s.p = np.abs(rng.normal(size=s.p.shape))
        s.p0 = np.abs(rng.normal(size=s.p0.shape))
        s.u_prev = rng.normal(size=s.u_prev.shape)
        s.prepare()
    for key in ("H", "g", "JNT", "rN", "g_all", "Gd3"):
        scale = max(1.0, np.abs(b.qp_data[key]).max())
        np.testing.assert_allclose(a.qp_data[key], b.qp_data[key], atol=1e-10 * scale, err_msg=key)


def test_closed_loop_is_identical_with_and_without_the_compiler():
    ref = Racetrack()
    pf = Platform.from_shape("L3")
    runs = []
    for compiled in (True, False):
        plant = Plant(pf, x0=np.array([*ref.start_pose, 0, 0, 0]))
        ctrl = LBNMPC(pf, ref, compiled=compiled)
        runs.append(run_closed_loop(plant, Sensors(seed=3), ctrl, ref, 12.0))
    np.testing.assert_allclose(runs[0].forces, runs[1].forces, rtol=0, atol=1e-11)
    np.testing.assert_allclose(runs[0].x_hat, runs[1].x_hat, rtol=0, atol=1e-11)


def test_soft_state_bounds_behave_the_same_on_both_backends():
    ref = Racetrack()
    pf = Platform.from_shape("single")
    runs = []
    for compiled in (True, False):
        plant = Plant(pf, x0=np.array([*ref.start_pose, 0, 0, 0]))
        ctrl = LBNMPC(pf, ref, compiled=compiled, area=(-2.0, 9.0, -5.0, 1.5),
                      speed_limits=(0.5, 0.3, 0.5))
        runs.append((run_closed_loop(plant, Sensors(seed=3), ctrl, ref, 30.0), ctrl))
    (a, ca_), (b, cb) = runs
    assert ca_.solver_failures == 0 and cb.solver_failures == 0
    np.testing.assert_allclose(a.forces, b.forces, rtol=0, atol=1e-9)  # DAQP on both: its tolerances
    assert np.abs(a.tau).max() <= 40.0 + 1e-9
