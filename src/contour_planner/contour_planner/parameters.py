"""Parameters of the planner node (``/planner`` in ``config/*.yaml``).

The planner streams either a contour of Table 1 (``contour``, its sizes, ``duration``,
``ramp_time``, ``offset_x/y``) or, when ``toolpath`` names a file, a toolpath: the
programmed path of that G-code, DXF or SVG file (``toolpath.read_path``, in the file's own
coordinates: the offsets shift contours only) planned under the feed limits ``feed_*``,
``corner_tolerance`` and ``default_feed`` (``toolpath.FeedLimits``, ``feed.plan_feed``).
``planner_path`` gives whichever of the two the values describe.
"""
from __future__ import annotations

import hashlib
from pathlib import Path

from contour_planner.approach import ApproachLimits, Travel
from contour_planner.contours import CONTOUR_NAMES, SIZE_PARAMETERS, Contour, make_contour
from contour_planner.toolpath import FeedLimits, Toolpath, ToolpathError
from contour_planner.toolpath_files import load_toolpath

PLANNER_PARAMETERS = {
    "contour": dict(default="star", choices=CONTOUR_NAMES,
                    description="contour of Table 1 (when toolpath is '')"),
    # a toolpath instead of a contour (contour_planner.toolpath): the file and its feed limits
    "toolpath": dict(default="",
                     description="G-code (.nc .ngc .gcode .tap .cnc), DXF or SVG file to stream "
                                 "instead of the contour; '' streams the contour"),
    **{f"feed_{quantity}_{axis}": dict(default=default, range=limits,
                                       description=f"{quantity} limit of axis {axis} of a "
                                                   f"toolpath's reference [{unit}]")
       for quantity, default, limits, unit in (
           ("velocity", FeedLimits().velocity[0], (1e-6, 1.0), "m/s"),
           ("acceleration", FeedLimits().acceleration[0], (1e-6, 100.0), "m/s^2"),
           ("jerk", FeedLimits().jerk[0], (1e-6, 1e6), "m/s^3"))
       for axis in "xy"},
    "corner_tolerance": dict(default=1e-5, range=(1e-9, 1e-2),
                             description="how far a toolpath's reference may leave the "
                                         "programmed path to round a corner [m]"),
    "default_feed": dict(default=0.02, range=(1e-6, 1.0),
                         description="feed of a toolpath move whose file programs none (DXF, "
                                     "SVG, G-code before its first F) [m/s]"),
    "chord_tolerance": dict(default=1e-6, range=(1e-9, 1e-3),
                            description="how far the lines and arcs of a toolpath may leave "
                                        "the file's splines and Beziers [m]"),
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


def planner_feed_limits(values: dict) -> FeedLimits:
    """The toolpath's feed limits (``FeedLimits``) from validated planner parameters."""
    return FeedLimits(velocity=(values["feed_velocity_x"], values["feed_velocity_y"]),
                      acceleration=(values["feed_acceleration_x"], values["feed_acceleration_y"]),
                      jerk=(values["feed_jerk_x"], values["feed_jerk_y"]),
                      corner_tolerance=values["corner_tolerance"],
                      default_feed=values["default_feed"])


def file_digest(file: str | Path) -> str:
    """SHA-256 of a file's bytes (hex): what a run folder records of its toolpath."""
    try:
        return hashlib.sha256(Path(file).read_bytes()).hexdigest()
    except OSError as exc:
        raise ToolpathError(f"cannot read the toolpath file {file}: "
                            f"{exc.strerror or exc}") from exc


def planner_toolpath(values: dict, file: str | Path | None = None) -> Toolpath:
    """The toolpath of ``file`` (default: the ``toolpath`` parameter) planned under the feed
    limits, sample time and chord tolerance of validated planner parameters.

    Plans are kept by the file's name and content (SHA-256) and the limits: the same file
    (or a copy of it under the same name, as in a run folder) is planned once per process.
    Raises ``ToolpathError`` for a missing, unreadable or unplannable file."""
    file = Path(file if file is not None else values["toolpath"])
    if not str(file) or str(file) == ".":
        raise ToolpathError("no toolpath file given")
    if not file.is_file():
        raise ToolpathError(f"no such toolpath file: {file}")
    key = (file.name, file_digest(file), planner_feed_limits(values), values["sample_time"],
           values["chord_tolerance"])
    if key not in _PLANNED:
        if len(_PLANNED) >= PLANNED_KEPT:
            _PLANNED.pop(next(iter(_PLANNED)))          # the oldest plan
        _PLANNED[key] = load_toolpath(file, key[2], sample_time=key[3], chord_tolerance=key[4])
    return _PLANNED[key]


# toolpaths planned in this process, by (file name, SHA-256, limits, Ts, chord tolerance)
_PLANNED: dict[tuple, Toolpath] = {}
PLANNED_KEPT = 32


def planner_path(values: dict) -> Contour | Toolpath:
    """What validated planner parameters stream: the toolpath when ``toolpath`` names a
    file, else the contour."""
    return planner_toolpath(values) if values["toolpath"] else planner_contour(values)
