"""Tests for roboat.control.discovery.reports and .layout: latch reports -> platform,
comparing layouts (correct / equivalent), the changes a layout can undergo."""

from __future__ import annotations

import numpy as np
import pytest
from _strategies import polyominoes
from hypothesis import given, settings
from hypothesis import strategies as st

from roboat.control.discovery import (LatchReportError, LatchReports, classify, equivalent,
                                      latch_candidates, latch_reports, platform_from_reports,
                                      random_platform, same_layout, unlatch_candidates)
from roboat.model.platform import Platform
from roboat.model.vessel import Hull


# ----------------------------------------------------------------------------- reports
@settings(max_examples=40, deadline=None)
@given(polyominoes(max_cells=8, shuffle=True), st.randoms(use_true_random=False))
def test_reports_rebuild_any_platform_in_any_order(cells: list, rnd) -> None:
    truth = Platform(cells)
    reports = list(latch_reports(truth).items())
    rnd.shuffle(reports)
    anchor = rnd.choice(truth.hull_ids)
    found = platform_from_reports(dict(reports), anchor=anchor)
    assert same_layout(found, truth)
    assert found.cell_of(anchor) == (0, 0)


def test_reports_grow_the_platform_as_they_arrive() -> None:
    # 0 - 1 - 2 in a row along x (bow = +x), 3 on the port side of 2
    reps = LatchReports(anchor=0)
    assert reps.add(0, {"bow": 1}).hull_map() == {0: (0, 0), 1: (1, 0)}  # 1 has not reported
    assert reps.add(3, {"starboard": 2}).hull_map() == {0: (0, 0), 1: (1, 0)}
    assert reps.unconnected == (2, 3)  # heard of, not yet connected to the anchor
    p = reps.add(1, {"stern": 0, "bow": 2})
    assert p.hull_map() == {0: (0, 0), 1: (1, 0), 2: (2, 0), 3: (2, 1)}
    assert reps.unconnected == ()


@pytest.mark.parametrize("reports, needle", [
    ({0: {"bow": 1}, 1: {"stern": 2}},
     "hull 0 says its bow is latched to hull 1, but hull 1 says its stern is latched to hull 2"),
    ({0: {"bow": 1}, 1: {"port": 2}}, "hull 0 says its bow is latched to hull 1, but hull 1 says its stern is free"),
    ({0: {"bow": 1, "port": 2}, 1: {"stern": 0, "port": 4}, 2: {"starboard": 0, "port": 4}},
     "at two cells"),
    ({0: {"bow": 1, "port": 2}, 1: {"stern": 0, "port": 3}, 2: {"starboard": 0, "bow": 4}},
     "hulls 3 and 4 would both be at cell [1, 1]"),
    ({0: {"bow": 0}}, "hull 0 says its bow is latched to itself"),
    ({0: {"bow": 1, "port": 1}}, "both its bow and its port are latched to hull 1"),
    ({0: {"top": 1}}, "unknown side 'top'; sides are bow, stern, port, starboard"),
    ({0: {"bow": -1}}, "must be a hull id (an integer >= 0)"),
])
def test_inconsistent_reports_are_rejected_naming_the_hulls(reports: dict, needle: str) -> None:
    with pytest.raises(LatchReportError) as info:
        platform_from_reports(reports, anchor=0)
    assert needle in str(info.value)


def test_a_rejected_report_keeps_the_earlier_ones() -> None:
    reps = LatchReports(anchor=0)
    reps.add(0, {"bow": 1})
    with pytest.raises(LatchReportError, match="hull 1 says its stern is latched to hull 5"):
        reps.add(1, {"stern": 5})
    assert reps.reports == {0: {"bow": 1}}
    assert reps.add(1, {"stern": 0}).hull_map() == {0: (0, 0), 1: (1, 0)}


# ----------------------------------------------------------------------------- layouts
def test_same_layout_is_up_to_translation_and_needs_every_id_in_place() -> None:
    a = Platform([(0, 0), (1, 0), (0, 1)], hull_ids=[4, 7, 9])
    b = Platform([(3, -2), (4, -2), (3, -1)], hull_ids=[4, 7, 9])
    swapped = Platform([(0, 0), (1, 0), (0, 1)], hull_ids=[7, 4, 9])
    assert same_layout(a, b) and classify(b, a) == "correct"
    assert not same_layout(a, swapped) and classify(swapped, a) == "wrong"
    assert classify(None, a) == "undecided"
    assert not same_layout(a, Platform([(0, 0), (1, 0)], hull_ids=[4, 7]))


def test_roboat_hulls_have_no_equivalent_layouts() -> None:
    """Every Roboat hull's forward and lateral thrusters pin its offset: equal columns of
    B mean the same layout, over random pairs of layouts of one id set."""
    rng = np.random.default_rng(3)
    for n in range(2, 7):
        for _ in range(30):
            a, b = random_platform(n, rng), random_platform(n, rng)
            assert equivalent(a, b) == same_layout(a, b)


def test_equivalent_layouts_of_hulls_whose_thrusters_miss_an_arm() -> None:
    forward_only = Hull(thruster_positions=np.array([[0.0, 0.225], [0.0, -0.225]]),
                        thruster_directions=np.array([[1.0, 0.0], [1.0, 0.0]]))
    row = Platform([(0, 0), (1, 0), (2, 0)], hull=forward_only)
    shuffled = Platform([(1, 0), (0, 0), (2, 0)], hull=forward_only)  # same y for every hull
    assert equivalent(row, shuffled) and not same_layout(row, shuffled)
    assert classify(shuffled, row) == "equivalent"
    # Roboat hulls that lost both lateral thrusters: their places along x are not in B
    a = Platform([(0, 0), (1, 0), (2, 0)])
    b = Platform([(0, 0), (2, 0), (1, 0)])  # hulls 1 and 2 swapped
    working = [n for n in a.thruster_names if n not in ("h1_f3", "h1_f4", "h2_f3", "h2_f4")]
    assert not equivalent(a, b) and classify(b, a) == "wrong"
    assert equivalent(a, b, working) and classify(b, a, working) == "equivalent"
    # with forward thrust only, x never enters B: any layout with the same y per hull
    here = Platform([(0, 0), (1, 0), (1, 1)], hull_ids=[0, 1, 2])
    there = Platform([(0, 0), (1, 0), (0, 1)], hull_ids=[0, 1, 2])
    forward = [n for n in here.thruster_names if n.endswith(("_f1", "_f2"))]
    assert equivalent(here, there, forward) and not equivalent(here, there)


def test_latch_and_unlatch_candidates() -> None:
    L3 = Platform.from_shape("L3")
    cands = latch_candidates(L3, [3])
    assert sorted(p.cell_of(3) for p in cands) == sorted(
        [(2, 0), (1, 1), (0, 2), (-1, 0), (-1, 1), (1, -1), (0, -1)])
    assert len(latch_candidates(L3, [3, 4])) > len(cands)
    out = unlatch_candidates(L3)
    assert [h for h, _ in out] == [1, 2]  # hull 0 at the corner holds the L together
    assert [h for h, _ in unlatch_candidates(L3, keep=[1])] == [2]
    assert unlatch_candidates(Platform.from_shape("single")) == []


def test_random_platforms_are_connected_with_ids_0_to_n() -> None:
    rng = np.random.default_rng(0)
    for n in range(1, 9):
        p = random_platform(n, rng)
        assert p.n_hulls == n and sorted(p.hull_ids) == list(range(n))


def test_a_platform_placed_elsewhere_keeps_B_and_moves_its_cm() -> None:
    p = Platform.from_shape("L3")
    q = p.placed((1.0, -2.0))
    np.testing.assert_array_equal(q.B, p.B)  # to the last bit
    np.testing.assert_allclose(q.cm - p.cm, [1.0, -2.0])
    assert q != p and q.with_hull((1, 1)).origin == (1.0, -2.0)
    assert q.without_hull_id(2).origin == (1.0, -2.0)
    with pytest.raises(ValueError, match="origin must be two finite numbers"):
        Platform([(0, 0)], origin=(np.nan, 0.0))


def test_the_fast_layout_check_agrees_with_platform_and_neighbours_are_valid() -> None:
    """neighbour_cells checks layouts without building a Platform: its check must accept
    exactly what Platform accepts, and every neighbour must be a platform."""
    from roboat.control.discovery.offsets import _valid, cells_key, neighbour_cells
    from roboat.control.discovery.bank import layout_key
    from roboat.model.platform import PlatformError

    rng = np.random.default_rng(5)
    for _ in range(300):
        n = int(rng.integers(1, 7))
        cells = [tuple(int(v) for v in rng.integers(0, 4, size=2)) for _ in range(n)]
        try:
            Platform(cells)
            ok = True
        except PlatformError:
            ok = False
        assert _valid(cells) == ok, cells
    for n in (2, 5, 8):
        p = random_platform(n, rng)
        for c in neighbour_cells(p.cells):
            q = Platform(c, hull_ids=list(p.hull_ids))
            assert cells_key(p.hull_ids, c) == layout_key(q) != layout_key(p)
