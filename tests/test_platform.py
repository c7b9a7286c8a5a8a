"""Tests for roboat.model.platform: geometry, B, truth M_p / D_p and validation.

Expected values are worked out by hand from the hull geometry of the design (hulls 0.90 x 0.45 m, thrusters in a "+"):
hull 0.90 m x 0.45 m, cell (i, j) -> hull centre (0.90 i, 0.45 j), thrusters per hull
f1 (0, +0.225) +x, f2 (0, -0.225) +x, f3 (+0.45, 0) +y, f4 (-0.45, 0) +y, and a B column
[d_x, d_y, x d_y - y d_x] with (x, y) taken from the platform CM. For the f1/f2 type
(d = (1, 0)) the yaw entry is -y; for f3/f4 (d = (0, 1)) it is +x.

For a hull at offset (x, y) from the CM, H' diag(a, b, c) H with
H = [[1, 0, -y], [0, 1, x], [0, 0, 1]] is

    [[a,      0,      -a y             ],
     [0,      b,       b x             ],
     [-a y,   b x,     c + a y^2 + b x^2]]
"""

from __future__ import annotations

import numpy as np
import pytest
from _strategies import polyominoes
from hypothesis import given, settings
from hypothesis import strategies as st

from roboat.model.platform import SHAPES, Platform, PlatformError, coriolis_matrix
from roboat.model.vessel import ROBOAT_HULL

M11, M22, M33 = 21.67, 39.08, 14.56
ZU, ZV, ZR = 23.52, 22.32, 3.762


# --------------------------------------------------------------------------- hand-derived cases
# single: CM (0, 0); thrusters at their hull positions.
#   f1 (0, .225) +x -> [1, 0, -0.225]; f2 (0, -.225) +x -> [1, 0, 0.225]
#   f3 (.45, 0) +y -> [0, 1, 0.45];    f4 (-.45, 0) +y -> [0, 1, -0.45]
SINGLE = dict(
    cm=[0.0, 0.0],
    tp=[[0.0, 0.225], [0.0, -0.225], [0.45, 0.0], [-0.45, 0.0]],
    B=[[1, 1, 0, 0],
       [0, 0, 1, 1],
       [-0.225, 0.225, 0.45, -0.45]],
    M=np.diag([21.67, 39.08, 14.56]),
    D=np.diag([23.52, 22.32, 3.762]),
)

# side_by_side: centres (0, 0), (0, 0.45) -> CM (0, 0.225); offsets (0, -0.225), (0, +0.225).
#   hull 0 thrusters: (0, 0), (0, -0.45), (0.45, -0.225), (-0.45, -0.225)
#   hull 1 thrusters: (0, 0.45), (0, 0), (0.45, 0.225), (-0.45, 0.225)
#   yaw row: hull 0: -0, +0.45, 0.45, -0.45; hull 1: -0.45, -0, 0.45, -0.45
#   M_p: x = 0, y = -+0.225 -> off-diagonals -a y cancel;
#        M33 = 2 m33 + 2 m11 0.225^2 = 29.12 + 2 * 21.67 * 0.050625 = 29.12 + 2.1940875
#        D33 = 2 zr + 2 zu 0.225^2 = 7.524 + 2 * 23.52 * 0.050625 = 7.524 + 2.3814
SIDE_BY_SIDE = dict(
    cm=[0.0, 0.225],
    tp=[[0.0, 0.0], [0.0, -0.45], [0.45, -0.225], [-0.45, -0.225],
        [0.0, 0.45], [0.0, 0.0], [0.45, 0.225], [-0.45, 0.225]],
    B=[[1, 1, 0, 0, 1, 1, 0, 0],
       [0, 0, 1, 1, 0, 0, 1, 1],
       [0.0, 0.45, 0.45, -0.45, -0.45, 0.0, 0.45, -0.45]],
    M=np.diag([43.34, 78.16, 31.3140875]),
    D=np.diag([47.04, 44.64, 9.9054]),
)

# back_to_front: centres (0, 0), (0.9, 0) -> CM (0.45, 0); offsets (-0.45, 0), (+0.45, 0).
#   hull 0 thrusters: (-0.45, 0.225), (-0.45, -0.225), (0, 0), (-0.9, 0)
#   hull 1 thrusters: (0.45, 0.225), (0.45, -0.225), (0.9, 0), (0, 0)
#   yaw row: hull 0: -0.225, 0.225, 0, -0.9; hull 1: -0.225, 0.225, 0.9, 0
#   M_p: y = 0, x = -+0.45 -> off-diagonals b x cancel;
#        M33 = 2 m33 + 2 m22 0.45^2 = 29.12 + 2 * 39.08 * 0.2025 = 29.12 + 15.8274
#        D33 = 2 zr + 2 zv 0.45^2 = 7.524 + 2 * 22.32 * 0.2025 = 7.524 + 9.0396
BACK_TO_FRONT = dict(
    cm=[0.45, 0.0],
    tp=[[-0.45, 0.225], [-0.45, -0.225], [0.0, 0.0], [-0.9, 0.0],
        [0.45, 0.225], [0.45, -0.225], [0.9, 0.0], [0.0, 0.0]],
    B=[[1, 1, 0, 0, 1, 1, 0, 0],
       [0, 0, 1, 1, 0, 0, 1, 1],
       [-0.225, 0.225, 0.0, -0.9, -0.225, 0.225, 0.9, 0.0]],
    M=np.diag([43.34, 78.16, 44.9474]),
    D=np.diag([47.04, 44.64, 16.5636]),
)

# L3: centres (0, 0), (0.9, 0), (0, 0.45) -> CM (0.3, 0.15);
#   offsets (-0.3, -0.15), (0.6, -0.15), (-0.3, 0.3)  (sum 0 in x and y)
#   hull 0 thrusters: (-0.3, 0.075), (-0.3, -0.375), (0.15, -0.15), (-0.75, -0.15)
#   hull 1 thrusters: (0.6, 0.075), (0.6, -0.375), (1.05, -0.15), (0.15, -0.15)
#   hull 2 thrusters: (-0.3, 0.525), (-0.3, 0.075), (0.15, 0.3), (-0.75, 0.3)
#   yaw row: -y for f1/f2, +x for f3/f4:
#     hull 0: -0.075, 0.375, 0.15, -0.75
#     hull 1: -0.075, 0.375, 1.05, 0.15
#     hull 2: -0.525, -0.075, 0.15, -0.75
#   M_p: off-diagonals -m11 sum(y) = 0 and m22 sum(x) = 0;
#        sum y^2 = 0.0225 + 0.0225 + 0.09 = 0.135, sum x^2 = 0.09 + 0.36 + 0.09 = 0.54
#        M33 = 3 m33 + m11 0.135 + m22 0.54 = 43.68 + 2.92545 + 21.1032 = 67.70865
#        D33 = 3 zr + zu 0.135 + zv 0.54 = 11.286 + 3.1752 + 12.0528 = 26.514
L3 = dict(
    cm=[0.3, 0.15],
    tp=[[-0.3, 0.075], [-0.3, -0.375], [0.15, -0.15], [-0.75, -0.15],
        [0.6, 0.075], [0.6, -0.375], [1.05, -0.15], [0.15, -0.15],
        [-0.3, 0.525], [-0.3, 0.075], [0.15, 0.3], [-0.75, 0.3]],
    B=[[1, 1, 0, 0, 1, 1, 0, 0, 1, 1, 0, 0],
       [0, 0, 1, 1, 0, 0, 1, 1, 0, 0, 1, 1],
       [-0.075, 0.375, 0.15, -0.75, -0.075, 0.375, 1.05, 0.15, -0.525, -0.075, 0.15, -0.75]],
    M=np.diag([65.01, 117.24, 67.70865]),
    D=np.diag([70.56, 66.96, 26.514]),
)

HAND = {"single": SINGLE, "side_by_side": SIDE_BY_SIDE, "back_to_front": BACK_TO_FRONT, "L3": L3}


@pytest.mark.parametrize("shape", list(HAND))
def test_named_shapes_match_hand_derivation(shape: str) -> None:
    p = Platform.from_shape(shape)
    ref = HAND[shape]
    n = len(ref["tp"]) // 4
    assert p.n_hulls == n
    assert p.n_thrusters == 4 * n
    np.testing.assert_allclose(p.cm, ref["cm"], atol=1e-12)
    np.testing.assert_allclose(p.thruster_positions, ref["tp"], atol=1e-12)
    assert p.B.shape == (3, 4 * n)
    np.testing.assert_allclose(p.B, ref["B"], atol=1e-12)
    np.testing.assert_allclose(p.mass_matrix, ref["M"], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(p.damping_matrix, ref["D"], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(p.f_max, np.full(4 * n, 35.0))
    assert p.name == shape


def test_named_shapes_cells() -> None:
    assert SHAPES["single"] == ((0, 0),)
    assert SHAPES["side_by_side"] == ((0, 0), (0, 1))
    assert SHAPES["back_to_front"] == ((0, 0), (1, 0))
    assert SHAPES["L3"] == ((0, 0), (1, 0), (0, 1))


def test_single_hull_model_is_the_identified_hull() -> None:
    h = ROBOAT_HULL
    assert (h.m11, h.m22, h.m33) == (M11, M22, M33)
    assert (h.zeta_u, h.zeta_v, h.zeta_r) == (ZU, ZV, ZR)
    assert (h.length, h.width, h.f_max) == (0.90, 0.45, 35.0)


def test_thrust_maps_to_expected_generalised_force_single() -> None:
    p = Platform.from_shape("single")
    # both forward thrusters at 10 N: pure surge 20 N, no moment (symmetric about x axis)
    np.testing.assert_allclose(p.B @ [10, 10, 0, 0], [20, 0, 0], atol=1e-12)
    # bow pushes to port +10 N, stern -10 N: couple 10 * 0.45 * 2 = 9 N m CCW
    np.testing.assert_allclose(p.B @ [0, 0, 10, -10], [0, 0, 9.0], atol=1e-12)
    # port forward thruster only: 10 N surge, CW (negative) moment 10 * 0.225
    np.testing.assert_allclose(p.B @ [10, 0, 0, 0], [10, 0, -2.25], atol=1e-12)


def test_off_centre_cm_l_shape_general_offdiagonal() -> None:
    # A non-symmetric shape still has zero off-diagonals: offsets sum to zero about the CM
    p = Platform.from_cells([(0, 0), (1, 0), (1, 1), (2, 1)])
    # centres (0,0), (.9,0), (.9,.45), (1.8,.45) -> CM (0.9, 0.225)
    np.testing.assert_allclose(p.cm, [0.9, 0.225], atol=1e-12)
    off = np.array([[-0.9, -0.225], [0, -0.225], [0, 0.225], [0.9, 0.225]])
    np.testing.assert_allclose(p.hull_offsets, off, atol=1e-12)
    m33 = 4 * M33 + M11 * 4 * 0.225**2 + M22 * 2 * 0.9**2
    np.testing.assert_allclose(p.mass_matrix, np.diag([4 * M11, 4 * M22, m33]), rtol=1e-12,
                               atol=1e-12)


def test_coriolis_matrix_matches_eq4_for_diagonal_M() -> None:
    M = np.diag([M11, M22, M33])
    u, v, r = 0.3, -0.2, 0.5
    C = coriolis_matrix(M, np.array([u, v, r]))
    C_eq4 = np.array([[0, 0, -M22 * v], [0, 0, M11 * u], [M22 * v, -M11 * u, 0]])
    np.testing.assert_allclose(C, C_eq4, atol=1e-14)


# --------------------------------------------------------------------------- properties
@settings(max_examples=60, deadline=None)
@given(polyominoes(8, shuffle=True))
def test_truth_matrices_spd_and_B_properties(cells) -> None:
    p = Platform.from_cells(cells)
    n = len(cells)
    M, D, B = p.mass_matrix, p.damping_matrix, p.B
    for A in (M, D):
        np.testing.assert_allclose(A, A.T, atol=1e-12)
        assert np.linalg.eigvalsh(A).min() > 0
    # translation totals: n hulls each of mass m11 / m22
    assert M[0, 0] == pytest.approx(n * M11, rel=1e-12)
    assert M[1, 1] == pytest.approx(n * M22, rel=1e-12)
    assert D[0, 0] == pytest.approx(n * ZU, rel=1e-12)
    # parallel axis: yaw inertia at least n m33, equality only for one hull
    assert M[2, 2] >= n * M33 - 1e-9
    if n > 1:
        assert M[2, 2] > n * M33
    assert B.shape == (3, 4 * n)
    assert np.linalg.matrix_rank(B) == 3
    # 2n forward (+x) thrusters, 2n lateral (+y) thrusters
    assert B[0].sum() == pytest.approx(2 * n)
    assert B[1].sum() == pytest.approx(2 * n)
    assert np.count_nonzero(B[0]) == 2 * n and np.count_nonzero(B[1]) == 2 * n
    # all forward thrusters at +1 N give no moment about the CM (mean of hull centres):
    # sum of -y over the f1/f2 pairs is -2 * sum(y_k) = 0, likewise for f3/f4
    assert B[2].sum() == pytest.approx(0.0, abs=1e-9)
    assert B[2, 0::4].sum() + B[2, 1::4].sum() == pytest.approx(0.0, abs=1e-9)
    # CM is the mean hull centre
    centres = np.array(cells, float) * [0.90, 0.45]
    np.testing.assert_allclose(p.cm, centres.mean(axis=0), atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(polyominoes(8, shuffle=True), st.integers(-20, 20), st.integers(-20, 20))
def test_translation_invariance(cells, di, dj) -> None:
    p = Platform.from_cells(cells)
    q = Platform.from_cells([(i + di, j + dj) for i, j in cells])
    np.testing.assert_allclose(q.B, p.B, atol=1e-9)
    np.testing.assert_allclose(q.mass_matrix, p.mass_matrix, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(q.damping_matrix, p.damping_matrix, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(q.hull_offsets, p.hull_offsets, atol=1e-9)


@settings(max_examples=30, deadline=None)
@given(polyominoes(8, shuffle=True))
def test_mass_matrix_is_kinetic_energy_of_hulls(cells) -> None:
    """0.5 nu' M_p nu equals the sum of each hull's own kinetic energy.

    A hull at offset (x_k, y_k) moves with (u - r y_k, v + r x_k, r) in its own frame, so
    its energy is 0.5 (m11 (u - r y_k)^2 + m22 (v + r x_k)^2 + m33 r^2).
    """
    p = Platform.from_cells(cells)
    rng = np.random.default_rng(len(cells))
    for _ in range(5):
        u, v, r = rng.normal(size=3)
        e_hulls = sum(0.5 * (M11 * (u - r * y) ** 2 + M22 * (v + r * x) ** 2 + M33 * r**2)
                      for x, y in p.hull_offsets)
        nu = np.array([u, v, r])
        assert 0.5 * nu @ p.mass_matrix @ nu == pytest.approx(e_hulls, rel=1e-12)


# --------------------------------------------------------------------------- errors
def test_platform_error_is_value_error() -> None:
    assert issubclass(PlatformError, ValueError)


def test_empty_platform_rejected() -> None:
    with pytest.raises(PlatformError, match="at least one hull"):
        Platform([])


def test_duplicate_cells_rejected_and_named() -> None:
    with pytest.raises(PlatformError) as ei:
        Platform([(0, 0), (1, 0), (0, 0)])
    msg = str(ei.value)
    assert "duplicate" in msg and "(0, 0)" in msg


def test_disconnected_rejected_and_groups_named() -> None:
    with pytest.raises(PlatformError) as ei:
        Platform([(0, 0), (2, 0)])
    msg = str(ei.value)
    assert "connected" in msg and "2 separate groups" in msg
    assert "(0, 0)" in msg and "(2, 0)" in msg
    # diagonal contact does not latch
    with pytest.raises(PlatformError, match="connected"):
        Platform([(0, 0), (1, 1)])


@pytest.mark.parametrize("bad", [[(1.5, 0)], [(0, 0), (0, 0.5)], [(float("nan"), 0)]])
def test_non_integer_cells_rejected(bad) -> None:
    with pytest.raises(PlatformError) as ei:
        Platform(bad)
    msg = str(ei.value)
    assert "non-integer" in msg
    assert repr(tuple(bad[-1])) in msg


def test_integral_floats_accepted() -> None:
    p = Platform([(0.0, 0.0), (1.0, 0.0)])
    assert p.cells == ((0, 0), (1, 0))
    assert all(isinstance(c, int) for cell in p.cells for c in cell)


@pytest.mark.parametrize("bad, needle", [
    ("L3", "string"),
    ([("a", 0)], "('a', 0)"),
    ([(0, 0, 0)], "exactly two"),
    ([5], "not a pair"),
    ([(True, 0)], "not a pair"),
])
def test_non_cell_inputs_rejected(bad, needle) -> None:
    with pytest.raises(PlatformError) as ei:
        Platform(bad)
    assert needle in str(ei.value)


def test_unknown_shape_rejected_and_lists_allowed() -> None:
    with pytest.raises(PlatformError) as ei:
        Platform.from_shape("triangle")
    msg = str(ei.value)
    assert "'triangle'" in msg
    for name in ("single", "side_by_side", "back_to_front", "L3"):
        assert name in msg


# --------------------------------------------------------------------------- latch / unlatch
def test_with_hull_latches_adjacent() -> None:
    p = Platform.from_shape("back_to_front").with_hull((0, 1))
    assert p.cells == ((0, 0), (1, 0), (0, 1))
    np.testing.assert_allclose(p.mass_matrix, L3["M"], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(p.B, L3["B"], atol=1e-12)


def test_with_hull_rejects_occupied_and_non_adjacent() -> None:
    p = Platform.from_shape("side_by_side")
    with pytest.raises(PlatformError, match=r"occupied") as ei:
        p.with_hull((0, 1))
    assert "(0, 1)" in str(ei.value)
    with pytest.raises(PlatformError, match=r"adjacent") as ei:
        p.with_hull((1, 1 + 1))
    assert "(1, 2)" in str(ei.value)
    with pytest.raises(PlatformError, match="non-integer"):
        p.with_hull((0.5, 0))


def test_without_hull() -> None:
    p = Platform.from_shape("L3")
    q = p.without_hull(2)
    assert q.cells == ((0, 0), (1, 0))
    np.testing.assert_allclose(q.mass_matrix, BACK_TO_FRONT["M"], rtol=1e-12, atol=1e-12)
    # removing the corner hull (0, 0) of the L disconnects (1, 0) from (0, 1)
    with pytest.raises(PlatformError, match="connected"):
        p.without_hull(0)
    with pytest.raises(PlatformError, match="connected"):
        Platform.from_shape("line3").without_hull(1)
    with pytest.raises(PlatformError, match="only hull"):
        Platform.from_shape("single").without_hull(0)
    with pytest.raises(PlatformError, match="index"):
        p.without_hull(3)
    with pytest.raises(PlatformError, match="index"):
        p.without_hull(-1)


def test_platform_matrices_read_only() -> None:
    p = Platform.from_shape("L3")
    with pytest.raises(ValueError):
        p.B[0, 0] = 5.0
    with pytest.raises(ValueError):
        p.mass_matrix[0, 0] = 5.0


# ---------------------------------------------------------------- stable hull ids
def test_hull_ids_default_to_the_initial_cell_order_and_survive_reconfiguration():
    p = Platform.from_shape("L3")
    assert p.hull_ids == (0, 1, 2)
    assert p.thruster_names[:4] == ("h0_f1", "h0_f2", "h0_f3", "h0_f4")
    q = p.without_hull(1)  # the middle hull leaves: the others keep their ids
    assert q.hull_ids == (0, 2) and q.cell_of(2) == (0, 1)
    assert q.thruster_names[4:] == ("h2_f1", "h2_f2", "h2_f3", "h2_f4")
    r = q.with_hull((1, 1))  # a newcomer gets a fresh id, never a recycled one
    assert r.hull_ids == (0, 2, 3) and r.cell_of(3) == (1, 1)
    assert r.without_hull_id(0).hull_ids == (2, 3)
    # the same physical thruster keeps its name while its column in B moves
    col = r.thruster_names.index("h3_f3")
    assert np.allclose(r.B[:, col], [0.0, 1.0, r.thruster_positions[col, 0]])


def test_hull_map_round_trip_and_json_keys():
    p = Platform.from_cells([(0, 0), (1, 0), (1, 1)], hull_ids=[7, 3, 5])
    m = p.hull_map()
    assert m == {7: (0, 0), 3: (1, 0), 5: (1, 1)}
    q = Platform.from_hull_map({"5": [1, 1], "3": [1, 0], "7": [0, 0]})
    assert q.hull_ids == (3, 5, 7) and q.hull_map() == m
    assert q != p  # same hulls in another column order: B differs
    assert sorted(zip(q.hull_ids, q.cells)) == sorted(zip(p.hull_ids, p.cells))


@pytest.mark.parametrize("ids, msg", [
    ([0, 0, 1], "unique"), ([0, 1], "one id per cell"), ([0, -1, 2], "integers in"),
    ([0, 1.5, 2], "integers in"), ("012", "string"), ([0, True, 2], "integers in"), ([0, 2**40, 1], "integers in"),
])
def test_bad_hull_ids_are_rejected_with_the_reason(ids, msg):
    with pytest.raises(PlatformError, match=msg):
        Platform.from_cells([(0, 0), (1, 0), (0, 1)], hull_ids=ids)


def test_bad_hull_map_and_ids():
    with pytest.raises(PlatformError, match="hull ids must be integers"):
        Platform.from_hull_map({"a": [0, 0]})
    with pytest.raises(PlatformError, match="non-empty"):
        Platform.from_hull_map({})
    with pytest.raises(PlatformError, match="no hull with id 9"):
        Platform.from_shape("L3").cell_of(9)
    with pytest.raises(PlatformError, match="already has it"):
        Platform.from_shape("L3").with_hull((1, 1), hull_id=2)
