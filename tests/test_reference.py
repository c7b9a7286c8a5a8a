"""Tests for roboat.model.reference (time-parametrised path references)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from roboat.model.reference import FigureEight, Racetrack, Reference, Waypoints

R_PAPER = 0.2 / 0.13
TWO_PI = 2.0 * math.pi


def _rot(psi: np.ndarray) -> np.ndarray:
    c, s = np.cos(psi), np.sin(psi)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def assert_kinematic_consistency(
    ref: Reference, t: np.ndarray, h: float = 1e-4, tol: float = 1e-6
) -> None:
    """Central differences of E, N equal R(psi) [u, v]; of psi equal r."""
    xp, xm, x = ref.states(t + h), ref.states(t - h), ref.states(t)
    dE = (xp[:, 0] - xm[:, 0]) / (2 * h)
    dN = (xp[:, 1] - xm[:, 1]) / (2 * h)
    dpsi = (xp[:, 2] - xm[:, 2]) / (2 * h)
    vel = np.einsum("nij,nj->ni", _rot(x[:, 2]), x[:, 3:5])
    np.testing.assert_allclose(dE, vel[:, 0], atol=tol)
    np.testing.assert_allclose(dN, vel[:, 1], atol=tol)
    np.testing.assert_allclose(dpsi, x[:, 5], atol=tol)


def _interior_times(ref: Reference, n: int, seed: int, margin: float = 1e-3) -> np.ndarray:
    """Random times away from segment joins (where r jumps) and the path ends."""
    rng = np.random.default_rng(seed)
    if ref.end_time <= 2 * margin:  # a path shorter than the margins has no interior
        return np.zeros(0)
    t = rng.uniform(margin, ref.end_time - margin, 4 * n)
    joins = np.array([seg.s0 for seg in ref.segments] + [ref.length]) / ref.speed
    far = np.min(np.abs(t[:, None] - joins[None, :]), axis=1) > margin
    return t[far][:n]


# ----------------------------------------------------------------- Racetrack
def test_racetrack_default_dimensions_and_timing() -> None:
    rt = Racetrack()
    assert rt.speed == 0.2
    assert rt.length == pytest.approx(2 * 6.0 + TWO_PI * R_PAPER, rel=1e-12)
    assert rt.end_time == pytest.approx((2 * 6.0 + TWO_PI * 1.5384615384615385) / 0.2, rel=1e-12)
    np.testing.assert_array_equal(rt.start_pose, [0.0, 0.0, 0.0])
    assert [s.kappa for s in rt.segments] == pytest.approx([0.0, -0.65, 0.0, -0.65])


def test_racetrack_yaw_rate_on_curves_and_straights() -> None:
    rt = Racetrack()
    t_str = 6.0 / 0.2  # duration of a straight
    t_arc = math.pi * R_PAPER / 0.2  # duration of a half circle
    t1, t2, t3 = t_str, t_str + t_arc, 2 * t_str + t_arc  # joins
    straights = np.r_[np.linspace(0.1, t1 - 0.1, 20), np.linspace(t2 + 0.1, t3 - 0.1, 20)]
    curves = np.r_[np.linspace(t1 + 0.1, t2 - 0.1, 20), np.linspace(t3 + 0.1, rt.end_time - 0.1, 20)]
    xs, xc = rt.states(straights), rt.states(curves)
    np.testing.assert_allclose(xs[:, 5], 0.0, atol=1e-15)
    np.testing.assert_allclose(xc[:, 5], -0.13, rtol=1e-12)
    np.testing.assert_allclose(np.r_[xs[:, 3], xc[:, 3]], 0.2)
    np.testing.assert_allclose(np.r_[xs[:, 4], xc[:, 4]], 0.0)
    # first straight heads east along N = 0, then turns right (south)
    np.testing.assert_allclose(xs[:20, 1], 0.0, atol=1e-12)
    np.testing.assert_allclose(xs[:20, 0], 0.2 * straights[:20], rtol=1e-12)
    assert rt.state(t_str + t_arc / 2)[1] < -R_PAPER + 1e-9  # south of the start


def test_racetrack_closed_and_unwrapped() -> None:
    rt = Racetrack()
    x_end = rt.state(rt.end_time)
    np.testing.assert_allclose(x_end[:2], [0.0, 0.0], atol=1e-9)
    assert x_end[2] == pytest.approx(-TWO_PI, abs=1e-12)
    psi = rt.states(np.linspace(0, rt.end_time, 2001))[:, 2]
    assert np.all(np.diff(psi) <= 1e-15)  # monotone, never wrapped
    assert np.max(np.abs(np.diff(psi))) < 0.01


def test_racetrack_bounding_box_fits() -> None:
    p = Racetrack().points(0.01)
    size = p.max(axis=0) - p.min(axis=0)
    assert size[0] <= 12.0 and size[1] <= 6.0
    np.testing.assert_allclose(size, [6.0 + 2 * R_PAPER, 2 * R_PAPER], atol=1e-3)
    np.testing.assert_allclose(p[0], [0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(p[-1], [0.0, 0.0], atol=1e-9)
    assert np.max(np.hypot(*np.diff(p, axis=0).T)) <= 0.01 + 1e-12


def test_racetrack_ccw_is_mirror_of_cw() -> None:
    cw, ccw = Racetrack(direction="cw"), Racetrack(direction="ccw")
    t = np.linspace(-1.0, cw.end_time + 1.0, 777)
    a, b = cw.states(t), ccw.states(t)
    np.testing.assert_allclose(b[:, 0], a[:, 0], atol=1e-12)
    np.testing.assert_allclose(b[:, 1], -a[:, 1], atol=1e-12)
    np.testing.assert_allclose(b[:, 2], -a[:, 2], atol=1e-12)
    np.testing.assert_allclose(b[:, 5], -a[:, 5], atol=1e-12)
    assert ccw.state(ccw.end_time)[2] == pytest.approx(TWO_PI)


def test_racetrack_laps_and_start_pose() -> None:
    one, two = Racetrack(), Racetrack(laps=2)
    assert two.end_time == pytest.approx(2 * one.end_time)
    t = np.linspace(0.0, one.end_time, 300)
    a, b = one.states(t), two.states(t + one.end_time)
    np.testing.assert_allclose(b[:, :2], a[:, :2], atol=1e-9)
    np.testing.assert_allclose(b[:, 2], a[:, 2] - TWO_PI, atol=1e-12)
    assert two.state(two.end_time)[2] == pytest.approx(-2 * TWO_PI)
    # a moved and rotated start pose moves the whole path rigidly
    E0, N0, p0 = 3.0, -2.0, 0.7
    moved = Racetrack(start=(E0, N0, p0))
    m = moved.states(t)
    Rm = _rot(np.full(len(t), p0))
    expect = np.einsum("nij,nj->ni", Rm, a[:, :2]) + [E0, N0]
    np.testing.assert_allclose(m[:, :2], expect, atol=1e-9)
    np.testing.assert_allclose(m[:, 2], a[:, 2] + p0, atol=1e-12)


def test_hold_before_start_and_after_end() -> None:
    rt = Racetrack(start=(1.0, 2.0, 0.5))
    for t in (-5.0, -1e-9):
        np.testing.assert_allclose(rt.state(t), [1.0, 2.0, 0.5, 0, 0, 0], atol=1e-12)
    final = rt.state(rt.end_time)
    for t in (rt.end_time + 1e-6, rt.end_time + 100.0):
        x = rt.state(t)
        np.testing.assert_allclose(x[:3], final[:3], atol=1e-12)
        np.testing.assert_array_equal(x[3:], 0.0)
    np.testing.assert_allclose(rt.state(0.0)[3], 0.2)


def test_kinematic_consistency_all_paths() -> None:
    refs = [
        Racetrack(),
        Racetrack(direction="ccw", laps=2, start=(1, 1, 2.0)),
        FigureEight(),
        Waypoints([[0, 0], [4, 0], [4, 3], [-1, 5]], corner_radius=0.8),
    ]
    for i, ref in enumerate(refs):
        assert_kinematic_consistency(ref, _interior_times(ref, 300, seed=i))


# ---------------------------------------------------- states / state / sample
def test_state_states_sample_agree() -> None:
    rt = Racetrack(laps=2, start=(0.5, -0.3, 1.0))
    t = np.random.default_rng(1).uniform(-10, rt.end_time + 10, 500)
    S = rt.states(t)
    assert S.shape == (500, 6)
    np.testing.assert_allclose(np.array([rt.state(x) for x in t]), S, atol=1e-12)
    t0, N, Ts = 37.3, 15, 0.2
    smp = rt.sample(t0, N, Ts)
    assert smp.shape == (N + 1, 6)
    np.testing.assert_allclose(smp, rt.states(t0 + Ts * np.arange(N + 1)), atol=1e-12)
    # horizon running past the end: trailing samples hold the final pose at rest
    tail = rt.sample(rt.end_time - 1.0, 15, 0.2)
    np.testing.assert_array_equal(tail[6:, 3:], 0.0)
    np.testing.assert_allclose(tail[6:, :3], np.tile(rt.state(rt.end_time)[:3], (10, 1)), atol=1e-12)
    assert rt.state(1.0).shape == (6,)


# --------------------------------------------------------------- cross_track
def test_cross_track_zero_on_path_and_normal_offsets() -> None:
    rt = Racetrack()
    p = rt.points(0.05)
    np.testing.assert_allclose(rt.cross_track(p[:, 0], p[:, 1]), 0.0, atol=1e-12)
    # offset along the left normal of the reference heading
    t = _interior_times(rt, 200, seed=3)
    x = rt.states(t)
    nrm = np.stack([-np.sin(x[:, 2]), np.cos(x[:, 2])], 1)
    for d in (0.3, -0.3, 1.0):
        q = x[:, :2] + d * nrm
        np.testing.assert_allclose(rt.cross_track(q[:, 0], q[:, 1]), abs(d), atol=1e-9)
    # centres of the half circles: distance = radius
    centres = np.array([[6.0, -R_PAPER], [0.0, -R_PAPER]])
    np.testing.assert_allclose(rt.cross_track(centres[:, 0], centres[:, 1]), R_PAPER, rtol=1e-12)
    # far point beyond the east end: distance to the circle
    np.testing.assert_allclose(rt.cross_track(6.0 + 5.0, -R_PAPER), 5.0 - R_PAPER, rtol=1e-12)
    # broadcasting keeps the input shape
    assert rt.cross_track(np.zeros((3, 4)), 0.0).shape == (3, 4)


def test_cross_track_arc_endpoints() -> None:
    # quarter circle (left turn) from (0,0) heading east, centre (0,1), ends at (1,1)
    ref = Reference([(math.pi / 2, 1.0)], speed=1.0)
    np.testing.assert_allclose(ref.state(ref.end_time)[:2], [1.0, 1.0], atol=1e-12)
    # point outside the arc's angular range: nearest is an endpoint, not the circle
    np.testing.assert_allclose(ref.cross_track(-1.0, 1.0), math.hypot(1.0, 1.0), rtol=1e-12)
    np.testing.assert_allclose(ref.cross_track(-0.5, -0.5), math.hypot(0.5, 0.5), rtol=1e-12)
    np.testing.assert_allclose(ref.cross_track(2.0, 1.0), 1.0, rtol=1e-12)  # within the sweep


def test_cross_track_line_segment_ends() -> None:
    ref = Reference([(2.0, 0.0)], speed=1.0, start=(0, 0, 0))
    d = ref.cross_track(np.array([1.0, -3.0, 5.0, 1.0]), np.array([0.5, 0.0, 4.0, -2.0]))
    np.testing.assert_allclose(d, [0.5, 3.0, 5.0, 2.0], rtol=1e-12)


# --------------------------------------------------------------- FigureEight
def test_figure_eight_shape() -> None:
    f8 = FigureEight(radius=1.5, start=(2.0, 1.0, 0.3))
    assert f8.length == pytest.approx(2 * TWO_PI * 1.5)
    x_end = f8.state(f8.end_time)
    np.testing.assert_allclose(x_end[:3], [2.0, 1.0, 0.3], atol=1e-9)
    half = f8.state(f8.end_time / 2)  # crossing point between the two circles
    np.testing.assert_allclose(half[:3], [2.0, 1.0, 0.3 + TWO_PI], atol=1e-9)
    psi = f8.states(np.linspace(0, f8.end_time, 1001))[:, 2]
    assert psi.max() == pytest.approx(0.3 + TWO_PI, abs=1e-9)
    assert f8.state(0.25 * f8.end_time)[5] == pytest.approx(0.2 / 1.5)
    assert f8.state(0.75 * f8.end_time)[5] == pytest.approx(-0.2 / 1.5)
    # first circle to the left of the start heading, second to the right
    left = np.array([-math.sin(0.3), math.cos(0.3)])
    c1, c2 = np.array([2.0, 1.0]) + 1.5 * left, np.array([2.0, 1.0]) - 1.5 * left
    p = f8.states(np.linspace(0, f8.end_time, 401))[:, :2]
    d = np.minimum(np.abs(np.hypot(*(p - c1).T) - 1.5), np.abs(np.hypot(*(p - c2).T) - 1.5))
    np.testing.assert_allclose(d, 0.0, atol=1e-9)
    np.testing.assert_allclose(f8.cross_track(*c1), 1.5, rtol=1e-12)
    assert FigureEight(laps=3).end_time == pytest.approx(3 * FigureEight().end_time)


# ----------------------------------------------------------------- Waypoints
SQUARE = np.array([[0.0, 0.0], [5.0, 0.0], [5.0, 5.0], [0.0, 5.0], [0.0, 0.0]])


def test_waypoints_square_continuity_and_end() -> None:
    wp = Waypoints(SQUARE, corner_radius=1.0)
    np.testing.assert_allclose(wp.start_pose, [0.0, 0.0, 0.0])
    # 4 legs of 5 m each shortened by 2 m, plus 3 quarter circles of radius 1
    assert wp.length == pytest.approx(4 * 5 - 3 * 2 + 3 * math.pi / 2)
    x_end = wp.state(wp.end_time)
    np.testing.assert_allclose(x_end[:2], [0.0, 0.0], atol=1e-9)
    assert x_end[2] == pytest.approx(3 * math.pi / 2)  # three left turns, unwrapped
    eps = 1e-9
    for seg in wp.segments[1:]:
        tj = seg.s0 / wp.speed
        a, b = wp.state(tj - eps), wp.state(tj + eps)
        np.testing.assert_allclose(a[:3], b[:3], atol=1e-8)
    kappas = [s.kappa for s in wp.segments]
    assert kappas == pytest.approx([0, 1, 0, 1, 0, 1, 0])
    # fillet midpoint distance to the corner: R (sqrt2 - 1)
    mid = wp.state((wp.segments[1].s0 + wp.segments[1].length / 2) / wp.speed)
    assert math.hypot(mid[0] - 5.0, mid[1]) == pytest.approx(math.sqrt(2) - 1)
    np.testing.assert_allclose(wp.cross_track(SQUARE[1:4, 0], SQUARE[1:4, 1]), math.sqrt(2) - 1, rtol=1e-9)


def test_waypoints_right_turns_and_collinear() -> None:
    wp = Waypoints([[0, 0], [2, 0], [4, 0], [4, -3]], speed=0.5, corner_radius=0.5)
    assert [s.kappa for s in wp.segments] == pytest.approx([0, -2.0, 0])  # collinear legs merged
    assert wp.segments[0].length == pytest.approx(3.5)
    assert wp.state(wp.end_time)[2] == pytest.approx(-math.pi / 2)
    np.testing.assert_allclose(wp.state(wp.end_time)[:2], [4, -3], atol=1e-9)
    # two waypoints only: a straight line
    line = Waypoints([[1, 1], [4, 5]])
    assert line.length == pytest.approx(5.0)
    assert line.start_pose[2] == pytest.approx(math.atan2(4, 3))


def test_waypoints_fillet_exactly_fits() -> None:
    # 90 deg corners: tangent length = R; shared 5 m leg gives each corner 2.5 m
    wp = Waypoints(SQUARE, corner_radius=2.5)
    np.testing.assert_allclose(wp.state(wp.end_time)[:2], [0, 0], atol=1e-9)
    # single corner may use a whole leg
    Waypoints([[0, 0], [1, 0], [1, 1]], corner_radius=1.0)


def test_waypoints_errors() -> None:
    with pytest.raises(ValueError, match=r"corner 1.*corner_radius <= 2\.5"):
        Waypoints(SQUARE, corner_radius=2.6)
    with pytest.raises(ValueError, match=r"corner 1.*<= 1\b"):
        Waypoints([[0, 0], [1, 0], [1, 5]], corner_radius=1.2)
    with pytest.raises(ValueError, match="waypoint 1"):
        Waypoints([[0, 0], [1, 0], [-1, 0]])
    with pytest.raises(ValueError, match="index 1 and 2"):
        Waypoints([[0, 0], [1, 0], [1, 0], [2, 2]])
    for bad in ([[0, 0]], [0, 1, 2], [[0, 0, 0], [1, 1, 1]], [[0, 0], [np.nan, 1]]):
        with pytest.raises(ValueError, match="points"):
            Waypoints(bad)
    with pytest.raises(ValueError, match=r"corner_radius must be > 0 .*got -1"):
        Waypoints(SQUARE, corner_radius=-1)


# ---------------------------------------------------------------- validation
@pytest.mark.parametrize(
    ("factory", "pattern"),
    [
        (lambda: Racetrack(radius=-1.0), r"Racetrack: radius must be > 0 .*\(got -1\.0\)"),
        (lambda: Racetrack(radius=0.0), r"radius must be > 0"),
        (lambda: Racetrack(speed=0.0), r"Racetrack: speed must be > 0 .*got 0\.0"),
        (lambda: Racetrack(speed=math.inf), r"speed must be > 0 and finite"),
        (lambda: Racetrack(speed=math.nan), r"speed"),
        (lambda: Racetrack(straight=-1.0), r"straight must be >= 0 .*got -1\.0"),
        (lambda: Racetrack(laps=0), r"laps must be an integer >= 1 \(got 0\)"),
        (lambda: Racetrack(laps=1.5), r"laps must be an integer >= 1 \(got 1\.5\)"),
        (lambda: Racetrack(laps=True), r"laps"),
        (lambda: Racetrack(direction="left"), r"direction must be one of 'cw', 'ccw' \(got 'left'\)"),
        (lambda: Racetrack(start=(0.0, math.nan, 0.0)), r"Racetrack: start must be 3 finite"),
        (lambda: Racetrack(start=(0.0, 0.0)), r"start"),
        (lambda: FigureEight(radius=-2), r"FigureEight: radius must be > 0 .*got -2"),
        (lambda: FigureEight(laps=0), r"FigureEight: laps"),
        (lambda: FigureEight(speed=-0.1), r"FigureEight: speed"),
        (lambda: Waypoints(SQUARE, speed=0), r"Waypoints: speed"),
        (lambda: Reference([(0.0, 1.0)]), r"length must be > 0"),
    ],
)
def test_validation_errors(factory, pattern) -> None:
    with pytest.raises(ValueError, match=pattern):
        factory()


def test_straight_zero_gives_circle() -> None:
    c = Racetrack(straight=0.0, radius=2.0)
    assert len(c.segments) == 1  # the two half circles merge into one full circle
    assert c.length == pytest.approx(TWO_PI * 2.0)
    np.testing.assert_allclose(c.cross_track(0.0, -2.0), 2.0)


# ---------------------------------------------------------- property-based
@settings(max_examples=40, deadline=None)
@given(
    speed=st.floats(0.05, 3.0),
    radius=st.floats(0.2, 20.0),
    straight=st.floats(0.0, 30.0),
    E0=st.floats(-100, 100),
    N0=st.floats(-100, 100),
    psi0=st.floats(-10.0, 10.0),
    ccw=st.booleans(),
    seed=st.integers(0, 2**16),
)
def test_property_kinematic_consistency(speed, radius, straight, E0, N0, psi0, ccw, seed) -> None:
    rt = Racetrack(straight, radius, speed, "ccw" if ccw else "cw", 1, (E0, N0, psi0))
    t = _interior_times(rt, 50, seed, margin=1e-3)
    assert_kinematic_consistency(rt, t, h=1e-4, tol=1e-6 * max(1.0, speed))
    x_end = rt.state(rt.end_time)
    np.testing.assert_allclose(x_end[:2], [E0, N0], atol=1e-8 * (1 + radius + straight))
    assert x_end[2] == pytest.approx(psi0 + (TWO_PI if ccw else -TWO_PI), abs=1e-9)
    np.testing.assert_allclose(rt.states(t)[:, 3], speed)
    p = rt.states(t)[:, :2]
    np.testing.assert_allclose(rt.cross_track(p[:, 0], p[:, 1]), 0.0, atol=1e-8)


@settings(max_examples=25, deadline=None)
@given(
    pts=st.lists(st.tuples(st.floats(-20, 20), st.floats(-20, 20)), min_size=2, max_size=6),
    radius=st.floats(0.01, 2.0),
)
def test_property_waypoints_end_at_last_point(pts, radius) -> None:
    try:
        wp = Waypoints(pts, corner_radius=radius)
    except ValueError:
        return  # duplicates, reversals or fillets that do not fit are rejected
    x_end = wp.state(wp.end_time)
    np.testing.assert_allclose(x_end[:2], pts[-1], atol=1e-7)
    np.testing.assert_allclose(wp.state(0.0)[:2], pts[0], atol=1e-12)
    t = _interior_times(wp, 40, seed=0, margin=1e-3)
    if len(t):
        assert_kinematic_consistency(wp, t, tol=1e-5)
