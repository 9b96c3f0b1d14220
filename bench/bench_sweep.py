"""Benchmark of the robustness sweep (issue: robustness sweeps), side by side in one run.

    .venv/bin/python bench/bench_sweep.py [--scenarios 334] [--serial-scenarios 17]
                                          [--workers 2] [--no-threads]

Target: 1000 ten-second runs (reference preset, all three controllers) in under 60 s on
the 2 cores here. Measures, one after the other in the same process:
  0. warm-up: numba compiles the batch loop or loads it from its cache (reported, never
     counted in a sweep figure);
  1. serial, in this process: --serial-scenarios x 3 runs, for the cost of one run;
  2. the full sweep (--scenarios x 3 = 1002 runs by default) on a local process pool
     (the CLI default), pool start-up and each worker's warm-up included;
  3. the same sweep on a local thread pool (the compiled loop releases the GIL).
The machine is shared: the load average before and after is printed; compare ratios.
"""
from __future__ import annotations

import argparse
import os
import platform
import time

from xy_stage_analysis.presets import load_preset
from xy_stage_analysis.sweep import SweepSpec, local_executor, run_sweep, warm_up


def timed_sweep(preset, spec, workers: int, kind: str) -> tuple[float, list[dict]]:
    start = time.perf_counter()
    with local_executor(workers, kind, preset) as executor:
        rows = run_sweep(preset, spec, executor, progress=False)
    return time.perf_counter() - start, rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", type=int, default=334)
    parser.add_argument("--serial-scenarios", type=int, default=17)
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--no-threads", action="store_true", help="skip the thread pool run")
    args = parser.parse_args()

    preset = load_preset("reference")
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"python {platform.python_version()}; load average before "
          f"{os.getloadavg()[0]:.2f}")
    print(f"warm-up (numba compile or cache load, not counted): {warm_up(preset):.2f} s")

    serial_spec = SweepSpec(scenarios=args.serial_scenarios)
    seconds, _ = timed_sweep(preset, serial_spec, 1, "processes")
    per_run = seconds / serial_spec.runs
    print(f"serial: {serial_spec.runs} runs in {seconds:.2f} s = {per_run * 1e3:.1f} ms per "
          f"10 s run ({seconds / serial_spec.runs / 10.0 * 1e3:.2f} ms per simulated second)")

    spec = SweepSpec(scenarios=args.scenarios)
    kinds = ["processes"] + ([] if args.no_threads else ["threads"])
    wall = {}
    reference_rows = None
    for kind in kinds:
        wall[kind], rows = timed_sweep(preset, spec, args.workers, kind)
        same = "" if reference_rows is None else \
            f", rows {'identical to' if rows == reference_rows else 'DIFFER from'} processes"
        reference_rows = reference_rows or rows
        print(f"{args.workers} {kind}: {spec.runs} runs in {wall[kind]:.2f} s "
              f"({wall[kind] / spec.runs * 1e3:.1f} ms per run, speed-up "
              f"{per_run * spec.runs / wall[kind]:.2f}x over serial; target < 60 s){same}")
    if len(wall) == 2:
        print(f"ratio threads / processes wall time: {wall['threads'] / wall['processes']:.2f}")
    print(f"load average after {os.getloadavg()[0]:.2f}")
    print(f"same sweep from the CLI: xystage sweep --preset reference --scenarios "
          f"{args.scenarios} --workers {args.workers} --out DIR")


if __name__ == "__main__":
    main()
