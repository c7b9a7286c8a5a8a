"""Tests for roboat.sim: Plant, Sensors, Waves and the closed-loop runner."""

from __future__ import annotations

import math

import numpy as np
import pytest

from roboat.model.platform import Platform
from roboat.model.reference import Racetrack
from roboat.control import Command
from roboat.sim import Plant, Sensors, Waves, run_closed_loop
from roboat.sim.sensors import wrap_angle

M11, ZU = 21.67, 23.52


# --------------------------------------------------------------------------- plant limits
def test_plant_clips_to_35N() -> None:
    plant = Plant(Platform.from_shape("single"))
    np.testing.assert_array_equal(plant.limit([100.0, -100.0, 10.0, -35.0]), [35, -35, 10, -35])


def test_plant_nonfinite_commands_give_zero() -> None:
    plant = Plant(Platform.from_shape("single"))
    np.testing.assert_array_equal(plant.limit([np.nan, 5.0, np.nan, -3.0]), [0, 5, 0, -3])
    # a NaN command must not contaminate the state
    plant.advance([np.nan] * 4, 0.2)
    np.testing.assert_array_equal(plant.x, np.zeros(6))


def test_plant_wrong_command_length_rejected() -> None:
    plant = Plant(Platform.from_shape("L3"))
    with pytest.raises(ValueError, match="12"):
        plant.limit(np.zeros(4))


def test_failed_thruster_gives_zero() -> None:
    plant = Plant(Platform.from_shape("side_by_side"))
    plant.fail_thruster(5)
    out = plant.limit(np.full(8, 10.0))
    expect = np.full(8, 10.0)
    expect[5] = 0.0
    np.testing.assert_array_equal(out, expect)
    # the applied force reported by advance honours the failure
    np.testing.assert_allclose(plant.advance(np.full(8, 10.0), 0.1), expect)
    with pytest.raises(ValueError):
        plant.fail_thruster(8)


def test_reverse_efficiency_scales_negative_commands() -> None:
    plant = Plant(Platform.from_shape("single"), reverse_efficiency=0.5)
    np.testing.assert_allclose(plant.limit([-20.0, 20.0, -100.0, 0.0]), [-10.0, 20.0, -17.5, 0.0])
    with pytest.raises(ValueError):
        Plant(Platform.from_shape("single"), reverse_efficiency=0.0)
    with pytest.raises(ValueError):
        Plant(Platform.from_shape("single"), reverse_efficiency=1.5)


@pytest.mark.parametrize("dt", [0.021, 0.05, 0.2, 0.0, -0.01])
def test_plant_dt_out_of_range_rejected(dt: float) -> None:
    with pytest.raises(ValueError, match="dt"):
        Plant(Platform.from_shape("single"), dt=dt)


def test_plant_accepts_fine_steps() -> None:
    for dt in (0.001, 0.01, 0.02):
        assert Plant(Platform.from_shape("single"), dt=dt).dt == dt


def test_thruster_lag_first_order() -> None:
    tau_lag = 0.5
    plant = Plant(Platform.from_shape("single"), thruster_lag=tau_lag, dt=0.01)
    cmd = np.array([10.0, 10.0, 0.0, 0.0])
    plant.advance(cmd, tau_lag)
    # after one time constant a first-order lag reaches 1 - e^-1 = 63.2 % of the step
    np.testing.assert_allclose(plant.f_actual, cmd * (1 - math.exp(-1)), rtol=1e-9)
    plant.advance(cmd, 4 * tau_lag)
    np.testing.assert_allclose(plant.f_actual, cmd * (1 - math.exp(-5)), rtol=1e-9)


def test_thruster_lag_mean_force_and_delayed_motion() -> None:
    tau_lag = 0.5
    lagged = Plant(Platform.from_shape("single"), thruster_lag=tau_lag, dt=0.005)
    instant = Plant(Platform.from_shape("single"), dt=0.005)
    cmd = np.array([10.0, 10.0, 0.0, 0.0])
    mean = lagged.advance(cmd, tau_lag)
    instant.advance(cmd, tau_lag)
    # exact mean over [0, T] of 10 (1 - e^-t/T) with T = tau: 10 e^-1 = 3.679
    np.testing.assert_allclose(mean[:2], 10 * math.exp(-1), rtol=0.03)
    assert 0 < lagged.x[3] < instant.x[3]
    # instant thrust from rest: u(T) = u_ss (1 - e^-T zeta/m), u_ss = 20 / zeta_u
    u_expect = 20 / ZU * (1 - math.exp(-tau_lag * ZU / M11))
    assert instant.x[3] == pytest.approx(u_expect, rel=1e-8)


def test_plant_at_rest_stays_at_rest() -> None:
    for shape in ("single", "L3"):
        plat = Platform.from_shape(shape)
        x0 = np.array([1.0, -2.0, 0.4, 0, 0, 0])
        plant = Plant(plat, x0=x0)
        f = plant.advance(np.zeros(plat.n_thrusters), 5.0)
        np.testing.assert_array_equal(plant.x, x0)
        np.testing.assert_array_equal(f, 0.0)
        assert plant.t == pytest.approx(5.0)


def test_plant_straight_line_speed() -> None:
    # 2 x 10 N forward on one hull: u -> 20 / zeta_u, travelling along the heading
    plant = Plant(Platform.from_shape("single"), x0=[0, 0, np.pi / 2, 0, 0, 0], dt=0.02)
    plant.advance([10.0, 10.0, 0, 0], 30.0)
    assert plant.x[3] == pytest.approx(20 / ZU, rel=1e-9)
    assert abs(plant.x[0]) < 1e-9 and plant.x[1] > 0
    assert abs(plant.x[4]) < 1e-12 and abs(plant.x[5]) < 1e-12


# --------------------------------------------------------------------------- sensors
def test_sensor_noise_statistics() -> None:
    s = Sensors(seed=0)
    x = np.array([1.0, 2.0, 0.3, 0.2, -0.1, 0.05])
    Y = np.array([s.measure(x) for _ in range(20000)])
    err = Y - np.array([1.0, 2.0, 0.3, 0.05])
    for i, sd in enumerate((0.05, 0.05, 0.07, 0.01)):
        assert err[:, i].std() == pytest.approx(sd, rel=0.05)
        assert abs(err[:, i].mean()) < 4 * sd / math.sqrt(20000)
    # independent channels
    C = np.corrcoef(err.T)
    assert np.all(np.abs(C - np.eye(4)) < 0.05)


def test_sensor_heading_wrapped() -> None:
    s = Sensors(seed=1)
    for psi in (np.pi - 0.01, -np.pi + 0.01, 7.0, -20.0, 3 * np.pi):
        Y = np.array([s.measure(np.array([0, 0, psi, 0, 0, 0]))[2] for _ in range(500)])
        assert np.all(Y > -np.pi) and np.all(Y <= np.pi)
        # the wrapped value is the true heading plus small noise, modulo 2 pi
        d = np.angle(np.exp(1j * (Y - psi)))
        assert np.abs(d).max() < 0.5
    assert float(wrap_angle(np.pi)) == pytest.approx(np.pi)
    assert float(wrap_angle(-np.pi)) == pytest.approx(np.pi)
    assert float(wrap_angle(3 * np.pi / 2)) == pytest.approx(-np.pi / 2)


def test_sensor_reproducible_from_seed() -> None:
    x = np.array([0.0, 0.0, 0.0, 0, 0, 0])
    a, b, c = Sensors(seed=7), Sensors(seed=7), Sensors(seed=8)
    ya = np.array([a.measure(x) for _ in range(10)])
    yb = np.array([b.measure(x) for _ in range(10)])
    yc = np.array([c.measure(x) for _ in range(10)])
    np.testing.assert_array_equal(ya, yb)
    assert not np.allclose(ya, yc)


def test_sensor_zero_noise_exact_and_negative_rejected() -> None:
    s = Sensors(0, 0, 0)
    np.testing.assert_array_equal(s.measure(np.array([1, 2, 0.5, 9, 9, 0.3])), [1, 2, 0.5, 0.3])
    with pytest.raises(ValueError):
        Sensors(position_std=-0.1)


# --------------------------------------------------------------------------- waves
def test_waves_reproducible_and_scales_with_hulls() -> None:
    w1, w2 = Waves(amplitude=2.0, seed=3), Waves(amplitude=2.0, seed=3)
    t = np.linspace(0, 30, 301)
    f1 = np.array([w1.force(ti, 0.4, 3) for ti in t])
    f2 = np.array([w2.force(ti, 0.4, 3) for ti in t])
    np.testing.assert_array_equal(f1, f2)
    f_one = np.array([w1.force(ti, 0.4, 1) for ti in t])
    np.testing.assert_allclose(f1, 3 * f_one, rtol=1e-12, atol=1e-15)
    f3 = np.array([Waves(amplitude=2.0, seed=4).force(ti, 0.4, 3) for ti in t])
    assert not np.allclose(f1, f3)
    assert np.abs(f1).max() > 0


def test_waves_direction_and_body_rotation() -> None:
    # waves travelling north push a north-facing boat forward and an east-facing one to port
    w = Waves(amplitude=1.0, direction=np.pi / 2, seed=0)
    for t in np.linspace(0, 10, 41):
        f_n = w.force(t, np.pi / 2)
        f_e = w.force(t, 0.0)
        assert abs(f_n[1]) < 1e-12 and abs(f_e[0]) < 1e-12
        assert f_n[0] == pytest.approx(f_e[1], abs=1e-12)


def test_waves_zero_amplitude_gives_zero() -> None:
    w = Waves(amplitude=0.0)
    np.testing.assert_array_equal(w.force(3.0, 0.1, 4), 0.0)
    with pytest.raises(ValueError):
        Waves(amplitude=-1.0)
    with pytest.raises(ValueError):
        Waves(period=0.0)


def test_waves_bounded_by_documented_peak() -> None:
    amp, n, arm = 1.5, 2, 0.1
    w = Waves(amplitude=amp, yaw_arm=arm, seed=0)
    t = np.arange(0.0, 2000.0, 0.05)
    F = np.array([w.force(ti, 0.3, n) for ti in t])
    assert np.hypot(F[:, 0], F[:, 1]).max() <= n * amp + 1e-9
    assert np.abs(F[:, 2]).max() <= n * amp * arm + 1e-9


def test_waves_in_plant_move_the_boat() -> None:
    plat = Platform.from_shape("single")
    calm = Plant(plat)
    wavy = Plant(plat, waves=Waves(amplitude=3.0, seed=1))
    calm.advance(np.zeros(4), 3.0)
    wavy.advance(np.zeros(4), 3.0)
    assert np.all(calm.x == 0)
    assert np.linalg.norm(wavy.x[3:]) > 1e-3


# --------------------------------------------------------------------------- runner
class ZeroController:
    def __init__(self, n: int):
        self.n = n
        self.calls: list[tuple[float, np.ndarray]] = []

    def step(self, t, y):
        self.calls.append((t, np.array(y)))
        return np.zeros(self.n)


class ConstantController:
    def __init__(self, f: np.ndarray):
        self.f = np.asarray(f, float)
        self.ys: list[np.ndarray] = []

    def step(self, t, y):
        self.ys.append(np.array(y))
        return Command(forces=self.f.copy(), tau=np.array([1.0, 2.0, 3.0]), alpha=2.0)


class FailingController(ZeroController):
    def step(self, t, y):
        if t >= 1.0 - 1e-9:
            raise RuntimeError("solver exploded at t=1")
        return super().step(t, y)


@pytest.mark.parametrize("shape, duration, dt", [("single", 3.0, 0.2), ("L3", 1.1, 0.2),
                                                 ("side_by_side", 2.0, 0.25)])
def test_run_closed_loop_shapes(shape: str, duration: float, dt: float) -> None:
    plat = Platform.from_shape(shape)
    ref = Racetrack()
    ctrl = ZeroController(plat.n_thrusters)
    res = run_closed_loop(Plant(plat), Sensors(seed=0), ctrl, ref, duration, dt=dt)
    K = math.floor(duration / dt + 1e-9) + 1
    n_f = plat.n_thrusters
    assert res.n_samples == K and len(ctrl.calls) == K
    assert res.t.shape == (K,)
    np.testing.assert_allclose(res.t, dt * np.arange(K), atol=1e-12)
    for name, shp in [("x", (K, 6)), ("x_ref", (K, 6)), ("y", (K, 4)), ("x_hat", (K, 6)),
                      ("tau", (K, 3)), ("tau_applied", (K, 3)), ("forces", (K, n_f)),
                      ("forces_applied", (K, n_f)), ("saturated", (K,)), ("cross_track", (K,))]:
        assert getattr(res, name).shape == shp, name
    assert res.completed and res.meta["completed"] is True
    assert res.meta["n_hulls"] == plat.n_hulls
    assert "error" not in res.meta
    np.testing.assert_array_equal(res.x, 0.0)  # no thrust, starting at rest
    np.testing.assert_allclose(res.x_ref, ref.states(res.t), atol=1e-12)
    np.testing.assert_allclose(res.cross_track, ref.cross_track(res.x[:, 0], res.x[:, 1]))
    assert res.timing["step"].shape == (K,)


def test_controller_gets_7_entries_with_previous_tau() -> None:
    plat = Platform.from_shape("single")
    f = np.array([10.0, 6.0, 4.0, -2.0])
    ctrl = ConstantController(f)
    res = run_closed_loop(Plant(plat), Sensors(seed=0), ctrl, Racetrack(), 1.0, dt=0.2)
    assert all(y.shape == (7,) for y in ctrl.ys)
    # first sample: nothing applied yet
    np.testing.assert_array_equal(ctrl.ys[0][4:], 0.0)
    # later: B f of the previous sample = [16, 2, -0.225*10 + 0.225*6 + 0.45*4 - 0.45*(-2)]
    tau_prev = np.array([16.0, 2.0, -2.25 + 1.35 + 1.8 + 0.9])
    for y in ctrl.ys[1:]:
        np.testing.assert_allclose(y[4:], tau_prev, atol=1e-12)
    # measurement part: pose + yaw rate of the true state, noisy
    for k, y in enumerate(ctrl.ys):
        assert np.all(np.abs(y[:2] - res.x[k, :2]) < 0.3)
        np.testing.assert_array_equal(y[:4], res.y[k])
    np.testing.assert_allclose(res.tau_applied, np.tile(tau_prev, (res.n_samples, 1)), atol=1e-12)
    np.testing.assert_allclose(res.tau, np.tile([1.0, 2.0, 3.0], (res.n_samples, 1)))
    np.testing.assert_allclose(res.alpha, 2.0)
    np.testing.assert_allclose(res.forces, np.tile(f, (res.n_samples, 1)))


def test_runner_logs_commands_and_applied_forces_separately() -> None:
    plat = Platform.from_shape("single")
    ctrl = ConstantController(np.array([50.0, np.nan, -10.0, 0.0]))
    res = run_closed_loop(Plant(plat), Sensors(seed=0), ctrl, Racetrack(), 0.4, dt=0.2)
    assert res.completed
    assert np.isnan(res.forces[:, 1]).all() and res.forces[0, 0] == 50.0
    np.testing.assert_allclose(res.forces_applied, np.tile([35.0, 0.0, -10.0, 0.0], (3, 1)))


def test_controller_exception_keeps_data() -> None:
    plat = Platform.from_shape("single")
    ctrl = FailingController(plat.n_thrusters)
    res = run_closed_loop(Plant(plat), Sensors(seed=0), ctrl, Racetrack(), 5.0, dt=0.2)
    assert res.completed is False and res.meta["completed"] is False
    assert res.n_samples == 5  # t = 0, 0.2, ..., 0.8
    np.testing.assert_allclose(res.t, [0.0, 0.2, 0.4, 0.6, 0.8], atol=1e-12)
    assert np.isfinite(res.x).all() and res.x.shape == (5, 6)
    assert "solver exploded at t=1" in res.meta["error"]
    assert "RuntimeError" in res.meta["error"]
    assert res.metrics()["completed"] is False
    assert "solver exploded" in res.metrics()["error"]


def test_runner_reproducible_from_seed() -> None:
    plat = Platform.from_shape("single")
    ref = Racetrack()
    runs = [run_closed_loop(Plant(plat, x0=[0, 0, 0, 0.1, 0, 0]), Sensors(seed=s),
                            ZeroController(4), ref, 1.0) for s in (5, 5, 6)]
    np.testing.assert_array_equal(runs[0].y, runs[1].y)
    np.testing.assert_array_equal(runs[0].x, runs[1].x)
    assert not np.allclose(runs[0].y, runs[2].y)


def test_set_platform_default_resets_failures_and_changes_B() -> None:
    plant = Plant(Platform.from_shape("side_by_side"))
    plant.fail_thruster(1)
    plant.set_platform(Platform.from_shape("L3"))
    assert plant.limit(np.full(12, 10.0)).tolist() == [10.0] * 12
    plant.advance(np.zeros(12), 0.1)  # right size accepted after the switch
