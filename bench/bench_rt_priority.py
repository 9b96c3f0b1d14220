"""Real time under SCHED_FIFO against normal scheduling, in interleaved pairs.

    .venv/bin/python bench/bench_rt_priority.py [--pairs 3] [--priority 50] [--contour star]

Each pair: a bare 1 kHz loop (3 s) and a real-time run of the graph (simulated stage, one
process, 10 s reference contour) at ``--priority``, then both again at normal scheduling
(``rt_priority`` 0). Prints one line per run: the bare loop's misses and p99 wake-up
lateness, the graph's deadline misses, late-or-missing commands and command latency.
The machine's load moves between minutes: compare within a pair.
"""
from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_graph import deadline_loop_baseline  # noqa: E402

from stage_contract.runtime import DEFAULT_RT_PRIORITY, realtime_thread  # noqa: E402
from xy_stage_bringup.ros_env import isolate  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=3)
    parser.add_argument("--priority", type=int, default=DEFAULT_RT_PRIORITY)
    parser.add_argument("--contour", default="star")
    args = parser.parse_args()
    isolate()
    from xy_stage_analysis.presets import load_preset
    from xy_stage_bringup.graph import RunOptions, run_graph
    work = Path(tempfile.mkdtemp(prefix="xystage-rt-bench-"))
    try:
        for pair in range(args.pairs):
            for priority in (args.priority, 0):
                with realtime_thread(priority) as scheduling:
                    bare = deadline_loop_baseline(3.0)
                s = run_graph(RunOptions(preset=load_preset("reference"), contour=args.contour,
                                         controller="afsmc", out=work / f"{pair}-{priority}",
                                         mode="realtime", rerun=None, progress=False,
                                         rt_priority=priority))
                r = s["realtime"] or {}
                policy = f"{scheduling['policy']} {scheduling['priority']}"
                print(f"pair {pair} {policy:<13}: bare loop misses "
                      f"{100 * bare['deadline_miss_rate']:.2f} %, p99 {bare['wake_p99_us']:.0f} us"
                      f" | graph {s['outcome']}, misses {100 * r.get('deadline_miss_rate', 0):.2f} %"
                      f", late or missing {100 * r.get('late_or_missing_rate', 0):.2f} %, latency "
                      f"p50/p99 {r.get('latency_p50_us', 0):.0f}/{r.get('latency_p99_us', 0):.0f} us",
                      flush=True)
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
