"""``xystage resim``: a recorded run's setpoints through another controller or preset, as a
new run folder (``resim.cmd_resim``)."""
from __future__ import annotations

from afsmc_controller.controller import CONTROLLER_NAMES
from xy_stage_analysis import resim
from xy_stage_analysis.outputs import RUNS_FOLDER, check_writable_folder, nearest_existing
from xy_stage_bringup.cli.arguments import new_run_folder

NAME = "resim"
HELP = ("re-simulate a recorded run's setpoints with another controller or preset (a "
        "what-if), as a new run folder")
DESCRIPTION = None


def add_arguments(parser) -> None:
    parser.add_argument("source", help="a run folder (runs/<run>) or a bag")
    parser.add_argument("--preset", default=None,
                        help="preset name or parameter file (default: the run's own "
                             "params.yaml; for a bare bag, reference)")
    parser.add_argument("--controller", default=None, choices=CONTROLLER_NAMES,
                        help="controller law (default: the one the run used)")
    parser.add_argument("--out", type=new_run_folder,
                        help="new run folder (must not exist; default runs/<time>-...-resim); "
                             "written whole at the end or not at all")
    parser.add_argument("--rerun", default="file", choices=("file", "none"),
                        help="write recording.rrd (default) or not")


def run(args) -> int:
    """Without --out, runs/ is checked to be writable before the work (with --out, its
    type checks the folder; the default name needs the bag's contour)."""
    if args.out is None:
        check_writable_folder(nearest_existing(RUNS_FOLDER), "runs/ (the default --out)")
    return resim.cmd_resim(args)
