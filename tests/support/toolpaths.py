"""Toolpaths made in code for tests: a programmed path of lines and arcs (and a rapid), and
a time law for it that needs no feed planner (each move rest to rest, as a Table 1 group)."""
import math

import numpy as np

from contour_planner.contours import Arc, Contour, Line
from contour_planner.paths import programmed_path
from contour_planner.toolpath import Move, ProgrammedPath, Toolpath


# a slot of 2 mm: a line, a half circle, a line back, a rapid home (mm, mm/min)
SLOT_GCODE = """G21 G90
G0 X0 Y0
G1 X2 Y0 F300
G3 X2 Y2 I0 J1
G1 X0 Y2
G0 X0 Y0
M2
"""

def toolpath_of(path: ProgrammedPath, duration: float, sample_time: float = 0.001,
                ramp_time: float = 0.1) -> Toolpath:
    """``path`` as a Toolpath whose reference runs each move rest to rest in a time
    proportional to its length (``contours.feed_profile``), sampled every ``sample_time``."""
    timing = Contour(path.name, tuple((m.primitive,) for m in path.moves), duration, ramp_time)
    samples = int(round(duration / sample_time)) + 1
    table = timing.sample(np.arange(samples) * sample_time)
    steps = np.linalg.norm(np.diff(table[:, :2], axis=0), axis=1)
    return Toolpath(path.name, path, sample_time, table,
                    np.concatenate(([0.0], np.cumsum(steps))))


def contour_as_toolpath(contour: Contour, sample_time: float = 0.001) -> Toolpath:
    """A Table 1 contour as a toolpath of the same kind and the same time law: its
    programmed path (``paths.programmed_path``: its lines and arcs) and its own samples."""
    samples = int(round(contour.duration / sample_time)) + 1
    table = contour.sample(np.arange(samples) * sample_time)
    steps = np.linalg.norm(np.diff(table[:, :2], axis=0), axis=1)
    return Toolpath(contour.name, programmed_path(contour), sample_time, table,
                    np.concatenate(([0.0], np.cumsum(steps))))


def slot_path(name: str = "slot", size: float = 0.002, feed: float = 0.005) -> ProgrammedPath:
    """A small part: a line, a half circle (counter-clockwise), a line back, a rapid to the
    start. ``size`` [m] is the slot's length and width."""
    r = size / 2.0
    moves = (Move(Line((0.0, 0.0), (size, 0.0)), feed, source=f"{name}:1"),
             Move(Arc((size, r), r, -math.pi / 2, math.pi / 2), feed, source=f"{name}:2"),
             Move(Line((size, size), (0.0, size)), feed, source=f"{name}:3"),
             Move(Line((0.0, size), (0.0, 0.0)), feed, rapid=True, source=f"{name}:4"))
    return ProgrammedPath(name, moves)
