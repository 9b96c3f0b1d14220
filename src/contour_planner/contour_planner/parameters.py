"""Parameters of the planner node (``/planner`` in ``config/*.yaml``)."""
from __future__ import annotations

from contour_planner.approach import ApproachLimits, Travel
from contour_planner.contours import CONTOUR_NAMES, SIZE_PARAMETERS, Contour, make_contour

PLANNER_PARAMETERS = {
    "contour": dict(default="star", choices=CONTOUR_NAMES, description="contour of Table 1"),
    "sample_time": dict(default=0.001, range=(1e-5, 0.1), description="setpoint period Ts [s]"),
    "duration": dict(default=10.0, range=(1e-3, 1e5),
                     description="duration T of the contour; the end point is held after it [s]"),
    "ramp_time": dict(default=0.5, range=(1e-6, 1e3),
                      description="longest speed ramp T_r of a rest-to-rest group [s]"),
    **{size.name: dict(default=size.default, range=(1e-6, size.high),
                       description=size.description) for size in SIZE_PARAMETERS},
    "offset_x": dict(default=0.0, range=(-1.0, 1.0), description="shift of the contour in x [m]"),
    "offset_y": dict(default=0.0, range=(-1.0, 1.0), description="shift of the contour in y [m]"),
    "window": dict(default=200, range=(1, 100000),
                   description="setpoints streamed ahead of the newest stage tick [ticks]"),
    "lead_ticks": dict(default=0, range=(0, 10**9),
                       description="the contour starts this many ticks after the first stage "
                                   "tick the planner sees"),
    # the approach (contour_planner.approach): from the measured position to the start
    "approach": dict(default=True,
                     description="before the contour, move from the measured position to its "
                                 "start (jerk-limited); false: the contour starts at once"),
    "approach_speed": dict(default=0.02, range=(1e-6, 1.0),
                           description="speed limit of the approach, per axis [m/s]"),
    "approach_acceleration": dict(default=0.2, range=(1e-6, 100.0),
                                  description="acceleration limit of the approach, per axis "
                                              "[m/s^2]"),
    "approach_jerk": dict(default=5.0, range=(1e-6, 1e5),
                          description="jerk limit of the approach, per axis [m/s^3]"),
    "approach_tolerance": dict(default=1e-5, range=(0.0, 1e-2),
                               description="a measured start this close to the contour's start "
                                           "(each axis) needs no approach [m]"),
    # the stage's travel, under the stage's names (x.travel_min, ...: one /** entry, or a
    # copy of /stage's, sets both); the approach must stay inside it
    **{f"{axis}.{bound}": dict(default=value, range=(-10.0, 10.0),
                               description=f"{bound.replace('_', ' ')} of axis {axis} the "
                                           f"approach must stay in: the stage's {axis}.{bound} [m]")
       for axis, travel in (("x", 0.13), ("y", 0.175))
       for bound, value in (("travel_min", -travel), ("travel_max", travel))},
}


def planner_contour(values: dict, name: str | None = None) -> Contour:
    """The contour that validated planner parameters describe (``name`` overrides it)."""
    return make_contour(
        name or values["contour"], values["duration"], values["ramp_time"],
        offset=(values["offset_x"], values["offset_y"]),
        **{size.name: values[size.name] for size in SIZE_PARAMETERS})


def planner_approach_limits(values: dict) -> ApproachLimits:
    """The approach's per-axis limits from validated planner parameters."""
    return ApproachLimits(values["approach_speed"], values["approach_acceleration"],
                          values["approach_jerk"])


def planner_travel(values: dict) -> Travel:
    """The travel the approach must stay in, from validated planner parameters."""
    return Travel((values["x.travel_min"], values["y.travel_min"]),
                  (values["x.travel_max"], values["y.travel_max"]))
