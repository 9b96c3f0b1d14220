"""Planner parameters of toolpaths: the schema, the feed limits they make, the choice of
contour or toolpath, and the travel check of a toolpath's bounds."""
import math

import numpy as np
import pytest

from contour_planner.approach import Travel
from contour_planner.contours import Arc, Line, make_contour
from contour_planner.parameters import (PLANNER_PARAMETERS, planner_feed_limits, planner_path,
                                        planner_toolpath)
from contour_planner.paths import path_bounds, travel_problem
from contour_planner.toolpath import Move, ProgrammedPath, ToolpathError
from stage_contract.schema import check_value, defaults

from support.toolpaths import slot_path, toolpath_of

FEED_PARAMETERS = ("feed_velocity_x", "feed_velocity_y", "feed_acceleration_x",
                   "feed_acceleration_y", "feed_jerk_x", "feed_jerk_y", "corner_tolerance",
                   "default_feed", "chord_tolerance")


def test_every_feed_parameter_is_a_positive_double_with_a_range():
    for name in FEED_PARAMETERS:
        spec = PLANNER_PARAMETERS[name]
        low, high = spec["range"]
        assert isinstance(spec["default"], float) and 0.0 < low <= spec["default"] <= high
        assert spec["description"]
        assert check_value(0.0, spec) is not None           # zero is refused
    assert PLANNER_PARAMETERS["toolpath"]["default"] == ""
    assert check_value(3, PLANNER_PARAMETERS["toolpath"]) is not None   # a string only


def test_feed_limits_are_the_parameters_per_axis():
    values = {**defaults(PLANNER_PARAMETERS), "feed_velocity_x": 0.01, "feed_velocity_y": 0.02,
              "feed_acceleration_x": 0.3, "feed_acceleration_y": 0.4, "feed_jerk_x": 30.0,
              "feed_jerk_y": 40.0, "corner_tolerance": 2e-5, "default_feed": 0.015}
    limits = planner_feed_limits(values)
    assert limits.velocity == (0.01, 0.02) and limits.acceleration == (0.3, 0.4)
    assert limits.jerk == (30.0, 40.0)
    assert limits.corner_tolerance == 2e-5 and limits.default_feed == 0.015


def test_without_a_toolpath_the_planner_streams_its_contour():
    values = defaults(PLANNER_PARAMETERS)
    path = planner_path(values)
    assert path.name == values["contour"] and path == make_contour(values["contour"])


def test_a_missing_toolpath_file_is_a_toolpath_error(tmp_path):
    values = {**defaults(PLANNER_PARAMETERS), "toolpath": str(tmp_path / "nothing.nc")}
    with pytest.raises(ToolpathError, match="no such toolpath file"):
        planner_path(values)
    with pytest.raises(ToolpathError, match="no such toolpath file"):
        planner_toolpath(values, tmp_path)                  # a folder is no file


def test_bounds_of_a_path_include_its_arcs_extremes_and_the_reference():
    # half circle of radius 1 mm about (2, 1) mm, counter-clockwise from the bottom: it
    # reaches x = 3 mm at its middle, beyond both of its ends (x = 2 mm)
    toolpath = toolpath_of(slot_path(size=0.002), 1.0)
    xmin, ymin, xmax, ymax = path_bounds(toolpath)
    assert (xmin, ymin, ymax) == pytest.approx((0.0, 0.0, 0.002), abs=1e-12)
    assert xmax == pytest.approx(0.003, abs=1e-12)
    # a reference that leaves the path's box (it never should) widens the bounds
    table = toolpath.table.copy()
    table[10, 1] = -0.001
    wider = type(toolpath)(toolpath.name, toolpath.path, toolpath.sample_time, table,
                           toolpath.arc_length)
    assert path_bounds(wider)[1] == -0.001


def test_a_toolpath_outside_the_travel_is_a_problem_naming_the_axis():
    far = ProgrammedPath("far", (Move(Line((0.0, 0.0), (0.0, 0.02)), 0.01),
                                 Move(Arc((0.0, 0.03), 0.01, -math.pi / 2, math.pi / 2), 0.01)))
    travel = Travel((-0.1, -0.1), (0.1, 0.035))
    problem = travel_problem(toolpath_of(far, 2.0), travel)
    assert problem.startswith("far spans y = 0.000 .. 40.000 mm")
    assert "travel of axis y" in problem
    assert travel_problem(toolpath_of(far, 2.0), Travel((-0.1, -0.1), (0.1, 0.04))) is None
    inside = np.array(path_bounds(toolpath_of(far, 2.0)))
    assert inside[3] == pytest.approx(0.04)
