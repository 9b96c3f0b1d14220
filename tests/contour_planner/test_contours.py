"""Contours of Table 1 with the feed profile of design.md §5.8."""
import math

import numpy as np
import pytest

from contour_planner.contours import (CONTOUR_NAMES, SHAPES, SIZE_PARAMETERS, Arc, ContourError,
                                      Line, feed_profile, make_contour, one_size)
from contour_planner.parameters import PLANNER_PARAMETERS
from contour_planner.paths import programmed_path

DT = 1e-4
LENGTHS = {"star": 5 * 0.025, "circle": 2 * math.pi * 0.025, "four_leaf": 4 * math.pi * 0.0075,
           "window": 4 * 0.03 + 2 * math.pi * 0.01}
GROUPS = {"star": 5, "circle": 1, "four_leaf": 5, "window": 1}


@pytest.fixture(params=CONTOUR_NAMES)
def contour(request):
    return make_contour(request.param)


def test_lengths_and_groups(contour):
    assert contour.length == pytest.approx(LENGTHS[contour.name], rel=1e-12)
    assert len(contour.groups) == GROUPS[contour.name]
    durations = contour.group_durations
    assert durations.sum() == pytest.approx(10.0)
    np.testing.assert_allclose(durations / contour.group_lengths, 10.0 / contour.length)


def test_start_points():
    assert np.allclose(make_contour("star").start, [0, 0])
    assert np.allclose(make_contour("circle").start, [0.025, 0])
    assert np.allclose(make_contour("four_leaf").start, [0, 0])
    assert np.allclose(make_contour("window").start, [-0.015, -0.025])


def test_closed_contours_end_where_they_start(contour):
    np.testing.assert_allclose(contour.end, contour.start, atol=1e-15)


def test_position_and_velocity_are_continuous(contour):
    t = np.arange(0.0, 10.5, DT)
    ref = contour.sample(t)
    step = np.abs(np.diff(ref[:, 0:2], axis=0)).max()
    vmax = np.abs(ref[:, 2:4]).max()
    assert step <= vmax * DT * (1 + 1e-9)
    accel_max = np.abs(ref[:, 4:6]).max()
    assert np.abs(np.diff(ref[:, 2:4], axis=0)).max() <= accel_max * DT * (1 + 1e-6)


def test_acceleration_is_continuous_where_curvature_is():
    # star, circle, four-leaf: constant curvature within each group, so a(t) is continuous;
    # the window's line-arc joints change curvature at speed, a jump the spec implies.
    for name in ("star", "circle", "four_leaf"):
        ref = make_contour(name).sample(np.arange(0.0, 10.5, DT))
        jerk = np.abs(np.diff(ref[:, 4:6], axis=0)).max() / DT
        assert jerk < 5.0, name      # bounded jerk [m/s^3]: no jumps in acceleration


def test_velocity_and_acceleration_match_finite_differences(contour):
    t = np.arange(0.001, 9.999, 0.0137)
    h = 1e-6
    ref = contour.sample(t)
    plus, minus = contour.sample(t + h), contour.sample(t - h)
    fd_v = (plus[:, 0:2] - minus[:, 0:2]) / (2 * h)
    fd_a = (plus[:, 2:4] - minus[:, 2:4]) / (2 * h)
    smooth = np.abs(fd_a - ref[:, 4:6]).max(axis=1) < 1e-2   # away from curvature jumps
    np.testing.assert_allclose(fd_v, ref[:, 2:4], atol=1e-8)
    assert smooth.mean() > 0.99
    np.testing.assert_allclose(fd_a[smooth], ref[smooth, 4:6], atol=2e-5)


def test_rest_at_every_corner(contour):
    bounds = np.concatenate(([0.0], np.cumsum(contour.group_durations)))
    ref = contour.sample(bounds)
    np.testing.assert_allclose(ref[:, 2:4], 0.0, atol=1e-15)


def test_star_corners_and_tangents():
    star = make_contour("star")
    expected = [(0, 0)]
    for heading in (0, 216, 72, 288, 144):
        a = math.radians(heading)
        expected.append((expected[-1][0] + 0.025 * math.cos(a), expected[-1][1] + 0.025 * math.sin(a)))
    corners = star.sample(np.concatenate(([0.0], np.cumsum(star.group_durations)[:-1], [10.0])))
    np.testing.assert_allclose(corners[:, 0:2], expected, atol=1e-15)


def test_holds_end_point_after_duration(contour):
    ref = contour.sample(np.array([10.0, 11.0, 100.0]))
    np.testing.assert_allclose(ref[:, 0:2], np.tile(contour.end, (3, 1)), atol=1e-15)
    assert np.all(ref[:, 2:] == 0.0)


def test_feed_profile_cruise_speed_and_ramp():
    tau = np.linspace(0.0, 2.0, 20001)
    sigma, speed, accel = feed_profile(tau, 2.0, 0.025, 0.5)
    assert speed.max() == pytest.approx(0.025 / 1.5)
    assert sigma[-1] == pytest.approx(0.025) and sigma[0] == 0.0
    np.testing.assert_allclose(np.gradient(sigma, tau)[1:-1], speed[1:-1], atol=1e-6)
    short = feed_profile(np.array([0.1]), 0.9, 0.01, 0.5)   # T_r = T_g / 3
    assert short[1][0] == pytest.approx(0.01 / 0.6 * (10 / 27 - 15 / 81 + 6 / 243))


def test_distance_to_path_is_exact():
    line = Line((0.0, 0.0), (1.0, 0.0))
    np.testing.assert_allclose(line.distance(np.array([[0.5, 0.2], [-3.0, 4.0], [2.0, 0.0]])),
                               [0.2, 5.0, 1.0])
    arc = Arc((0.0, 0.0), 1.0, 0.0, math.pi / 2)
    np.testing.assert_allclose(arc.distance(np.array([[0.0, 2.0], [0.5, 0.5], [1.0, -1.0]])),
                               [1.0, 1 - math.sqrt(0.5), 1.0])
    circle = make_contour("circle")
    assert circle.distance(np.array([[0.0, 0.026]]))[0] == pytest.approx(0.001)


def test_distance_to_a_zero_length_line_is_the_distance_to_its_point():
    points = np.array([[3.0, 4.0], [1.0, 2.0], [-2.0, 2.0]])
    distance = Line((1.0, 2.0), (1.0, 2.0)).distance(points)
    np.testing.assert_allclose(distance, [math.sqrt(8.0), 0.0, 3.0], rtol=1e-15, atol=0.0)


def test_offset_and_size_parameters():
    shifted = make_contour("circle", circle_radius=0.01, offset=(0.1, -0.2))
    assert shifted.length == pytest.approx(2 * math.pi * 0.01)
    np.testing.assert_allclose(shifted.start, [0.11, -0.2])


def test_unknown_contour_lists_the_valid_ones():
    with pytest.raises(ContourError, match="star, circle, four_leaf, window"):
        make_contour("triangle")


@pytest.mark.parametrize("kwargs", [dict(duration=0.0), dict(duration=-1.0),
                                    dict(star_side=0.0), dict(circle_radius=-0.01),
                                    dict(duration=float("nan"))])
def test_non_positive_size_or_duration_is_an_error(kwargs):
    with pytest.raises(ContourError, match="must be a positive number"):
        make_contour("star", **kwargs)


def test_window_corner_radius_must_fit():
    with pytest.raises(ContourError, match="corner_radius"):
        make_contour("window", window_side=0.02, window_corner_radius=0.01)


def test_the_registry_gives_every_contour_its_sizes_as_planner_parameters():
    assert CONTOUR_NAMES == tuple(shape.name for shape in SHAPES)
    for size in SIZE_PARAMETERS:
        spec = PLANNER_PARAMETERS[size.name]
        assert spec["default"] == size.default and spec["range"] == (1e-6, size.high)
    assert set(one_size(0.01)) == {shape.sizes[0].name for shape in SHAPES}
    shifted = make_contour("window", window_side=0.02, window_corner_radius=0.005)
    assert shifted.length == pytest.approx(4 * (0.02 - 2 * 0.005) + 2 * math.pi * 0.005)
    with pytest.raises(TypeError, match="unknown size"):
        make_contour("star", star_size=0.01)


@pytest.mark.parametrize("name", CONTOUR_NAMES)
def test_a_contour_is_a_programmed_path_of_its_lines_and_arcs(name):
    contour = make_contour(name)
    path = programmed_path(contour)           # ProgrammedPath checks that the moves join
    assert path.name == name and path.primitives == contour.primitives
    assert path.length == pytest.approx(contour.length, rel=1e-12)
    np.testing.assert_allclose(path.start, contour.start, atol=1e-15)
    np.testing.assert_allclose(path.end, contour.end, atol=1e-15)
    # the contour error to the path is the contour's own (to rounding: the path's distance
    # is computed another way)
    points = contour.sample(np.linspace(0.0, contour.duration, 997))[:, :2] + [3e-5, -2e-5]
    np.testing.assert_allclose(path.distance(points), contour.distance(points), rtol=0,
                               atol=1e-15)


def test_a_contour_path_is_programmed_at_each_groups_cruise_speed():
    contour = make_contour("star", duration=10.0, ramp_time=0.5)
    # five strokes of 25 mm in 2 s each, ramps of 0.5 s: V_c = L / (T_g - T_r)
    assert [m.feed for m in programmed_path(contour).moves] == pytest.approx([0.025 / 1.5] * 5, rel=1e-12)
    sampled = contour.sample(np.array([1.0]))      # mid-stroke: cruising
    assert np.hypot(*sampled[0, 2:4]) == pytest.approx(0.025 / 1.5, rel=1e-12)
    assert not any(m.rapid for m in programmed_path(contour).moves)


def test_the_window_is_a_toolpath_with_true_corner_arcs():
    path = programmed_path(make_contour("window"))
    kinds = [type(m.primitive).__name__ for m in path.moves]
    assert kinds == ["Arc", "Line"] * 4
    assert {m.primitive.radius for m in path.moves if isinstance(m.primitive, Arc)} == {0.01}
