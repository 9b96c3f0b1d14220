"""DXF reader (ezdxf): the drawing's lines, arcs, circles, polylines and splines as a
programmed path. No ROS.

- LINE -> a line; ARC -> an arc (counter-clockwise from its start angle to its end angle,
  as DXF draws it); CIRCLE -> one counter-clockwise turn from angle 0;
- LWPOLYLINE -> lines, and arcs where a vertex has a bulge b (the segment to the next vertex
  sweeps theta = 4 atan b, b > 0 counter-clockwise; closed: the last vertex to the first);
- SPLINE -> lines and arcs within ``chord_tolerance`` (``drawing.fit_lines_and_arcs`` on
  ezdxf's flattening of the B-spline at a tenth of the tolerance).

Only the modelspace is read. Any other entity (TEXT, POINT, INSERT, HATCH, POLYLINE, ...)
is refused naming its type and handle (``gear.dxf: TEXT #2A``), and so is an entity not
drawn in the x-y plane (extrusion other than +z); z coordinates are dropped.

Units from $INSUNITS: 1 in, 2 ft, 4 mm, 5 cm, 6 m, 8 microinch, 9 mil, 13 micron, 14 dm;
0 (unitless) is taken as mm. Other units are refused.

The entities are chained end to start (reversed as needed) and the chains are ordered
greedy nearest from the origin (``drawing.chain_pieces``), joined by rapids; every feed
move has the feed ``feed`` [m/s].
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from contour_planner.contours import Arc, Line
from contour_planner.drawing import Piece, chain_pieces, fit_lines_and_arcs, programmed_path
from contour_planner.programmed import ProgrammedPath, ToolpathError

# $INSUNITS code -> metres per drawing unit (0, unitless: mm assumed)
INSUNITS_METRES = {0: 1e-3, 1: 0.0254, 2: 0.3048, 4: 1e-3, 5: 1e-2, 6: 1.0, 8: 2.54e-8,
                   9: 2.54e-5, 13: 1e-6, 14: 0.1}
SPLINE_SAMPLE_FRACTION = 0.1     # the flattening's chord error, as a fraction of the tolerance
SPLINE_FIT_FRACTION = 0.8        # the arcs' distance to the samples, as a fraction of it


def _bulge_primitive(p0, p1, bulge: float, scale: float):
    """The arc (or line, bulge 0) from vertex p0 to p1 of a polyline: sweep
    theta = 4 atan b, radius r = d (1 + b^2) / (4 |b|), centre at (d/2)(1 - b^2)/(2 b) to
    the left of the chord's midpoint (d: the chord)."""
    a = (p0[0] * scale, p0[1] * scale)
    b = (p1[0] * scale, p1[1] * scale)
    dx, dy = b[0] - a[0], b[1] - a[1]
    chord = math.hypot(dx, dy)
    if chord == 0.0:
        return None
    if bulge == 0.0:
        return Line(a, b)
    left = (-dy / chord, dx / chord)
    offset = 0.5 * chord * (1.0 - bulge * bulge) / (2.0 * bulge)
    centre = (0.5 * (a[0] + b[0]) + offset * left[0], 0.5 * (a[1] + b[1]) + offset * left[1])
    radius = chord * (1.0 + bulge * bulge) / (4.0 * abs(bulge))
    phi = math.atan2(a[1] - centre[1], a[0] - centre[0])
    return Arc(centre, radius, phi, phi + 4.0 * math.atan(bulge))


def _entity_piece(entity, scale: float, chord_tolerance: float, where: str) -> Piece:
    kind = entity.dxftype()
    if entity.dxf.hasattr("extrusion"):
        extrusion = entity.dxf.extrusion
        if not (abs(extrusion[0]) < 1e-12 and abs(extrusion[1]) < 1e-12 and extrusion[2] > 0):
            raise ToolpathError(f"{kind} is not drawn in the x-y plane (extrusion "
                                f"{tuple(extrusion)})", where)
    if kind == "LINE":
        start, end = entity.dxf.start, entity.dxf.end
        a, b = (start[0] * scale, start[1] * scale), (end[0] * scale, end[1] * scale)
        return Piece([Line(a, b)] if a != b else [], where)
    if kind in ("ARC", "CIRCLE"):
        centre = (entity.dxf.center[0] * scale, entity.dxf.center[1] * scale)
        radius = entity.dxf.radius * scale
        if not radius > 0.0:
            raise ToolpathError(f"{kind} radius must be positive", where)
        if kind == "CIRCLE":
            return Piece([Arc(centre, radius, 0.0, 2.0 * math.pi)], where)
        start = math.radians(entity.dxf.start_angle)
        sweep = math.radians((entity.dxf.end_angle - entity.dxf.start_angle) % 360.0)
        if sweep == 0.0:
            raise ToolpathError("ARC with equal start and end angles", where)
        return Piece([Arc(centre, radius, start, start + sweep)], where)
    if kind == "LWPOLYLINE":
        vertices = [(x, y, b) for x, y, b in entity.get_points("xyb")]
        if entity.closed and vertices:
            vertices.append(vertices[0])
        primitives = []
        for (x0, y0, bulge), (x1, y1, _) in zip(vertices, vertices[1:]):
            primitive = _bulge_primitive((x0, y0), (x1, y1), bulge, scale)
            if primitive is not None:
                primitives.append(primitive)
        return Piece(primitives, where)
    if kind == "SPLINE":
        spline = entity.construction_tool()
        flat = spline.flattening(SPLINE_SAMPLE_FRACTION * chord_tolerance / scale, segments=16)
        points = np.array([(v[0] * scale, v[1] * scale) for v in flat])
        return Piece(fit_lines_and_arcs(points, SPLINE_FIT_FRACTION * chord_tolerance), where)
    raise ToolpathError(f"entity type {kind} is not supported (LINE, ARC, CIRCLE, LWPOLYLINE, "
                        f"SPLINE only)", where)


def read_dxf(file: str | Path, *, chord_tolerance: float = 1e-6, feed: float = 0.02,
             name: str | None = None) -> ProgrammedPath:
    """The programmed path of the DXF file ``file`` [m, m/s]; ``chord_tolerance`` [m]:
    how far a spline's lines and arcs may lie from it."""
    import ezdxf  # on demand: slow to import, only a DXF file needs it

    file = Path(file)
    if not (math.isfinite(chord_tolerance) and chord_tolerance > 0.0):
        raise ToolpathError(f"chord_tolerance must be positive, got {chord_tolerance!r}",
                            file.name)
    try:
        document = ezdxf.readfile(file)
    except (OSError, ezdxf.DXFError) as error:
        raise ToolpathError(f"cannot read DXF: {error}", file.name) from error
    units = int(document.header.get("$INSUNITS", 0))
    if units not in INSUNITS_METRES:
        raise ToolpathError(f"$INSUNITS {units} is not supported (known: "
                            f"{sorted(INSUNITS_METRES)})", file.name)
    scale = INSUNITS_METRES[units]
    pieces = []
    for entity in document.modelspace():
        where = f"{file.name}: {entity.dxftype()} #{entity.dxf.handle}"
        pieces.append(_entity_piece(entity, scale, chord_tolerance, where))
    chains = chain_pieces([p for p in pieces if p.primitives])
    return programmed_path(name or file.stem, chains, feed)


__all__ = ["read_dxf", "INSUNITS_METRES"]
