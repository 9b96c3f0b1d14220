"""Toolpath files: the programmed path of a G-code, DXF or SVG file, by its suffix, and
its planned toolpath. No ROS."""
from __future__ import annotations

from pathlib import Path

from contour_planner import gcode
from contour_planner.feed import plan_feed
from contour_planner.toolpath import (DXF_SUFFIXES, GCODE_SUFFIXES, SVG_SUFFIXES,
                                      TOOLPATH_SUFFIXES, FeedLimits, ProgrammedPath, Toolpath,
                                      ToolpathError)


def read_path(file: str | Path, *, chord_tolerance: float = 1e-6,
              default_feed: float = FeedLimits.default_feed) -> ProgrammedPath:
    """The programmed path of a G-code, DXF or SVG file, by its suffix. ``default_feed``
    [m/s] is the feed of a DXF or SVG drawing (which programs none); a G-code file must
    program F before its first feed move (``gcode.read_gcode`` refuses it otherwise)."""
    file = Path(file)
    suffix = file.suffix.lower()
    if not file.is_file():
        raise ToolpathError(f"no such toolpath file: {file}")
    if suffix in GCODE_SUFFIXES:
        return gcode.read_gcode(file)
    if suffix in DXF_SUFFIXES:
        from contour_planner import dxf          # on demand: ezdxf takes ~0.3 s to import
        return dxf.read_dxf(file, chord_tolerance=chord_tolerance, feed=default_feed)
    if suffix in SVG_SUFFIXES:
        from contour_planner import svg          # (svgpathtools imports scipy)
        return svg.read_svg(file, chord_tolerance=chord_tolerance, feed=default_feed)
    raise ToolpathError(f"unknown toolpath format {suffix!r} of {file}; known: "
                        f"{', '.join(TOOLPATH_SUFFIXES)}")


def load_toolpath(file: str | Path, limits: FeedLimits | None = None, *,
                  sample_time: float = 0.001, chord_tolerance: float = 1e-6) -> Toolpath:
    """Read ``file`` (``read_path``) and plan its feed (``feed.plan_feed``)."""
    limits = limits or FeedLimits()
    path = read_path(file, chord_tolerance=chord_tolerance, default_feed=limits.default_feed)
    return plan_feed(path, limits, sample_time)
