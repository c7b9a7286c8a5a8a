"""Tests for configuration discovery (roboat.control.discovery): the yaw model it rests on,
the hypothesis bank, and the LayoutSupervisor in closed loop (identification from motion,
unannounced latch / unlatch / failed latch, a told platform left alone, wrong reports).

The closed-loop limits are the issue's targets; the values measured on these seeds are in
the comments (benchmarks/discovery.py measures them over hundreds of random cases).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from roboat.cli import main
from roboat.control.discovery import (DiscoveryOptions, LayoutSupervisor, classify,
                                      random_platform, same_layout)
from roboat.control.discovery.bank import HypothesisBank
from roboat.control.discovery.offsets import neighbours
from roboat.control.discovery.yaw import YawData, hull_wrenches, layout_coefficients, yaw_physics
from roboat.model.platform import Platform
from roboat.sim import Plant
from roboat.study.scenario import ScenarioError, load_scenario, simulate


def _null_space_forces(p: Platform, rng: np.random.Generator, rms: float = 10.0) -> np.ndarray:
    """Random thrust with no net force (it turns the platform only)."""
    B = p.B[:2]
    g = rng.standard_normal(p.n_thrusters)
    v = g - B.T @ np.linalg.solve(B @ B.T, B @ g)
    return rms * v / np.sqrt(np.mean(v ** 2))


def test_the_sampled_yaw_model_is_exact_for_the_truth_plant() -> None:
    """r_k = a r_{k-1} + g tau_r with the layout's arms, inertia and damping (no net force:
    no sway or surge, so no Munk moment)."""
    rng = np.random.default_rng(4)
    for n in (2, 5, 8):
        p = random_platform(n, rng)
        plant = Plant(p, x0=np.array([0, 0, 0.3, 0, 0, 0.05]))
        data = YawData()
        a, g, _ = yaw_physics(p, 0.2)
        ids = sorted(p.hull_ids)
        C = layout_coefficients(p, ids)
        for _ in range(20):
            f = _null_space_forces(p, rng)
            r0 = plant.x[5]
            plant.advance(f, 0.2)
            wr = hull_wrenches(p.thruster_names, f, p.hull)
            tau = sum(C[i] @ wr[h] for i, h in enumerate(ids))
            assert abs(plant.x[5] - (a * r0 + g * tau)) < 1e-9
            assert abs(tau - float(p.B[2] @ f)) < 1e-9
        del data


def test_the_bank_picks_the_layout_among_its_neighbours() -> None:
    rng = np.random.default_rng(7)
    p = random_platform(5, rng)
    plant = Plant(p)
    data = YawData()
    bank = HypothesisBank(data, 0.2)
    cands = [p] + neighbours(p)[:40]
    bank.add(cands, k_from=0)
    f = np.zeros(p.n_thrusters)
    for k in range(60):
        z = plant.x[5] + 0.01 * rng.standard_normal()
        data.append(0.2 * k, z, hull_wrenches(p.thruster_names, f, p.hull))
        bank.update()
        if k % 2 == 0:
            f = _null_space_forces(p, rng)
        plant.advance(f, 0.2)
    i, post = bank.best()
    assert same_layout(bank.layouts[i], p) and post > 0.999
    nis, K = bank.recent_nis()
    assert 0.5 < nis[i] < 1.6 and K[i] > 10


def _sc(**kw) -> dict:
    base = {"seed": 1, "sensors": {"antenna": 0}, "path": {"kind": "racetrack", "laps": 2}}
    base.update(kw)
    return base


def _findings(r, kind: str) -> list[dict]:
    return [e for e in r.meta["discovery"]["log"] if e["kind"] == kind]


def test_layout_identified_from_motion_while_tracking() -> None:
    truth = random_platform(5, np.random.default_rng(11))
    cells = [list(truth.cell_of(h)) for h in range(5)]
    r = simulate(_sc(duration=25.0, platform={"cells": cells}, discovery={"start": "motion"}))
    assert r.completed and r.meta["honest"]
    found = _findings(r, "identified")
    assert found, r.meta["discovery"]["log"]
    assert found[0]["t"] <= 20.0 and found[0]["confidence"] >= 0.999  # measured: 5.8 s
    layout = Platform.from_hull_map({int(h): tuple(c) for h, c in found[0]["cells"].items()})
    assert classify(layout, truth) == "correct"
    assert np.mean(r.error[r.t > found[0]["t"] + 5]) < 0.06  # measured: 0.03 m


@pytest.mark.slow
def test_no_layout_is_reported_before_the_excitation_has_shown_its_scale() -> None:
    """A 6-hull platform whose early data fixed the moment arms only up to a common scale:
    a layout of another scale was reported at 4.8 s (confidence 0.9999998, caught as a
    misfit 7 s later); with the yaw gain required to 15 % the first report is the right one
    (measured: 7.2 s)."""
    rng = np.random.default_rng(10_000 * 6 + 46)  # benchmarks/discovery.py, 6 hulls, seed 46
    truth = random_platform(6, rng)
    path = {"kind": "racetrack", "speed": 0.195, "straight": 2.03, "radius": 1.65,
            "direction": "ccw", "laps": 3, "start": [0.0, 0.0, -2.26]}
    r = simulate({"seed": 46, "duration": 25.0, "platform": {"cells": [list(truth.cell_of(h)) for h in range(6)]},
                  "path": path, "sensors": {"antenna": 0}, "discovery": {"start": "motion"}})
    found = _findings(r, "identified")
    assert found and found[0]["t"] <= 20.0
    layout = Platform.from_hull_map({int(h): tuple(c) for h, c in found[0]["cells"].items()})
    assert classify(layout, truth) == "correct"
    with pytest.raises(ValueError, match="discovery.gain_rel_std must be a number > 0"):
        DiscoveryOptions(gain_rel_std=0.0)


def _pair(events_told: list, events_unk: list, t_event: float, shape: str = "L3"):
    base = _sc(duration=t_event + 22.0, platform={"shape": shape}, discovery={"start": "told"})
    rt = simulate({**base, "events": events_told})
    ru = simulate({**base, "events": events_unk})
    w = (rt.t >= t_event) & (rt.t < t_event + 20.0)
    return rt, ru, w


def test_unannounced_latch_is_found_and_tracking_stays_close_to_the_told_run() -> None:
    te = 31.4
    rt, ru, w = _pair([{"t": te, "kind": "latch", "cell": [1, 1]}],
                      [{"t": te, "kind": "latch", "cell": [1, 1], "known": False}], te)
    found = _findings(ru, "latched")
    assert found and found[0]["hull"] == 3 and found[0]["cells"][3] == [1, 1]
    assert found[0]["t"] - te <= 3.0  # measured: 1.0 s
    assert ru.error[w].mean() <= 1.2 * rt.error[w].mean() + 0.01
    assert ru.error[w].max() <= rt.error[w].max() + 0.10


def test_unannounced_unlatch_and_a_failed_latch_are_detected() -> None:
    te = 28.2
    rt, ru, w = _pair([{"t": te, "kind": "unlatch", "hull": 2}],
                      [{"t": te, "kind": "unlatch", "hull": 2, "known": False}], te)
    found = _findings(ru, "unlatched")
    assert found and found[0]["hull"] == 2 and found[0]["t"] - te <= 3.0  # measured: 0.9 s
    assert ru.error[w].mean() <= 1.2 * rt.error[w].mean() + 0.01
    assert ru.error[w].max() <= rt.error[w].max() + 0.10
    r = simulate(_sc(duration=40.0, platform={"shape": "L3"}, discovery={"start": "told"},
                     events=[{"t": 20.0, "kind": "latch", "cell": [1, 1], "fails_after": 6.5}]))
    found = _findings(r, "unlatched")
    assert found and found[0]["hull"] == 3 and 26.5 <= found[0]["t"] <= 31.5  # measured: 27.6 s
    assert r.meta["discovery"]["detached"] == [3]


def test_a_told_platform_where_nothing_happens_is_left_alone() -> None:
    r = simulate(_sc(duration=108.0, platform={"shape": "square4"}, discovery={"start": "told"}))
    kinds = [e["kind"] for e in r.meta["discovery"]["log"]]
    assert kinds == [], kinds
    plain = simulate({"seed": 1, "duration": 108.0, "platform": {"shape": "square4"},
                      "path": {"kind": "racetrack", "laps": 2}})
    assert np.mean(r.error[r.t > 20]) < np.mean(plain.error[plain.t > 20]) + 0.01


def test_wrong_latch_reports_are_caught_by_the_data_and_the_layout_reidentified() -> None:
    # the truth is L3; the (consistent) reports say hull 2 is at the bow of hull 1
    reports = [{"hull": 0, "bow": 1}, {"hull": 1, "stern": 0, "bow": 2}, {"hull": 2, "stern": 1}]
    r = simulate(_sc(duration=45.0, platform={"shape": "L3"},
                     discovery={"start": "reports", "reports": reports}))
    log = r.meta["discovery"]["log"]
    kinds = [e["kind"] for e in log]
    assert "misfit" in kinds and "identified" in kinds, kinds
    found = _findings(r, "identified")[-1]
    assert found["cells"] == {0: [0, 0], 1: [1, 0], 2: [0, 1]}


def test_supervisor_options_and_inputs_are_checked() -> None:
    with pytest.raises(ValueError, match="discovery.watch must be a number >= 0 and <= 5"):
        DiscoveryOptions(watch=9.0)
    with pytest.raises(ValueError, match="discovery.hold must be an integer >= 1"):
        DiscoveryOptions(hold=0)
    from roboat.control.lbnmpc import LBNMPC
    from roboat.model.reference import Racetrack
    p = Platform.from_shape("L3")
    with pytest.raises(ValueError, match="antenna hull 7 is not on the layout"):
        LayoutSupervisor(LBNMPC(p, Racetrack()), antenna=7, layout=p)
    with pytest.raises(ValueError, match="needs the hull_ids"):
        LayoutSupervisor(LBNMPC(p, Racetrack()), antenna=0)


def test_scenario_discovery_keys(tmp_path: Path) -> None:
    sc = load_scenario({"platform": {"shape": "L3"}, "sensors": {"antenna": 2},
                        "discovery": {"start": "reports", "watch": 0.1}})
    assert sc.discovery.start == "reports" and sc.to_dict()["discovery"] == {"start": "reports", "watch": 0.1}
    assert load_scenario(sc.to_dict()) == sc
    for bad, needle in [
        ({"discovery": {"start": "guess"}}, 'discovery.start must be one of "motion", "reports", "told"'),
        ({"discovery": {"confidence": 1.5}}, "discovery.confidence must be a number > 0.5"),
        ({"discovery": {"reports": [{"hull": 0, "bow": 0}]}, "platform": {"shape": "L3"}}, None),
        ({"discovery": {"start": "reports", "reports": [{"hull": 0, "bow": 1}, {"hull": 1, "port": 0}]},
          "platform": {"shape": "back_to_front"}}, "hull 1 says its stern is free"),
        ({"platform": {"shape": "L3"}, "sensors": {"antenna": 1}, "discovery": {},
          "events": [{"t": 5, "kind": "unlatch", "hull": 1}]}, "hull 1 carries the antenna"),
        ({"sensors": {"antenna": 3}}, "sensors.antenna must be one of the platform's hull ids [0]"),
    ]:
        if needle is None:
            load_scenario(bad)  # reports are only read with start = "reports"
            continue
        with pytest.raises(ScenarioError, match=None) as info:
            load_scenario(bad)
        assert needle in str(info.value)


def test_cli_discover(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "d.toml"
    f.write_text('name = "disc"\n[platform]\ncells = [[0, 0], [1, 0], [1, 1], [2, 1]]\n'
                 '[sensors]\nantenna = 3\n')
    assert main(["discover", str(f)]) == 0
    out = capsys.readouterr().out
    assert "layout found after" in out and "hull 3: cell" in out and ": correct;" in out
    assert main(["discover", str(f), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["found"] and res["verdict"] == "correct" and res["antenna"] == 3
    assert res["cells"] == {"0": [0, 0], "1": [1, 0], "2": [1, 1], "3": [2, 1]}
    assert res["max_drift_m"] < 0.5
    assert main(["discover", str(f), "--timeout", "1", "--json"]) == 1  # too short to decide
    assert not json.loads(capsys.readouterr().out)["found"]
    assert main(["discover", str(tmp_path / "missing.toml")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_a_layout_that_stops_fitting_is_reidentified_allowing_for_hulls_that_left(monkeypatch) -> None:
    """Without the watch probe a hull that leaves during steady tracking changes nothing
    measurable; once the layout is questioned (here: forced), re-identification from
    motion finds the hulls that are still attached (the departed one keeps echoing)."""
    import roboat.control.discovery.identify as ident

    orig = ident.Watch.update
    fired = []

    def update(self, t):  # noqa: ANN001 - the watch calls the layout into question at 10 s
        out = orig(self, t)
        if t >= 10.0 and not fired:
            fired.append(t)
            return "misfit"
        return out

    monkeypatch.setattr(ident.Watch, "update", update)
    r = simulate(_sc(duration=25.0, platform={"shape": "L3"},
                     discovery={"start": "told", "watch": 0.0},
                     events=[{"t": 5.0, "kind": "unlatch", "hull": 2, "known": False}]))
    assert not _findings(r, "unlatched")  # invisible without the probe
    found = _findings(r, "identified")
    assert found and found[0]["cells"] == {0: [0, 0], 1: [1, 0]}  # measured: 4.6 s after
    assert r.meta["discovery"]["detached"] == [2]


def test_discovery_works_with_the_ekf_peer_too() -> None:
    """The supervisor continues learning from given parameters through the estimator's
    set_parameters: the EKF has it as the NMHE does (it ended the run with AttributeError)."""
    truth = random_platform(3, np.random.default_rng(778))
    cells = [list(truth.cell_of(h)) for h in range(3)]
    r = simulate(_sc(duration=20.0, platform={"cells": cells}, discovery={"start": "motion"},
                     controller={"estimator": "ekf"}))
    assert r.completed, r.meta.get("error")
    found = _findings(r, "identified")
    assert found
    layout = Platform.from_hull_map({int(h): tuple(c) for h, c in found[0]["cells"].items()})
    assert classify(layout, truth) == "correct"
