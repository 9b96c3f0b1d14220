"""The approach move (contour_planner.approach): jerk-limited, time-synchronised, in travel."""
import math

import numpy as np
import pytest

from contour_planner.approach import (ApproachError, ApproachLimits, Travel, approach_needed,
                                      measured_xy, plan_approach)
from contour_planner.contours import APPROACH_CONTOUR, CONTOUR_NAMES
from contour_planner.parameters import (PLANNER_PARAMETERS, planner_approach_limits,
                                        planner_travel)
from stage_contract.schema import defaults
from xy_stage_analysis.presets import load_preset

TS = 1e-3
LIMITS = ApproachLimits(speed=0.02, acceleration=0.2, jerk=5.0)
TRAVEL = Travel((-0.13, -0.175), (0.13, 0.175))
SLACK = 1 + 1e-9          # floating-point rounding of the sampled profile


def assert_within(rows: np.ndarray, limits: ApproachLimits, ts: float = TS) -> None:
    """Speed, acceleration and jerk of the sampled references within the limits, per axis;
    the velocities and accelerations are those of the positions (not just numbers)."""
    velocity, acceleration = rows[:, 2:4], rows[:, 4:6]
    jerk = np.diff(acceleration, axis=0) / ts
    assert np.abs(velocity).max() <= limits.speed * SLACK
    assert np.abs(acceleration).max() <= limits.acceleration * SLACK
    assert np.abs(jerk).max() <= limits.jerk * SLACK
    # trapezoidal integration of v gives the position steps (piecewise-cubic: exact to
    # O(j Ts^3)), of a the velocity steps
    steps = np.diff(rows[:, 0:2], axis=0)
    np.testing.assert_allclose(steps, 0.5 * (velocity[1:] + velocity[:-1]) * ts,
                               atol=limits.jerk * ts ** 3)
    np.testing.assert_allclose(np.diff(velocity, axis=0),
                               0.5 * (acceleration[1:] + acceleration[:-1]) * ts,
                               atol=limits.jerk * ts ** 2)


@pytest.mark.parametrize("start, target", [
    ((0.0, 0.0), (0.03, 0.0)),            # one axis
    ((0.0, 0.0), (0.025, 0.0)),           # the star's start to the circle's
    ((0.1, -0.15), (-0.015, -0.025)),     # far, diagonal: the window's start
    ((0.0, 0.0), (1e-6, -2e-6)),          # a micrometre: never reaches any limit
])
def test_limits_hold_and_it_ends_at_rest_exactly_on_the_target(start, target):
    rows = plan_approach(start, (0.0, 0.0), target, LIMITS, TS, TRAVEL)
    assert rows.shape[1] == 6 and len(rows) >= 2
    np.testing.assert_array_equal(rows[0, 0:2], start)
    np.testing.assert_array_equal(rows[0, 2:6], 0.0)
    np.testing.assert_array_equal(rows[-1], [*target, 0.0, 0.0, 0.0, 0.0])
    assert_within(rows, LIMITS)


def test_both_axes_move_together_on_the_straight_line():
    start, target = np.array([0.1, -0.15]), np.array([-0.015, -0.025])
    rows = plan_approach(start, (0.0, 0.0), target, LIMITS, TS)
    along = (rows[:, 0:2] - start) / (target - start)          # 0 .. 1 on each axis
    np.testing.assert_allclose(along[:, 0], along[:, 1], atol=1e-12)
    assert np.all(np.diff(along[:, 0]) >= -1e-12)               # never back
    # the longer axis runs at its limit: the other one is slowed to arrive with it
    speed = np.abs(rows[:, 2:4]).max(axis=0)
    assert speed[1] == pytest.approx(LIMITS.speed, rel=1e-9)                  # 125 mm
    assert speed[0] == pytest.approx(LIMITS.speed * 0.115 / 0.125, rel=1e-9)  # 115 mm


def test_a_30_mm_move_takes_the_time_optimal_profile():
    """30 mm at 20 mm/s, 0.2 m/s^2, 5 m/s^3: jerk 40 ms, acceleration to 100 ms (jerk
    phases of a/j = 40 ms, constant acceleration for v/a - a/j = 60 ms), cruise, mirrored:
    duration = d/v + v/a + a/j = 1.5 + 0.1 + 0.04 = 1.64 s (Biagiotti & Melchiorri,
    "Trajectory Planning for Automatic Machines and Robots", 2008, §3.4, double S)."""
    rows = plan_approach((0.0, 0.0), (0.0, 0.0), (0.03, 0.0), LIMITS, TS)
    assert (len(rows) - 1) * TS == pytest.approx(0.03 / 0.02 + 0.02 / 0.2 + 0.2 / 5.0, abs=TS)
    assert np.abs(rows[:, 2]).max() == pytest.approx(0.02, rel=1e-9)
    assert np.abs(rows[:, 4]).max() == pytest.approx(0.2, rel=1e-9)
    assert np.abs(np.diff(rows[:, 4]) / TS).max() == pytest.approx(5.0, rel=1e-6)


def test_a_start_in_motion_is_braked_and_brought_back():
    rows = plan_approach((0.0, 0.0), (0.01, -0.005), (0.02, 0.01), LIMITS, TS, TRAVEL)
    np.testing.assert_array_equal(rows[0, 2:4], [0.01, -0.005])
    np.testing.assert_array_equal(rows[-1], [0.02, 0.01, 0.0, 0.0, 0.0, 0.0])
    assert_within(rows, LIMITS)


def test_zero_length_move_gives_no_samples():
    rows = plan_approach((0.025, 0.0), (0.0, 0.0), (0.025, 0.0), LIMITS, TS, TRAVEL)
    assert rows.shape == (0, 6)


def test_approach_needed_only_beyond_the_tolerance():
    assert not approach_needed((0.025 + 1e-7, -1e-7), (0.025, 0.0), 1e-5)
    assert approach_needed((0.025, 2e-5), (0.025, 0.0), 1e-5)
    assert approach_needed((0.0, 1e-12), (0.0, 0.0), 0.0)
    assert not approach_needed((0.0, 0.0), (0.0, 0.0), 0.0)


@pytest.mark.parametrize("start, target, words", [
    ((0.0, 0.0), (0.2, 0.0), "approach target x = 200.000 mm is outside the travel of axis x"),
    ((0.0, 0.0), (0.0, -0.18), "approach target y = -180.000 mm is outside the travel of axis y"),
    ((0.14, 0.0), (0.0, 0.0), "stage's position x = 140.000 mm is outside the travel"),
    ((0.0, 0.0), (math.nan, 0.0), "approach target x = nan mm"),
])
def test_a_point_outside_the_travel_is_refused_with_one_line(start, target, words):
    with pytest.raises(ApproachError) as error:
        plan_approach(start, (0.0, 0.0), target, LIMITS, TS, TRAVEL)
    assert words in str(error.value)
    assert "\n" not in str(error.value)


def test_a_move_that_cannot_stop_inside_the_travel_is_refused():
    # 0.5 mm from the edge, moving out at 20 mm/s: braking at 0.2 m/s^2 takes ~1 mm
    with pytest.raises(ApproachError, match="outside the travel of axis x.*cannot stop"):
        plan_approach((0.1295, 0.0), (0.02, 0.0), (0.0, 0.0), LIMITS, TS, TRAVEL)


@pytest.mark.parametrize("bad", [0.0, -1.0, math.inf, math.nan])
def test_limits_must_be_positive(bad):
    with pytest.raises(ApproachError, match="approach jerk must be a positive number"):
        ApproachLimits(0.02, 0.2, bad)


def test_measured_xy_by_joint_name_else_in_the_contract_order():
    position, velocity = measured_xy(["y", "x"], [0.2, 0.1], [2.0, 1.0])
    np.testing.assert_array_equal(position, [0.1, 0.2])
    np.testing.assert_array_equal(velocity, [1.0, 2.0])
    position, velocity = measured_xy([], [0.1, 0.2], [])
    np.testing.assert_array_equal(position, [0.1, 0.2])
    assert np.isnan(velocity).all()
    position, _ = measured_xy(["stage_x", "stage_y"], [0.1, 0.2], [0.0, 0.0])
    np.testing.assert_array_equal(position, [0.1, 0.2])
    with pytest.raises(ApproachError, match="no x and y to start from"):
        measured_xy(["x"], [0.1], [0.0])


def test_planner_defaults_approach_every_reference_contour_start_within_the_stage_limits():
    """With the default limits, an approach from any corner of the reference stage's travel
    to any contour's start stays inside the travel, and the current it takes at most,
    (M a + B v + F_L + F_S) / Kt on each axis, is under half the drive's limit."""
    values = defaults(PLANNER_PARAMETERS)
    assert values["approach"] is True
    limits, travel = planner_approach_limits(values), planner_travel(values)
    reference = load_preset("reference")
    stage = reference.nodes["/stage"]
    assert travel == Travel((stage["x.travel_min"], stage["y.travel_min"]),
                            (stage["x.travel_max"], stage["y.travel_max"]))
    for axis in "xy":
        plant = reference.plant(axis)
        force = (plant.mass * limits.acceleration + plant.viscous * limits.speed
                 + abs(plant.load_force) + plant.static_friction)
        assert force / plant.force_constant < 0.5 * plant.current_limit
    corners = [(x, y) for x in (travel.low[0], travel.high[0])
               for y in (travel.low[1], travel.high[1])]
    for name in CONTOUR_NAMES:
        target = reference.contour(name).start
        for corner in corners:
            rows = plan_approach(corner, (0.0, 0.0), target, limits, TS, travel)
            assert_within(rows, limits)
            np.testing.assert_array_equal(rows[-1, 0:2], target)


def test_the_approach_name_is_not_a_contour():
    assert APPROACH_CONTOUR not in CONTOUR_NAMES
