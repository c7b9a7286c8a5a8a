"""Closed-loop LB-NMPC on the truth plant with paper noise (fixed seeds, real metrics)."""

import json

import numpy as np
import pytest

from roboat import Platform, Racetrack, Waypoints
from roboat.study.experiments import run_one, run_paper
from roboat.control.lbnmpc import LBNMPC
from roboat.sim import Plant, Sensors, run_closed_loop

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def l3_runs():
    return {c: run_one("L3", c, seed=3) for c in ("lbnmpc", "lbnmpc_frozen", "lbnmpc_legacy", "oracle")}


def test_l3_learning_tracks_within_2cm_and_learns_the_truth_plant(l3_runs):
    """The default learns the L3's exact model (gains and yaw damping ratio) within a lap."""
    from roboat.control.lbnmpc import oracle_parameters

    m = l3_runs["lbnmpc"].metrics()
    assert m["completed"]
    assert m["mean_error_m"] < 0.022  # measured 0.0189 (seed 3)
    truth = oracle_parameters(Platform.from_shape("L3"))
    assert abs(m["g_trans_mean_last"] / truth[0] - 1) < 0.01
    assert abs(m["g_yaw_mean_last"] / truth[1] - 1) < 0.05
    assert abs(m["yaw_damping_ratio_mean_last"] / truth[2] - 1) < 0.1
    assert abs(m["current_E_mean_last"]) < 0.01 and abs(m["current_N_mean_last"]) < 0.01
    assert m["nonfinite_commands"] == 0 and m["max_abs_force_N"] <= 35.0
    assert m["mean_estimation_error_m"] < 0.3 * m["mean_measurement_error_m"]


def test_paper_preset_learns_alpha_between_surge_and_yaw(l3_runs):
    m = l3_runs["lbnmpc_legacy"].metrics()
    assert m["completed"] and m["mean_error_m"] < 0.05
    assert 2.0 < m["alpha_mean_last"] < 4.0  # three hulls: between surge (3) and yaw values
    assert 0.25 <= m["alpha_min"] and m["alpha_max"] <= 10.0


def test_learning_beats_frozen_alpha_on_l3(l3_runs):
    e_learn = l3_runs["lbnmpc"].metrics()["mean_error_m"]
    e_frozen = l3_runs["lbnmpc_frozen"].metrics()["mean_error_m"]
    assert e_frozen > 3 * e_learn


def test_paper_literal_cost_lags_behind():
    """tau_ref = 0 with the paper's weights follows a moving reference far behind."""
    res = run_one("single", "lbnmpc_paper", seed=0, duration=40.0)
    good = run_one("single", "lbnmpc", seed=0, duration=40.0)
    assert res.metrics()["final_error_m"] > 10 * good.metrics()["final_error_m"]


def test_any_platform_path_and_current():
    """A custom 4-hull shape on a waypoint path in a current: stays on the path."""
    platform = Platform.from_cells([(0, 0), (1, 0), (1, 1), (2, 1)])
    ref = Waypoints([[0, 0], [4, 0], [4, 3], [0, 3]], corner_radius=1.0)
    plant = Plant(platform, x0=np.array([*ref.start_pose, 0, 0, 0]), current=(0.03, -0.02))
    res = run_closed_loop(plant, Sensors(seed=5), LBNMPC(platform, ref), ref, ref.end_time)
    m = res.metrics()
    assert m["completed"] and m["nonfinite_commands"] == 0
    assert m["mean_cross_track_m"] < 0.1
    assert np.abs(res.forces).max() <= 35.0 + 1e-9


def test_feedback_prepare_split_equals_step():
    platform = Platform.from_shape("side_by_side")
    ref = Racetrack()
    a, b = LBNMPC(platform, ref), LBNMPC(platform, ref)
    rng = np.random.default_rng(0)
    for k in range(10):
        y = np.array([0.02 * k, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0]) + rng.normal(0, 0.01, 7)
        ca_ = a.step(0.2 * k, y)
        cb = b.feedback(0.2 * k, y)
        b.prepare()
        np.testing.assert_allclose(ca_.forces, cb.forces)
    for key in ("mhe", "nmpc", "allocation", "total", "feedback", "prepare"):
        assert key in cb.timing and cb.timing[key] >= 0


def test_run_paper_writes_everything_and_reports_failures(tmp_path, monkeypatch):
    out = tmp_path / "paper"
    m = run_paper(reps=1, out=out, progress=False, controllers=("lbnmpc", "baseline"),
                  configs=("single", "L3"), workers=1, duration=6.0)
    data = json.loads((out / "metrics.json").read_text())
    assert set(data["configs"]) == {"single", "L3"}
    cell = data["configs"]["L3"]["lbnmpc"]
    assert len(cell["mean_errors_m"]) == 1 and cell["completed"]
    assert "learned_mean_last30s" in cell and "total_ms_median" in cell
    assert set(cell["learned_mean_last30s"]) == {"g_trans", "g_yaw", "yaw_damping_ratio",
                                                 "current_E", "current_N"}
    assert (out / "summary.md").read_text().count("|") > 20
    assert (out / "figures" / "fig7_boxplot.png").stat().st_size > 0
    with pytest.raises(ValueError, match="controller must be one of"):
        run_paper(reps=1, out=out, controllers=("nope",), progress=False)


def test_run_paper_reports_a_failing_configuration_and_writes_the_others(tmp_path, monkeypatch):
    import roboat.study.experiments as E

    real = E.run_one

    def flaky(config, controller, seed, duration=None):
        if config == "L3":
            raise RuntimeError("simulated crash in L3")
        return real(config, controller, seed, duration)

    monkeypatch.setattr(E, "run_one", flaky)
    m = E.run_paper(reps=1, out=tmp_path / "p", progress=False, controllers=("lbnmpc",),
                    configs=("single", "L3"), workers=1, duration=4.0)
    assert [f["config"] for f in m["failures"]] == ["L3"]
    assert "simulated crash" in m["failures"][0]["error"]
    assert m["configs"]["single"]["lbnmpc"]["completed"]
    assert (tmp_path / "p" / "runs" / "single_lbnmpc_seed0" / "timeseries.csv").is_file()
    assert "simulated crash in L3" in (tmp_path / "p" / "summary.md").read_text()


def test_large_platforms_get_bounds_that_fit_them():
    """16 hulls need more than 40 N to hold 0.2 m/s and an alpha beyond the paper's 10."""
    from roboat.control.lbnmpc import _auto_tau_max

    np.testing.assert_allclose(_auto_tau_max(Platform.from_shape("single")), 40.0)
    cells = [(i, j) for i in range(4) for j in range(4)]
    pf = Platform.from_cells(cells)
    ref = Racetrack(radius=3.0)
    assert LBNMPC(pf, ref, learn="alpha").mhe.pset.upper[0] == 32.0  # alpha: n hulls x 2
    ctrl = LBNMPC(pf, ref)  # the default's gains reach 1/16 from 1 (bounds 0.01 .. 4)
    assert ctrl.mhe.pset.lower[0] < 1.0 / 16
    assert np.all(ctrl.mpc.tau_max > 40.0)
    plant = Plant(pf, x0=np.array([*ref.start_pose, 0, 0, 0]))
    res = run_closed_loop(plant, Sensors(seed=0), ctrl, ref, 90.0)
    m = res.metrics()
    assert m["completed"] and m["nonfinite_commands"] == 0
    assert res.error[res.t > 60].mean() < 0.03
    assert abs(m["g_trans_mean_last"] * 16 - 1.0) < 0.01  # 1/16: sixteen hulls


@pytest.mark.parametrize("kw, field", [
    (dict(native_sample="no"), "native_sample"), (dict(compiled="no"), "compiled"),
    (dict(freeze_alpha=1), "freeze_alpha"), (dict(tau_max=[1.0, 2.0]), "tau_max"),
    (dict(integrator_steps=0), "integrator_steps"), (dict(alpha_arrival_var=-1.0), "alpha_arrival_var"),
    (dict(current_arrival_var=-1.0), "current_arrival_var"), (dict(alpha0=20.0), "alpha0"),
])
def test_bad_options_name_the_field(kw, field):
    with pytest.raises(ValueError, match=field):
        LBNMPC(Platform.from_shape("single"), Racetrack(), **kw)


def test_non_numeric_measurement_is_a_clear_error():
    ctrl = LBNMPC(Platform.from_shape("single"), Racetrack())
    with pytest.raises(ValueError, match="measurement y must be numbers"):
        ctrl.step(0.0, "abc")


def test_timing_keys_are_the_documented_ones_and_measurement_forms_are_checked():
    import numpy as np
    import pytest

    from roboat import LBNMPC, Platform, Racetrack
    from roboat.control.command import TIMING_KEYS

    ref = Racetrack()
    ctrl = LBNMPC(Platform.from_shape("single"), ref)
    y7 = np.array([*ref.start_pose, 0.0, 0.0, 0.0, 0.0])
    for k, y in enumerate((y7, y7[:4], list(y7[:4]))):  # the 7- and the 4-entry forms
        cmd = ctrl.step(0.2 * k, y)
        assert set(cmd.timing) == set(TIMING_KEYS)
        assert all(v >= 0 for v in cmd.timing.values())
    cmd = ctrl.feedback(0.6, y7)
    assert set(cmd.timing) == set(TIMING_KEYS)
    for bad in (y7[:5], np.zeros((2, 4)), ["a", 1, 2, 3]):
        with pytest.raises(ValueError, match=r"\[E, N, psi, r\]"):
            ctrl.feedback(0.8, bad)


def test_a_failed_thruster_stays_failed_across_a_reconfiguration_and_bounds_are_public():
    import numpy as np

    from roboat import LBNMPC, Platform, Racetrack

    pf = Platform.from_shape("side_by_side")
    ctrl = LBNMPC(pf, Racetrack())
    ctrl.fail_thruster(pf.thruster_names.index("h1_f3"))
    bigger = pf.with_hull((1, 0))
    ctrl.set_platform(bigger)
    working = ctrl.allocator.f_max > ctrl.allocator.f_min
    assert [n for n, ok in zip(bigger.thruster_names, working) if not ok] == ["h1_f3"]
    ctrl.set_platform(bigger.without_hull_id(1))  # the hull with the failed thruster left
    assert np.all(ctrl.allocator.f_max > ctrl.allocator.f_min)
    assert ctrl.tau_max.shape == (3,) and np.all(ctrl.tau_max > 0)
    assert set(ctrl.param_bounds) == set(ctrl.param_names)


def test_oracle_is_the_floor_and_learning_costs_little(l3_runs):
    """The oracle (the default given the truth plant's parameters) is better than the
    learned default, which is within 60 % of it (measured 1.3x over one lap, seed 3: the
    cost of learning gains and current from alpha0 = 1), and both beat the legacy default."""
    e = {c: r.metrics()["mean_error_m"] for c, r in l3_runs.items()}
    assert e["oracle"] < e["lbnmpc"] < 1.6 * e["oracle"]
    assert e["lbnmpc"] < 0.7 * e["lbnmpc_legacy"]


def test_run_paper_reports_each_learned_variant_against_the_oracle(tmp_path):
    from roboat.study.experiments import oracle_ratios

    data = run_paper(reps=2, out=tmp_path, progress=False, configs=("back_to_front",), workers=1,
                     duration=30.0, controllers=("lbnmpc", "oracle", "lbnmpc_ekf", "lbnmpc_frozen"))
    r = oracle_ratios(data)
    assert set(r) == {"lbnmpc", "lbnmpc_ekf"}  # frozen and oracle are not learned variants
    assert 1.0 < r["lbnmpc"]["back_to_front"] < 2.5  # the start from alpha0 = 1 costs most here
    assert r["lbnmpc_ekf"]["back_to_front"] > 1.0  # (the EKF diverges on some starts: seed 1)
    summary = (tmp_path / "summary.md").read_text()
    assert "divided by the oracle's" in summary and "| lbnmpc_ekf |" in summary


def test_ekf_peer_learns_the_l3_and_tracks_like_the_nmhe():
    from roboat.control.lbnmpc import oracle_parameters

    pf, ref = Platform.from_shape("L3"), Racetrack()
    runs = {}
    for est in ("nmhe", "ekf"):
        ctrl = LBNMPC(pf, ref, estimator=est, tau_max=40.0)
        from roboat.ocp.build import native_available

        assert ctrl.native == (est == "nmhe" and native_available())
        plant = Plant(pf, x0=np.array([*ref.start_pose, 0, 0, 0]))
        runs[est] = run_closed_loop(plant, Sensors(seed=2), ctrl, ref, ref.end_time).metrics()
    m = runs["ekf"]
    assert m["completed"] and m["mean_error_m"] < 0.025
    assert abs(m["g_trans_mean_last"] / oracle_parameters(pf)[0] - 1) < 0.02
    assert m["mean_error_m"] < 1.25 * runs["nmhe"]["mean_error_m"]


@pytest.mark.requires_cc  # the spin is reproduced on the native arithmetic (chaotic at rounding)
def test_saturated_spin_is_left_by_a_cold_restart():
    """L3 without the current estimate, seed 5: an early gain estimate 20x too small spins
    the platform with every thrust axis saturated; the watchdog restarts the NMPC and the
    run recovers (without it: 4.1 m mean error). Native sample and Python agree."""
    pf, ref = Platform.from_shape("L3"), Racetrack()
    out = []
    for native in (True, False):
        ctrl = LBNMPC(pf, ref, estimate_current=False, tau_max=40.0, native_sample=native)
        plant = Plant(pf, x0=np.array([*ref.start_pose, 0, 0, 0]))
        res = run_closed_loop(plant, Sensors(seed=5), ctrl, ref, ref.end_time)
        out.append((res.metrics()["mean_error_m"], ctrl.mpc_restarts))
    assert out[0][1] == 1 and out[0][0] < 0.03
    assert out[0][0] == pytest.approx(out[1][0], abs=1e-9) and out[0][1] == out[1][1]


@pytest.mark.parametrize("estimator", ["nmhe", "ekf"])
def test_a_restart_with_a_known_velocity_starts_moving(estimator):
    """initialize(nu=) starts both estimators at that body velocity, where the measurement
    puts the platform (the EKF's idle predictions build only its covariance)."""
    ctrl = LBNMPC(Platform.from_shape("L3"), Racetrack(), estimator=estimator)
    y = np.array([1.0, -2.0, 0.3, 0.02])
    nu = [0.2, 0.01, 0.02]
    ctrl.mhe.initialize(y, None, nu)
    z = ctrl.mhe.z if estimator == "ekf" else ctrl.mhe.solver.x[-1]
    assert np.allclose(z[:3], y[:3]) and np.allclose(z[3:6], nu)
    ctrl.reset(velocity=nu)  # the controller's restart goes through the same door
    cmd = ctrl.step(0.1, y)
    assert np.all(np.isfinite(cmd.forces))


@pytest.mark.parametrize("estimator", ["nmhe", "ekf"])
def test_a_restart_may_say_how_well_the_parameters_are_known(estimator):
    """reset(parameter_variance=) restarts the estimator with that prior on the parameters
    (values a known layout implies, say); a wrong one names the field."""
    ctrl = LBNMPC(Platform.from_shape("L3"), Racetrack(), estimator=estimator)
    y = np.array([0.0, 0.0, 0.0, 0.0])
    ctrl.step(0.0, y)
    var = [1e-4, 2e-4, 3e-4, 4e-6, 5e-6]
    ctrl.reset(parameter_variance=var)
    ctrl.step(0.2, y)
    cov = ctrl.mhe.P if estimator == "ekf" else None
    if cov is None:  # the NMHE's prior at its start, before the data of the first window
        m = ctrl.mhe
        m.initialize(y, None, None, parameter_variance=var)
        cov = m.arrival_covariance
    assert np.allclose(np.diag(cov)[6:], var, rtol=0.5)
    with pytest.raises(ValueError, match="parameter_variance must be 5 finite numbers > 0"):
        ctrl.reset(parameter_variance=[1.0, 1.0])


def test_given_parameters_before_the_start_are_where_it_starts():
    """set_platform(p, parameters=) before the first sample: the estimator starts there;
    bad values and a bad restart velocity name the field."""
    ctrl = LBNMPC(Platform.from_shape("L3"), Racetrack())
    ctrl.set_platform(Platform.from_shape("L3"), parameters=[0.34, 0.2, 1.5, 0.0, 0.0])
    cmd = ctrl.step(0.0, np.array([0.0, 0.0, 0.0, 0.0]))
    assert np.allclose(cmd.alpha[:3], [0.34, 0.2, 1.5], atol=0.05)
    with pytest.raises(ValueError, match="parameters must be 5 finite numbers"):
        LBNMPC(Platform.from_shape("L3"), Racetrack()).set_platform(Platform.from_shape("L3"), parameters=[1.0])
    with pytest.raises(ValueError, match="velocity must be 3 finite numbers"):
        ctrl.reset(velocity=[0.1, float("nan"), 0.0])


@pytest.mark.slow
def test_the_ekf_peer_does_not_turn_the_first_samples_noise_into_its_gains():
    """With the parameter set's prior (sigma 1 on g_trans) the EKF drove g_trans to its bound
    within 0.6 s and this run reached 2.4 m; with its narrower prior it tracks (measured
    0.10 m max)."""
    from roboat.study.scenario import simulate

    r = simulate({"seed": 1, "platform": {"cells": [[0, 0], [0, 1]]},
                  "path": {"kind": "waypoints", "speed": 0.1, "corner_radius": 1.0,
                           "points": [[0, 0], [6, 0], [6, 4], [1, 5], [-2, 2], [0, 0.5]]},
                  "controller": {"estimator": "ekf"}})
    assert r.completed and float(np.max(r.error)) < 0.3
    assert float(np.min(r.alpha[:, 0])) > 0.1  # g_trans (truth 0.5) never near its bound 0.01


def test_param_bounds_with_either_estimator():
    """LBNMPC.param_bounds asks the estimator (the EKF has no solver to read them from)."""
    for est in ("nmhe", "ekf"):
        b = LBNMPC(Platform.from_shape("L3"), Racetrack(), estimator=est).param_bounds
        assert b["g_trans"] == (0.01, 4.0) and b["current_E"] == (-1.0, 1.0)
