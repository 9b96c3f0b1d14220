"""Benchmark of the feed planner (issue 14, item 2): plan a 10 000-segment toolpath.

    python bench/bench_feed.py [--segments 10000] [--repeats 5] [--json FILE]

The toolpath is an outward spiral of short lines and arcs (``spiral_path``): every fourth
move an arc tangent to the line before it (a curvature step), the other joins corners of a
few degrees (blended), every 50th a 90 deg corner, the feed alternating between 20 and
30 mm/s every 100 moves. Times ``plan_feed`` with the default ``FeedLimits`` at Ts = 1 ms:
the first call (compiles the kernels or loads numba's cache) apart, then the median of
``--repeats`` calls. Prints the time, the cycle time of the plan and its sample count.
"""
from __future__ import annotations

import argparse
import json
import math
import platform
import statistics
import time

from contour_planner.contours import Arc, Line
from contour_planner.feed import plan_feed, reference_deviation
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--segments", type=int, default=10000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--json", metavar="FILE", help="also write the numbers to FILE")
    args = parser.parse_args()
    path = spiral_path(args.segments)
    limits, sample_time = FeedLimits(), 0.001

    start = time.perf_counter()
    toolpath = plan_feed(path, limits, sample_time)
    first = time.perf_counter() - start
    times = []
    for _ in range(args.repeats):
        start = time.perf_counter()
        toolpath = plan_feed(path, limits, sample_time)
        times.append(time.perf_counter() - start)
    median = statistics.median(times)
    deviation = reference_deviation(toolpath)
    result = {"segments": len(path.moves), "path_length_m": path.length,
              "plan_time_s": median, "plan_times_s": times, "first_call_s": first,
              "cycle_time_s": toolpath.duration, "samples": int(toolpath.table.shape[0]),
              "reference_deviation_m": deviation, "corner_tolerance_m": limits.corner_tolerance,
              "python": platform.python_version(), "machine": platform.machine()}
    print(f"feed planning, {result['segments']} segments, {path.length:.3f} m of path")
    print(f"  plan_feed: median {median:.3f} s of {args.repeats} (first call {first:.2f} s)")
    print(f"  cycle time {toolpath.duration:.3f} s, {result['samples']} samples at 1 ms")
    print(f"  reference deviation {deviation * 1e6:.2f} um "
          f"(corner tolerance {limits.corner_tolerance * 1e6:.1f} um)")
    if args.json:
        with open(args.json, "w") as out:
            json.dump(result, out, indent=2)


if __name__ == "__main__":
    main()
