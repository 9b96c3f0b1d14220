"""``xystage report``: runs, bags or a whole preset as the paper's comparison, Markdown + PNG
(``report.cmd_report``)."""
from __future__ import annotations

from afsmc_controller.controller import CONTROLLER_NAMES
from contour_planner.contours import CONTOUR_NAMES
from xy_stage_analysis import report
from xy_stage_bringup.cli.arguments import name_list, toolpath_file

NAME = "report"
HELP = ("turn runs (or a whole preset) into the paper's comparison: a table and figures, as "
        "Markdown + PNG")
DESCRIPTION = None


def add_arguments(parser) -> None:
    parser.add_argument("runs", nargs="*", help="run folders (runs/<run>) or bags")
    parser.add_argument("--batch", metavar="PRESET",
                        help="instead of runs: every contour x controller of PRESET on the batch engine")
    parser.add_argument("--contours", default=None, type=name_list(CONTOUR_NAMES, "contour"),
                        help="with --batch: comma-separated subset (default: all)")
    parser.add_argument("--toolpath", type=toolpath_file, nargs="+", action="extend",
                        default=None, metavar="FILE",
                        help="with --batch: also (or, without --contours, only) these G-code, "
                             "DXF or SVG files")
    parser.add_argument("--controllers", default=None,
                        type=name_list(CONTROLLER_NAMES, "controller"),
                        help="with --batch: comma-separated subset (default: all)")
    parser.add_argument("--preset", default=None,
                        help="parameters for bare bags and for run folders without a readable "
                             "params.yaml (default: reference); run folders use their own "
                             "params.yaml")
    parser.add_argument("--out", help="report folder, new or empty (default reports/<time>); "
                                      "written whole at the end or not at all")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def run(args) -> int:
    return report.cmd_report(args)
