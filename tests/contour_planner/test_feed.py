"""Feed planning (contour_planner.feed): limits, tolerance, corners, stops, ends, optimality."""
import math
from pathlib import Path

import numpy as np
import pytest

from contour_planner.contours import Arc, Line, window
from contour_planner.feed import (FILTER_SHARE, PLANNING_MARGIN, REVERSAL_ANGLE, blend_corners,
                                  filter_samples, kink_speed_caps, kink_velocity_step,
                                  moving_average, moving_average_direct, plan_feed,
                                  reachable_speeds, reference_deviation,
                                  reference_deviations, segment_geometry)
from contour_planner.toolpath import FeedLimits, Move, ProgrammedPath, ToolpathError
from contour_planner.toolpath_files import read_path

TS = 0.001
# a fast stage (not the defaults, which may change): V 0.05, A 0.5, J 50 per axis, 10 um
LIMITS = FeedLimits(velocity=(0.05, 0.05), acceleration=(0.5, 0.5), jerk=(50.0, 50.0),
                    corner_tolerance=1e-5)


def polyline(points, feed=0.03, name="poly"):
    return ProgrammedPath(name, tuple(Move(Line(a, b), feed) for a, b in zip(points, points[1:])))


def check_limits(toolpath, limits):
    """Every sampled-reference check of the issue; returns (speed, table)."""
    table, ts = toolpath.table, toolpath.sample_time
    v, a = table[:, 2:4], table[:, 4:6]
    jerk = np.diff(a, axis=0) / ts
    for axis in range(2):
        assert np.max(np.abs(v[:, axis])) <= limits.velocity[axis] * (1 + 1e-9)
        assert np.max(np.abs(a[:, axis])) <= limits.acceleration[axis] * (1 + 1e-9)
        assert np.max(np.abs(jerk[:, axis])) <= limits.jerk[axis] * (1 + 1e-6)
    # at rest exactly on the start and the end
    np.testing.assert_array_equal(table[0], [*toolpath.path.start, 0, 0, 0, 0])
    np.testing.assert_array_equal(table[-1], [*toolpath.path.end, 0, 0, 0, 0])
    # within the corner tolerance of the programmed path everywhere
    moves = toolpath.path.moves
    distances = np.array([m.primitive.distance(table[:, 0:2]) for m in moves])
    assert np.max(np.min(distances, axis=0)) <= limits.corner_tolerance
    # the columns agree: central differences (bounds A Ts / 2 and ~J Ts, see feed_planning.md)
    fd_v = (table[2:, 0:2] - table[:-2, 0:2]) / (2 * ts)
    fd_a = (table[2:, 2:4] - table[:-2, 2:4]) / (2 * ts)
    assert np.max(np.abs(fd_v - v[1:-1])) <= max(limits.acceleration) * ts
    assert np.max(np.abs(fd_a - a[1:-1])) <= 2 * max(limits.jerk) * ts
    speed = np.hypot(v[:, 0], v[:, 1])
    # path speed below the feed of the move nearest each sample (rapids: axis limits only)
    feed = np.array([math.inf if m.rapid else m.feed for m in moves])[np.argmin(distances, 0)]
    assert np.all(speed <= feed * (1 + 1e-9))
    return speed, table


def test_square_corners_are_rounded_without_stopping():
    side, feed = 0.02, 0.03
    path = polyline([(0, 0), (side, 0), (side, side), (0, side), (0, 0)], feed)
    toolpath = plan_feed(path, LIMITS, TS)
    speed, table = check_limits(toolpath, LIMITS)
    # through each 90 deg corner the speed stays near the blend's sqrt(a_n,max R)
    n = filter_samples(LIMITS, TS)
    a_n = 24 * 0.45 * LIMITS.corner_tolerance / (n * TS) ** 2
    radius = 0.45 * LIMITS.corner_tolerance / (1 - math.cos(math.pi / 4))
    corners = np.array([[side, 0], [side, side], [0, side]])
    near = np.min(np.linalg.norm(table[:, None, 0:2] - corners[None], axis=2), axis=1) < 1e-4
    assert np.min(speed[near]) >= 0.5 * math.sqrt(a_n * radius) > 0.0
    assert np.max(speed) == pytest.approx(feed, rel=1e-9)


def test_blend_arc_geometry_line_line():
    path = polyline([(0, 0), (0.01, 0), (0.01 + 0.01 * math.cos(1.0), 0.01 * math.sin(1.0))])
    segments = blend_corners(path, 2e-6)
    assert list(segments.kind) == [0, 1, 0]
    radius, theta = segments.radius[1], 1.0
    assert radius * (1 - math.cos(theta / 2)) == pytest.approx(2e-6, rel=1e-9)
    reach = radius * math.tan(theta / 2)
    assert segments.length[0] == pytest.approx(0.01 - reach, rel=1e-12)
    # the arc is tangent to both lines: it starts where line 1 ends and ends where line 2 starts
    index = np.array([0, 1, 1, 2])
    sigma = np.array([segments.length[0], 0.0, segments.length[1], 0.0])
    point, tangent, _ = segment_geometry(segments, index, sigma)
    np.testing.assert_allclose(point[0], point[1], atol=1e-15)
    np.testing.assert_allclose(point[2], point[3], atol=1e-15)
    np.testing.assert_allclose(tangent[0], tangent[1], atol=1e-12)
    np.testing.assert_allclose(tangent[2], tangent[3], atol=1e-12)


def test_reversal_is_an_exact_stop_on_the_tip():
    path = polyline([(0, 0), (0.01, 0.005), (0, 0)])
    toolpath = plan_feed(path, LIMITS, TS)
    speed, table = check_limits(toolpath, LIMITS)
    at_tip = np.linalg.norm(table[:, 0:2] - [0.01, 0.005], axis=1) < 1e-15
    assert at_tip.any()
    assert np.all(speed[at_tip] == 0.0)


def incoming(kind, heading, length=0.005, radius=0.004):
    """A move that ends at (0, 0) heading ``heading``: a line (kind 0) or an arc turning
    counter-clockwise (kind +1) or clockwise (kind -1) of radius ``radius``."""
    if kind == 0:
        return Line((-length * math.cos(heading), -length * math.sin(heading)), (0.0, 0.0))
    centre = (-kind * radius * math.sin(heading), kind * radius * math.cos(heading))
    phi_end = math.atan2(-centre[1], -centre[0])
    return Arc(centre, radius, phi_end - kind * length / radius, phi_end)


def outgoing(kind, heading, length=0.005, radius=0.004, start=(0.0, 0.0)):
    """A move that starts at ``start`` heading ``heading`` (kinds as ``incoming``)."""
    x, y = start
    if kind == 0:
        return Line((x, y), (x + length * math.cos(heading), y + length * math.sin(heading)))
    centre = (x - kind * radius * math.sin(heading), y + kind * radius * math.cos(heading))
    phi_start = math.atan2(y - centre[1], x - centre[0])
    return Arc(centre, radius, phi_start, phi_start + kind * length / radius)


# (kind in, kind out, turn at the corner): line-arc, arc-line, arc-arc; both turning
# directions; each arc turning with the corner (concave to it) and against it (convex)
ARC_CORNERS = [(a, b, turn) for a in (0, 1, -1) for b in (0, 1, -1) if (a, b) != (0, 0)
               for turn in (1.0, -1.0)]


@pytest.mark.parametrize("kind_in, kind_out, turn", ARC_CORNERS)
def test_corner_next_to_an_arc_is_blended_tangent_within_tolerance(kind_in, kind_out, turn):
    path = ProgrammedPath("corner", (Move(incoming(kind_in, 0.3), 0.02),
                                     Move(outgoing(kind_out, 0.3 + turn), 0.02)))
    deviation = 0.45 * LIMITS.corner_tolerance
    segments = blend_corners(path, deviation)
    # move, blend, move: a trimmed arc stays an arc, trimmed by at most half
    assert list(segments.move) == [0, -1, 1] and not segments.stop_after[:-1].any()
    assert list(segments.kind[[0, 2]]) == [int(kind_in != 0), int(kind_out != 0)]
    assert np.all(segments.length[[0, 2]] >= 0.5 * 0.005 * (1 - 1e-12))
    # the blend turns with the corner and is tangent to both moves at its ends
    assert segments.turn[1] == turn
    index = np.array([0, 1, 1, 2])
    sigma = np.array([segments.length[0], 0.0, segments.length[1], 0.0])
    point, tangent, _ = segment_geometry(segments, index, sigma)
    np.testing.assert_allclose(point[0], point[1], rtol=0, atol=1e-12)
    np.testing.assert_allclose(point[2], point[3], rtol=0, atol=1e-12)
    np.testing.assert_allclose(tangent[0], tangent[1], rtol=0, atol=1e-9)
    np.testing.assert_allclose(tangent[2], tangent[3], rtol=0, atol=1e-9)
    # the trimmed moves lie on the programmed ones; the blend within its deviation of them
    ends = segment_geometry(segments, np.array([0, 0, 2, 2]),
                            np.array([0.0, segments.length[0], 0.0, segments.length[2]]))[0]
    assert np.max(path.distance(ends)) <= 1e-15
    blend = segment_geometry(segments, np.ones(2001, dtype=np.int64),
                             np.linspace(0.0, segments.length[1], 2001))[0]
    assert np.max(path.distance(blend)) <= deviation
    assert np.max(path.distance(blend)) >= 0.8 * deviation          # and uses most of it
    # planned: through the corner near the blend's sqrt(a_n,max R), never stopping
    toolpath = plan_feed(path, LIMITS, TS)
    speed, table = check_limits(toolpath, LIMITS)
    n = filter_samples(LIMITS, TS)
    a_n = 24 * FILTER_SHARE * LIMITS.corner_tolerance / (n * TS) ** 2
    near = np.linalg.norm(table[:, 0:2], axis=1) < 2e-4
    assert near.any()
    assert np.min(speed[near]) >= 0.5 * math.sqrt(a_n * segments.radius[1]) > 1e-3


@pytest.mark.parametrize("kind_in, kind_out", [(0, 1), (-1, 0), (1, -1), (1, 1)])
@pytest.mark.parametrize("turn", [1e-3, -1e-3, 3.0, -3.0])
def test_small_and_sharp_corners_next_to_arcs_are_blended(kind_in, kind_out, turn):
    path = ProgrammedPath("corner", (Move(incoming(kind_in, 0.3), 0.02),
                                     Move(outgoing(kind_out, 0.3 + turn), 0.02)))
    deviation = 0.45 * LIMITS.corner_tolerance
    segments = blend_corners(path, deviation)
    assert list(segments.move) == [0, -1, 1] and not segments.stop_after[:-1].any()
    point, tangent, _ = segment_geometry(segments, np.array([0, 1, 1, 2]),
                                         np.array([segments.length[0], 0.0,
                                                   segments.length[1], 0.0]))
    assert np.max(np.abs(point[[0, 2]] - point[[1, 3]])) <= 1e-12
    assert np.max(np.abs(tangent[[0, 2]] - tangent[[1, 3]])) <= 1e-9
    blend = segment_geometry(segments, np.ones(501, dtype=np.int64),
                             np.linspace(0.0, segments.length[1], 501))[0]
    assert np.max(path.distance(blend)) <= deviation


def test_reversal_next_to_an_arc_is_an_exact_stop_on_the_corner():
    path = ProgrammedPath("reversal", (Move(incoming(0, 0.0), 0.02),
                                       Move(outgoing(1, math.pi), 0.02)))
    assert blend_corners(path, 4.5e-6).stop_after[0]
    speed, table = check_limits(plan_feed(path, LIMITS, TS), LIMITS)
    at_corner = np.linalg.norm(table[:, 0:2], axis=1) < 1e-15
    assert at_corner.any() and np.all(speed[at_corner] == 0.0)


def test_tangent_join_into_an_arc_does_not_slow_much():
    arc = Arc((0.0, 0.005), 0.005, -math.pi / 2, math.pi / 2)     # from (0, 0), heading +x
    tangent = ProgrammedPath("tangent", (Move(Line((-0.01, 0.0), (0.0, 0.0)), 0.02),
                                         Move(arc, 0.02)))
    assert list(blend_corners(tangent, 4.5e-6).kind) == [0, 1]       # no blend, no stop
    smooth = check_limits(plan_feed(tangent, LIMITS, TS), LIMITS)[0]
    middle = slice(len(smooth) // 4, 3 * len(smooth) // 4)
    assert np.min(smooth[middle]) > 0.5 * 0.02


def test_outline_of_teeth_never_stops_between_its_ends():
    # per tooth: a line, a corner, a convex (clockwise) arc over the tip, a corner, a line,
    # a corner, a concave (counter-clockwise) arc at the root, a corner
    moves, start, heading = [], (0.0, 0.0), 0.0
    for _ in range(4):
        for kind, corner in ((0, -0.5), (-1, -0.5), (0, 0.4), (1, 0.4)):
            move = outgoing(kind, heading, 0.003, 0.002, start)
            moves.append(Move(move, 0.02))
            start = tuple(move.point(np.array([move.length]))[0])
            heading += kind * move.length / 0.002 + corner
    path = ProgrammedPath("teeth", tuple(moves))
    segments = blend_corners(path, 0.45 * LIMITS.corner_tolerance)
    assert np.sum(segments.move == -1) == len(moves) - 1
    assert not segments.stop_after[:-1].any()
    speed, table = check_limits(plan_feed(path, LIMITS, TS), LIMITS)
    inside = np.linalg.norm(table[:, 0:2] - path.start, axis=1) > 1e-3
    inside &= np.linalg.norm(table[:, 0:2] - path.end, axis=1) > 1e-3
    assert np.min(speed[inside]) > 1e-3


def test_running_moving_average_is_the_direct_one():
    rng = np.random.default_rng(3)
    raw = np.cumsum(rng.normal(size=(5000, 6)), axis=0) * 1e-3
    raw[1000:1100] = raw[1000]                                       # a rest
    for length in (1, 7, 20):
        running, direct = moving_average(raw, length), moving_average_direct(raw, length)
        assert np.max(np.abs(running - direct)) <= 1e-12 * np.max(np.abs(direct))
        np.testing.assert_array_equal(running[1000 + length - 1:1100], raw[1000:1100 - length + 1])


def test_long_line_cruises_at_the_feed_in_the_optimal_time():
    feed, length = 0.04, 0.3
    toolpath = plan_feed(polyline([(0, 0), (length, 0)], feed), LIMITS, TS)
    speed, _ = check_limits(toolpath, LIMITS)
    assert np.max(speed) == pytest.approx(feed, rel=1e-9)
    # trapezoid at the planned acceleration, then the filter's N samples
    accel = PLANNING_MARGIN * LIMITS.acceleration[0]
    optimal = length / feed + feed / accel + filter_samples(LIMITS, TS) * TS
    assert toolpath.duration == pytest.approx(optimal, rel=2e-3)


def test_rapid_runs_at_the_axis_limit():
    path = ProgrammedPath("rapid", (Move(Line((0, 0), (0.1, 0.0)), 0.0, rapid=True),))
    speed, _ = check_limits(plan_feed(path, LIMITS, TS), LIMITS)
    assert np.max(speed) == pytest.approx(PLANNING_MARGIN * LIMITS.velocity[0], rel=1e-9)


def test_feed_change_is_honoured_on_both_sides():
    path = ProgrammedPath("feeds", (Move(Line((0, 0), (0.03, 0)), 0.04),
                                    Move(Line((0.03, 0), (0.05, 0)), 0.01),
                                    Move(Line((0.05, 0), (0.08, 0)), 0.04)))
    speed, table = check_limits(plan_feed(path, LIMITS, TS), LIMITS)
    slow = (table[:, 0] > 0.03) & (table[:, 0] < 0.05)
    assert np.max(speed[slow]) <= 0.01 * (1 + 1e-9)
    assert np.max(speed[slow]) == pytest.approx(0.01, rel=1e-6)
    assert np.max(speed) == pytest.approx(0.04, rel=1e-9)


def test_programmed_arcs_and_curvature_steps_within_tolerance():
    path = ProgrammedPath("window", tuple(Move(p, 0.03) for p in window(0.03, 0.004)[0]))
    toolpath = plan_feed(path, LIMITS, TS)
    speed, _ = check_limits(toolpath, LIMITS)
    middle = slice(100, -100)
    assert np.min(speed[middle]) > 0.5 * 0.03         # tangent joins: no slowing to a stop


def test_unequal_axis_limits_on_a_spiral_with_rapids_and_corners():
    limits = FeedLimits(velocity=(0.05, 0.02), acceleration=(0.8, 0.3), jerk=(80.0, 15.0),
                        corner_tolerance=2e-5)
    moves, heading, p = [], 0.0, np.zeros(2)
    for k in range(60):
        r = 0.002 + 0.0002 * k
        if k % 3 == 2:                            # an arc tangent to the line before
            centre = p + r * np.array([-math.sin(heading), math.cos(heading)])
            phi0 = math.atan2(*(p - centre)[::-1])
            arc = Arc(tuple(centre), r, phi0, phi0 + 0.4)
            moves.append(Move(arc, 0.015))
            p = centre + r * np.array([math.cos(phi0 + 0.4), math.sin(phi0 + 0.4)])
            heading += 0.4
            continue
        q = p + 0.3 * r * np.array([math.cos(heading), math.sin(heading)])
        moves.append(Move(Line(tuple(p), tuple(q)), 0.03 if k % 20 < 10 else 0.01,
                          rapid=(k % 40 == 0)))
        p = q
        if k % 3 == 0:
            heading += 0.3
    toolpath = plan_feed(ProgrammedPath("spiral", tuple(moves)), limits, TS)
    check_limits(toolpath, limits)
    assert reference_deviation(toolpath) == pytest.approx(
        np.max(toolpath.path.distance(toolpath.table[:, 0:2])), rel=1e-9)


def test_reference_deviation_is_the_distance_to_the_path():
    path = polyline([(0, 0), (0.01, 0), (0.01, 0.01), (0.02, 0.0)])
    toolpath = plan_feed(path, LIMITS, TS)
    np.testing.assert_allclose(reference_deviations(toolpath),
                               path.distance(toolpath.table[:, 0:2]), rtol=1e-9, atol=1e-15)


def test_bad_sample_time_is_refused():
    with pytest.raises(ToolpathError):
        plan_feed(polyline([(0, 0), (0.01, 0)]), LIMITS, 0.0)


class ArcPath:
    """A single arc in toppra's geometric-path interface (position, tangent, curvature)."""

    def __init__(self, segments):
        self.segments = segments

    def __call__(self, s, order=0):
        s = np.atleast_1d(np.asarray(s, dtype=float))
        point, tangent, curvature = segment_geometry(self.segments,
                                                     np.zeros(s.size, dtype=np.int64), s)
        return (point, tangent, curvature)[order]

    @property
    def dof(self):
        return 2

    @property
    def path_interval(self):
        return np.array([0.0, self.segments.length[0]])


def test_reachability_pass_agrees_with_toppra():
    toppra = pytest.importorskip("toppra")
    velocity, accel = np.array([0.05, 0.04]), np.array([0.5, 0.3])
    arc = Arc((0.0, 0.0), 0.005, 0.0, 1.5 * math.pi)
    segments = blend_corners(ProgrammedPath("arc", (Move(arc, 1.0),)), 1e-6)
    s = np.linspace(0.0, segments.length[0], 401)
    _, tangent, curvature = segment_geometry(segments, np.zeros(s.size, dtype=np.int64), s)
    with np.errstate(divide="ignore"):
        x_max = np.minimum.reduce([(velocity[0] / np.abs(tangent[:, 0])) ** 2,
                                   (velocity[1] / np.abs(tangent[:, 1])) ** 2,
                                   (accel[0] * np.abs(tangent[:, 1])
                                    + accel[1] * np.abs(tangent[:, 0]))
                                   / np.hypot(*curvature.T)])
    x_max[[0, -1]] = 0.0
    x, u, _ = reachable_speeds(np.diff(s), x_max, tangent[:, 0], tangent[:, 1],
                               curvature[:, 0], curvature[:, 1], accel[0], accel[1])
    constraints = [toppra.constraint.JointVelocityConstraint(np.column_stack((-velocity, velocity))),
                   toppra.constraint.JointAccelerationConstraint(
                       np.column_stack((-accel, accel)),
                       discretization_scheme=toppra.constraint.DiscretizationType.Collocation)]
    instance = toppra.algorithm.TOPPRA(constraints, ArcPath(segments), gridpoints=s,
                                       solver_wrapper="seidel")
    sdd, sd, _ = instance.compute_parameterization(0.0, 0.0)
    # the same discretisation (collocation at the grid points): the same speeds to 1e-3 of the
    # top speed (toppra's solver stops short of the bounds by ~2e-4), the same time to 1e-4
    np.testing.assert_allclose(np.sqrt(x), sd, atol=1e-3 * np.max(sd))

    def duration(speed):
        return np.sum(2 * np.diff(s) / (speed[1:] + speed[:-1]))
    assert duration(np.sqrt(x)) == pytest.approx(duration(sd), rel=1e-4)
    assert duration(np.sqrt(x)) <= duration(sd)
    # and the profile is feasible at the grid points
    a = tangent[:-1] * u[:, None] + curvature[:-1] * x[:-1, None]
    assert np.all(np.abs(a) <= accel * (1 + 1e-9))
    assert np.all(np.abs(tangent) * np.sqrt(x)[:, None] <= velocity * (1 + 1e-9))


def chain(pieces, heading=0.3, feed=0.02):
    """Moves from (0, 0): ``pieces`` (kind, length, radius, turn at the join after it),
    kinds as ``incoming``."""
    moves, start = [], (0.0, 0.0)
    for kind, length, radius, turn in pieces:
        move = outgoing(kind, heading, length, radius, start)
        moves.append(Move(move, feed))
        start = tuple(move.point(np.array([move.length]))[0])
        heading += (kind * length / radius if kind else 0.0) + turn
    return ProgrammedPath("chain", tuple(moves))


def test_tiny_kinks_next_to_arcs_are_passed_without_stopping():
    # line-arc and arc-arc joins of 1e-7 and 1e-6 rad; the blend search found no radius for
    # the first, the fourth and the sixth (their offset circles nearly tangent) and stopped
    pieces = [(0, 0.002, 0.0, 1e-7), (1, 0.0006, 0.0003, 1e-7), (1, 0.0006, 0.001, -1e-7),
              (1, 0.002, 0.01, -1e-6), (-1, 0.0006, 0.0003, -1e-6), (1, 0.002, 0.08, -1e-7),
              (-1, 0.0006, 0.0003, 0.0)]
    path = chain(pieces)
    segments = blend_corners(path, 0.45 * LIMITS.corner_tolerance)
    assert list(segments.move) == list(range(len(pieces)))           # no blend,
    assert not segments.stop_after[:-1].any()                         # no stop
    np.testing.assert_allclose(segments.kink_after[:-1], [p[3] for p in pieces[:-1]],
                               rtol=1e-6)
    toolpath = plan_feed(path, LIMITS, TS)
    speed, table = check_limits(toolpath, LIMITS)
    assert reference_deviation(toolpath) <= LIMITS.corner_tolerance
    inside = np.linalg.norm(table[:, 0:2] - path.start, axis=1) > 2e-3
    inside &= np.linalg.norm(table[:, 0:2] - path.end, axis=1) > 2e-3
    # no stop: near the speed the 0.3 mm arcs allow, sqrt(a_n,max R)
    a_n = 24 * FILTER_SHARE * LIMITS.corner_tolerance / (filter_samples(LIMITS, TS) * TS) ** 2
    assert np.min(speed[inside]) > 0.8 * math.sqrt(a_n * 0.0003)


def test_kink_speed_caps_share_the_step_of_a_window():
    rng = np.random.default_rng(5)
    s = np.sort(rng.uniform(0.0, 1.0, 200))
    theta = rng.uniform(-1e-4, 1e-4, 200) * (rng.uniform(size=200) < 0.8)
    travel, step = 0.03, 5e-6
    caps = kink_speed_caps(s, theta, travel, step)
    assert np.all(caps > 0.0)
    for low in np.linspace(-travel, 1.0, 500):                   # every window of span travel
        inside = (s >= low) & (s <= low + travel) & (theta != 0.0)
        assert np.sum(caps[inside] * np.abs(theta[inside])) <= step * (1 + 1e-12)
    # a lone kink: v |theta| = Delta v_max exactly
    np.testing.assert_allclose(kink_speed_caps(np.array([0.0, 1.0]), np.array([2e-5, 1e-4]),
                                               0.1, step), [step / 2e-5, step / 1e-4])


def test_kink_above_its_cap_slows_but_does_not_stop():
    feed = 0.04
    step = kink_velocity_step(LIMITS, TS, filter_samples(LIMITS, TS))
    theta = 1e-4
    # four kinks 0.2 mm apart, all within one window's travel (feed T_f = 0.8 mm): they
    # share the step
    cap = step / (4 * theta)
    assert cap < 0.5 * feed
    path = chain([(0, 0.02, 0.0, theta)] + [(0, 0.0002, 0.0, theta)] * 3 + [(0, 0.02, 0.0, 0.0)],
                 feed=feed)
    speed, table = check_limits(plan_feed(path, LIMITS, TS), LIMITS)
    corner = np.array(path.moves[2].primitive.start)
    near = np.linalg.norm(table[:, 0:2] - corner, axis=1) < 2e-4
    assert near.any()
    assert 0.5 * cap < np.min(speed[near]) < 0.5 * (cap + feed)


PARTS = Path(__file__).resolve().parents[2] / "config" / "toolpaths"


def join_turns(path):
    """The turn [rad] at each join of ``path``'s moves (end tangent to start tangent)."""
    ends = [m.primitive.tangent(np.array([m.primitive.length]))[0] for m in path.moves[:-1]]
    starts = [m.primitive.tangent(np.array([0.0]))[0] for m in path.moves[1:]]
    return np.array([math.atan2(a[0] * b[1] - a[1] * b[0], a @ b) for a, b in zip(ends, starts)])


@pytest.mark.parametrize("name", ["tight_corners.nc", "pocket_spiral.nc", "gear.dxf",
                                  "text.svg"])
def test_sample_part_never_stops_between_its_ends_except_at_reversals(name):
    path = read_path(PARTS / name)
    turns = join_turns(path)
    segments = blend_corners(path, 0.45 * LIMITS.corner_tolerance)
    stops = np.flatnonzero(segments.stop_after[:-1])
    reversals = np.abs(turns) > REVERSAL_ANGLE
    assert len(stops) == np.sum(reversals)
    toolpath = plan_feed(path, LIMITS, TS)
    speed, table = check_limits(toolpath, LIMITS)               # limits, tolerance (exact)
    assert reference_deviation(toolpath) <= LIMITS.corner_tolerance
    rest_points = [path.start, path.end] + [np.asarray(path.moves[j].primitive.end)
                                            for j in np.flatnonzero(reversals)]
    away = np.ones(len(table), dtype=bool)
    for point in rest_points:
        away &= np.linalg.norm(table[:, 0:2] - point, axis=1) > 5e-4
    assert np.min(speed[away]) > 1e-4                         # no stop anywhere else
