"""Time-parametrised path references for path-tracking controllers.

A reference is a chain of constant-curvature segments (straight lines and
circular arcs) traversed at a constant speed, so that the arc length is
``s = speed * t``.  The reference state at time ``t`` is

``x_r(t) = [E(s), N(s), psi(s), speed, 0, kappa(s) * speed]``

in the ENU world frame (E east, N north, heading ``psi`` from east,
counter-clockwise positive).  ``psi`` is *unwrapped* (continuous), ``kappa``
is the signed curvature (positive = left/CCW turn, negative = right/CW turn).
Before ``t = 0`` the start pose is held, after :attr:`Reference.end_time` the
final pose is held, both with zero velocity.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Iterable, Sequence
from typing import NamedTuple

import numpy as np

__all__ = ["Segment", "Reference", "Racetrack", "FigureEight", "Waypoints"]

_TWO_PI = 2.0 * math.pi
_MIN_LEN = 1e-12  # segments shorter than this are dropped


class Segment(NamedTuple):
    """One constant-curvature piece of a path: start arc length ``s0`` (m),
    ``length`` (m), signed curvature ``kappa`` (1/m, 0 = line, > 0 = left
    turn) and start pose ``E0, N0, psi0`` (m, m, rad, ``psi0`` unwrapped)."""

    s0: float
    length: float
    kappa: float
    E0: float
    N0: float
    psi0: float


def _check_real(cls: str, name: str, value: float, lower: float, strict: bool) -> float:
    """Return ``float(value)`` if finite and ``> lower`` (strict) / ``>= lower``."""
    rng = f"{'>' if strict else '>='} {lower:g}"
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = math.nan
    if not (math.isfinite(v) and (v > lower if strict else v >= lower)):
        raise ValueError(f"{cls}: {name} must be {rng} and finite (got {value!r})")
    return v


def _check_positive(cls: str, name: str, value: float) -> float:
    return _check_real(cls, name, value, 0.0, True)


def _check_laps(cls: str, laps: int) -> int:
    ok = not isinstance(laps, bool)
    try:
        ok = ok and math.isfinite(float(laps)) and float(laps) == int(laps) and int(laps) >= 1
    except (TypeError, ValueError, OverflowError):
        ok = False
    if not ok:
        raise ValueError(f"{cls}: laps must be an integer >= 1 (got {laps!r})")
    return int(laps)


def _check_start(cls: str, start: Iterable[float]) -> tuple[float, float, float]:
    try:
        arr = np.asarray(start, dtype=float)
    except (TypeError, ValueError):
        arr = np.array([np.nan])
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{cls}: start must be 3 finite numbers (E0, N0, psi0) (got {start!r})")
    return float(arr[0]), float(arr[1]), float(arr[2])


class Reference:
    """Constant-speed reference along a chain of line/arc segments.

    Parameters
    ----------
    pieces : sequence of (length, kappa)
        Segment lengths (m, >= 0) and signed curvatures (1/m) in traversal
        order.  Zero-length pieces are dropped and consecutive pieces of
        equal curvature merged; the total length must be > 0.
    speed : float
        Constant path speed (m/s), > 0.
    start : tuple of float
        Start pose ``(E0, N0, psi0)``.

    Notes
    -----
    Segment start poses are obtained by exact integration of the
    constant-curvature kinematics, so position and heading are continuous.
    """

    _name = "Reference"

    def __init__(
        self,
        pieces: Sequence[tuple[float, float]],
        speed: float = 0.2,
        start: Iterable[float] = (0.0, 0.0, 0.0),
    ) -> None:
        cls = self._name
        self.speed: float = _check_positive(cls, "speed", speed)
        E, N, psi = _check_start(cls, start)
        self._start = np.array([E, N, psi])
        rows = []
        s = 0.0
        for i, (L, k) in enumerate(pieces):
            L, k = float(L), float(k)
            if not (math.isfinite(L) and L >= 0.0) or not math.isfinite(k):
                raise ValueError(
                    f"{cls}: piece {i} needs finite length >= 0 and finite curvature "
                    f"(got length={L!r}, kappa={k!r})"
                )
            if L < _MIN_LEN:
                continue
            if rows and rows[-1][2] == k:  # same curvature: extend previous segment
                s_p, L_p, _, E_p, N_p, psi_p = rows[-1]
                rows[-1] = (s_p, L_p + L, k, E_p, N_p, psi_p)
                E, N, psi = self._advance(E_p, N_p, psi_p, k, L_p + L)
            else:
                rows.append((s, L, k, E, N, psi))
                E, N, psi = self._advance(E, N, psi, k, L)
            s += L
        if not rows:
            raise ValueError(f"{cls}: total path length must be > 0 (got {s!r})")
        self._length = s
        self._end = np.array([E, N, psi])
        tab = np.array(rows, dtype=float)
        self._seg = tab
        # Split points for segment lookup: searchsorted on the interior starts
        # gives an index in [0, nseg - 1] for any s without clipping.
        self._s_split = np.ascontiguousarray(tab[1:, 0])
        # Position uses 2 sin(k ds / 2) / k, which equals ds for a line when a
        # tiny power-of-two "curvature" replaces 0 (sin(x) == x for tiny x and
        # the reciprocal is exact), so lines and arcs share one formula.
        kpos = np.where(tab[:, 2] == 0.0, 2.0**-100, tab[:, 2])
        # rows: s0, E0, N0, psi0, kappa, kappa / 2, kpos / 2, 2 / kpos
        k = tab[:, 2]
        self._tabT = np.ascontiguousarray(
            np.vstack([tab[:, 0], tab[:, 3], tab[:, 4], tab[:, 5], k, 0.5 * k, 0.5 * kpos, 2.0 / kpos])
        )
        self._rows = [tuple(map(float, row)) for row in tab]  # for the scalar path
        self._split_list = [float(x) for x in self._s_split]
        self._aranges: dict[int, np.ndarray] = {}
        # geometrically distinct segments (repeated laps overlap) for cross_track
        geo: dict[tuple[float, ...], tuple[float, ...]] = {}
        for row in self._rows:
            key = tuple(round(x, 9) for x in (*row[1:5], row[5] % _TWO_PI))
            geo.setdefault(key, row)
        self._geo = list(geo.values())
        self._nseg = len(rows)
        self._end_time = s / self.speed

    @staticmethod
    def _advance(E: float, N: float, psi: float, k: float, s: float) -> tuple[float, float, float]:
        half = 0.5 * k * s
        sc = s if half == 0.0 else s * math.sin(half) / half
        return (E + sc * math.cos(psi + half), N + sc * math.sin(psi + half), psi + k * s)

    @property
    def length(self) -> float:
        """Total path length (m)."""
        return self._length

    @property
    def end_time(self) -> float:
        """Time at which the end of the path is reached, ``length / speed`` (s)."""
        return self._end_time

    @property
    def start_pose(self) -> np.ndarray:
        """Start pose ``[E0, N0, psi0]``, shape (3,)."""
        return self._start.copy()

    @property
    def end_pose(self) -> np.ndarray:
        """Final pose ``[E, N, psi]`` (psi unwrapped), shape (3,)."""
        return self._end.copy()

    @property
    def segments(self) -> list[Segment]:
        """The segments of the path in traversal order."""
        return [Segment(*map(float, row)) for row in self._seg]

    def _eval(self, t: np.ndarray) -> np.ndarray:
        """Reference states at the 1-D float array of times ``t``, shape (n, 6)."""
        tc = np.minimum(np.maximum(t, 0.0), self._end_time)
        s = np.minimum(tc * self.speed, self._length)
        seg = self._tabT[:, np.searchsorted(self._s_split, s, "right")]
        ds = s - seg[0]
        hd = seg[5] * ds  # heading change to the chord direction
        sc = np.sin(seg[6] * ds) * seg[7]  # chord length 2 sin(k ds / 2) / k
        mid = seg[3] + hd
        k = seg[4]
        # u = speed for 0 <= t <= end_time, 0 while a pose is held
        u = self.speed * (tc == t)
        out = np.array(
            [seg[1] + sc * np.cos(mid), seg[2] + sc * np.sin(mid), mid + hd, u, 0.0 * u, k * u + 0.0]
        )
        return np.ascontiguousarray(out.T)

    def states(self, t: np.ndarray) -> np.ndarray:
        """Reference states at the times ``t``.

        Parameters
        ----------
        t : array_like, shape (n,)
            Times (s).  Times outside ``[0, end_time]`` hold the start/final
            pose with zero velocity.

        Returns
        -------
        numpy.ndarray, shape (n, 6)
            Rows ``[E, N, psi, u, v, r]``.
        """
        return self._eval(np.asarray(t, dtype=float).reshape(-1))

    def state(self, t: float) -> np.ndarray:
        """Reference state ``[E, N, psi, u, v, r]`` at time ``t``, shape (6,)."""
        t = float(t)
        moving = 0.0 <= t <= self._end_time
        s = min(max(t, 0.0) * self.speed, self._length)
        s0, _, k, E0, N0, psi0 = self._rows[bisect.bisect_right(self._split_list, s)]
        E, N, psi = self._advance(E0, N0, psi0, k, s - s0)
        u = self.speed if moving else 0.0
        return np.array([E, N, psi, u, 0.0, k * u + 0.0])

    def sample(self, t0: float, N: int, Ts: float) -> np.ndarray:
        """States at ``t0, t0 + Ts, ..., t0 + N * Ts`` (an MPC horizon).

        Parameters
        ----------
        t0 : float
            First sample time (s).
        N : int
            Number of steps (>= 0); ``N + 1`` states are returned.
        Ts : float
            Sampling period (s).

        Returns
        -------
        numpy.ndarray, shape (N + 1, 6)
        """
        ar = self._aranges.get(N)
        if ar is None:
            ar = self._aranges[N] = np.arange(N + 1, dtype=float)
        return self._eval(t0 + Ts * ar)

    def points(self, ds: float = 0.02) -> np.ndarray:
        """Dense polyline of the path for plotting.

        Parameters
        ----------
        ds : float
            Maximum spacing between consecutive points along the path (m).

        Returns
        -------
        numpy.ndarray, shape (M, 2)
            ``[E, N]`` points, including every segment join and both ends.
        """
        ds = _check_positive(self._name, "ds", ds)
        parts = []
        for s0, L, *_ in self._seg:
            n = max(1, math.ceil(L / ds))
            parts.append(s0 + np.linspace(0.0, L, n, endpoint=False))
        parts.append(np.array([self._length]))
        t = np.minimum(np.concatenate(parts), self._length) / self.speed
        return self._eval(t)[:, :2].copy()

    def cross_track(self, E: np.ndarray, N: np.ndarray) -> np.ndarray:
        """Unsigned distance from points to the nearest point of the path.

        Parameters
        ----------
        E, N : array_like
            Point coordinates (m), broadcastable to a common shape.

        Returns
        -------
        numpy.ndarray
            Distances (m), same shape as the broadcast inputs.
        """
        E, N = np.broadcast_arrays(np.asarray(E, dtype=float), np.asarray(N, dtype=float))
        shape = E.shape
        E = E.reshape(-1)
        N = N.reshape(-1)
        best = np.full(E.shape, np.inf)
        for _, L, k, E0, N0, psi0 in self._geo:
            c, sn = math.cos(psi0), math.sin(psi0)
            if k == 0.0:
                dx, dy = E - E0, N - N0
                a = np.clip(dx * c + dy * sn, 0.0, L)
                d = np.hypot(dx - a * c, dy - a * sn)
            else:
                R = 1.0 / abs(k)
                Ec, Nc = E0 - sn / k, N0 + c / k
                dx, dy = E - Ec, N - Nc
                rho = np.hypot(dx, dy)
                sweep = abs(k) * L
                if sweep >= _TWO_PI - 1e-12:
                    d = np.abs(rho - R)
                else:
                    phi0 = math.atan2(N0 - Nc, E0 - Ec)
                    # angle travelled from the start point, in the direction of motion
                    delta = np.mod(math.copysign(1.0, k) * (np.arctan2(dy, dx) - phi0), _TWO_PI)
                    E1, N1, _ = self._advance(E0, N0, psi0, k, L)
                    d_end = np.minimum(np.hypot(E - E0, N - N0), np.hypot(E - E1, N - N1))
                    d = np.where(delta <= sweep, np.abs(rho - R), d_end)
            np.minimum(best, d, out=best)
        return best.reshape(shape)

    def __repr__(self) -> str:
        name, n = type(self).__name__, self._nseg
        return f"{name}(length={self._length:.4g} m, speed={self.speed:.4g} m/s, segments={n})"


class Racetrack(Reference):
    """Stadium-shaped closed path (the paper's reference).

    Two straights of length ``straight`` joined by two half circles of radius
    ``radius``.  The path starts at ``start`` at the beginning of the first
    straight, heading ``psi0``.  With ``direction="cw"`` all turns are to the
    right (``r_ref = -speed / radius`` on the curves, 0 on the straights) and
    the loop lies to the right of the first straight; ``"ccw"`` is the mirror
    image.  Each lap changes ``psi`` by ``-2*pi`` (cw) or ``+2*pi`` (ccw).

    Parameters
    ----------
    straight : float
        Length of each straight (m), >= 0.
    radius : float
        Turn radius (m), > 0.  Default ``0.2 / 0.13`` gives
        ``r_ref = -0.13 rad/s`` at the default speed.
    speed : float
        Path speed (m/s), > 0.
    direction : {"cw", "ccw"}
        Turning direction.
    laps : int
        Number of laps, >= 1.
    start : tuple of float
        Start pose ``(E0, N0, psi0)``.
    """

    _name = "Racetrack"

    def __init__(
        self,
        straight: float = 6.0,
        radius: float = 0.2 / 0.13,
        speed: float = 0.2,
        direction: str = "cw",
        laps: int = 1,
        start: tuple[float, float, float] = (0.0, 0.0, 0.0),
    ) -> None:
        cls = self._name
        straight = _check_real(cls, "straight", straight, 0.0, False)
        radius = _check_positive(cls, "radius", radius)
        laps = _check_laps(cls, laps)
        if direction not in ("cw", "ccw"):
            raise ValueError(f"{cls}: direction must be one of 'cw', 'ccw' (got {direction!r})")
        k = (-1.0 if direction == "cw" else 1.0) / radius
        arc = math.pi * radius
        lap = [(straight, 0.0), (arc, k), (straight, 0.0), (arc, k)]
        super().__init__(lap * laps, speed=speed, start=start)
        self.straight = straight
        self.radius = radius
        self.direction = direction
        self.laps = laps


class FigureEight(Reference):
    """Figure-eight made of two tangent circles of equal radius.

    From the start pose the path first runs a full counter-clockwise circle
    (left turn, centre at ``radius`` to the left of the start), then a full
    clockwise circle (right turn, centre at ``radius`` to the right).  Both
    circles touch at the start point, where their headings coincide, so the
    path is C1-continuous; ``psi`` rises by ``2*pi`` then falls back by
    ``2*pi`` each lap.  The curvature jumps from ``+1/radius`` to
    ``-1/radius`` at the crossing.

    Parameters
    ----------
    radius : float
        Circle radius (m), > 0.
    speed : float
        Path speed (m/s), > 0.
    laps : int
        Number of laps, >= 1.
    start : tuple of float
        Start pose ``(E0, N0, psi0)`` (the crossing point).
    """

    _name = "FigureEight"

    def __init__(
        self,
        radius: float = 1.5,
        speed: float = 0.2,
        laps: int = 1,
        start: tuple[float, float, float] = (0.0, 0.0, 0.0),
    ) -> None:
        cls = self._name
        radius = _check_positive(cls, "radius", radius)
        laps = _check_laps(cls, laps)
        circ = _TWO_PI * radius
        lap = [(circ, 1.0 / radius), (circ, -1.0 / radius)]
        super().__init__(lap * laps, speed=speed, start=start)
        self.radius = radius
        self.laps = laps


class Waypoints(Reference):
    """Polyline through waypoints with filleted (rounded) corners.

    Each interior corner is replaced by a circular arc of radius
    ``corner_radius`` tangent to both adjacent legs.  The path starts at the
    first waypoint, heading along the first leg, and ends exactly at the last
    waypoint.  Collinear interior waypoints get no arc.

    Parameters
    ----------
    points : array_like, shape (K, 2)
        Waypoints ``[E, N]``, ``K >= 2``, finite.
    speed : float
        Path speed (m/s), > 0.
    corner_radius : float
        Fillet radius (m), > 0.

    Raises
    ------
    ValueError
        On bad parameters, consecutive duplicate waypoints, a 180 degree
        reversal at a waypoint, or a fillet that does not fit.  A fillet at
        corner ``i`` needs the tangent length ``corner_radius * tan(|theta_i|/2)``
        on both adjacent legs; a leg whose other end is also a (turning) corner
        gives each corner at most half of its length.
    """

    _name = "Waypoints"

    def __init__(self, points: np.ndarray, speed: float = 0.2, corner_radius: float = 0.5) -> None:
        cls = self._name
        try:
            P = np.asarray(points, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"{cls}: points must be a numeric array of shape (K, 2)") from None
        if P.ndim != 2 or P.shape[1] != 2 or P.shape[0] < 2:
            raise ValueError(f"{cls}: points must have shape (K, 2) with K >= 2 (got {P.shape})")
        if not np.all(np.isfinite(P)):
            raise ValueError(f"{cls}: points must be finite")
        R = _check_positive(cls, "corner_radius", corner_radius)
        D = np.diff(P, axis=0)
        legs = np.hypot(D[:, 0], D[:, 1])
        for j, lj in enumerate(legs):
            if lj <= 1e-12 * max(1.0, float(np.abs(P).max())):
                raise ValueError(
                    f"{cls}: consecutive duplicate waypoints at index {j} and {j + 1} ({P[j].tolist()})"
                )
        heading = np.arctan2(D[:, 1], D[:, 0])
        K = P.shape[0]
        theta = np.zeros(K)  # signed turn angle at each waypoint (0 at the ends)
        for i in range(1, K - 1):
            th = (heading[i] - heading[i - 1] + math.pi) % _TWO_PI - math.pi
            if abs(abs(th) - math.pi) < 1e-9:
                raise ValueError(
                    f"{cls}: path reverses direction (180 deg turn) at waypoint {i} ({P[i].tolist()})"
                )
            theta[i] = 0.0 if abs(th) < 1e-9 else th
        tang = R * np.tan(0.5 * np.abs(theta))
        turning = theta != 0.0

        def avail(leg: int, other: int) -> float:
            return legs[leg] * (0.5 if turning[other] else 1.0)

        for i in range(1, K - 1):
            if not turning[i]:
                continue
            a = min(avail(i - 1, i - 1), avail(i, i + 1))
            if tang[i] > a * (1.0 + 1e-12):
                rmax = a / math.tan(0.5 * abs(theta[i]))
                raise ValueError(
                    f"{cls}: corner_radius={R!r} does not fit at corner {i} "
                    f"(waypoint {P[i].tolist()}); the allowed range there is "
                    f"0 < corner_radius <= {rmax:.6g}"
                )
        pieces: list[tuple[float, float]] = []
        for j in range(K - 1):
            pieces.append((max(0.0, legs[j] - tang[j] - tang[j + 1]), 0.0))
            if j + 1 < K - 1 and turning[j + 1]:
                pieces.append((R * abs(theta[j + 1]), math.copysign(1.0 / R, theta[j + 1])))
        super().__init__(pieces, speed=speed, start=(P[0, 0], P[0, 1], heading[0]))
        self.waypoints = P.copy()
        self.corner_radius = R
