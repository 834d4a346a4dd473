"""Tests of link-obstacle clearance: brute force, closed forms, intersections, validation.

The brute-force reference samples each link densely; for polygons it also samples the
boundary densely and tests containment with scipy's Delaunay triangulation, so it
shares no code with ``planner.options.obstacles``. Sampled distances can only overestimate the
true one, by at most the sampling resolution: ``0 <= brute - exact <= resolution``.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray
from scipy.spatial import ConvexHull, Delaunay, cKDTree

from planner.arm.kinematics import task_pose
from planner.arm.manipulator import PAPER_LINK3, Arm, Link
from planner.errors import InvalidInputError
from planner.options.obstacles import (
    Circle,
    Clearance,
    ConvexPolygon,
    Obstacle,
    clearance,
    link_segments,
)

SEGMENT_SAMPLES = 801
"""Points per link in the brute force: resolution |link| / 1600."""

EDGE_SAMPLES = 401
"""Points per polygon edge in the brute force: resolution |edge| / 800."""

EXACT = 1e-12
"""Roundoff allowance, m, for distances of order 1 m computed in closed form."""


@functools.cache
def polygon_reference(polygon: ConvexPolygon) -> tuple[Delaunay, cKDTree, float]:
    """Triangulated interior, tree of dense boundary samples and their resolution, m."""
    vertices = np.array(polygon.vertices)
    s = np.linspace(0.0, 1.0, EDGE_SAMPLES)[:, None, None]
    following = np.roll(vertices, -1, axis=0)
    boundary = (vertices + s * (following - vertices)).reshape(-1, 2)
    longest = float(np.max(np.linalg.norm(following - vertices, axis=1)))
    return Delaunay(vertices), cKDTree(boundary), longest / (EDGE_SAMPLES - 1) / 2


def brute_distance(segment: NDArray[np.float64], obstacle: Obstacle) -> tuple[float, float]:
    """Sampled distance from a segment (2, 2) to an obstacle, and its resolution, m."""
    a, b = segment
    t = np.linspace(0.0, 1.0, SEGMENT_SAMPLES)[:, None]
    points = a + t * (b - a)
    resolution = float(np.linalg.norm(b - a)) / (SEGMENT_SAMPLES - 1) / 2
    if isinstance(obstacle, Circle):
        gaps = np.linalg.norm(points - np.array(obstacle.center), axis=1) - obstacle.radius
        return max(float(gaps.min()), 0.0), resolution
    interior, boundary, edge_resolution = polygon_reference(obstacle)
    if np.any(interior.find_simplex(points) >= 0):
        return 0.0, resolution
    gaps, _ = boundary.query(points)
    return float(np.min(gaps)), resolution + edge_resolution


def brute_clearance(
    arm: Arm, q: NDArray[np.float64], obstacles: Sequence[Obstacle]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Brute-force distances and resolutions, both shape (N, 3, K), m."""
    segments = link_segments(arm, np.atleast_2d(q))
    values = np.empty((*segments.shape[:2], len(obstacles)))
    resolutions = np.empty_like(values)
    for n, k, j in np.ndindex(values.shape):
        values[n, k, j], resolutions[n, k, j] = brute_distance(segments[n, k], obstacles[j])
    return values, resolutions


def make_arm(base: tuple[float, float], lengths: Sequence[float]) -> Arm:
    """An arm with the given base and link lengths (the masses do not matter here)."""
    links = tuple(Link(length=ell, mass=1.0, com=ell / 2, inertia=0.01) for ell in lengths)
    assert len(links) == 3
    return Arm(links=(links[0], links[1], links[2]), base=base)


def random_polygon(seed: int, center: tuple[float, float], scale: float) -> ConvexPolygon:
    """Convex hull of 3 to 12 random points, in a random orientation."""
    rng = np.random.default_rng(seed)
    points = np.array(center) + scale * rng.uniform(-1.0, 1.0, (int(rng.integers(3, 13)), 2))
    vertices = points[ConvexHull(points).vertices]
    if rng.random() < 0.5:
        vertices = vertices[::-1]
    try:
        return ConvexPolygon(vertices=tuple((float(x), float(y)) for x, y in vertices))
    except InvalidInputError:  # a nearly flat corner: rare, not what is under test
        assume(False)
        raise


coordinate = st.floats(-2.5, 2.5)
angle = st.floats(-math.pi, math.pi)
length = st.floats(0.05, 2.0)
arms = st.builds(
    make_arm,
    st.tuples(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0)),
    st.tuples(length, length, length),
)
circles = st.builds(
    lambda x, y, r: Circle(center=(x, y), radius=r), coordinate, coordinate, st.floats(0.01, 1.5)
)
polygons = st.builds(
    random_polygon,
    st.integers(0, 2**32 - 1),
    st.tuples(coordinate, coordinate),
    st.floats(0.05, 1.5),
)
obstacle_lists = st.lists(st.one_of(circles, polygons), min_size=1, max_size=4)


def assert_matches_brute(arm: Arm, q: NDArray[np.float64], obstacles: list[Obstacle]) -> Clearance:
    """clearance(...) against the brute force: per sample, overall and at the witness."""
    result = clearance(arm, q, obstacles)
    values, resolutions = brute_clearance(arm, q, obstacles)
    brute = values.min(axis=(1, 2))
    slack = resolutions.max(axis=(1, 2))
    assert result.per_sample.shape == brute.shape
    assert np.all(result.per_sample <= brute + EXACT)
    assert np.all(brute - result.per_sample <= slack + EXACT)
    assert result.distance == result.per_sample.min()
    assert result.sample is not None and result.link is not None and result.obstacle is not None
    assert result.per_sample[result.sample] == result.distance
    assert result.sample == int(np.argmin(result.per_sample))
    witness = values[result.sample, result.link - 1, result.obstacle]
    witness_slack = resolutions[result.sample, result.link - 1, result.obstacle]
    assert result.distance <= witness + EXACT <= result.distance + witness_slack + 2 * EXACT
    return result


@settings(max_examples=150, deadline=None)
@given(arm=arms, q=st.tuples(angle, angle, angle), obstacle=circles)
def test_circle_clearance_matches_brute_force(
    arm: Arm, q: tuple[float, float, float], obstacle: Circle
) -> None:
    assert_matches_brute(arm, np.array(q), [obstacle])


@settings(max_examples=150, deadline=None)
@given(arm=arms, q=st.tuples(angle, angle, angle), obstacle=polygons)
def test_polygon_clearance_matches_brute_force(
    arm: Arm, q: tuple[float, float, float], obstacle: ConvexPolygon
) -> None:
    assert_matches_brute(arm, np.array(q), [obstacle])


@settings(max_examples=40, deadline=None)
@given(
    arm=arms,
    q=st.lists(st.tuples(angle, angle, angle), min_size=1, max_size=6),
    obstacles=obstacle_lists,
)
def test_many_samples_and_obstacles_match_brute_force(
    arm: Arm, q: list[tuple[float, float, float]], obstacles: list[Obstacle]
) -> None:
    assert_matches_brute(arm, np.array(q), obstacles)


@settings(max_examples=60, deadline=None)
@given(
    arm=arms,
    seed=st.integers(0, 2**32 - 1),
    obstacles=st.lists(st.one_of(circles, polygons), min_size=2, max_size=12),
)
def test_pruning_keeps_every_sample_minimum(arm: Arm, seed: int, obstacles: list[Obstacle]) -> None:
    # With one obstacle no pair can be pruned, so each alone gives the exact distance.
    q = np.random.default_rng(seed).uniform(-math.pi, math.pi, (300, 3))
    together = clearance(arm, q, obstacles)
    alone = np.array([clearance(arm, q, [o]).per_sample for o in obstacles])
    np.testing.assert_array_equal(together.per_sample, alone.min(axis=0))
    assert together.obstacle is not None
    assert alone[together.obstacle, together.sample] == together.distance


def test_blocks_do_not_change_the_result() -> None:
    # 5000 samples span several blocks and pair batches; compare with per-sample calls.
    rng = np.random.default_rng(7)
    arm = Arm()
    q = rng.uniform(-math.pi, math.pi, (5000, 3))
    obstacles: list[Obstacle] = [
        *(Circle(center=(float(x), float(y)), radius=0.1) for x, y in rng.uniform(-2, 2, (5, 2))),
        *(random_polygon(int(s), (0.5, 0.5), 1.0) for s in rng.integers(0, 2**32, 5)),
    ]
    result = clearance(arm, q, obstacles)
    picks = rng.choice(5000, 50, replace=False)
    for i in picks:
        assert clearance(arm, q[i], obstacles).per_sample[0] == result.per_sample[i]


# Exact distances in closed form, with a single straight link (links 2 and 3 fold away).

UNIT_SQUARE = ConvexPolygon(vertices=((0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)))


def segment_arm(
    start: tuple[float, float], end: tuple[float, float]
) -> tuple[Arm, NDArray[np.float64]]:
    """An arm whose link 1 is the segment start-end and whose links 2, 3 retrace it.

    Links 2 and 3 (each half as long) fold back along link 1, so every link lies on the
    segment and the arm's distance to anything is the segment's.
    """
    dx, dy = end[0] - start[0], end[1] - start[1]
    ell = math.hypot(dx, dy)
    return make_arm(start, (ell, ell / 2, ell / 2)), np.array([math.atan2(dy, dx), math.pi, 0.0])


@pytest.mark.parametrize(
    ("start", "end", "obstacle", "expected"),
    [
        # Parallel to the square's top edge, 0.5 m above it.
        ((-1.0, 1.5), (2.0, 1.5), UNIT_SQUARE, 0.5),
        # An endpoint nearest: the edge x = 1 is 0.25 m from (1.25, 0.5).
        ((1.25, 0.5), (3.0, 0.7), UNIT_SQUARE, 0.25),
        # A polygon vertex nearest the segment's interior: corner (1, 1) to x + y = 2.5.
        ((0.5, 2.0), (2.0, 0.5), UNIT_SQUARE, math.sqrt(2) / 4),
        # A corner nearest an endpoint: (2, 2) to (1, 1).
        ((2.0, 2.0), (3.0, 4.0), UNIT_SQUARE, math.sqrt(2)),
        # Circle: the segment's interior is nearest, 2 - 0.5 = 1.5 m.
        ((-1.0, 2.0), (1.0, 2.0), Circle(center=(0.0, 0.0), radius=0.5), 1.5),
        # Circle: an endpoint is nearest, (3, 4) is 5 m from the centre.
        ((3.0, 4.0), (6.0, 8.0), Circle(center=(0.0, 0.0), radius=1.0), 4.0),
    ],
)
def test_closed_form_distances(
    start: tuple[float, float], end: tuple[float, float], obstacle: Obstacle, expected: float
) -> None:
    arm, q = segment_arm(start, end)
    result = clearance(arm, q, [obstacle])
    assert result.distance == pytest.approx(expected, abs=EXACT)
    assert result.collision_free


@pytest.mark.parametrize(
    ("start", "end", "obstacle"),
    [
        pytest.param((-1.0, 0.5), (2.0, 0.6), UNIT_SQUARE, id="crossing-polygon"),
        pytest.param((0.2, 0.3), (0.8, 0.7), UNIT_SQUARE, id="inside-polygon"),
        pytest.param((0.5, 0.5), (3.0, 3.0), UNIT_SQUARE, id="endpoint-inside-polygon"),
        pytest.param((-1.0, -1.0), (2.0, 2.0), UNIT_SQUARE, id="through-two-vertices"),
        pytest.param((-1.0, 0.0), (2.0, 0.0), UNIT_SQUARE, id="along-an-edge"),
        pytest.param((1.0, 0.5), (3.0, 0.5), UNIT_SQUARE, id="endpoint-on-edge"),
        pytest.param((2.0, -1.0), (0.0, 1.0), UNIT_SQUARE, id="touching-a-vertex"),
        pytest.param(
            (0.1, 0.1), (3.0, 3.0), Circle(center=(0.0, 0.0), radius=0.5), id="endpoint-in-circle"
        ),
        pytest.param(
            (-2.0, 0.1), (2.0, 0.1), Circle(center=(0.0, 0.0), radius=0.5), id="crossing-circle"
        ),
        pytest.param(
            (-0.1, 0.0), (0.1, 0.0), Circle(center=(0.0, 0.0), radius=0.5), id="inside-circle"
        ),
        pytest.param(
            (-2.0, 0.5), (2.0, 0.5), Circle(center=(0.0, 0.0), radius=0.5), id="tangent-circle"
        ),
    ],
)
def test_touching_or_overlapping_is_distance_zero(
    start: tuple[float, float], end: tuple[float, float], obstacle: Obstacle
) -> None:
    arm, q = segment_arm(start, end)
    result = clearance(arm, q, [obstacle])
    assert result.distance == pytest.approx(0.0, abs=EXACT)
    assert result.distance >= 0.0


def test_segment_wholly_inside_a_polygon_is_exactly_zero() -> None:
    big = ConvexPolygon(vertices=((-10.0, -10.0), (10.0, -10.0), (10.0, 10.0), (-10.0, 10.0)))
    q = np.random.default_rng(3).uniform(-math.pi, math.pi, (100, 3))
    result = clearance(Arm(), q, [big])
    np.testing.assert_array_equal(result.per_sample, 0.0)
    assert not result.collision_free
    assert (result.sample, result.link, result.obstacle) == (0, 1, 0)


# The real arm.

Q_REAL = np.array([0.3, -2.0, 1.9])


def test_real_arm_clearance_to_a_circle_beside_link_2() -> None:
    arm = Arm()
    l1, l2 = arm.links[0].length, arm.links[1].length
    a1, a2 = 0.3, 0.3 - 2.0
    joint2 = np.array(arm.base) + l1 * np.array([math.cos(a1), math.sin(a1)])
    joint3 = joint2 + l2 * np.array([math.cos(a2), math.sin(a2)])
    # 0.05 m clear of link 2's midpoint, on the base's side (away from link 3).
    gap, radius = 0.05, 0.1
    normal = np.array([-math.sin(a2), math.cos(a2)])
    center = (joint2 + joint3) / 2 + (radius + gap) * normal
    near = Circle(center=(float(center[0]), float(center[1])), radius=radius)
    far = ConvexPolygon(vertices=((5.0, 5.0), (6.0, 5.0), (5.5, 6.0)))
    q = np.stack([[math.pi, 0.5, 0.5], Q_REAL])  # sample 0 reaches the other way
    result = clearance(arm, q, [far, near])
    assert result.distance == pytest.approx(gap, abs=EXACT)
    assert (result.sample, result.link, result.obstacle) == (1, 2, 1)
    assert result.per_sample[0] > 0.5
    assert result.collision_free
    # Links 1 and 3 are farther than link 2 from the circle.
    segments = link_segments(arm, Q_REAL)
    for k in (0, 2):
        assert brute_distance(segments[k], near)[0] > gap + 0.05


def test_link_segments_follow_the_forward_kinematics() -> None:
    arm = Arm()
    q = np.random.default_rng(5).uniform(-math.pi, math.pi, (20, 3))
    segments = link_segments(arm, q)
    assert segments.shape == (20, 3, 2, 2)
    np.testing.assert_array_equal(segments[:, 0, 0], np.broadcast_to(arm.base, (20, 2)))
    np.testing.assert_allclose(segments[:, 1:, 0], segments[:, :-1, 1], rtol=0, atol=0)
    lengths = np.linalg.norm(segments[:, :, 1] - segments[:, :, 0], axis=-1)
    np.testing.assert_allclose(lengths, [[1.0, 1.0, PAPER_LINK3.length]] * 20, rtol=1e-14)
    pose = task_pose(arm, q)
    direction = np.stack([np.cos(pose[:, 2]), np.sin(pose[:, 2])], axis=1)
    tip = pose[:, :2] + (PAPER_LINK3.length - arm.percussion) * direction
    np.testing.assert_allclose(segments[:, 2, 1], tip, rtol=0, atol=1e-14)
    np.testing.assert_array_equal(link_segments(arm, q[0]), segments[0])


def test_no_obstacles_is_infinitely_clear() -> None:
    result = clearance(Arm(), np.stack([Q_REAL, Q_REAL]), [])
    assert result.distance == math.inf
    assert (result.sample, result.link, result.obstacle) == (None, None, None)
    np.testing.assert_array_equal(result.per_sample, [math.inf, math.inf])
    assert result.collision_free


def test_one_state_is_one_sample() -> None:
    result = clearance(Arm(), Q_REAL, [Circle(center=(0.0, 0.0), radius=0.1)])
    assert result.per_sample.shape == (1,)
    assert result.sample == 0


# Validation.


def test_clockwise_vertices_are_stored_counter_clockwise() -> None:
    clockwise = ((0.0, 0.0), (0.0, 1.0), (1.0, 1.0), (1.0, 0.0))
    polygon = ConvexPolygon(vertices=clockwise)
    assert polygon.vertices == tuple(reversed(clockwise))
    assert ConvexPolygon(vertices=polygon.vertices).vertices == polygon.vertices
    xy = np.array(polygon.vertices)
    area = 0.5 * np.sum(xy[:, 0] * np.roll(xy[:, 1], -1) - np.roll(xy[:, 0], -1) * xy[:, 1])
    assert area == pytest.approx(1.0)


def test_vertices_are_stored_as_float_pairs() -> None:
    polygon = ConvexPolygon(vertices=np.array([[0, 0], [2, 0], [0, 2]]))  # type: ignore[arg-type]
    assert polygon.vertices == ((0.0, 0.0), (2.0, 0.0), (0.0, 2.0))
    assert all(type(v) is float for vertex in polygon.vertices for v in vertex)
    circle = Circle(center=(1, 2), radius=3)
    assert circle.center == (1.0, 2.0) and type(circle.radius) is float


@pytest.mark.parametrize(
    ("vertices", "match"),
    [
        pytest.param(((0.0, 0.0), (1.0, 0.0)), "at least 3 vertices", id="two-vertices"),
        pytest.param((), "at least 3 vertices", id="empty"),
        pytest.param(
            ((0.0, 0.0), (2.0, 0.0), (1.0, 0.5), (2.0, 2.0), (0.0, 2.0)),
            "not convex",
            id="non-convex",
        ),
        pytest.param(
            ((0.0, 0.0), (1.0, 0.0), (2.0, 0.0), (1.0, 1.0)), "collinear", id="collinear-vertex"
        ),
        pytest.param(((0.0, 0.0), (1.0, 1.0), (2.0, 2.0)), "collinear", id="flat-triangle"),
        pytest.param(
            ((0.0, 0.0), (1.0, 0.0), (1.0, 0.0), (0.0, 1.0)), "repeated", id="repeated-vertex"
        ),
        pytest.param(
            tuple((math.cos(4 * math.pi * k / 5), math.sin(4 * math.pi * k / 5)) for k in range(5)),
            "not convex",
            id="pentagram",
        ),
        pytest.param(((0.0, 0.0), (1.0, math.nan), (0.0, 1.0)), "finite", id="nan"),
        pytest.param(((0.0, 0.0), (math.inf, 0.0), (0.0, 1.0)), "finite", id="inf"),
        pytest.param(((0.0, 0.0), (1.0,), (0.0, 1.0)), "two real numbers", id="short-vertex"),
        pytest.param(((0.0, 0.0), (True, 0.0), (0.0, 1.0)), "two real numbers", id="bool"),
        pytest.param(((0.0, 0.0), ("1", 0.0), (0.0, 1.0)), "two real numbers", id="string"),
        pytest.param("abc", "sequence", id="not-a-sequence"),
        pytest.param(((0.0, 0.0), (1e308, 0.0), (-1e308, 1e308)), "overflow", id="overflowing"),
    ],
)
def test_invalid_polygons_are_rejected(vertices: object, match: str) -> None:
    with pytest.raises(InvalidInputError, match=match) as info:
        ConvexPolygon(vertices=vertices)  # type: ignore[arg-type]
    assert info.value.argument == "obstacles"


@pytest.mark.parametrize(
    ("center", "radius", "match"),
    [
        pytest.param((0.0, 0.0), 0.0, "> 0", id="zero-radius"),
        pytest.param((0.0, 0.0), -1.0, "> 0", id="negative-radius"),
        pytest.param((0.0, 0.0), math.nan, "> 0", id="nan-radius"),
        pytest.param((0.0, 0.0), math.inf, "> 0", id="inf-radius"),
        pytest.param((0.0, 0.0), True, "real number", id="bool-radius"),
        pytest.param((math.inf, 0.0), 1.0, "finite", id="inf-center"),
        pytest.param((0.0,), 1.0, "two real numbers", id="short-center"),
        pytest.param(None, 1.0, "two real numbers", id="no-center"),
    ],
)
def test_invalid_circles_are_rejected(center: object, radius: object, match: str) -> None:
    with pytest.raises(InvalidInputError, match=match) as info:
        Circle(center=center, radius=radius)  # type: ignore[arg-type]
    assert info.value.argument == "obstacles"


@pytest.mark.parametrize(
    ("q", "obstacles", "argument", "match"),
    [
        pytest.param(Q_REAL, [(0.0, 0.0)], "obstacles", "Circle or ConvexPolygon", id="tuple"),
        pytest.param(Q_REAL, Circle(center=(0, 0), radius=1), "obstacles", "sequence", id="bare"),
        pytest.param(np.zeros((0, 3)), [], "q", "at least one sample", id="no-samples"),
        pytest.param(np.zeros((2, 2)), [], "q", "shape", id="bad-shape"),
        pytest.param([0.0, math.nan, 0.0], [], "q", "finite", id="nan-q"),
    ],
)
def test_invalid_clearance_arguments_are_rejected(
    q: object, obstacles: object, argument: str, match: str
) -> None:
    with pytest.raises(InvalidInputError, match=match) as info:
        clearance(Arm(), q, obstacles)  # type: ignore[arg-type]
    assert info.value.argument == argument
