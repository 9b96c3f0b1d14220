"""Benchmark of the ROS 2 graph against its floor, side by side in one run.

    .venv/bin/python bench/bench_graph.py [--contour star] [--controller afsmc] [--repeats 3]

Interleaves (A B A B ...) the floor of ``bench_floor.py`` and the project's graph on the
full 10 s reference contour, every topic recorded to MCAP (Rerun off: its .rrd is written
from the bag after a run and is not part of the loop), and reports:
  1. lockstep, one process: the project's tick cost against F0, and its RTF;
  2. lockstep, one process per node: against F0p; and F0raw (the floor on raw CDR bytes,
     ``bench_floor.py --raw``) against F0: what keeping the hot paths off message objects
     can give at most;
  3. real time in one process: tick rate, deadline misses, late/missing commands and the
     command latency, beside a bare Python 1 kHz loop on absolute deadlines (the floor of
     what this machine's scheduler allows) measured in the same repeat, under the same
     scheduling as the graph's loop (``--rt-priority``, the product's default SCHED_FIFO 50;
     the ratio is taken to that loop), and once more at normal priority for reference.
Absolute figures are printed too; they move with the machine's load, the ratios much less.
"""
from __future__ import annotations

import argparse
import os
import shutil
import statistics
import sys
import tempfile
import time
import timeit
from pathlib import Path

from stage_contract.runtime import DEFAULT_RT_PRIORITY, realtime_thread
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


def tick_cost(summary: dict | None) -> float | None:
    """A lockstep run's wall time per tick [us] from the answers to its first state until
    its bag holds every message (``lockstep_tick_us``), as the floor measures its own from
    its first step: without the start (discovery, the planner's first setpoints), which
    with one process per node took 0-2 s of a 7 s run here."""
    if summary is None:
        return None
    return summary.get("lockstep_tick_us")   # None: its bag never became complete


SPEED_STATEMENT = "sum(i * i for i in range(100))"


def python_speed_us(repeats: int = 5, loops: int = 2000) -> float:
    """The time of a fixed pure-Python statement (``SPEED_STATEMENT``), best of
    ``repeats``, in us: how fast this machine runs Python at this moment. A yardstick
    beside the real-time figures, which follow it: on one 2-core VM of this project it went
    from 9.7 to 16.6 us within an hour, nothing else running (docs/drive_timing.md)."""
    timer = timeit.Timer(SPEED_STATEMENT)
    return min(timer.repeat(repeats, loops)) / loops * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--contour", default="star")
    parser.add_argument("--controller", default="afsmc")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--floor-ticks", type=int, default=5000)
    parser.add_argument("--rt-priority", type=int, default=DEFAULT_RT_PRIORITY,
                        help="SCHED_FIFO priority of the real-time run and its bare loop "
                             "(0: normal scheduling for both)")
    args = parser.parse_args()
    isolate()
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_floor import measure_floor

    from xy_stage_bringup.graph import RunOptions, run_graph
    from xy_stage_analysis.presets import load_preset

    preset = load_preset("reference")
    work = Path(tempfile.mkdtemp(prefix="xystage-bench-"))
    rows = {key: [] for key in ("speed", "F0", "F0raw", "lockstep", "F0p", "processes", "realtime",
                                "baseline", "baseline_normal")}
    scheduling = {}
    outcomes: list[str] = []      # runs that did not finish: counted and said

    def project(mode: str, processes: bool, name: str) -> dict:
        out = work / f"{name}-{len(rows[name])}"
        summary = run_graph(RunOptions(preset=preset, contour=args.contour,
                                       controller=args.controller, out=out, mode=mode,
                                       processes=processes, rerun=None, progress=False,
                                       rt_priority=args.rt_priority))
        shutil.rmtree(out, ignore_errors=True)
        if summary["outcome"] != "finished":
            if mode == "realtime" and "realtime" not in summary:
                raise SystemExit(f"{name}: {summary['outcome']} ({summary.get('reason', '')})")
            outcomes.append(f"{name}: {summary['outcome']} ({summary.get('reason', '')})")
            if mode != "realtime":
                return None             # its tick cost is not a finished run's: left out
        return summary

    try:
        for _ in range(args.repeats):
            rows["speed"].append(python_speed_us())
            rows["F0"].append(measure_floor(False, args.floor_ticks)["tick_us"])
            rows["F0raw"].append(measure_floor(False, args.floor_ticks, raw=True)["tick_us"])
            s = project("lockstep", False, "lockstep")
            rows["lockstep"].append(tick_cost(s))
            rows["F0p"].append(measure_floor(True, args.floor_ticks)["tick_us"])
            s = project("lockstep", True, "processes")
            rows["processes"].append(tick_cost(s))
            rows["baseline_normal"].append(deadline_loop_baseline())
            with realtime_thread(args.rt_priority) as scheduling:
                rows["baseline"].append(deadline_loop_baseline())
            rows["realtime"].append(project("realtime", False, "realtime")["realtime"])
    finally:
        shutil.rmtree(work, ignore_errors=True)

    med = statistics.median
    print(f"contour {args.contour}, controller {args.controller}, 10 s at 1 kHz, every topic "
          f"recorded; {args.repeats} interleaved repeats, {os.cpu_count()} cores; medians")
    print(f"Python speed (`{SPEED_STATEMENT}`, best of 5 x 2000) before each repeat: "
          + ", ".join(f"{v:.1f}" for v in rows["speed"]) + " us")
    print()
    print("| graph | floor [us/tick] | project [us/tick] | project / floor | RTF |")
    print("|---|---:|---:|---:|---:|")
    for label, floor, ours in (("lockstep, one process", "F0", "lockstep"),
                               ("lockstep, one process per node", "F0p", "processes")):
        pairs = [(a, b) for a, b in zip(rows[floor], rows[ours]) if b is not None]
        if not pairs:
            print(f"| {label} | {med(rows[floor]):.0f} | - (no run finished) | - | - |")
            continue
        ratios = [b / a for a, b in pairs]
        ours_us = [b for _, b in pairs]
        print(f"| {label} | {med(rows[floor]):.0f} | {med(ours_us):.0f} | "
              f"{med(ratios):.2f} (" + ", ".join(f"{r:.2f}" for r in ratios) + ") | "
              f"{1e3 / med(ours_us):.2f} |")
    raw = [b / a for a, b in zip(rows["F0"], rows["F0raw"])]
    print(f"| the floor on raw CDR (F0raw: raw subscriptions, pre-serialised publishing) | "
          f"{med(rows['F0']):.0f} | {med(rows['F0raw']):.0f} | {med(raw):.2f} (" +
          ", ".join(f"{r:.2f}" for r in raw) + f") | {1e3 / med(rows['F0raw']):.2f} |")
    print()
    policy = (f"{scheduling['policy']} {scheduling['priority']}" if scheduling else "-") + (
        f" (SCHED_FIFO refused: {scheduling['refused']})" if scheduling.get("refused") else "")
    print(f"real time: the project's loop and the bare loop under {policy}")
    print()
    print("| real time, one process | bare 1 kHz loop | project | project / loop |")
    print("|---|---:|---:|---:|")
    miss_loop = [b["deadline_miss_rate"] for b in rows["baseline"]]
    miss_ours = [r["deadline_miss_rate"] for r in rows["realtime"]]
    print(f"| deadline misses [%] | {100 * med(miss_loop):.3f} | {100 * med(miss_ours):.3f} | "
          + (f"{med(miss_ours) / med(miss_loop):.2f}" if med(miss_loop) > 0 else "-") + " |")
    print(f"| late or missing commands [%] | - | "
          f"{100 * med(r['late_or_missing_rate'] for r in rows['realtime']):.3f} | - |")
    print(f"| command latency p50 / p99 [us] | - | "
          f"{med(r['latency_p50_us'] for r in rows['realtime']):.0f} / "
          f"{med(r['latency_p99_us'] for r in rows['realtime']):.0f} | - |")
    if outcomes:
        print("| runs that did not finish (left out of the lockstep medians) | - | "
              + "; ".join(outcomes) + " | - |")
    print(f"| wake-up lateness p50 / p99 [us] | {med(b['wake_p50_us'] for b in rows['baseline']):.0f}"
          f" / {med(b['wake_p99_us'] for b in rows['baseline']):.0f} | - | - |")
    normal = rows["baseline_normal"]
    print(f"| the bare loop at normal priority: misses [%], wake-up p50 / p99 [us] | "
          f"{100 * med(b['deadline_miss_rate'] for b in normal):.3f}, "
          f"{med(b['wake_p50_us'] for b in normal):.0f} / {med(b['wake_p99_us'] for b in normal):.0f}"
          " | - | - |")


if __name__ == "__main__":
    main()
