"""The native boundary: nothing wrong crosses it silently.

Shapes are checked before a pointer goes to C, struct layouts are checked at load, every
load failure is KernelUnavailable, the cache is used before a compiler is needed (and only
for the CPU a library was built for), and whoever holds native addresses keeps their
owners alive.
"""

from __future__ import annotations

import gc
import json

import numpy as np
import pytest

from roboat import Platform, Racetrack
from roboat.control.lbnmpc import LBNMPC
from roboat.control.mhe import NMHE
from roboat.control.native_sample import NativeSample
from roboat.control.nmpc import NMPC
from roboat.ocp import build
from roboat.ocp.cstruct import CStruct
from roboat.ocp.kernel import OCP_CONTEXT

pytestmark = pytest.mark.requires_cc


@pytest.mark.parametrize("compiled", [True, False])
def test_wrong_sizes_are_refused_by_both_backends(compiled: bool) -> None:
    s = NMPC(compiled=compiled).solver
    assert s.backend == ("compiled" if compiled else "casadi-vm")
    x, u, p = np.zeros(s.ocp.nx), np.zeros(3), np.zeros(s.ocp.n_p)
    p[16:] = 1.0  # alpha (stage data of the NMPC)
    assert np.all(np.isfinite(s.dynamics(x, u, p)))
    for bad in ((x[:-1], u, p), (x, u[:2], p), (x, u, p[:-2])):
        with pytest.raises((ValueError, RuntimeError)):
            s.dynamics(*bad)
    with pytest.raises((ValueError, RuntimeError)):
        s.terminal_residual(x[:3], p)


def test_a_layout_that_differs_is_named() -> None:
    k = NMHE().solver.kernel
    assert OCP_CONTEXT.check(k.lib) is None
    wrong = CStruct("rb_ocp", list(OCP_CONTEXT.fields[:-1]) + [("t_feedback", "long long"), ("x", "double")])
    msg = wrong.check(k.lib)
    assert msg is not None and "rb_ocp" in msg


def test_a_broken_library_is_kernel_unavailable(tmp_path) -> None:
    bad = tmp_path / "roboat_bad.so"
    bad.write_bytes(b"not a shared object")
    with pytest.raises(build.KernelUnavailable, match="cannot load"):
        build.load_library(bad)


def test_a_filled_cache_works_without_a_compiler(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert NMHE().solver.backend == "compiled"  # built into the empty cache
    libs = list((tmp_path / "roboat").glob("roboat_mhe_*.so"))
    assert libs and all(json.loads(p.with_name(p.name + ".json").read_text())["hosts"] == [build.host_signature()]
                        for p in libs)
    monkeypatch.setattr(build, "compiler", lambda: None)
    assert NMHE().solver.backend == "compiled"  # the cache, no compiler
    # a library recorded for another CPU is not loaded without a compiler: the VM
    for p in libs:
        side = p.with_name(p.name + ".json")
        meta = json.loads(side.read_text())
        meta["hosts"] = ["another-cpu"]
        side.write_text(json.dumps(meta))
    assert NMHE().solver.backend == "casadi-vm"


def test_the_cache_key_is_the_resolved_target() -> None:
    cc = build.compiler()
    target = build.native_target(cc)
    assert target.startswith(f"{__import__('sys').platform}|")
    assert "-march=native" not in target  # resolved, not the request


def test_the_native_sample_keeps_what_it_points_to_alive() -> None:
    ref, pf = Racetrack(), Platform.from_shape("L3")
    ctrl = LBNMPC(pf, ref)
    fast = ctrl._fast  # noqa: SLF001 - the object under test
    y = np.array([*ref.start_pose, 0.0, 0.0, 0.0, 0.0])
    ctrl.step(0.0, y)
    del ctrl
    gc.collect()
    fast.xref_last[:] = ref.state(3.4)
    assert fast.step(y) in range(5)  # no crash: the kernels and arrays are still there
    assert np.all(np.isfinite(fast.forces))


def test_bad_arrays_do_not_reach_the_native_sample() -> None:
    ref, pf = Racetrack(), Platform.from_shape("single")
    ctrl = LBNMPC(pf, ref)
    m = ctrl.mhe
    kw = dict(settings=m.settings_array, w_meas=m.w_meas, gate_counters=m.counters,
              filter_state=m.filter_state, walk=m.walk_array, walk_settings=m.walk_settings,
              arrival=True, newest_W=m.newest_W, still_settings=m.still_settings,
              carry=m.carry_function(), q_run=ctrl.mpc.q_run, p_model=ctrl.mpc.p_model, tau_sent=np.zeros(3),
              counters=np.zeros(5, np.int64), allocator=ctrl.allocator)
    NativeSample(ctrl.mhe.solver.kernel, ctrl.mpc.solver.kernel, **kw)
    ro = np.zeros(3)
    ro.flags.writeable = False
    for name, bad in (("counters", np.zeros(5)), ("tau_sent", np.zeros(4)), ("w_meas", np.zeros(4, np.float32)),
                      ("tau_sent", ro)):
        with pytest.raises(build.KernelUnavailable, match=name):
            NativeSample(ctrl.mhe.solver.kernel, ctrl.mpc.solver.kernel, **{**kw, name: bad})


def test_a_damaged_cached_library_is_rebuilt_not_loaded(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    NMHE()
    so = next((tmp_path / "roboat").glob("roboat_mhe_*.so"))
    bad = so.with_suffix(".bad")
    bad.write_bytes(so.read_bytes()[:1000])  # truncated: dlopen would crash the process
    bad.replace(so)  # a new file (the loaded one stays mapped, as in another process)
    assert NMHE().solver.backend == "compiled"
    assert so.stat().st_size > 1000  # built again


def test_clearing_the_cache_removes_libraries_with_their_records(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    NMHE()
    d = tmp_path / "roboat"
    (d / "tmpbuilding").mkdir()  # a build in progress elsewhere: left alone
    n, freed = build.clear_cache()
    assert n >= 2 and freed > 0
    assert not list(d.glob("roboat_*.so")) and not list(d.glob("roboat_*.json"))
    assert (d / "tmpbuilding").exists()
