"""``xystage run``: the ROS 2 graph on one contour, recorded into a new run folder."""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from urllib.parse import urlsplit

from afsmc_controller.controller import CONTROLLER_NAMES
from contour_planner.contours import CONTOUR_NAMES
from xy_stage_analysis.metrics import summary_text
from xy_stage_analysis.outputs import RUNS_FOLDER, OutputError, check_new_folder, dated_folder
from xy_stage_analysis.presets import load_preset
from xy_stage_bringup import graph
from stage_contract.runtime import DEFAULT_RT_PRIORITY
from xy_stage_bringup.cli.arguments import (RT_PRIORITY_HELP, drive, drive_id, new_run_folder,
                                           rt_priority, toolpath_file)
from xy_stage_bringup.cli.drive_key import key_file_problem
from xy_stage_bringup.ros_env import DomainError, domain_id_arg, isolate, requested_domain

NAME = "run"
HELP = "run the ROS 2 graph on one contour and record it"
DESCRIPTION = None
RERUN_SCHEMES = ("rerun", "rerun+http", "rerun+https")
DISCOVERY_RANGES = ("LOCALHOST", "SUBNET", "SYSTEM_DEFAULT")


def positive_seconds(text: str) -> float:
    """argparse ``type=``: a duration in seconds, finite and > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"{text} must be a finite number of seconds > 0")
    return value


def drive_timeout(text: str) -> float:
    """argparse ``type=`` of --drive-timeout: the bridge's command/state watchdog range."""
    value = positive_seconds(text)
    low, high = 1e-3, 10.0       # BRIDGE_PARAMETERS["command_timeout"]["range"] (no rclpy here)
    if not low <= value <= high:
        raise argparse.ArgumentTypeError(f"{text} s is outside the bridge's {low:g}..{high:g} s")
    return value


def position(text: str) -> tuple[float, float]:
    """argparse ``type=`` of --start: ``X,Y`` in metres, finite."""
    parts = text.split(",")
    try:
        x, y = (float(v) for v in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: give X,Y in metres, e.g. 0.01,-0.02") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise argparse.ArgumentTypeError(f"{text}: X and Y must be finite")
    return x, y


def rerun_target(text: str) -> str:
    """argparse ``type=`` of --rerun: file, none, spawn, or a viewer's gRPC URL
    rerun+http://HOST[:PORT]/proxy (rerun:// and rerun+https:// too), as Rerun parses it."""
    if text in ("file", "none", "spawn"):
        return text
    url = urlsplit(text)
    try:
        port = url.port
    except ValueError:
        port = -1
    if url.scheme not in RERUN_SCHEMES or not url.hostname or port == -1 \
            or url.path != "/proxy" or url.query or url.fragment:
        raise argparse.ArgumentTypeError(
            f"{text!r}: give file, none, spawn, or a viewer URL such as "
            "rerun+http://127.0.0.1:9876/proxy")
    return text


def add_arguments(parser) -> None:
    parser.add_argument("--preset", default="reference")
    what = parser.add_mutually_exclusive_group()
    # default None, not "star": argparse sees a conflict with --toolpath only for a value
    # that is not the default object itself
    what.add_argument("--contour", default=None, choices=CONTOUR_NAMES,
                      help="contour of Table 1 (default: star)")
    what.add_argument("--toolpath", type=toolpath_file, default=None, metavar="FILE",
                      help="run a G-code (.nc .ngc .gcode .tap .cnc), DXF or SVG file instead "
                           "of a contour, feed-planned under the preset's /planner feed "
                           "limits; the run folder keeps a copy")
    parser.add_argument("--controller", default="afsmc", choices=CONTROLLER_NAMES)
    parser.add_argument("--mode", default="lockstep", choices=("lockstep", "realtime"))
    parser.add_argument("--out", type=new_run_folder,
                        help="run folder (must not exist; default runs/<time>-...)")
    parser.add_argument("--processes", action="store_true",
                        help="one OS process per node (default: all nodes in one process)")
    parser.add_argument("--rerun", default="file", type=rerun_target,
                        help="file (DIR/recording.rrd, default), none, spawn, or a viewer URL "
                             "such as rerun+http://127.0.0.1:9876/proxy")
    parser.add_argument("--domain-id", type=domain_id_arg, default=None,
                        help="ROS_DOMAIN_ID, 0..232 (default: $ROS_DOMAIN_ID if set, "
                             "else a free one on this host)")
    parser.add_argument("--discovery-range", default="LOCALHOST", choices=DISCOVERY_RANGES,
                        help="ROS_AUTOMATIC_DISCOVERY_RANGE (default LOCALHOST: this machine "
                             "only; the others warn)")
    parser.add_argument("--timeout", type=positive_seconds, default=600.0,
                        help="wall-clock limit of the contour, finite and > 0 [s] (default 600)")
    parser.add_argument("--drive", default="sim", type=drive,
                        help="sim (the simulated stage, default) or udp://HOST:PORT: the drive "
                             "bridge to a networked drive (needs --mode realtime and --drive-id)")
    parser.add_argument("--drive-id", type=drive_id,
                        help="the drive_id the bridge expects the drive to report")
    parser.add_argument("--start", type=position, default=None, metavar="X,Y",
                        help="where the simulated stage is at tick 0 [m] (default: the "
                             "contour's start); the planner approaches the contour from there")
    parser.add_argument("--drive-timeout", type=drive_timeout, default=None,
                        help="the bridge's watchdogs (silent drive, silent controllers), "
                             "0.001..10 [s] (default 0.2)")
    parser.add_argument("--rt-priority", type=rt_priority, default=DEFAULT_RT_PRIORITY,
                        help=RT_PRIORITY_HELP.format(default=DEFAULT_RT_PRIORITY)
                        + "; --mode realtime only")
    parser.add_argument("--key-file", default=None,
                        help="the drive's secret key file for the bridge (mode 0600, "
                             "`xystage drive-key`; default: the well-known loopback key)")


def option_problem(args) -> str:
    """What is wrong with the combination of ``run`` options ('' if nothing)."""
    if args.drive == "sim":
        given = [name for name, value in (("--drive-id", args.drive_id),
                                          ("--drive-timeout", args.drive_timeout),
                                          ("--key-file", args.key_file))
                 if value is not None]
        if given:
            return f"{' and '.join(given)} only apply to a networked drive (--drive udp://HOST:PORT)"
        return ""
    if args.start is not None:
        return "--start places the simulated stage; a networked drive is where it was left " \
               "(the planner approaches the contour from its measured position)"
    if args.mode != "realtime":
        return "a networked drive runs on its own clock: use --mode realtime"
    if not args.drive_id:
        return "a networked drive needs --drive-id: the bridge refuses to command a drive " \
               "it cannot identify"
    if args.key_file:
        return key_file_problem(args.key_file)
    return ""


def default_out_problem(out: Path) -> str:
    """Why the default run folder ``out`` cannot be made ('' if it can); ``--out`` itself
    is checked by its type, ``new_run_folder``."""
    try:
        check_new_folder(out, "runs/ (the default --out)", empty_ok=False)
    except OutputError as exc:
        return str(exc)
    return ""


def run(args) -> int:
    if args.contour is None:
        args.contour = "star"
    preset = load_preset(args.preset)
    if args.toolpath is not None:        # read, planned and inside the travel, or refused
        name = preset.with_toolpaths(args.toolpath, planner=True).contour().name
    else:
        name = preset.contour(args.contour).name
    preset.controller("x", args.controller)
    problem = option_problem(args)
    out = args.out or dated_folder(RUNS_FOLDER, name, args.controller, args.mode)
    if not problem and args.out is None:
        problem = default_out_problem(out)
    try:
        domain, source = requested_domain(args.domain_id)
    except DomainError as exc:
        problem = problem or str(exc)
    if problem:
        print(f"xystage run: error: {problem}", file=sys.stderr)
        return 2
    if args.discovery_range != "LOCALHOST":
        print(f"xystage run: warning: --discovery-range {args.discovery_range}: discovery "
              "goes beyond this machine; nodes elsewhere on the network can join this run "
              "(and a drive there can receive its commands)", file=sys.stderr)
    domain = isolate(domain, args.discovery_range)
    rerun = None if args.rerun == "none" else args.rerun
    print(f"xystage run: {preset.name} / {name} / {args.controller}, {args.mode}, "
          f"{'one process per node' if args.processes else 'one process'}; "
          f"ROS_DOMAIN_ID={domain} ({source}), discovery {args.discovery_range}; out {out}",
          file=sys.stderr, flush=True)
    try:
        summary = graph.run_graph(graph.RunOptions(
            preset=preset, contour=args.contour, controller=args.controller, out=out,
            mode=args.mode, processes=args.processes, rerun=rerun, timeout=args.timeout,
            drive=args.drive, drive_id=args.drive_id or "",
            drive_timeout=0.2 if args.drive_timeout is None else args.drive_timeout,
            start=args.start, toolpath=args.toolpath, rt_priority=args.rt_priority,
            key_file=str(Path(args.key_file).absolute()) if args.key_file else ""))
    except graph.OutputError as exc:
        print(f"xystage: error: {exc}", file=sys.stderr)
        return 1
    except graph.StartInterrupted as exc:            # before the run folder was made
        print(f"xystage: interrupted ({exc}): nothing written", file=sys.stderr)
        return 130
    except graph.RunError as exc:
        print(f"xystage: error: {exc}", file=sys.stderr)
        return 2
    print(format_summary(summary))
    if summary["outcome"] == "failed":
        print(f"xystage: error: {summary['reason']}", file=sys.stderr)
    elif summary.get("signal"):
        kept = "summary.json and the bag are written" + (
            f", no .rrd ({summary['rrd_skipped']})" if summary.get("rrd_skipped") else "")
        print(f"xystage: interrupted by {summary['signal']}: {kept}", file=sys.stderr)
    return exit_code(summary)


def exit_code(summary: dict) -> int:
    """130 if a signal stopped anything, 0 for a finished run, else 1."""
    if summary.get("signal") or summary["outcome"] == "interrupted":
        return 130
    return 0 if summary["outcome"] == "finished" else 1


def format_summary(s: dict) -> str:
    """The lines ``xystage run`` prints at the end: outcome, metrics, timing, outputs."""
    lines = [f"outcome: {s['outcome']}" + (f" ({s['reason']})" if s.get("reason") else "")]
    if s.get("fault") and s["outcome"] != "faulted":
        lines.append(f"stage fault at tick {s.get('fault_tick')}: {s['fault']}")
    if s.get("disabled_at_tick") is not None and s["outcome"] != "disabled":
        lines.append(f"the stage was switched off at tick {s['disabled_at_tick']}")
    if "ATE_um" in s:
        lines.append(summary_text(s) + f" over {s['ticks']} ticks")
    if "rtf" in s:
        lines.append(f"wall {s['wall_time_s']:.2f} s, RTF {s['rtf']:.2f}")
    rt = s.get("realtime")
    if rt:
        lines.append("real time: " + ", ".join(
            f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in rt.items()))
    lines.append(f"bag: {s['bag']}" + (f"  rrd: {s['rrd']}" if s.get("rrd") else "")
                 + (f"  (no rrd: {s['rrd_skipped']})" if s.get("rrd_skipped") else ""))
    if s.get("bag_error"):
        lines.append(f"bag problem: {s['bag_error']}")
    if s.get("signal") and s["outcome"] != "interrupted":
        lines.append(f"{s['signal']} after the last tick: the summary is complete")
    return "\n".join(lines)
