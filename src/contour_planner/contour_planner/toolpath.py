"""Toolpaths: programmed paths of lines and circular arcs read from G-code, DXF or SVG,
and the planned time law that streams them. No ROS.

Three layers, each a plain value:

``ProgrammedPath``
    What the file programs: a chain of ``Move`` s (a ``Line`` or an ``Arc`` of
    ``contours``, in metres, in the stage's x-y frame), each with its programmed feed
    [m/s] or marked as a rapid (G0, or the travel between the strokes of a drawing).
    Consecutive moves join end to start. Splines and Béziers of the source are already
    lines and arcs here, within the reader's chord tolerance. Readers:
    ``gcode.read_gcode``, ``dxf.read_dxf``, ``svg.read_svg``; ``toolpath_files.read_path``
    picks one by the file's suffix. The types live in ``programmed``.
``FeedLimits``
    What the feed planner must honour: the programmed feed, per-axis velocity,
    acceleration and jerk limits, and the corner tolerance (how far the reference may
    leave the programmed path where it rounds a corner instead of stopping).
``Toolpath``
    The planned reference: x, y, vx, vy, ax, ay at every sample t = k Ts (k = 0..n),
    at rest at both ends (``feed.plan_feed``; ``toolpath_files.load_toolpath`` reads and
    plans a file). It has the interface of a Table 1
    ``Contour`` (``name``, ``duration``, ``start``, ``end``, ``sample(t)``,
    ``distance(points)``, ``primitives``), so the planner node, the batch engine, the
    report and the sweep take either.

The contour error of a toolpath run is the exact distance to the programmed path
(``ProgrammedPath.distance``: to its lines and arcs, rapids included), not to the
rounded reference.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from contour_planner.contours import Arc, Line, Primitive
from contour_planner.programmed import (Move, PathDistanceIndex, ProgrammedPath,  # noqa: F401
                                        ToolpathError, primitive_bounds, primitive_end,
                                        primitive_start)

# file suffixes of each reader (case-insensitive)
GCODE_SUFFIXES = (".nc", ".ngc", ".gcode", ".tap", ".cnc")
DXF_SUFFIXES = (".dxf",)
SVG_SUFFIXES = (".svg",)
TOOLPATH_SUFFIXES = GCODE_SUFFIXES + DXF_SUFFIXES + SVG_SUFFIXES


@dataclass(frozen=True)
class FeedLimits:
    """What the feed planner honours (planner parameters ``feed_*``; docs/feed_planning.md).

    ``velocity``, ``acceleration``, ``jerk``: per-axis limits (x, y) [m/s, m/s^2, m/s^3]
    of the reference. ``corner_tolerance`` [m]: how far the reference may leave the
    programmed path where it rounds a corner or a curvature step instead of stopping.
    ``default_feed`` [m/s]: the feed of a drawing's moves (DXF and SVG program none; a
    G-code file must program F before its first feed move)."""

    # the defaults: what the reference preset's laws track about as well as the Table 1
    # contours (docs/cli.md, "Toolpaths"); the approach's speed and jerk
    velocity: tuple[float, float] = (0.02, 0.02)
    acceleration: tuple[float, float] = (0.1, 0.1)
    jerk: tuple[float, float] = (5.0, 5.0)
    corner_tolerance: float = 1e-5
    default_feed: float = 0.02

    def __post_init__(self):
        for label, pair in (("velocity", self.velocity), ("acceleration", self.acceleration),
                            ("jerk", self.jerk)):
            if len(pair) != 2 or not all(math.isfinite(v) and v > 0.0 for v in pair):
                raise ToolpathError(f"feed limit {label} must be two positive numbers (x, y), "
                                    f"got {pair!r}")
        for label, value in (("corner_tolerance", self.corner_tolerance),
                             ("default_feed", self.default_feed)):
            if not (math.isfinite(value) and value > 0.0):
                raise ToolpathError(f"feed limit {label} must be positive, got {value!r}")


@dataclass(frozen=True)
class Toolpath:
    """A planned toolpath: ``table`` rows x, y, vx, vy, ax, ay (SI) at t = k ``sample_time``,
    k = 0..n, at rest at both ends; ``arc_length`` (n+1,) is the distance travelled along
    the planned reference (for the report's feed along the path). After t = n Ts the end
    point is held, as a contour holds its end."""

    name: str
    path: ProgrammedPath
    sample_time: float
    table: np.ndarray
    arc_length: np.ndarray = field(repr=False)

    @property
    def duration(self) -> float:
        return (self.table.shape[0] - 1) * self.sample_time

    @property
    def start(self) -> np.ndarray:
        return self.path.start

    @property
    def end(self) -> np.ndarray:
        return self.path.end

    @property
    def primitives(self) -> tuple[Primitive, ...]:
        return self.path.primitives

    @property
    def length(self) -> float:
        return self.path.length

    def sample(self, t: np.ndarray) -> np.ndarray:
        """Reference at times ``t`` [s]: array (len(t), 6). Times on the sample grid give
        its rows; times between are interpolated linearly; after the end, the end point
        at rest; before 0, the start at rest."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        position = t / self.sample_time
        last = self.table.shape[0] - 1
        k = np.clip(np.floor(position + 1e-9).astype(np.int64), 0, last)
        frac = np.clip(position - k, 0.0, 1.0)
        nxt = np.minimum(k + 1, last)
        out = self.table[k] + (self.table[nxt] - self.table[k]) * frac[:, None]
        out[position >= last] = self.table[last]
        out[position <= 0.0] = self.table[0]
        return out

    def distance(self, points: np.ndarray) -> np.ndarray:
        """The contour error: distance to the programmed path (not to the reference)."""
        return self.path.distance(points)


__all__ = ["Arc", "Line", "Move", "ProgrammedPath", "FeedLimits", "Toolpath", "ToolpathError",
           "primitive_bounds", "TOOLPATH_SUFFIXES"]
