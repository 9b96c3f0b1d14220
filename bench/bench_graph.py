"""Benchmark of the ROS 2 graph (issue: the ROS graph), side by side in one run.

    .venv/bin/python bench/bench_graph.py [--contour star] [--controller afsmc] [--repeats 1]

Runs the full 10 s reference contour, every topic recorded to MCAP (Rerun off: its .rrd is
written from the bag after a run and is not part of the loop), and reports:
  1. lockstep steps per second (= RTF x 1000): all nodes in one process vs one process per node;
  2. real time in one process (and one process per node): tick rate, deadline-miss rate,
     late/missing commands, command latency p50/p99;
  3. the same 1 kHz absolute-deadline loop in plain Python with no ROS at all, as the
     baseline of what this machine's scheduler allows.
"""
from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

from xy_stage_bringup.ros_env import isolate


def deadline_loop_baseline(seconds: float = 10.0, period_ns: int = 1_000_000) -> dict:
    """Sleep to absolute 1 kHz deadlines with nothing else to do; count late wake-ups."""
    origin = time.monotonic_ns() + period_ns
    k, misses, late = 0, 0, []
    total = int(seconds * 1e9 / period_ns)
    while k < total:
        k += 1
        deadline = origin + k * period_ns
        remaining = deadline - time.monotonic_ns()
        if remaining > 0:
            time.sleep(remaining / 1e9)
        lateness = time.monotonic_ns() - deadline
        late.append(lateness)
        if lateness > period_ns:
            misses += lateness // period_ns
            k += lateness // period_ns
    late.sort()
    return {"deadline_miss_rate": misses / total, "wake_p50_us": late[len(late) // 2] / 1e3,
            "wake_p99_us": late[int(len(late) * 0.99)] / 1e3}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--contour", default="star")
    parser.add_argument("--controller", default="afsmc")
    parser.add_argument("--repeats", type=int, default=1)
    args = parser.parse_args()
    isolate()
    from xy_stage_bringup.graph import RunOptions, run_graph
    from xy_stage_bringup.presets import load_preset

    preset = load_preset("reference")
    work = Path(tempfile.mkdtemp(prefix="xystage-bench-"))
    rows = []
    try:
        for repeat in range(args.repeats):
            for mode, processes in (("lockstep", False), ("lockstep", True),
                                    ("realtime", False), ("realtime", True)):
                out = work / f"{mode}-{'multi' if processes else 'one'}-{repeat}"
                s = run_graph(RunOptions(preset=preset, contour=args.contour,
                                         controller=args.controller, out=out, mode=mode,
                                         processes=processes, rerun=None, progress=False))
                rows.append((mode, processes, s))
            rows.append(("baseline", None, deadline_loop_baseline()))
    finally:
        shutil.rmtree(work, ignore_errors=True)

    print(f"contour {args.contour}, controller {args.controller}, 10 s at 1 kHz, all topics "
          "recorded")
    for mode, processes, s in rows:
        where = "one process" if processes is False else "process per node"
        if mode == "baseline":
            print(f"baseline (no ROS) 1 kHz sleep loop : miss rate {100 * s['deadline_miss_rate']:.2f} %,"
                  f" wake-up lateness p50 {s['wake_p50_us']:.0f} us, p99 {s['wake_p99_us']:.0f} us")
        elif mode == "lockstep":
            print(f"lockstep, {where:<16}: {s['outcome']}, {s['ticks'] / s['wall_time_s']:.0f} "
                  f"steps/s (RTF {s['rtf']:.2f}), ATE {s['ATE_um']:.3f} um")
        else:
            rt = s["realtime"]
            print(f"realtime, {where:<16}: {s['outcome']}, {rt['tick_rate_hz']:.1f} Hz, deadline "
                  f"misses {100 * rt['deadline_miss_rate']:.2f} %, late/missing commands "
                  f"{100 * rt['late_or_missing_rate']:.2f} %, latency p50 "
                  f"{rt['latency_p50_us']:.0f} us p99 {rt['latency_p99_us']:.0f} us, "
                  f"ATE {s['ATE_um']:.3f} um")


if __name__ == "__main__":
    main()
