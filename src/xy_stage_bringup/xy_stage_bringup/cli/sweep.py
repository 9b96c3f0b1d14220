"""``xystage sweep``: a Monte Carlo robustness sweep of every controller on the batch engine
(no ROS): its options, the ``SweepSpec`` they make, and the command (``xy_stage_analysis.sweep``
draws, runs and summarizes)."""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

from afsmc_controller.controller import CONTROLLER_NAMES
from contour_planner.contours import CONTOUR_NAMES, ContourError
from contour_planner.parameters import file_digest
from xy_stage_analysis import sweep
from xy_stage_analysis.outputs import OutputError, check_new_folder, writing
from xy_stage_analysis.presets import PresetError, load_preset, toolpath_name
from xy_stage_analysis.sweep import (DEFAULT_CHUNK_SCENARIOS, LOCAL_EXECUTORS,
                                     MAX_SCHEDULER_TIMEOUT, Range, SweepError, SweepSpec)
from xy_stage_bringup.cli.arguments import name_list, toolpath_file
from xy_stage_sim.parameters import AXIS_PARAMETERS

NAME = "sweep"
HELP = "Monte Carlo robustness sweep of every controller (no ROS)"
DESCRIPTION = ("Draw N scenarios (true plants: mass, friction, loads, cross-coupling, encoder) "
               "and run each once with every controller: N x controllers simulated runs, each "
               "one contour of the preset (10 s for reference).")


def float_list(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers: {exc}") from exc


def encoder_steps(text: str) -> tuple[float, ...]:
    """``--encoder-resolutions``: comma-separated steps in [0, 1] m, each once."""
    steps = float_list(text)
    bad = [v for v in steps if not (0.0 <= v <= 1.0)]
    if bad or not steps:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated encoder steps in [0, 1] m (0 keeps the preset's "
            f"encoder), got {text!r}")
    if len(set(steps)) != len(steps):
        raise argparse.ArgumentTypeError(
            f"each encoder step once (a repeated one would be drawn more often), got {text!r}")
    return steps


def bounded(name: str, high: float, below: bool = False, unit: str = ""):
    """The type of a symmetric range flag: a finite number in [0, high] (or [0, high)).
    The highs are where the drawn plant stops being one: a mass or friction of zero, or a
    value beyond the stage parameter's own range (``xy_stage_sim.parameters``)."""
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not (math.isfinite(value) and 0.0 <= value and (value < high if below
                                                           else value <= high)):
            raise argparse.ArgumentTypeError(
                f"expected a number in [0, {high:g}{')' if below else ']'}{unit} for {name}, "
                f"got {text!r}")
        return value
    return parse


def non_negative_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {text!r}")
    return value


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return value


def frequency_range(text: str) -> Range:
    """``--disturbance-frequency LO,HI``: a range of frequencies [Hz], 0 <= LO <= HI, HI
    within the stage's ``disturbance_frequency`` range."""
    values = float_list(text)
    high = AXIS_PARAMETERS["disturbance_frequency"]["range"][1]
    if len(values) != 2 or not all(math.isfinite(v) for v in values) \
            or not 0.0 <= values[0] <= values[1] <= high:
        raise argparse.ArgumentTypeError(
            f"expected LO,HI in Hz with 0 <= LO <= HI <= {high:g} (e.g. 0.5,5), got {text!r}")
    return values


def scheduler_timeout(text: str) -> float:
    """``--scheduler-timeout``: a positive, finite number of seconds."""
    try:
        return sweep.check_timeout(float(text))
    except (ValueError, SweepError):
        raise argparse.ArgumentTypeError(
            f"expected a positive number of seconds, at most {MAX_SCHEDULER_TIMEOUT:g}, "
            f"got {text!r}") from None


def add_arguments(parser) -> None:
    parser.add_argument("--preset", default="reference",
                        help="preset name in config/ or a path to a parameter YAML "
                             "(default: reference); its gains stay nominal")
    parser.add_argument("--scenarios", type=positive_int, default=100, metavar="N",
                        help="number of drawn scenarios (default 100); each runs once per "
                             "controller, so 334 scenarios x 3 controllers = 1002 runs")
    parser.add_argument("--seed", type=non_negative_int, default=0,
                        help="random seed, a non-negative integer (default 0)")
    parser.add_argument("--contours", default=None, type=name_list(CONTOUR_NAMES, "contour"),
                        help=f"comma-separated subset of {','.join(CONTOUR_NAMES)}; "
                             "scenario i runs contour i mod count (default: all, or none with "
                             "--toolpath)")
    parser.add_argument("--toolpath", type=toolpath_file, nargs="+", action="extend",
                        default=None, metavar="FILE",
                        help="also (or, without --contours, only) run these G-code, DXF or "
                             "SVG files, after the contours in the i mod count rotation")
    parser.add_argument("--controllers", default=CONTROLLER_NAMES,
                        type=name_list(CONTROLLER_NAMES, "controller"),
                        help=f"comma-separated subset of {','.join(CONTROLLER_NAMES)}")
    spec = SweepSpec
    parser.add_argument("--mass-change", type=bounded("--mass-change", 1.0, below=True),
                        default=spec.mass_change[1], metavar="R",
                        help="true mass = M (1 + U[-R, R]), 0 <= R < 1 (default 0.5: +-50 %%)")
    parser.add_argument("--friction-change", type=bounded("--friction-change", 1.0),
                        default=spec.friction_change[1], metavar="R",
                        help="F_S and F_C scaled by 1 + U[-R, R], 0 <= R <= 1 (default 0.5)")
    force = AXIS_PARAMETERS["disturbance_force"]["range"][1]
    parser.add_argument("--load", type=bounded("--load", force, unit=" N"), default=spec.load[1],
                        metavar="N", help="extra constant load per axis U[-N, N] newton "
                                          f"(default 0.5, at most {force:g})")
    amplitude = AXIS_PARAMETERS["disturbance_amplitude"]["range"][1]
    parser.add_argument("--disturbance-amplitude",
                        type=bounded("--disturbance-amplitude", amplitude, unit=" N"),
                        default=spec.disturbance_amplitude[1], metavar="N",
                        help="sinusoidal load amplitude U[0, N] newton per axis (default 0.3)")
    parser.add_argument("--disturbance-frequency", type=frequency_range,
                        default=spec.disturbance_frequency, metavar="LO,HI",
                        help="frequency of the sinusoidal load U[LO, HI] Hz per axis "
                             f"(default {spec.disturbance_frequency[0]:g},"
                             f"{spec.disturbance_frequency[1]:g})")
    parser.add_argument("--cross-coupling", type=bounded("--cross-coupling", 10.0),
                        default=spec.cross_coupling[1], metavar="C",
                        help="cross-coupling per axis U[-C, C], 0 <= C <= 10 (default 0.05)")
    parser.add_argument("--encoder-resolutions", type=encoder_steps,
                        default=spec.encoder_resolutions, metavar="LIST",
                        help="encoder steps to choose from, in [0, 1] m, comma-separated "
                             "(default 0,1e-7,1e-6,5e-6; 0 keeps the preset's encoder)")
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--workers", type=positive_int, default=None,
                       metavar="N", help="local workers (default: the CPU count, "
                                         f"{os.cpu_count()} here); 1 runs in this process")
    where.add_argument("--scheduler", metavar="ADDRESS",
                       help="run on an existing Dask distributed cluster, e.g. "
                            "tcp://127.0.0.1:8786 (its workers need this project installed)")
    parser.add_argument("--executor", default=None, choices=LOCAL_EXECUTORS,
                        help="kind of local workers (default processes; threads share this "
                             "process); not with --scheduler")
    parser.add_argument("--scheduler-timeout", type=scheduler_timeout, default=10.0,
                        metavar="S",
                        help="give up if the scheduler or a worker is not there within S "
                             f"seconds (default 10, at most {MAX_SCHEDULER_TIMEOUT:g})")
    parser.add_argument("--chunk", type=positive_int, default=DEFAULT_CHUNK_SCENARIOS,
                        metavar="N", help="scenarios per task (default "
                                          f"{DEFAULT_CHUNK_SCENARIOS})")
    parser.add_argument("--out", metavar="DIR",
                        help="write sweep.json (every run and the summary), sweep.png and "
                             "summary.md into DIR (must not exist or be empty); written "
                             "whole at the end or not at all")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def spec_from_args(args) -> SweepSpec:
    """The ``SweepSpec`` of parsed ``xystage sweep`` arguments (symmetric ranges)."""
    for name in ("mass_change", "friction_change", "load", "disturbance_amplitude",
                 "cross_coupling"):
        if getattr(args, name) < 0:
            raise SweepError(f"--{name.replace('_', '-')} must be >= 0, got {getattr(args, name)}")
    return SweepSpec(scenarios=args.scenarios, seed=args.seed,
                     mass_change=(-args.mass_change, args.mass_change),
                     friction_change=(-args.friction_change, args.friction_change),
                     load=(-args.load, args.load),
                     disturbance_amplitude=(0.0, args.disturbance_amplitude),
                     disturbance_frequency=tuple(args.disturbance_frequency),
                     cross_coupling=(-args.cross_coupling, args.cross_coupling),
                     encoder_resolutions=tuple(args.encoder_resolutions),
                     contours=tuple(args.contours if args.contours is not None else
                                    (() if args.toolpath else CONTOUR_NAMES)),
                     controllers=tuple(args.controllers),
                     toolpaths=tuple(toolpath_name(f) for f in args.toolpath or ()))


def run(args) -> int:
    """Run, print the summary, write the outputs; 2 on bad input, 1 if the outputs cannot
    be written (a full disk: nothing is left in --out)."""
    try:
        return _sweep(args)
    except (SweepError, OutputError, PresetError, ContourError) as exc:
        print(f"xystage: error: {exc}", file=sys.stderr)
        return 2


def _sweep(args) -> int:
    if args.scheduler and args.executor is not None:
        raise SweepError("--executor chooses the local workers; it cannot be combined with "
                         "--scheduler (the Dask cluster has its own workers)")
    workers = sweep.check_workers(args.workers if args.workers is not None
                                  else (os.cpu_count() or 1))
    kind = args.executor or "processes"
    # the toolpaths go to the workers inside the preset, planned here (no file there)
    preset = load_preset(args.preset).with_toolpaths(*(args.toolpath or ()))
    spec = spec_from_args(args)
    for contour in spec.paths:           # sizes and travel, before any work
        preset.contour(contour)
    out = Path(args.out) if args.out else None
    if out is not None:
        check_new_folder(out, "--out", empty_ok=True)
    compile_s = sweep.warm_up(preset)
    if args.scheduler:
        where = f"Dask cluster {args.scheduler}"
        context = sweep.dask_executor(args.scheduler, args.scheduler_timeout, preset)
    else:
        where = f"{workers} local {kind}" if workers > 1 else "this process (serial)"
        context = sweep.local_executor(workers, kind, preset)
    print(f"xystage sweep: {preset.name}, {spec.scenarios} scenarios x "
          f"{len(spec.controllers)} controllers = {spec.runs} runs on {where} "
          f"(warm-up/compile in this process {compile_s:.2f} s, not counted)", file=sys.stderr)
    # The timed figure: the executor's set-up (Dask: connect, wait for a worker, warm up
    # every worker), the run (local worker processes start and warm up with their first
    # task) and the executor's shut-down; not the warm-up of this process above.
    start = time.perf_counter()
    with context as executor:
        started = time.perf_counter()
        rows = sweep.run_sweep(preset, spec, executor, progress=not args.no_progress,
                               chunk_scenarios=args.chunk)
    seconds = time.perf_counter() - start
    summary = sweep.summarize(rows)
    paired = {metric: sweep.paired_wins(rows, metric) for metric in ("ATE_um", "TV_A_per_s")}
    table = sweep.format_summary(summary)
    if len(spec.controllers) > 1:
        table += "".join(f"\n\nPaired, same scenarios: {metric}\n\n"
                         + sweep.format_paired(wins, metric) for metric, wins in paired.items())
    timing = (f"{spec.runs} runs in {seconds:.2f} s wall ({seconds / spec.runs * 1e3:.1f} ms "
              f"per run) on {where}; included: executor set-up {started - start:.2f} s and "
              f"every worker's warm-up; not included: warm-up/compile in this process "
              f"{compile_s:.2f} s")
    print(f"preset {preset.name}: {timing}\n\n{table}")
    if out is not None:
        command = "xystage " + " ".join(sys.argv[1:]) if sys.argv[1:] else "xystage sweep"
        document = {"preset": preset.name, "preset_file": str(preset.path),
                    "sample_time": preset.sample_time, "substeps": preset.substeps,
                    "spec": spec.as_dict(), "runs": spec.runs, "executor": where,
                    "wall_time_s": seconds, "compile_time_s": compile_s,
                    "summary": summary, "paired_wins": paired}
        if args.toolpath:
            document["toolpaths"] = [{"name": toolpath_name(f), "file": str(f.absolute()),
                                      "sha256": file_digest(f)} for f in args.toolpath]
        text = (f"# Robustness sweep of preset `{preset.name}`\n\n{timing}.\n\n"
                f"Command: `{command}`\n\nSpec: `{json.dumps(spec.as_dict())}`\n\n"
                "Per controller over every scenario: median / p95 / worst (max); "
                "`sweep.json` names the worst scenario of each metric.\n\n" + table)
        with writing(out):          # a full disk: WriteFailed, one line from cli.main
            written = sweep.write_outputs(out, document, rows, text)
        for path in written:
            print(f"wrote {path}")
    return 0
