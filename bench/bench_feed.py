"""Benchmark of the feed planner (issue 14, item 2): plan a 10 000-segment toolpath.

    python bench/bench_feed.py [--segments 10000] [--repeats 5] [--path teeth|spiral]
                               [--json FILE]

``--path teeth`` (the default, ``teeth_path``): an outward spiral of teeth shaped like the
sample parts' (config/toolpaths/gear.dxf's spline fits, text.svg's glyphs): per tooth of
12 moves, kinked line-arc and arc-line corners (0.3-0.6 rad), arc-arc kinks of the spline
fits (3e-3-3e-2 rad, and 2e-5 rad as in the glyphs), a line-line corner and a tangent
line-arc join, so ten of its twelve joins are corners next to an arc. ``--path spiral``
(``spiral_path``, the earlier benchmark): short lines with corners of a few degrees, every
fourth move an arc tangent to the line before it, every 50th corner 90 deg; its arcs are
tangent joins, so it does not exercise the blends next to arcs. Both alternate the feed
between 20 and 30 mm/s every 100 moves. Times ``plan_feed`` with the default
``FeedLimits`` at Ts = 1 ms: the first call (compiles the kernels or loads numba's cache)
apart, then the median of ``--repeats`` calls (wall and process CPU time). Prints the
times, the cycle time of the plan, its sample count, its exact stops between the ends and
its reference deviation.
"""
from __future__ import annotations

import argparse
import json
import math
import platform
import statistics
import time

from contour_planner.contours import Arc, Line
from contour_planner.feed import BLEND_SHARE, blend_corners, plan_feed, reference_deviation
from contour_planner.toolpath import FeedLimits, Move, ProgrammedPath


def spiral_path(segments: int = 10000, turns: float = 10.0, r0: float = 0.005,
                r1: float = 0.05) -> ProgrammedPath:
    """An outward spiral of ``segments`` moves (module docstring)."""
    heading, x, y = 0.0, r0, 0.0
    heading = math.pi / 2
    total_turn = 2.0 * math.pi * turns
    step_angle = total_turn / segments
    moves = []
    for k in range(segments):
        radius = r0 + (r1 - r0) * k / segments
        feed = 0.02 if (k // 100) % 2 == 0 else 0.03
        if k % 4 == 3:                                   # arc tangent to the line before
            turn = 2.0 * step_angle
            cx, cy = x - radius * math.sin(heading), y + radius * math.cos(heading)
            phi0 = math.atan2(y - cy, x - cx)
            arc = Arc((cx, cy), radius, phi0, phi0 + turn)
            moves.append(Move(arc, feed, source=f"spiral:{k}"))
            x, y = cx + radius * math.cos(phi0 + turn), cy + radius * math.sin(phi0 + turn)
            heading += turn
            continue
        length = radius * step_angle
        end = (x + length * math.cos(heading), y + length * math.sin(heading))
        moves.append(Move(Line((x, y), end), feed, source=f"spiral:{k}"))
        x, y = end
        if (k + 1) % 4 != 3:                             # a corner unless an arc follows
            heading += math.pi / 2 if k % 50 == 49 else 0.5 * step_angle
    return ProgrammedPath("spiral", tuple(moves))


# one tooth: (kind, length [m], radius [m], turn at the join after it [rad]); kind 0 a line,
# +1 an arc turning counter-clockwise, -1 clockwise. The last join's turn is set so that a
# tooth turns the heading by 2 pi / TEETH_PER_TURN in all.
TOOTH = ((0, 0.0010, 0.0, -0.6),        # flank, line-arc corner
         (-1, 0.0006, 0.0015, 0.01),    # tip: spline-fit arcs with kinks
         (-1, 0.0006, 0.0012, -0.004),
         (-1, 0.0006, 0.0015, -0.6),    # arc-line corner
         (0, 0.0010, 0.0, 0.5),         # flank, line-arc corner
         (1, 0.0005, 0.0010, 0.03),     # root: arc-arc kinks
         (1, 0.0005, 0.0008, -2e-5),    # a glyph's near-tangent kink
         (1, 0.0005, 0.0010, 0.4),      # arc-line corner
         (0, 0.0004, 0.0, 0.3),         # line-line corner
         (0, 0.0004, 0.0, 0.0),         # tangent join into the arc
         (1, 0.0004, 0.0020, 0.003),    # arc-arc kink
         (1, 0.0004, 0.0025, None))     # arc-line corner into the next tooth
TEETH_PER_TURN = 60


def teeth_path(segments: int = 10000, r0: float = 0.3, r1: float = 0.6) -> ProgrammedPath:
    """An outward spiral of ``segments`` moves of ``TOOTH`` (module docstring), the tooth
    scaled from ``r0`` to ``r1`` along the path."""
    arc_turn = sum(kind * length / radius for kind, length, radius, _ in TOOTH if kind)
    corners = sum(turn for *_, turn in TOOTH if turn is not None)
    closing = 2.0 * math.pi / TEETH_PER_TURN - arc_turn - corners
    heading, x, y = 0.0, 0.0, 0.0
    moves = []
    for k in range(segments):
        kind, length, radius, turn = TOOTH[k % len(TOOTH)]
        scale = r0 + (r1 - r0) * k / segments
        length, radius = scale * length, scale * radius
        feed = 0.02 if (k // 100) % 2 == 0 else 0.03
        if kind == 0:
            end = (x + length * math.cos(heading), y + length * math.sin(heading))
            moves.append(Move(Line((x, y), end), feed, source=f"teeth:{k}"))
            x, y = end
        else:
            cx, cy = x - kind * radius * math.sin(heading), y + kind * radius * math.cos(heading)
            phi0 = math.atan2(y - cy, x - cx)
            phi1 = phi0 + kind * length / radius
            moves.append(Move(Arc((cx, cy), radius, phi0, phi1), feed, source=f"teeth:{k}"))
            x, y = cx + radius * math.cos(phi1), cy + radius * math.sin(phi1)
            heading += kind * length / radius
        heading += closing if turn is None else turn
    return ProgrammedPath("teeth", tuple(moves))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--segments", type=int, default=10000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--path", choices=("teeth", "spiral"), default="teeth")
    parser.add_argument("--json", metavar="FILE", help="also write the numbers to FILE")
    args = parser.parse_args()
    path = (teeth_path if args.path == "teeth" else spiral_path)(args.segments)
    limits, sample_time = FeedLimits(), 0.001
    segments = blend_corners(path, BLEND_SHARE * limits.corner_tolerance)
    blends, stops = int(sum(segments.move == -1)), int(segments.stop_after[:-1].sum())

    start = time.perf_counter()
    toolpath = plan_feed(path, limits, sample_time)
    first = time.perf_counter() - start
    times, cpu_times = [], []
    for _ in range(args.repeats):
        start, cpu_start = time.perf_counter(), time.process_time()
        toolpath = plan_feed(path, limits, sample_time)
        times.append(time.perf_counter() - start)
        cpu_times.append(time.process_time() - cpu_start)
    median, cpu_median = statistics.median(times), statistics.median(cpu_times)
    deviation = reference_deviation(toolpath)
    result = {"path": args.path, "segments": len(path.moves), "path_length_m": path.length,
              "blends": blends, "exact_stops": stops,
              "plan_time_s": median, "plan_times_s": times, "first_call_s": first,
              "plan_cpu_time_s": cpu_median,
              "cycle_time_s": toolpath.duration, "samples": int(toolpath.table.shape[0]),
              "reference_deviation_m": deviation, "corner_tolerance_m": limits.corner_tolerance,
              "python": platform.python_version(), "machine": platform.machine()}
    print(f"feed planning, {args.path}: {result['segments']} segments, {path.length:.3f} m "
          f"of path, {blends} blends, {stops} exact stops between the ends")
    print(f"  plan_feed: median {median:.3f} s of {args.repeats} (first call {first:.2f} s), "
          f"CPU time {cpu_median:.3f} s (the process's: less of the other load)")
    print(f"  cycle time {toolpath.duration:.3f} s, {result['samples']} samples at 1 ms")
    print(f"  reference deviation {deviation * 1e6:.2f} um "
          f"(corner tolerance {limits.corner_tolerance * 1e6:.1f} um)")
    if args.json:
        with open(args.json, "w") as out:
            json.dump(result, out, indent=2)


if __name__ == "__main__":
    main()
