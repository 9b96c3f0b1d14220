"""Contours and toolpaths alike: the programmed path of either, its bounds, and whether it
fits in the travel. No ROS.

A Table 1 ``Contour`` and a ``Toolpath`` have one interface (``name``, ``duration``,
``start``, ``end``, ``sample``, ``distance``, ``primitives``); ``programmed_path`` adds
the ``ProgrammedPath`` of either, so the report and the Rerun view draw both alike: a
contour's is its primitives as moves, each programmed at its group's cruise speed V_c
(``Contour.cruise_speeds``). (This lives here, not on ``Contour``: ``toolpath`` imports
``contours``, and ``contours`` importing ``toolpath`` back would be a cycle.)
"""
from __future__ import annotations

import numpy as np

from contour_planner.approach import Travel
from contour_planner.contours import Contour
from contour_planner.toolpath import Move, ProgrammedPath, Toolpath, primitive_bounds


def sampled(path: Contour | Toolpath, sample_time: float) -> np.ndarray:
    """The reference (n+1, 6) of a contour or toolpath at t_k = k Ts, k = 0..n, n =
    duration / Ts: what the planner streams and the batch engine runs. A toolpath planned
    at this Ts gives its own table, exactly (a copy); anything else is ``sample``d."""
    if isinstance(path, Toolpath) and path.sample_time == sample_time:
        return path.table.copy()
    samples = int(round(path.duration / sample_time)) + 1
    return path.sample(np.arange(samples) * sample_time)


def programmed_path(path: Contour | Toolpath) -> ProgrammedPath:
    """The programmed path of a toolpath (its own), or of a contour (its lines and arcs,
    each at its group's cruise speed; no rapids). The same lines and arcs give the same
    contour error: ``programmed_path(c).distance(p) == c.distance(p)``."""
    if isinstance(path, Toolpath):
        return path.path
    return ProgrammedPath(path.name, tuple(
        Move(primitive, float(speed), source=f"{path.name} group {g + 1}")
        for g, (group, speed) in enumerate(zip(path.groups, path.cruise_speeds))
        for primitive in group))


def path_bounds(path) -> tuple[float, float, float, float]:
    """(xmin, ymin, xmax, ymax) [m] of a contour or toolpath: of its lines and arcs, and
    of a toolpath's planned reference (its corners are rounded inside the path, but the
    travel is checked on what is streamed)."""
    boxes = [primitive_bounds(p) for p in path.primitives]
    table = getattr(path, "table", None)
    if table is not None and len(table):
        boxes.append((float(table[:, 0].min()), float(table[:, 1].min()),
                      float(table[:, 0].max()), float(table[:, 1].max())))
    return (min(b[0] for b in boxes), min(b[1] for b in boxes),
            max(b[2] for b in boxes), max(b[3] for b in boxes))


def travel_problem(path, travel: Travel) -> str | None:
    """Why ``path`` (a contour or a toolpath) does not fit in ``travel`` (one line), or None."""
    xmin, ymin, xmax, ymax = path_bounds(path)
    for i, (axis, low, high) in enumerate((("x", xmin, xmax), ("y", ymin, ymax))):
        if low < travel.low[i] or high > travel.high[i]:
            return (f"{path.name} spans {axis} = {low * 1e3:.3f} .. {high * 1e3:.3f} mm, "
                    f"outside the travel of axis {axis} ({travel.low[i] * 1e3:g} .. "
                    f"{travel.high[i] * 1e3:g} mm)")
    return None
