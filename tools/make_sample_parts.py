#!/usr/bin/env python3
"""Write the sample parts of config/toolpaths/ (deterministic: the same bytes every run on
one machine; between machines the last digit of a gear spline's control point may differ,
as ezdxf fits the splines with a linear solve in numpy, whose BLAS kernels depend on the CPU).

- ``gear.dxf``: a 12-tooth spur gear outline (module 2 mm, 20 deg pressure angle): root
  ARCs, radial LINEs from the root to the base circle, involute flanks as SPLINEs through
  points of the involute (the left flanks drawn base to tip, so the reader must reverse
  them), tip ARCs; a bore with a keyway as a closed LWPOLYLINE with a bulge.
- ``text.svg``: engraved text, the glyph outlines of matplotlib's TextPath (DejaVu Sans)
  as SVG path data (lines, quadratic and cubic Béziers), 1 user unit = 1 mm, centred.
- ``pocket_spiral.nc``: a pocket spiral of half circles of growing radius (G3, I J and R
  forms alternating), a finishing full circle (G3 I J), a step in and a 270 deg G2 arc
  in the R form (R < 0).
- ``tight_corners.nc``: a star of acute points, a G91 incremental segment, comments and
  line numbers.

Usage: ``python tools/make_sample_parts.py [OUTPUT_DIR]`` (default config/toolpaths).
ezdxf orders some DXF objects by string hashes, so the script runs itself again with
PYTHONHASHSEED=0 when that is not set: the files are then the same bytes on every run.
"""
from __future__ import annotations

import math
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUTPUT = ROOT / "config" / "toolpaths"


def _mm(value: float) -> str:
    text = f"{value:.4f}".rstrip("0").rstrip(".")
    return "0" if text in ("-0", "") else text


# ---------------------------------------------------------------------------- gear.dxf
def gear_dxf(path: Path, teeth: int = 12, module: float = 2.0,
             pressure_angle: float = math.radians(20.0), bore: float = 4.0) -> None:
    import ezdxf
    from ezdxf import options

    options.write_fixed_meta_data_for_testing = True
    document = ezdxf.new("R2010")
    document.header["$INSUNITS"] = 4                     # mm
    msp = document.modelspace()
    pitch = 0.5 * module * teeth
    base = pitch * math.cos(pressure_angle)
    tip = pitch + module
    root = pitch - 1.25 * module

    def involute(t):                                    # the involute of the base circle
        return base * (math.cos(t) + t * math.sin(t)), base * (math.sin(t) - t * math.cos(t))

    inv = math.tan(pressure_angle) - pressure_angle
    t_tip = math.sqrt((tip / base) ** 2 - 1.0)
    half_base = math.pi / (2 * teeth) + inv              # half the tooth's angle at the base
    flank = [involute(t_tip * k / 8) for k in range(9)]  # right flank before rotation

    def rotate(point, angle):
        c, s = math.cos(angle), math.sin(angle)
        return point[0] * c - point[1] * s, point[0] * s + point[1] * c

    def polar(radius, angle):
        return radius * math.cos(angle), radius * math.sin(angle)

    for k in range(teeth):
        middle = 2.0 * math.pi * k / teeth
        right = middle - half_base                       # right flank's base angle
        left = middle + half_base
        right_flank = [rotate(p, right) for p in flank]
        left_flank = [rotate((p[0], -p[1]), left) for p in flank]   # mirrored, base -> tip
        msp.add_line(polar(root, right), right_flank[0])
        msp.add_spline_control_frame(right_flank, degree=3)
        tip_start = math.degrees(math.atan2(right_flank[-1][1], right_flank[-1][0]))
        tip_end = math.degrees(math.atan2(left_flank[-1][1], left_flank[-1][0]))
        msp.add_arc((0.0, 0.0), tip, tip_start, tip_end)
        msp.add_spline_control_frame(left_flank, degree=3)  # drawn base to tip
        msp.add_line(left_flank[0], polar(root, left))
        next_right = middle + 2.0 * math.pi / teeth - half_base
        msp.add_arc((0.0, 0.0), root, math.degrees(left), math.degrees(next_right))
    # bore with a keyway (2 mm wide, 1 mm deep at +y): up, right, down, then the long
    # clockwise arc back (bulge tan(theta / 4), theta < 0)
    key = 1.0
    y_key = math.sqrt(bore * bore - key * key)
    theta = -(2.0 * math.pi - 2.0 * math.asin(key / bore))
    msp.add_lwpolyline([(-key, y_key, 0.0), (-key, bore + 1.0, 0.0), (key, bore + 1.0, 0.0),
                        (key, y_key, math.tan(theta / 4.0))], format="xyb", close=True)
    document.saveas(path)
    options.write_fixed_meta_data_for_testing = False


# ---------------------------------------------------------------------------- text.svg
def text_svg(path: Path, text: str = "ROS 2", size: float = 10.0) -> None:
    from matplotlib.font_manager import FontProperties
    from matplotlib.path import Path as MplPath
    from matplotlib.textpath import TextPath

    glyphs = TextPath((0.0, 0.0), text, size=size, prop=FontProperties(family="DejaVu Sans"))
    vertices, codes = glyphs.vertices, glyphs.codes
    x0, y0 = vertices[:, 0].min(), vertices[:, 1].min()
    x1, y1 = vertices[:, 0].max(), vertices[:, 1].max()
    cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)

    def xy(v):                                           # centred, y down (SVG)
        return f"{_mm(v[0] - cx)} {_mm(-(v[1] - cy))}"

    data, k = [], 0
    while k < len(codes):
        code = codes[k]
        if code == MplPath.MOVETO:
            data.append(f"M {xy(vertices[k])}")
            k += 1
        elif code == MplPath.LINETO:
            data.append(f"L {xy(vertices[k])}")
            k += 1
        elif code == MplPath.CURVE3:
            data.append(f"Q {xy(vertices[k])} {xy(vertices[k + 1])}")
            k += 2
        elif code == MplPath.CURVE4:
            data.append(f"C {xy(vertices[k])} {xy(vertices[k + 1])} {xy(vertices[k + 2])}")
            k += 3
        elif code == MplPath.CLOSEPOLY:
            data.append("Z")
            k += 1
        else:
            k += 1
    width, height = 80, 40
    svg = (f'<?xml version="1.0" encoding="UTF-8"?>\n'
           f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}mm" height="{height}mm" '
           f'viewBox="{-width // 2} {-height // 2} {width} {height}">\n'
           f'  <title>engraved text "{text}" (DejaVu Sans outlines, 1 unit = 1 mm)</title>\n'
           f'  <path fill="none" stroke="black" stroke-width="0.2" d="{" ".join(data)}"/>\n'
           f'</svg>\n')
    path.write_text(svg)


# ---------------------------------------------------------------------- pocket_spiral.nc
def pocket_spiral_nc(path: Path, stepover: float = 4.0, turns: int = 5) -> None:
    """Half circles k = 1..turns of diameter k * stepover, each from the end of the one
    before, counter-clockwise about centres on the x axis: a tangent-continuous spiral out
    from the origin; the last circle once more in full; a step in, and three quarters of
    a clockwise circle (G2 with R < 0: more than 180 deg)."""
    lines = ["%", "(pocket spiral: half circles of growing radius, then a finishing circle)",
             "G17 G21 G90 G91.1", "G0 X0 Y0", "F1200"]
    x = centre = 0.0
    for k in range(1, turns + 1):
        end = x + (1.0 if k % 2 else -1.0) * k * stepover
        centre = 0.5 * (x + end)
        if k % 2:
            lines.append(f"G3 X{_mm(end)} Y0 I{_mm(centre - x)} J0")
        else:
            lines.append(f"G3 X{_mm(end)} Y0 R{_mm(0.5 * k * stepover)}")
        x = end
    radius = 0.5 * turns * stepover
    lines.append(f"G3 I{_mm(centre - x)} J0 (finishing circle: no X Y, a full turn)")
    inner = radius - stepover
    side = 1.0 if x > centre else -1.0
    lines.append(f"G1 X{_mm(centre + side * inner)} (step in)")
    # clockwise 270 deg from angle 0 (or pi) ends at angle +90 deg (or -90 deg)
    lines.append(f"G2 X{_mm(centre)} Y{_mm(side * inner)} R-{_mm(inner)} (270 deg)")
    lines += ["M30", "%"]
    path.write_text("\n".join(lines) + "\n")


# ---------------------------------------------------------------------- tight_corners.nc
def tight_corners_nc(path: Path, points: int = 5, outer: float = 14.0,
                     inner: float = 3.5) -> None:
    """A star of ``points`` acute points (tip angle about 25 deg), a G91 incremental
    zigzag (corners of 28 deg), comments and N line numbers."""
    lines = ["%", "(tight corners: a star of acute points and an incremental zigzag)"]
    body = ["G17 G21 G90", f"G0 X0 Y{_mm(outer)} (the first point: the top of the star)",
            "G1 F900"]
    for k in range(1, 2 * points + 1):
        radius = outer if k % 2 == 0 else inner
        angle = math.pi / 2 + math.pi * k / points
        body.append(f"X{_mm(radius * math.cos(angle))} Y{_mm(radius * math.sin(angle))}")
    body += ["G0 X-12 Y-26 ; to the zigzag", "G91 (incremental)"]
    for k in range(6):
        body.append(f"G1 X2 Y{8 if k % 2 == 0 else -8}")
    body += ["G90", "G1 X10 Y-20", "M2"]
    lines += [f"N{10 * (n + 1)} {block}" for n, block in enumerate(body)]
    lines.append("%")
    path.write_text("\n".join(lines) + "\n")


PARTS = {"gear.dxf": gear_dxf, "text.svg": text_svg, "pocket_spiral.nc": pocket_spiral_nc,
         "tight_corners.nc": tight_corners_nc}


def write_parts(folder: Path) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for file_name, make in PARTS.items():
        make(folder / file_name)
        written.append(folder / file_name)
    return written


if __name__ == "__main__":
    if os.environ.get("PYTHONHASHSEED") != "0":
        os.execve(sys.executable, [sys.executable, *sys.argv],
                  {**os.environ, "PYTHONHASHSEED": "0"})
    for written in write_parts(Path(sys.argv[1]) if len(sys.argv) > 1 else OUTPUT):
        print(written)
