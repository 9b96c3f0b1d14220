"""``xystage batch``: contour x controller cases on the batch engine (no ROS), the table."""
from __future__ import annotations

import sys
from pathlib import Path

from afsmc_controller.controller import CONTROLLER_NAMES
from contour_planner.contours import CONTOUR_NAMES
from xy_stage_analysis.batch import run_batch
from xy_stage_analysis.files import write_json_atomic
from xy_stage_analysis.metrics import text_table
from xy_stage_analysis.outputs import OutputError, check_new_file, write_failure
from contour_planner.parameters import file_digest
from xy_stage_analysis.presets import load_preset, toolpath_name
from xy_stage_bringup.cli.arguments import name_list, toolpath_file

NAME = "batch"
HELP = "run contour x controller cases without ROS, print the table"
DESCRIPTION = None


def add_arguments(parser) -> None:
    parser.add_argument("--preset", default="reference",
                        help="preset name in config/ or a path to a parameter YAML (default: reference)")
    parser.add_argument("--contours", default=None, type=name_list(CONTOUR_NAMES, "contour"),
                        help=f"comma-separated subset of {','.join(CONTOUR_NAMES)} (default: "
                             "all, or none with --toolpath)")
    parser.add_argument("--toolpath", type=toolpath_file, nargs="+", action="extend",
                        default=None, metavar="FILE",
                        help="also (or, without --contours, only) run these G-code, DXF or "
                             "SVG files, feed-planned under the preset's /planner feed limits")
    parser.add_argument("--controllers", default=CONTROLLER_NAMES,
                        type=name_list(CONTROLLER_NAMES, "controller"),
                        help=f"comma-separated subset of {','.join(CONTROLLER_NAMES)}")
    parser.add_argument("--json", metavar="FILE", help="also write the table as JSON")


def selected_paths(args) -> tuple:
    """The contour and toolpath names ``batch`` (and ``report --batch``) runs: --contours
    (default: every contour, none when toolpaths are given), then the toolpaths."""
    toolpaths = tuple(toolpath_name(f) for f in args.toolpath or ())
    contours = args.contours if args.contours is not None else (
        () if toolpaths else CONTOUR_NAMES)
    return tuple(contours) + toolpaths


def run(args) -> int:
    preset = load_preset(args.preset).with_toolpaths(*(args.toolpath or ()))
    paths = selected_paths(args)
    for contour in paths:               # sizes and travel, before any case runs
        preset.contour(contour)
    target = None
    if args.json:                       # before the cases run, not after
        try:
            target = check_new_file(Path(args.json), "--json")
        except OutputError as exc:
            print(f"xystage: error: {exc}", file=sys.stderr)
            return 2

    def progress(done, total):
        if sys.stderr.isatty():
            print(f"\r  case {done}/{total}", end="" if done < total else "\n", file=sys.stderr)

    results, seconds = run_batch(preset, paths, args.controllers, progress)
    cases = [{"contour": r.contour, "controller": r.controller, **r.metrics} for r in results]
    print(format_table(preset.name, cases, seconds))
    if args.json:
        document = {"preset": preset.name, "preset_file": str(preset.path),
                    "sample_time": preset.sample_time, "substeps": preset.substeps,
                    "cases": cases}
        if args.toolpath:
            document["toolpaths"] = [{"name": toolpath_name(f), "file": str(f.absolute()),
                                      "sha256": file_digest(f)} for f in args.toolpath]
        try:                            # whole or not at all: never a cut file
            write_json_atomic(target, document)
        except OSError as exc:
            print(f"xystage: error: {write_failure(exc, args.json)}; nothing was written",
                  file=sys.stderr)
            return 1
        print(f"wrote {args.json}")
    return 0


def format_table(preset: str, cases: list[dict], seconds: float | None = None) -> str:
    """The paper-style table (Table 2 layout) with TV, HF and contour error added."""
    lines = [f"preset {preset}: {len(cases)} cases"
             + (f" in {seconds:.2f} s" if seconds is not None else "")]
    return "\n".join(lines + text_table(cases))
