"""SVG reader (svgpathtools): the drawing's paths and shapes as a programmed path. No ROS.

- ``<path>``, ``<line>``, ``<polyline>``, ``<polygon>``, ``<rect>``, ``<circle>``,
  ``<ellipse>`` in the root and in ``<g>`` groups, with their ``transform`` s applied
  (svgpathtools ``Document.paths``);
- a line segment -> a line; a circular arc (rx = ry after the transforms) -> an arc;
  elliptical arcs and quadratic / cubic Béziers -> lines and arcs within
  ``chord_tolerance`` (``drawing.fit_lines_and_arcs`` on adaptive samples of the curve at
  a tenth of the tolerance);
- each continuous subpath is a chain; the chains in document order, joined by rapids.

Refused: ``<text>`` (convert text to paths), ``<use>``, ``<image>``, nested ``<svg>``,
``<a>``, ``<switch>``, ``<foreignObject>`` and any other drawn element that is not one of
the shapes above; an arc under a mirroring transform (svgpathtools cannot apply it exactly).
Not drawn and skipped: ``<defs>``, ``<title>``, ``<desc>``, ``<metadata>``, ``<style>``,
clip paths, masks, markers, patterns, gradients, filters, symbols, and elements of other
namespaces (an editor's own, e.g. Inkscape's).

Units: with ``width`` and ``height`` (mm, cm, in, pt, pc, px at 96 px/in; a bare number is
px) and a ``viewBox``, one user unit is width / viewBox width (the same as height /
viewBox height, else refused); with width and height and no viewBox, one user unit is
1 px; without width and height, one user unit is 1 mm. The user coordinate origin is the
stage origin (the viewBox scales, its offset does not move the drawing). SVG's y runs
down: y_stage = -y_svg (x_stage = x_svg), times the unit.
"""
from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

from contour_planner.contours import Arc, Line
from contour_planner.drawing import Piece, fit_lines_and_arcs, programmed_path, sample_curve
from contour_planner.programmed import ProgrammedPath, ToolpathError

SVG_NS = "{http://www.w3.org/2000/svg}"
LENGTH_METRES = {"mm": 1e-3, "cm": 1e-2, "in": 0.0254, "pt": 0.0254 / 72.0,
                 "pc": 0.0254 / 6.0, "px": 0.0254 / 96.0, "": 0.0254 / 96.0}
SHAPES = ("path", "line", "polyline", "polygon", "rect", "circle", "ellipse")
NOT_DRAWN = ("defs", "title", "desc", "metadata", "style", "clipPath", "mask", "marker",
             "pattern", "linearGradient", "radialGradient", "filter", "symbol", "script")
TEXT = ("text", "tspan", "textPath")
CURVE_SAMPLE_FRACTION = 0.1      # samples' chord error, as a fraction of the tolerance
CURVE_FIT_FRACTION = 0.8         # the arcs' distance to the samples, as a fraction of it
CIRCULAR = 1e-9                  # relative |rx - ry| of an arc taken as circular

_LENGTH = re.compile(r"^\s*([+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)\s*([a-z%]*)\s*$")


def _length(text: str, label: str, where: str) -> float:
    match = _LENGTH.match(text)
    if match is None or match.group(2) not in LENGTH_METRES:
        raise ToolpathError(f"{label}={text!r}: a length in mm, cm, in, pt, pc or px is needed",
                            where)
    value = float(match.group(1)) * LENGTH_METRES[match.group(2)]
    if not value > 0.0:
        raise ToolpathError(f"{label}={text!r} must be positive", where)
    return value


def user_unit(root, where: str) -> float:
    """Metres per user unit of the SVG root (module docstring)."""
    width, height = root.get("width"), root.get("height")
    if width is None and height is None:
        return 1e-3
    if width is None or height is None:
        raise ToolpathError("give both width and height, or neither (1 unit = 1 mm)", where)
    width_m, height_m = _length(width, "width", where), _length(height, "height", where)
    box = root.get("viewBox")
    if box is None:
        return LENGTH_METRES["px"]
    try:
        _, _, box_w, box_h = (float(v) for v in box.replace(",", " ").split())
    except ValueError as error:
        raise ToolpathError(f"viewBox={box!r} is not four numbers", where) from error
    if not (box_w > 0.0 and box_h > 0.0):
        raise ToolpathError(f"viewBox={box!r}: width and height must be positive", where)
    sx, sy = width_m / box_w, height_m / box_h
    if abs(sx - sy) > 1e-9 * max(sx, sy):
        raise ToolpathError(f"viewBox={box!r} and width/height {width}/{height} scale x and y "
                            f"differently", where)
    return sx


def _check_elements(root, where: str) -> dict[int, int]:
    """Refuse text and the drawn elements this reader does not follow; the document order
    of the shapes (id(element) -> index)."""
    for element in root.iter():
        if element.tag in tuple(SVG_NS + t for t in TEXT):
            raise ToolpathError(f"<{element.tag[len(SVG_NS):]}> element refused: convert text "
                                f"to paths (e.g. Inkscape: Path > Object to Path)", where)
    order: dict[int, int] = {}

    def walk(group):
        for child in group:
            tag = child.tag if isinstance(child.tag, str) else ""
            if not tag.startswith(SVG_NS):
                continue                       # comments, other namespaces: not drawn
            local = tag[len(SVG_NS):]
            if local == "g":
                walk(child)
            elif local in SHAPES:
                order[id(child)] = len(order)
            elif local not in NOT_DRAWN:
                label = child.get("id")
                raise ToolpathError(f"<{local}>{f' id={label!r}' if label else ''} is not "
                                    f"supported (paths and basic shapes in groups only)", where)

    walk(root)
    return order


def _stage(z: complex, unit: float) -> np.ndarray:
    return np.array([z.real * unit, -z.imag * unit])


def _segment_primitives(segment, unit: float, chord_tolerance: float, where: str):
    # svgpathtools on demand: slow to import, only an SVG file needs it
    from svgpathtools import Arc as SvgArc
    from svgpathtools import Line as SvgLine

    start, end = _stage(segment.start, unit), _stage(segment.end, unit)
    if isinstance(segment, SvgLine):
        if np.array_equal(start, end):
            return []
        return [Line(tuple(start), tuple(end))]
    if isinstance(segment, SvgArc):
        rx, ry = abs(segment.radius.real), abs(segment.radius.imag)
        if abs(rx - ry) <= CIRCULAR * max(rx, ry):
            centre = _stage(segment.center, unit)
            radius = float(np.hypot(*(start - centre)))
            middle = _stage(segment.point(0.5), unit)
            turn = ((middle[0] - start[0]) * (end[1] - middle[1])
                    - (middle[1] - start[1]) * (end[0] - middle[0]))
            direction = 1.0 if turn > 0.0 else -1.0
            phi = math.atan2(start[1] - centre[1], start[0] - centre[0])
            arc = Arc((float(centre[0]), float(centre[1])), radius, phi,
                      phi + direction * math.radians(abs(segment.delta)))
            return [arc]
    samples = sample_curve(segment.point, CURVE_SAMPLE_FRACTION * chord_tolerance / unit)
    points = samples * np.array([unit, -unit])
    points[0], points[-1] = start, end
    return fit_lines_and_arcs(points, CURVE_FIT_FRACTION * chord_tolerance)


def read_svg(file: str | Path, *, chord_tolerance: float = 1e-6, feed: float = 0.02,
             name: str | None = None) -> ProgrammedPath:
    """The programmed path of the SVG file ``file`` [m, m/s]; ``chord_tolerance`` [m]:
    how far the lines and arcs of a Bézier or an elliptical arc may lie from it."""
    # svgpathtools on demand: slow to import, only an SVG file needs it
    from svgpathtools import Arc as SvgArc
    from svgpathtools import Document

    file = Path(file)
    where = file.name
    if not (math.isfinite(chord_tolerance) and chord_tolerance > 0.0):
        raise ToolpathError(f"chord_tolerance must be positive, got {chord_tolerance!r}", where)
    try:
        document = Document(str(file))
    except Exception as error:             # ElementTree's ParseError, OSError
        raise ToolpathError(f"cannot read SVG: {error}", where) from error
    root = document.tree.getroot()
    if root.tag != SVG_NS + "svg":
        raise ToolpathError(f"the root element is {root.tag!r}, not an SVG <svg> (is the "
                            f"xmlns=\"http://www.w3.org/2000/svg\" declared?)", where)
    order = _check_elements(root, where)
    unit = user_unit(root, where)
    paths = sorted(document.paths(), key=lambda p: order.get(id(p.element), len(order)))
    pieces = []
    for path in paths:
        element = path.element
        label = f"{where}: <{element.tag[len(SVG_NS):]}>"
        if element.get("id"):
            label += f" id={element.get('id')!r}"
        matrix = np.asarray(path.transform, dtype=float)[:2, :2]
        mirrored = np.linalg.det(matrix) < 0.0
        if mirrored and matrix[0, 0] * matrix[1, 1] >= 0.0 and any(
                isinstance(s, SvgArc) for s in path):
            raise ToolpathError("an arc under a mirroring transform is refused (svgpathtools "
                                "does not flip its sweep): apply the transform in the editor",
                                label)
        for subpath in path.continuous_subpaths():
            primitives = []
            for segment in subpath:
                primitives += _segment_primitives(segment, unit, chord_tolerance, label)
            if primitives:
                pieces.append(Piece(primitives, label))
    return programmed_path(name or file.stem, [[piece] for piece in pieces], feed)


__all__ = ["read_svg", "user_unit", "LENGTH_METRES"]
