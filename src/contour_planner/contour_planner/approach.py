"""The approach move: from wherever the stage is to the contour's start, jerk-limited. No ROS.

A real stage is wherever it was left; a contour starts at rest at its start point. Before
the contour the planner streams a point-to-point move between the two: a time-optimal,
jerk-limited profile on each axis (at most seven phases of constant jerk: jerk up,
constant acceleration, jerk down, cruise, and mirrored; Kröger & Wahl style online
trajectory generation as implemented by Ruckig: L. Berscheid and T. Kröger, "Jerk-limited
Real-time Trajectory Generation with Arbitrary Target States", RSS 2021,
https://ruckig.com). Both axes are synchronised in time (and, from rest, in phase: the
path is the straight segment between the points), and the duration is a whole number of
samples, so the last sample is exactly the target at rest.

The limits are per axis, as a drive's are (``ApproachLimits``): |v_i| <= speed,
|a_i| <= acceleration, |j_i| <= jerk on x and on y; along a diagonal the path speed is at
most sqrt(2) times the axis limit. A target outside the travel, a start outside it, or a
move that would overshoot it, is refused (``ApproachError``) before anything moves.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import ruckig

AXIS_COUNT = 2


class ApproachError(ValueError):
    """An approach that cannot be made: a point outside the travel, bad limits, a failed plan."""


@dataclass(frozen=True)
class ApproachLimits:
    """Per-axis limits of the approach: speed [m/s], acceleration [m/s^2], jerk [m/s^3]."""

    speed: float
    acceleration: float
    jerk: float

    def __post_init__(self):
        for label, value in (("speed", self.speed), ("acceleration", self.acceleration),
                             ("jerk", self.jerk)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
                raise ApproachError(f"approach {label} must be a positive number, got {value!r}")


@dataclass(frozen=True)
class Travel:
    """The box the stage may move in: ``low`` and ``high`` (x, y) [m], inclusive."""

    low: tuple[float, float]
    high: tuple[float, float]

    def problem(self, point, what: str) -> str | None:
        """Why ``point`` is outside the travel (one line), or None when it is inside."""
        for i, axis in enumerate("xy"):
            value, low, high = float(point[i]), self.low[i], self.high[i]
            if not (math.isfinite(value) and low <= value <= high):
                return (f"{what} {axis} = {value * 1e3:.3f} mm is outside the travel of axis "
                        f"{axis} ({low * 1e3:g} .. {high * 1e3:g} mm)")
        return None


def plan_approach(start_xy, start_v, target_xy, limits: ApproachLimits, sample_time: float,
                  travel: Travel | None = None) -> np.ndarray:
    """The approach from ``start_xy`` moving at ``start_v`` (x, y) to ``target_xy`` at rest.

    Returns an array (n, 6) of x, y, vx, vy, ax, ay (SI, the layout of
    ``Contour.sample``) at t = k Ts, k = 0 .. n-1: row 0 is the start, row n-1 is exactly
    the target with zero velocity and acceleration; every row obeys ``limits`` on both
    axes (and so does the jerk between rows, (a_k+1 - a_k)/Ts) when the start is within
    them. A start at rest on the target gives no rows (shape (0, 6)). With ``travel``, a
    start or target outside it, or a profile whose extrema leave it, raises
    ``ApproachError``.
    """
    start = np.asarray(start_xy, dtype=float).reshape(AXIS_COUNT)
    velocity = np.asarray(start_v, dtype=float).reshape(AXIS_COUNT)
    target = np.asarray(target_xy, dtype=float).reshape(AXIS_COUNT)
    if not (np.isfinite(start).all() and np.isfinite(velocity).all()):
        raise ApproachError(f"approach from a non-finite state: position {start.tolist()}, "
                            f"velocity {velocity.tolist()}")
    if not (math.isfinite(sample_time) and sample_time > 0.0):
        raise ApproachError(f"sample_time must be a positive number, got {sample_time!r}")
    if travel is not None:
        problem = travel.problem(target, "the approach target") or travel.problem(
            start, "the stage's position")
        if problem:
            raise ApproachError(problem)
    if np.array_equal(start, target) and not velocity.any():
        return np.zeros((0, 6))
    trajectory = _ruckig_trajectory(start, velocity, target, limits, sample_time)
    if travel is not None:
        for i, axis in enumerate("xy"):
            extrema = trajectory.position_extrema[i]
            if extrema.min < travel.low[i] or extrema.max > travel.high[i]:
                raise ApproachError(
                    f"the approach would reach {axis} = {extrema.min * 1e3:.3f} .. "
                    f"{extrema.max * 1e3:.3f} mm, outside the travel of axis {axis} "
                    f"({travel.low[i] * 1e3:g} .. {travel.high[i] * 1e3:g} mm): the stage "
                    "cannot stop inside it")
    samples = int(round(trajectory.duration / sample_time))
    rows = np.empty((samples + 1, 6))
    for k in range(samples + 1):
        position, speed, acceleration = trajectory.at_time(k * sample_time)
        rows[k] = (*position, *speed, *acceleration)
    rows[-1] = (*target, 0.0, 0.0, 0.0, 0.0)     # exactly at rest on the target
    return rows


def _ruckig_trajectory(start, velocity, target, limits: ApproachLimits, sample_time: float):
    """Ruckig's time-optimal trajectory, phase-synchronised where it can be (else
    time-synchronised), its duration a whole number of samples."""
    generator = ruckig.Ruckig(AXIS_COUNT, sample_time)
    given = ruckig.InputParameter(AXIS_COUNT)
    given.current_position = start.tolist()
    given.current_velocity = velocity.tolist()
    given.current_acceleration = [0.0] * AXIS_COUNT
    given.target_position = target.tolist()
    given.target_velocity = [0.0] * AXIS_COUNT
    given.target_acceleration = [0.0] * AXIS_COUNT
    given.max_velocity = [float(limits.speed)] * AXIS_COUNT
    given.max_acceleration = [float(limits.acceleration)] * AXIS_COUNT
    given.max_jerk = [float(limits.jerk)] * AXIS_COUNT
    given.synchronization = ruckig.Synchronization.Phase
    given.duration_discretization = ruckig.DurationDiscretization.Discrete
    trajectory = ruckig.Trajectory(AXIS_COUNT)
    try:
        result = generator.calculate(given, trajectory)
    except ruckig.RuckigError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else "invalid input"
        raise ApproachError(f"no approach from {start.tolist()} to {target.tolist()}: "
                            f"{first}") from exc
    if result not in (ruckig.Result.Working, ruckig.Result.Finished):
        raise ApproachError(f"no approach from {start.tolist()} to {target.tolist()}: {result}")
    return trajectory


def approach_needed(start_xy, target_xy, tolerance: float) -> bool:
    """True when the stage is farther than ``tolerance`` from the target on some axis.

    Within it the contour starts directly, as it always did from its start point: the
    encoder's quantisation and noise leave the reading a fraction of a micrometre off
    the start, which the controllers absorb and an approach should not replace.
    """
    offset = np.abs(np.asarray(target_xy, dtype=float) - np.asarray(start_xy, dtype=float))
    return bool(np.max(offset) > tolerance)


def measured_xy(names, position, velocity) -> tuple[np.ndarray, np.ndarray]:
    """Position and velocity (x, y) from a JointState's fields: the joints named ``x`` and
    ``y`` when it has both, else its first two, in the drive contract's order (x, then y,
    whatever ``joint_names`` calls them: docs/drive_contract.md). NaN velocity where the
    state gives none."""
    names = list(names)
    i, j = (names.index("x"), names.index("y")) if {"x", "y"} <= set(names) else (0, 1)
    if max(i, j) >= len(position):
        raise ApproachError(f"a JointState with {len(position)} position(s) (names {names}): "
                            "no x and y to start from")
    pos = np.array([position[i], position[j]], dtype=float)
    vel = np.array([velocity[i] if i < len(velocity) else math.nan,
                    velocity[j] if j < len(velocity) else math.nan], dtype=float)
    return pos, vel
