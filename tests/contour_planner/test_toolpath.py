"""Programmed paths: exact bounds of arcs, the exact distance to the path (against the
brute-force minimum over every primitive, and analytic values)."""
import math
import time

import numpy as np
import pytest

from contour_planner.contours import Arc, Line
from contour_planner.toolpath import (Move, PathDistanceIndex, ProgrammedPath, primitive_bounds)


def random_path(count, rng, step=0.002):
    """A continuous chain of random lines and arcs (sweeps up to +-1.5 pi)."""
    moves, p = [], np.zeros(2)
    for _ in range(count):
        if rng.random() < 0.5:
            q = p + rng.normal(size=2) * step
            moves.append(Move(Line(tuple(p), tuple(q)), 0.02, rapid=rng.random() < 0.05))
            p = q
        else:
            radius = rng.uniform(0.2, 3.0) * step
            phi = rng.uniform(-math.pi, math.pi)
            centre = p - radius * np.array([math.cos(phi), math.sin(phi)])
            arc = Arc(tuple(centre), radius, phi, phi + rng.uniform(-1.5, 1.5) * math.pi)
            moves.append(Move(arc, 0.02))
            p = arc.point(np.array([arc.length]))[0]
    return ProgrammedPath("random", tuple(moves))


def brute_force(path, points):
    return np.min([p.distance(points) for p in path.primitives], axis=0)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_distance_equals_brute_force_minimum_on_random_paths(seed):
    rng = np.random.default_rng(seed)
    path = random_path(300, rng)
    x0, y0, x1, y1 = path.bounds()
    on_path = np.concatenate([p.point(rng.uniform(0, p.length, 3)) for p in path.primitives])
    points = np.concatenate([
        on_path + rng.normal(size=on_path.shape) * 1e-5,               # near: contour errors
        np.column_stack([rng.uniform(x0, x1, 2000), rng.uniform(y0, y1, 2000)]),
        rng.normal(size=(200, 2)) * 1.0,                               # far away
    ])
    assert np.abs(path.distance(points) - brute_force(path, points)).max() < 1e-15


def test_distance_with_fewer_samples_than_neighbours():
    path = ProgrammedPath("l", (Move(Line((0.0, 0.0), (1e-3, 0.0)), 0.01),))
    PathDistanceIndex.MIN_SAMPLES, saved = 2, PathDistanceIndex.MIN_SAMPLES
    try:
        index = PathDistanceIndex(path.primitives)
        assert index.samples.shape[0] < index.NEIGHBOURS
        assert index.distance(np.array([[5e-4, 2e-3], [-3e-3, 4e-3]])) == pytest.approx(
            [2e-3, 5e-3])
    finally:
        PathDistanceIndex.MIN_SAMPLES = saved


def test_distance_to_a_circle_and_a_line_is_analytic():
    circle = Move(Arc((0.0, 0.0), 0.01, 0.0, 2 * math.pi), 0.02)
    rapid = Move(Line((0.01, 0.0), (0.03, 0.0)), 0.02, rapid=True)
    path = ProgrammedPath("c", (circle, rapid))
    angles = np.linspace(0, 2 * math.pi, 50, endpoint=False)
    for rho in (0.0, 0.004, 0.0099, 0.012):
        points = rho * np.column_stack([np.cos(angles), np.sin(angles)])
        distance = path.distance(points)
        assert np.all(distance <= abs(rho - 0.01) + 1e-15)
        # on the far side from the rapid, the circle is the nearest: |rho - R|
        away = points[:, 0] < 0.0
        assert distance[away] == pytest.approx(abs(rho - 0.01), abs=1e-15)
    # beyond the rapid's end: the distance to its end point
    assert path.distance(np.array([[0.034, 0.003]]))[0] == pytest.approx(0.005)


def test_distance_of_100k_points_to_10k_primitives_is_fast():
    rng = np.random.default_rng(7)
    path = random_path(10_000, rng)
    points = np.concatenate([p.point(rng.uniform(0, p.length, 10)) for p in path.primitives])
    points += rng.normal(size=points.shape) * 1e-5
    path.distance(points[:10])                           # build the index
    start = time.perf_counter()
    distance = path.distance(points)
    elapsed = time.perf_counter() - start
    sample = rng.choice(points.shape[0], 500, replace=False)
    assert distance[sample] == pytest.approx(brute_force(path, points[sample]), abs=1e-15)
    assert elapsed < 2.0                                 # ~0.4 s on a free core


@pytest.mark.parametrize("seed", range(5))
def test_arc_bounds_contain_the_arc_and_touch_it(seed):
    rng = np.random.default_rng(seed)
    for _ in range(40):
        phi = rng.uniform(-2 * math.pi, 2 * math.pi)
        arc = Arc(tuple(rng.normal(size=2)), rng.uniform(0.1, 2.0), phi,
                  phi + rng.uniform(-2, 2) * math.pi)
        points = arc.point(np.linspace(0.0, arc.length, 20001))
        xmin, ymin, xmax, ymax = primitive_bounds(arc)
        assert (xmin, ymin) == pytest.approx(tuple(points.min(axis=0)), abs=1e-7 * arc.radius)
        assert (xmax, ymax) == pytest.approx(tuple(points.max(axis=0)), abs=1e-7 * arc.radius)


def test_quarter_arc_bounds_are_analytic():
    # from angle pi/4 counter-clockwise to 3 pi/4 passes the top (pi/2)
    arc = Arc((0.0, 0.0), 1.0, math.pi / 4, 3 * math.pi / 4)
    s = math.sqrt(0.5)
    assert primitive_bounds(arc) == pytest.approx((-s, s, s, 1.0))
    # the same ends clockwise: the long way round, through 0, -pi/2 and pi
    assert primitive_bounds(Arc((0.0, 0.0), 1.0, math.pi / 4, -5 * math.pi / 4)) == \
        pytest.approx((-1.0, -1.0, 1.0, s))
