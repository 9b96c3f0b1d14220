"""Benchmark of the stage core (issue: the stage core).

    .venv/bin/python bench/bench_core.py [--repeats 5]

Measures, side by side in one run (the machine is shared; compare ratios):
  1. the 20-case batch (4 contours x 5 laws: the 12 cases of sgn, sat, afsmc plus the 8 of
     sat_phi and pid_ff, 10 s each), compiled loop: the reference preset (exact sensing)
     and the realistic one (encoder, seeded noise, observer on for every law);
  2. one axis-step (encoder read + controller + plant with 10 RK4 sub-steps), single lane,
     called from Python the way a ROS node calls it;
  3. the same axis-step inside the compiled batch loop.
The first call compiles (or loads the numba cache); it is timed separately.
"""
from __future__ import annotations

import argparse
import platform
import statistics
import time

import numpy as np

from afsmc_controller.controller import controller_step, initial_adaptive_state
from afsmc_controller.estimator import initial_estimator_state
from xy_stage_analysis.batch import run_batch
from xy_stage_analysis.presets import load_preset
from xy_stage_sim.plant import initial_sensor, initial_state, measure, plant_step


def single_lane_axis_step(preset, steps: int) -> float:
    """Seconds per axis-step, called from Python with one axis (x) on the star contour."""
    ctrl, plant = preset.controller("x", "afsmc"), preset.plant("x")
    contour = preset.contour("star")
    ts, substeps = preset.sample_time, preset.substeps
    reference = contour.sample(np.arange(steps) * ts)
    adaptive, state = initial_adaptive_state(ctrl), initial_state(reference[0, 0])
    estimator, sensor = initial_estimator_state(ctrl), initial_sensor()
    start = time.perf_counter()
    for k in range(steps):
        r = reference[k]
        measured, velocity = measure(plant, state, sensor, k, ts)
        u = controller_step(ctrl, adaptive, estimator, measured, velocity, r[0], r[2], r[4])[0]
        plant_step(plant, state, u, 0.0, k * ts, ts, substeps)
    return (time.perf_counter() - start) / steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--steps", type=int, default=10000)
    args = parser.parse_args()
    preset, realistic = load_preset("reference"), load_preset("realistic")

    t0 = time.perf_counter()
    run_batch(preset, contours=("star",), controllers=("afsmc",))
    run_batch(realistic, contours=("star",), controllers=("afsmc",))
    single_lane_axis_step(preset, 10)
    first = time.perf_counter() - t0

    batch_times, realistic_times, lane_times = [], [], []
    for _ in range(args.repeats):            # interleaved, so all see the same load
        results, seconds = run_batch(preset)
        batch_times.append(seconds)
        realistic_times.append(run_batch(realistic)[1])
        lane_times.append(single_lane_axis_step(preset, args.steps))
    axis_steps = sum(r.trace.shape[0] - 1 for r in results) * 2
    batch_median = statistics.median(batch_times)
    print(f"machine: {platform.processor() or platform.machine()}, python {platform.python_version()}")
    print(f"first call (compile or load cache): {first:.2f} s")
    print(f"{len(results)}-case reference batch: median {batch_median:.3f} s, "
          f"min {min(batch_times):.3f} s over {args.repeats} runs (target < 2 s)")
    print(f"{len(results)}-case realistic batch: median {statistics.median(realistic_times):.3f} s, "
          f"min {min(realistic_times):.3f} s over {args.repeats} runs (target < 2 s)")
    print(f"axis-step inside the compiled loop: {batch_median / axis_steps * 1e6:.2f} us "
          f"(incl. reference sampling and metrics)")
    lane = statistics.median(lane_times)
    print(f"axis-step from Python, single lane: median {lane * 1e6:.2f} us, "
          f"min {min(lane_times) * 1e6:.2f} us (target < 25 us)")
    print(f"ratio single-lane call / in-loop: {lane / (batch_median / axis_steps):.1f}x")


if __name__ == "__main__":
    main()
