"""Planar obstacles and the arm's clearance from them.

An obstacle is a closed disc (:class:`Circle`) or a closed, strictly convex polygon
(:class:`ConvexPolygon`) in the task frame O-XY. The arm is seen as its three links,
each the straight segment from its joint to the next joint (link 3: to its tip), as in
:func:`link_segments`.

Distance semantics
------------------
:func:`clearance` reports the Euclidean distance between point sets: the smallest
distance between a point of a link segment and a point of an obstacle. It is never
negative: a link that touches, crosses or lies inside an obstacle is at distance 0.0
(no penetration depth is reported). A configuration is therefore collision-free if and
only if its clearance is > 0. Lengths are in m and angles in rad.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from numbers import Real
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planner.arm.kinematics import arm_points
from planner.arm.manipulator import BASE_POINT, JOINT2_POINT, JOINT3_POINT, TIP_POINT, Arm
from planner.core.arguments import finite_stack
from planner.errors import InvalidInputError

__all__ = [
    "BLOCK_ELEMENTS",
    "COLLINEAR_SINE",
    "CULL_SLACK",
    "PAIR_ELEMENTS",
    "Circle",
    "Clearance",
    "ConvexPolygon",
    "Obstacle",
    "clearance",
    "link_segments",
    "outline",
]

FloatArray = NDArray[np.float64]
"""Array of float64 values."""

COLLINEAR_SINE = 1e-9
"""Smallest ``|sin|`` of the turn at a polygon vertex: a flatter corner lies within 1e-9
edge lengths of its neighbours' line, which roundoff alone can produce in coordinates
~1e7 times the edges, so it is taken as collinear."""

CULL_SLACK = 1e-9
"""Margin, m, by which a link-polygon pair's lower bound may exceed the sample's best
upper bound and still be computed exactly: covers roundoff in both bounds (~1e-15 m)."""

BLOCK_ELEMENTS = 12_000
"""Link-obstacle pairs per block of samples: keeps each temporary array under ~100 kB,
below glibc's default mmap threshold (128 kB), so temporaries are reused from the heap
instead of page-faulted in afresh (about twice as fast for N = 5000, 20 discs)."""

PAIR_ELEMENTS = 12_000
"""Link-polygon-vertex triples per batch of exact pair distances (see BLOCK_ELEMENTS)."""

_ARGUMENT = "obstacles"


def _point(value: Any, what: str) -> tuple[float, float]:
    """Two finite real numbers as a float pair, or InvalidInputError on ``obstacles``."""
    if (
        isinstance(value, str | bytes)
        or not isinstance(value, Sequence | np.ndarray)
        or len(value) != 2
        or not all(isinstance(v, Real) and not isinstance(v, bool) for v in value)
    ):
        raise InvalidInputError(
            f"{what} must be two real numbers (m), got {value!r}", argument=_ARGUMENT
        )
    x, y = float(value[0]), float(value[1])
    if not (math.isfinite(x) and math.isfinite(y)):
        raise InvalidInputError(f"{what} must be finite, got {(x, y)!r}", argument=_ARGUMENT)
    return x, y


@dataclass(frozen=True, kw_only=True)
class Circle:
    """Closed disc.

    Parameters
    ----------
    center : tuple of two float, m
        Centre in the task frame O-XY.
    radius : float, m
        Radius; must be positive.

    Raises
    ------
    InvalidInputError
        If ``center`` is not two finite numbers or ``radius`` not a finite number > 0;
        the error's ``argument`` is ``"obstacles"``.
    """

    center: tuple[float, float]
    radius: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _point(self.center, "circle center"))
        radius = self.radius
        if isinstance(radius, bool) or not isinstance(radius, Real):
            raise InvalidInputError(
                f"circle radius must be a real number (m), got {radius!r}", argument=_ARGUMENT
            )
        r = float(radius)
        if not (math.isfinite(r) and r > 0.0):
            raise InvalidInputError(
                f"circle radius must be finite and > 0 (m), got {r!r}", argument=_ARGUMENT
            )
        object.__setattr__(self, "radius", r)


@dataclass(frozen=True, kw_only=True)
class ConvexPolygon:
    """Closed, strictly convex polygon.

    Parameters
    ----------
    vertices : tuple of (float, float), m
        At least three corners in order around the boundary, either orientation; stored
        counter-clockwise (reversed if given clockwise). Every turn must be strictly
        convex (no collinear or repeated vertices) and the boundary must wind once
        (no star polygons).

    Raises
    ------
    InvalidInputError
        If a vertex is not two finite numbers, there are fewer than three, or the
        polygon is not strictly convex; the error's ``argument`` is ``"obstacles"``.
    """

    vertices: tuple[tuple[float, float], ...]

    def __post_init__(self) -> None:
        raw = self.vertices
        if isinstance(raw, str | bytes) or not isinstance(raw, Sequence | np.ndarray):
            raise InvalidInputError(
                f"polygon vertices must be a sequence of (x, y) pairs, got {raw!r}",
                argument=_ARGUMENT,
            )
        points = [_point(v, "polygon vertex") for v in raw]
        if len(points) < 3:
            raise InvalidInputError(
                f"a polygon needs at least 3 vertices, got {len(points)}", argument=_ARGUMENT
            )
        xy = np.array(points)
        with np.errstate(over="ignore", invalid="ignore"):
            edges = np.roll(xy, -1, axis=0) - xy
            lengths = np.hypot(edges[:, 0], edges[:, 1])
        if not np.all(np.isfinite(lengths)):
            raise InvalidInputError(
                "polygon vertices are too large: their differences overflow float64",
                argument=_ARGUMENT,
            )
        if np.any(lengths == 0.0):
            raise InvalidInputError(
                "polygon has repeated consecutive vertices (a zero-length edge)",
                argument=_ARGUMENT,
            )
        following = np.roll(edges, -1, axis=0)
        cross = edges[:, 0] * following[:, 1] - edges[:, 1] * following[:, 0]
        dot = np.sum(edges * following, axis=1)
        sine = cross / (lengths * np.roll(lengths, -1))
        if not np.all(np.isfinite(sine)) or np.any(np.abs(sine) <= COLLINEAR_SINE):
            raise InvalidInputError(
                "polygon has collinear consecutive edges (a degenerate corner)",
                argument=_ARGUMENT,
            )
        turning = float(np.sum(np.arctan2(cross, dot)))
        if not (np.all(sine > 0.0) or np.all(sine < 0.0)) or abs(abs(turning) - 2 * math.pi) > 1e-6:
            raise InvalidInputError(
                "polygon is not convex: its corners must all turn the same way, once around",
                argument=_ARGUMENT,
            )
        if sine[0] < 0.0:
            points.reverse()
        object.__setattr__(self, "vertices", tuple(points))


Obstacle = Circle | ConvexPolygon
"""An obstacle in the task frame: a closed disc or a closed convex polygon."""


@dataclass(frozen=True, eq=False)
class Clearance:
    """Smallest distance between the arm's links and the obstacles over a motion.

    Attributes
    ----------
    distance : float, m
        Minimum over samples, links and obstacles of the link-obstacle distance; 0.0
        if some link touches or overlaps an obstacle, ``inf`` with no obstacles.
    sample : int or None
        Index of the sample where the minimum occurs (the first, on ties); None with no
        obstacles.
    link : int or None
        Link (1, 2 or 3) where the minimum occurs (the lowest, on ties); None with no
        obstacles.
    obstacle : int or None
        Index, in the list passed to :func:`clearance`, of the nearest obstacle to that
        link (the lowest, on ties); None with no obstacles.
    per_sample : ndarray, shape (N,), m
        Minimum over links and obstacles at each sample.
    """

    distance: float
    sample: int | None
    link: int | None
    obstacle: int | None
    per_sample: FloatArray

    @property
    def collision_free(self) -> bool:
        """Every link stays strictly clear of every obstacle at every sample."""
        return self.distance > 0.0

    @property
    def nearest(self) -> tuple[int, int, int] | None:
        """(sample, link, obstacle) of the minimum; None with no obstacles."""
        if self.sample is None or self.link is None or self.obstacle is None:
            return None
        return self.sample, self.link, self.obstacle


def link_segments(arm: Arm, q: ArrayLike) -> FloatArray:
    """The arm's three links as segments from joint to joint (link 3: joint 3 to tip).

    Parameters
    ----------
    arm : Arm
        The arm.
    q : array_like, shape (3,) or (N, 3), rad
        Relative joint angles.

    Returns
    -------
    ndarray, shape (3, 2, 2) or (N, 3, 2, 2), m
        ``segments[..., i, 0]`` is the start and ``segments[..., i, 1]`` the end of
        link ``i + 1`` in the task frame.

    Raises
    ------
    InvalidInputError
        If ``q`` has the wrong shape or is not finite.
    """
    states = finite_stack(q, "q", 3)
    points = _joint_points(arm, np.atleast_2d(states))
    segments = np.stack([points[:, :-1], points[:, 1:]], axis=2)
    return segments[0] if states.ndim == 1 else segments


def clearance(arm: Arm, q: ArrayLike, obstacles: Sequence[Obstacle]) -> Clearance:
    """Smallest distance between the arm's links and the obstacles over samples ``q``.

    The distance between a link and an obstacle is that between their point sets:
    0.0 when they touch, cross or one contains the other, never negative. The motion
    is collision-free if and only if ``clearance(...).distance > 0``.

    Parameters
    ----------
    arm : Arm
        The arm.
    q : array_like, shape (3,) or (N, 3), rad
        Relative joint angles at N >= 1 samples; one state counts as N = 1.
    obstacles : sequence of Circle or ConvexPolygon
        The obstacles, possibly empty.

    Returns
    -------
    Clearance
        The minimum, where it occurs, and the minimum at each sample.

    Raises
    ------
    InvalidInputError
        If ``q`` is malformed or empty, or ``obstacles`` holds anything but
        :class:`Circle` and :class:`ConvexPolygon`.

    Notes
    -----
    Discs are exact in closed form. Each link-polygon pair is first bounded by the
    polygon's circumscribed and inscribed discs about its vertex centroid; only pairs
    whose lower bound can beat the sample's best upper bound are computed exactly, so
    a far-away polygon costs about one point-segment distance per link. Samples are
    processed in blocks of about :data:`BLOCK_ELEMENTS` link-obstacle pairs.
    """
    states = np.atleast_2d(finite_stack(q, "q", 3))
    if states.shape[0] == 0:
        raise InvalidInputError("q must hold at least one sample", argument="q")
    if isinstance(obstacles, str | bytes) or not isinstance(obstacles, Sequence):
        raise InvalidInputError(
            f"obstacles must be a sequence of Circle or ConvexPolygon, got {obstacles!r}",
            argument=_ARGUMENT,
        )
    circles: list[Circle] = []
    circle_index: list[int] = []
    polygons: list[ConvexPolygon] = []
    polygon_index: list[int] = []
    for index, obstacle in enumerate(obstacles):
        if isinstance(obstacle, Circle):
            circles.append(obstacle)
            circle_index.append(index)
        elif isinstance(obstacle, ConvexPolygon):
            polygons.append(obstacle)
            polygon_index.append(index)
        else:
            raise InvalidInputError(
                f"obstacles[{index}] must be a Circle or ConvexPolygon, got {obstacle!r}",
                argument=_ARGUMENT,
            )
    n = states.shape[0]
    if not obstacles:
        return Clearance(math.inf, None, None, None, np.full(n, math.inf))
    links = _Links.build(arm, states)
    discs = _DiscTable.build(circles) if circles else None
    table = _PolygonTable.build(polygons) if polygons else None

    # Phase 1, by blocks of samples: discs exactly; polygons bounded, and the pairs that
    # may hold their sample's minimum listed for phase 2.
    per_sample = np.full(n, math.inf)
    pair_polygons: list[NDArray[np.intp]] = []
    pair_links: list[NDArray[np.intp]] = []
    step = max(1, BLOCK_ELEMENTS // (3 * len(obstacles)))
    for lo in range(0, n, step):
        block = links.samples(lo, lo + step)
        rows = slice(lo, lo + step)
        if discs is not None:
            per_sample[rows] = _sample_minimum(_disc_distances(block, discs))
        if table is not None:
            polygon, link = _polygon_candidates(block, table, per_sample[rows])
            pair_polygons.append(polygon)
            pair_links.append(link + 3 * lo)
    # Phase 2: the listed link-polygon pairs exactly.
    if table is not None:
        polygon, link = np.concatenate(pair_polygons), np.concatenate(pair_links)
        step = max(1, PAIR_ELEMENTS // table.vx.shape[0])
        for lo in range(0, link.size, step):
            p, k = polygon[lo : lo + step], link[lo : lo + step]
            np.minimum.at(per_sample, k // 3, _pair_distances(links.pick(k), table, p))

    sample = int(np.argmin(per_sample))
    witness = np.empty((3, len(obstacles)))
    single = links.samples(sample, sample + 1)
    if discs is not None:
        witness[:, circle_index] = _disc_distances(single, discs).T
    if table is not None:
        p = np.repeat(np.arange(len(polygons)), 3)
        k = np.tile(np.arange(3), len(polygons))
        witness[:, polygon_index] = _pair_distances(single.pick(k), table, p).reshape(-1, 3).T
    link_index, obstacle_index = np.unravel_index(int(np.argmin(witness)), witness.shape)
    return Clearance(
        distance=float(per_sample[sample]),
        sample=sample,
        link=int(link_index) + 1,
        obstacle=int(obstacle_index),
        per_sample=per_sample,
    )


_LINK_CHAIN = [BASE_POINT, JOINT2_POINT, JOINT3_POINT, TIP_POINT]
"""Rows of :func:`planner.arm.kinematics.arm_points` that bound the three links."""


def _joint_points(arm: Arm, q: FloatArray) -> FloatArray:
    """Base, joint 2, joint 3 and tip of link 3 for states (N, 3); shape (N, 4, 2), m."""
    return arm_points(arm, q)[:, _LINK_CHAIN]


def _sample_minimum(distances: FloatArray) -> FloatArray:
    """Minimum over rows and links of distances (K, 3 n) to n samples' links; (n,), m."""
    return np.asarray(distances.min(axis=0).reshape(-1, 3).min(axis=1))


@dataclass(frozen=True)
class _Links:
    """The links of n samples as segments ``s + t d``, t in [0, 1], flattened by sample.

    Entry ``3 i + k`` is link ``k + 1`` of sample ``i``.

    Attributes
    ----------
    sx, sy : ndarray, shape (3 n,), m
        Start points (the links' joints).
    dx, dy : ndarray, shape (3 n,), m
        Start-to-end vectors.
    inv_sq : ndarray, shape (3 n,), 1/m^2
        ``1 / |d|^2`` (links have positive length).
    """

    sx: FloatArray
    sy: FloatArray
    dx: FloatArray
    dy: FloatArray
    inv_sq: FloatArray

    @staticmethod
    def build(arm: Arm, q: FloatArray) -> _Links:
        """The links of ``arm`` at states ``q`` (n, 3)."""
        points = _joint_points(arm, q)
        start = points[:, :-1].reshape(-1, 2)
        d = (points[:, 1:] - points[:, :-1]).reshape(-1, 2)
        dx, dy = np.ascontiguousarray(d[:, 0]), np.ascontiguousarray(d[:, 1])
        sx, sy = np.ascontiguousarray(start[:, 0]), np.ascontiguousarray(start[:, 1])
        return _Links(sx, sy, dx, dy, 1.0 / (dx * dx + dy * dy))

    def pick(self, index: NDArray[np.intp]) -> _Links:
        """The links ``index`` (any order, repeats allowed)."""
        return _Links(
            self.sx[index], self.sy[index], self.dx[index], self.dy[index], self.inv_sq[index]
        )

    @property
    def size(self) -> int:
        """Number of links, 3 n."""
        return int(self.sx.shape[0])

    def samples(self, lo: int, hi: int) -> _Links:
        """The links of samples ``lo`` to ``hi - 1``."""
        rows = slice(3 * lo, 3 * hi)
        return _Links(self.sx[rows], self.sy[rows], self.dx[rows], self.dy[rows], self.inv_sq[rows])


def _point_segment_sq(
    px: FloatArray,
    py: FloatArray,
    sx: FloatArray,
    sy: FloatArray,
    dx: FloatArray,
    dy: FloatArray,
    inv_sq: FloatArray,
) -> FloatArray:
    """Squared distance from points p to segments s + t d, t in [0, 1]; broadcasts, m^2.

    ``inv_sq`` is ``1 / |d|^2``, or 0 for a zero-length segment (then the point s).
    """
    wx = np.subtract(px, sx)
    wy = np.subtract(py, sy)
    t = wx * dx
    t += wy * dy
    t *= inv_sq
    np.clip(t, 0.0, 1.0, out=t)
    wx -= t * dx
    wy -= t * dy
    wx *= wx
    wy *= wy
    wx += wy
    return wx


def _to_links(links: _Links, px: FloatArray, py: FloatArray) -> FloatArray:
    """Distance from points (K,) to every link; shape (K, 3 n), m."""
    return np.sqrt(
        _point_segment_sq(
            px[:, None], py[:, None], links.sx, links.sy, links.dx, links.dy, links.inv_sq
        )
    )


@dataclass(frozen=True)
class _DiscTable:
    """C discs: centres ``cx``, ``cy`` (C,), m, and radii ``radius`` (C,), m."""

    cx: FloatArray
    cy: FloatArray
    radius: FloatArray

    @staticmethod
    def build(circles: list[Circle]) -> _DiscTable:
        centers = np.array([c.center for c in circles])
        return _DiscTable(
            centers[:, 0].copy(), centers[:, 1].copy(), np.array([c.radius for c in circles])
        )


def _disc_distances(links: _Links, table: _DiscTable) -> FloatArray:
    """Distance from the discs to the links, clamped at 0; shape (C, 3 n), m."""
    distance = _to_links(links, table.cx, table.cy)
    distance -= table.radius[:, None]
    return np.maximum(distance, 0.0, out=distance)


@dataclass(frozen=True)
class _PolygonTable:
    """P polygons padded to V vertices, vertex-major for broadcasting.

    Attributes
    ----------
    vx, vy : ndarray, shape (V, P), m
        Counter-clockwise corners; a polygon with fewer than V repeats its first corner,
        so its extra edges have zero length and add nothing.
    ux, uy : ndarray, shape (V, P), m
        Edge j, from vertex j to vertex j + 1 (cyclically).
    inv_sq : ndarray, shape (V, P), 1/m^2
        ``1 / |u|^2``; 0 for padding edges.
    nx, ny : ndarray, shape (V, P)
        Outward unit normal of edge j; 0 for padding edges.
    offset : ndarray, shape (V, P), m
        ``n . v``: a point x is inside iff ``n . x <= offset`` for every edge.
    cx, cy : ndarray, shape (P,), m
        Mean of the corners, strictly inside the polygon.
    outer : ndarray, shape (P,), m
        Radius about the centroid of a disc that contains the polygon.
    inner : ndarray, shape (P,), m
        Radius about the centroid of a disc contained in the polygon.
    """

    vx: FloatArray
    vy: FloatArray
    ux: FloatArray
    uy: FloatArray
    inv_sq: FloatArray
    nx: FloatArray
    ny: FloatArray
    offset: FloatArray
    cx: FloatArray
    cy: FloatArray
    outer: FloatArray
    inner: FloatArray

    @staticmethod
    def build(polygons: list[ConvexPolygon]) -> _PolygonTable:
        width = max(len(p.vertices) for p in polygons)
        vertices = np.empty((width, len(polygons), 2))
        for i, polygon in enumerate(polygons):
            m = len(polygon.vertices)
            vertices[:m, i] = polygon.vertices
            vertices[m:, i] = polygon.vertices[0]
        vx, vy = vertices[..., 0].copy(), vertices[..., 1].copy()
        ux, uy = np.roll(vx, -1, axis=0) - vx, np.roll(vy, -1, axis=0) - vy
        sq = ux * ux + uy * uy
        real = sq > 0.0
        length = np.sqrt(sq)
        inv_sq = np.divide(1.0, sq, out=np.zeros_like(sq), where=real)
        nx = np.divide(uy, length, out=np.zeros_like(sq), where=real)
        ny = np.divide(-ux, length, out=np.zeros_like(sq), where=real)
        offset = nx * vx + ny * vy
        corners = np.array([np.mean(p.vertices, axis=0) for p in polygons])
        cx, cy = corners[:, 0].copy(), corners[:, 1].copy()
        outer = np.hypot(vx - cx, vy - cy).max(axis=0)
        inner = np.where(real, offset - nx * cx - ny * cy, np.inf).min(axis=0)
        return _PolygonTable(vx, vy, ux, uy, inv_sq, nx, ny, offset, cx, cy, outer, inner)


def _polygon_candidates(
    links: _Links, table: _PolygonTable, best: FloatArray
) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Link-polygon pairs that may hold their sample's minimum distance.

    Each pair's distance lies between those to the polygon's circumscribed and
    inscribed discs. Where a link reaches into an inscribed disc its sample's minimum
    is 0 and no pair of it is listed; otherwise every pair whose lower bound is within
    :data:`CULL_SLACK` of the sample's best upper bound is.

    Parameters
    ----------
    links : _Links
        The links of n samples.
    table : _PolygonTable
        The polygons.
    best : ndarray, shape (n,), m
        Each sample's minimum over the other obstacles so far; lowered in place to the
        polygons' upper bound.

    Returns
    -------
    polygon, link : ndarray of int, shape (M,)
        Polygon and link (index into ``links``) of each listed pair.
    """
    to_centroid = _to_links(links, table.cx, table.cy)
    lower = np.maximum(to_centroid - table.outer[:, None], 0.0)
    upper = np.maximum(to_centroid - table.inner[:, None], 0.0)
    np.minimum(best, _sample_minimum(upper), out=best)
    bound = np.repeat(np.where(best > 0.0, best + CULL_SLACK, -1.0), 3)
    polygon, link = np.nonzero(lower <= bound)
    return polygon, link


def _pair_distances(links: _Links, table: _PolygonTable, polygon: NDArray[np.intp]) -> FloatArray:
    """Exact distance of M links to polygons ``table[polygon]`` (M,); shape (M,), m.

    0 if an endpoint is inside the polygon (so also for a segment wholly inside) or the
    segment properly crosses an edge; otherwise the smaller of the endpoint-to-edge and
    vertex-to-segment distances, which is where two disjoint convex polygons come
    closest. Touching (an endpoint on an edge, a vertex on the segment, collinear
    overlap) gives 0 up to roundoff through those distances.
    """
    vx, vy = table.vx[:, polygon], table.vy[:, polygon]
    ux, uy = table.ux[:, polygon], table.uy[:, polygon]
    nx, ny, offset = table.nx[:, polygon], table.ny[:, polygon], table.offset[:, polygon]
    sx, sy, dx, dy = links.sx, links.sy, links.dx, links.dy
    ex, ey = sx + dx, sy + dy
    # Signed distances of both endpoints from each edge's line, > 0 outside.
    side_start = nx * sx + ny * sy - offset
    side_end = nx * ex + ny * ey - offset
    inside = (side_start.max(axis=0) <= 0.0) | (side_end.max(axis=0) <= 0.0)
    # Proper crossing: the endpoints straddle edge j's line and its ends the link's.
    vertex_side = dx * (vy - sy) - dy * (vx - sx)
    crossing = np.any(
        (side_start * side_end < 0.0) & (vertex_side * np.roll(vertex_side, -1, axis=0) < 0.0),
        axis=0,
    )
    edge_inv_sq = table.inv_sq[:, polygon]
    sq = np.minimum(
        _point_segment_sq(sx, sy, vx, vy, ux, uy, edge_inv_sq),
        _point_segment_sq(ex, ey, vx, vy, ux, uy, edge_inv_sq),
    )
    np.minimum(sq, _point_segment_sq(vx, vy, sx, sy, dx, dy, links.inv_sq), out=sq)
    return np.where(inside | crossing, 0.0, np.sqrt(sq.min(axis=0)))


def outline(obstacle: Obstacle, points: int = 48) -> FloatArray:
    """The obstacle's boundary as a closed polygon's vertices, shape (M, 2), m.

    A circle becomes ``points`` vertices on it; a polygon gives its own vertices.
    """
    if isinstance(obstacle, Circle):
        angle = np.linspace(0.0, 2.0 * np.pi, points, endpoint=False)
        centre = np.array(obstacle.center, dtype=np.float64)
        ring: FloatArray = centre + obstacle.radius * np.stack(
            [np.cos(angle), np.sin(angle)], axis=1
        )
        return ring
    return np.array(obstacle.vertices, dtype=np.float64)
