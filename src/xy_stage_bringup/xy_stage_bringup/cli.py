"""``xystage``: the project's command-line tool.

    xystage batch --preset reference [--contours star,circle] [--controllers afsmc,sgn] [--json FILE]
    xystage run --preset reference --contour star --controller afsmc [--mode lockstep|realtime]
                [--out DIR] [--processes] [--rerun file|none|spawn|URL] [--domain-id N]
    xystage run ... --mode realtime --drive udp://127.0.0.1:PORT --drive-id xy-emulator
    xystage replay BAG [--rate R | --fast] [--topics T1,T2] [--loop]
    xystage resim RUN_OR_BAG [--preset NAME] [--controller sgn|sat|sat_phi|pid_ff|afsmc] [--out DIR]
    xystage report RUN_OR_BAG... [--out DIR] | xystage report --batch PRESET [--out DIR]
    xystage sweep --preset reference --scenarios 334 [--workers 2 | --scheduler tcp://HOST:PORT] [--out DIR]
    xystage drive-emulator --port PORT [--preset reference] [--drive-id xy-emulator]
    xystage conformance --drive sim|udp://HOST:PORT [--drive-id xy-emulator]
    xystage presets
"""
from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import threading
from pathlib import Path

from afsmc_controller.controller import CONTROLLER_NAMES
from contour_planner.contours import CONTOUR_NAMES


def _names(text: str, valid: tuple[str, ...], what: str) -> tuple[str, ...]:
    """A comma-separated selection of ``valid`` names, each at most once."""
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    unknown = [n for n in names if n not in valid]
    if unknown or not names:
        raise argparse.ArgumentTypeError(
            f"unknown {what} {', '.join(unknown) or '(none given)'}; valid: {', '.join(valid)}")
    twice = list(dict.fromkeys(n for n in names if names.count(n) > 1))
    if twice:
        raise argparse.ArgumentTypeError(
            f"{what} {', '.join(twice)} given twice; name each {what} once")
    return names


def _seconds(low: float, high: float | None = None):
    """The type of an option in seconds: a finite number with low < value (<= high)."""
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not (math.isfinite(value) and value > low and (high is None or value <= high)):
            limit = f" and at most {high:g}" if high is not None else ""
            raise argparse.ArgumentTypeError(
                f"expected a finite number of seconds above {low:g}{limit}, got {text!r}")
        return value
    return parse


def _port(text: str) -> int:
    """A UDP port to bind: 1-65535, or 0 for a free one (the address is printed)."""
    if not text.strip().isdigit() or not 0 <= int(text) <= 65535:
        raise argparse.ArgumentTypeError(f"expected a port 0-65535 (0: a free one), got {text!r}")
    return int(text)


DRIVE_ID_BYTES = 16         # drive_protocol: drive_id is 16 ASCII bytes, zero-padded


def _drive_id(text: str) -> str:
    """A drive_id as the drive protocol carries it: 1-16 printable ASCII characters."""
    if not 1 <= len(text) <= DRIVE_ID_BYTES or not all(" " <= c <= "~" for c in text):
        raise argparse.ArgumentTypeError(
            f"expected 1-{DRIVE_ID_BYTES} printable ASCII characters (the drive protocol's "
            f"drive_id), got {text!r}")
    return text


def _drive(text: str) -> str:
    """``sim`` or ``udp://HOST:PORT`` (port 1-65535)."""
    if text == "sim":
        return text
    from xy_stage_drive.protocol import parse_address
    try:
        host, _ = parse_address(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"{exc} (or sim)") from None
    if not host:
        raise argparse.ArgumentTypeError(f"no host in drive address {text!r}")
    return text


def _topics(text: str) -> str:
    """``replay --topics``: each topic at most once (empty entries are refused by replay)."""
    names = [t.strip() for t in text.split(",") if t.strip()]
    twice = list(dict.fromkeys(t for t in names if names.count(t) > 1))
    if twice:
        raise argparse.ArgumentTypeError(f"topic {', '.join(twice)} given twice")
    return text


def _new_run_folder(text: str) -> str:
    """``resim --out``: a folder that does not exist yet, where one can be made."""
    from xy_stage_analysis.outputs import OutputError, check_new_folder
    try:
        check_new_folder(Path(text), "--out", empty_ok=False)
    except OutputError as exc:
        raise argparse.ArgumentTypeError(str(exc).removeprefix("--out: ")) from None
    return text


def format_table(preset: str, cases: list[dict], seconds: float | None = None) -> str:
    """The paper-style table (Table 2 layout) with TV, HF and contour error added."""
    contours = list(dict.fromkeys(c["contour"] for c in cases))
    controllers = list(dict.fromkeys(c["controller"] for c in cases))
    by_key = {(c["contour"], c["controller"]): c for c in cases}
    width = 12
    lines = [f"preset {preset}: {len(cases)} cases"
             + (f" in {seconds:.2f} s" if seconds is not None else "")]
    header = f"{'':<22}" + "".join(f"{name:>{width}}" for name in controllers)
    for key, title in (("ATE_um", "ATE E_M [um]"), ("TESD_um", "TESD E_STD [um]"),
                       ("contour_error_um", "contour error [um]"),
                       ("TV_A_per_s", "TV of i_q* [A/s]"), ("HF_mA", "HF of i_q* >50 Hz [mA]")):
        lines += ["", f"{title:<22}" + header[22:]]
        for contour in contours:
            row = [by_key[(contour, c)][key] for c in controllers]
            lines.append(f"  {contour:<20}" + "".join(f"{v:>{width}.3f}" for v in row))
        if len(contours) > 1:
            means = [sum(by_key[(k, c)][key] for k in contours) / len(contours)
                     for c in controllers]
            lines.append(f"  {'average':<20}" + "".join(f"{v:>{width}.3f}" for v in means))
    return "\n".join(lines)


def cmd_batch(args) -> int:
    from xy_stage_analysis.batch import run_batch
    from xy_stage_analysis.files import write_json_atomic
    from xy_stage_analysis.outputs import OutputError, check_new_file, write_failure
    from xy_stage_analysis.presets import load_preset

    preset = load_preset(args.preset)
    for contour in args.contours:       # sizes and travel, before any case runs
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

    results, seconds = run_batch(preset, args.contours, args.controllers, progress)
    cases = [{"contour": r.contour, "controller": r.controller, **r.metrics} for r in results]
    print(format_table(preset.name, cases, seconds))
    if args.json:
        document = {"preset": preset.name, "preset_file": str(preset.path),
                    "sample_time": preset.sample_time, "substeps": preset.substeps,
                    "cases": cases}
        try:                            # whole or not at all: never a cut file
            write_json_atomic(target, document)
        except OSError as exc:
            print(f"xystage: error: {write_failure(exc, args.json)}; nothing was written",
                  file=sys.stderr)
            return 1
        print(f"wrote {args.json}")
    return 0


def _positive_seconds(text: str) -> float:
    """argparse ``type=``: a duration in seconds, finite and > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"{text} must be a finite number of seconds > 0")
    return value


def _drive_timeout(text: str) -> float:
    """argparse ``type=`` of --drive-timeout: the bridge's command/state watchdog range."""
    value = _positive_seconds(text)
    low, high = 1e-3, 10.0       # BRIDGE_PARAMETERS["command_timeout"]["range"] (no rclpy here)
    if not low <= value <= high:
        raise argparse.ArgumentTypeError(f"{text} s is outside the bridge's {low:g}..{high:g} s")
    return value


RERUN_SCHEMES = ("rerun", "rerun+http", "rerun+https")


def _rerun_target(text: str) -> str:
    """argparse ``type=`` of --rerun: file, none, spawn, or a viewer's gRPC URL
    rerun+http://HOST[:PORT]/proxy (rerun:// and rerun+https:// too), as Rerun parses it."""
    from urllib.parse import urlsplit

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


def _run_out_folder(text: str) -> Path:
    """argparse ``type=`` of run --out: a folder that does not exist yet, in a writable place."""
    problem = run_folder_problem(Path(text))
    if problem:
        raise argparse.ArgumentTypeError(problem)
    return Path(text)


def run_folder_problem(out: Path) -> str:
    """Why ``out`` cannot become a new run folder ('' if it can): it exists, or the deepest
    of its parents that exists is not a writable folder."""
    if out.exists() or out.is_symlink():
        return f"{out} exists already; choose a new folder (runs are never overwritten)"
    parent = out.parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        return f"{out}: {parent} is not a folder"
    if not os.access(parent, os.W_OK | os.X_OK):
        return f"{out}: cannot create it, {parent} is not writable"
    return ""


def run_option_problem(args) -> str:
    """What is wrong with the combination of ``run`` options ('' if nothing)."""
    if args.drive == "sim":
        given = [name for name, value in (("--drive-id", args.drive_id),
                                          ("--drive-timeout", args.drive_timeout))
                 if value is not None]
        if given:
            return f"{' and '.join(given)} only apply to a networked drive (--drive udp://HOST:PORT)"
        return ""
    if args.mode != "realtime":
        return "a networked drive runs on its own clock: use --mode realtime"
    if not args.drive_id:
        return "a networked drive needs --drive-id: the bridge refuses to command a drive " \
               "it cannot identify"
    return ""


def cmd_run(args) -> int:
    import datetime

    from xy_stage_analysis.presets import load_preset
    from xy_stage_bringup.ros_env import DomainError, isolate, requested_domain

    preset = load_preset(args.preset)
    preset.contour(args.contour)
    preset.controller("x", args.controller)
    problem = run_option_problem(args)
    out = args.out or Path("runs") / (
        datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
        + f"-{args.contour}-{args.controller}-{args.mode}")
    problem = problem or run_folder_problem(out)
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
    from xy_stage_bringup.graph import (OutputError, RunError, RunOptions, StartInterrupted,
                                        run_graph)

    rerun = None if args.rerun == "none" else args.rerun
    print(f"xystage run: {preset.name} / {args.contour} / {args.controller}, {args.mode}, "
          f"{'one process per node' if args.processes else 'one process'}; "
          f"ROS_DOMAIN_ID={domain} ({source}), discovery {args.discovery_range}; out {out}",
          file=sys.stderr, flush=True)
    try:
        summary = run_graph(RunOptions(
            preset=preset, contour=args.contour, controller=args.controller, out=out,
            mode=args.mode, processes=args.processes, rerun=rerun, timeout=args.timeout,
            drive=args.drive, drive_id=args.drive_id or "",
            drive_timeout=0.2 if args.drive_timeout is None else args.drive_timeout))
    except OutputError as exc:
        print(f"xystage: error: {exc}", file=sys.stderr)
        return 1
    except StartInterrupted as exc:                  # before the run folder was made
        print(f"xystage: interrupted ({exc}): nothing written", file=sys.stderr)
        return 130
    except RunError as exc:
        print(f"xystage: error: {exc}", file=sys.stderr)
        return 2
    print(format_summary(summary))
    if summary["outcome"] == "failed":
        print(f"xystage: error: {summary['reason']}", file=sys.stderr)
    elif summary.get("signal"):
        kept = "summary.json and the bag are written" + (
            f", no .rrd ({summary['rrd_skipped']})" if summary.get("rrd_skipped") else "")
        print(f"xystage: interrupted by {summary['signal']}: {kept}", file=sys.stderr)
    return run_exit_code(summary)


def run_exit_code(summary: dict) -> int:
    """130 if a signal stopped anything, 0 for a finished run, else 1."""
    if summary.get("signal") or summary["outcome"] == "interrupted":
        return 130
    return 0 if summary["outcome"] == "finished" else 1


def format_summary(s: dict) -> str:
    lines = [f"outcome: {s['outcome']}" + (f" ({s['reason']})" if s.get("reason") else "")]
    if s.get("fault") and s["outcome"] != "faulted":
        lines.append(f"stage fault at tick {s.get('fault_tick')}: {s['fault']}")
    if s.get("disabled_at_tick") is not None and s["outcome"] != "disabled":
        lines.append(f"the stage was switched off at tick {s['disabled_at_tick']}")
    if "ATE_um" in s:
        lines.append(f"ATE {s['ATE_um']:.3f} um, TESD {s['TESD_um']:.3f} um, "
                     f"contour error {s['contour_error_um']:.3f} um, "
                     f"TV {s['TV_A_per_s']:.1f} A/s, HF {s['HF_mA']:.1f} mA over {s['ticks']} ticks")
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


def cmd_drive_emulator(args) -> int:
    import signal

    from xy_stage_analysis.presets import load_preset
    from xy_stage_drive.emulator import DriveEmulator

    preset = load_preset(args.preset)
    values = dict(preset.nodes["/stage"])
    if args.contour:
        start = preset.contour(args.contour).start
        values["x.initial_position"], values["y.initial_position"] = map(float, start)
    try:
        emulator = DriveEmulator(values, args.port, args.host, args.drive_id,
                                 args.command_timeout)
    except OSError as exc:              # a port in use, an address not on this host
        print(f"xystage: error: cannot bind udp://{args.host}:{args.port} "
              f"({exc.strerror or exc})", file=sys.stderr)
        return 2
    stopping = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stopping.append(True))
    print(f"drive emulator {args.drive_id!r} on udp://{emulator.address[0]}:{emulator.address[1]}"
          f" ({preset.name} plant, 1 kHz, command timeout {args.command_timeout * 1e3:.0f} ms)",
          file=sys.stderr, flush=True)
    try:
        stats = emulator.run(args.duration, stop=lambda: bool(stopping))
    finally:
        emulator.close()
    print(json.dumps(stats, indent=2))
    return 0


def cmd_conformance(args) -> int:
    from xy_stage_drive.conformance import format_report, run_conformance
    from xy_stage_bringup.ros_env import isolate

    isolate(args.domain_id)
    results = run_conformance(args.drive, drive_id=args.drive_id, preset=args.preset)
    print(format_report(results))
    return 0 if all(r.passed for r in results) else 1


def cmd_resim(args) -> int:
    """``xystage resim``; without --out, runs/ is checked to be writable before the work
    (with --out, its parser type checks the folder)."""
    from xy_stage_analysis.outputs import check_writable_folder, nearest_existing
    from xy_stage_analysis.resim import cmd_resim as resim

    if args.out is None:
        check_writable_folder(nearest_existing(Path("runs")), "runs/ (the default --out)")
    return resim(args)


def cmd_presets(args) -> int:
    from xy_stage_analysis.presets import available_presets, find_preset

    for name in available_presets():
        print(f"{name:<12} {find_preset(name)}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from xy_stage_bringup.ros_env import domain_id_arg

    parser = argparse.ArgumentParser(prog="xystage", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    batch = sub.add_parser("batch", help="run contour x controller cases without ROS, print the table")
    batch.add_argument("--preset", default="reference",
                       help="preset name in config/ or a path to a parameter YAML (default: reference)")
    batch.add_argument("--contours", default=CONTOUR_NAMES,
                       type=lambda t: _names(t, CONTOUR_NAMES, "contour"),
                       help=f"comma-separated subset of {','.join(CONTOUR_NAMES)}")
    batch.add_argument("--controllers", default=CONTROLLER_NAMES,
                       type=lambda t: _names(t, CONTROLLER_NAMES, "controller"),
                       help=f"comma-separated subset of {','.join(CONTROLLER_NAMES)}")
    batch.add_argument("--json", metavar="FILE", help="also write the table as JSON")
    batch.set_defaults(func=cmd_batch)

    run = sub.add_parser("run", help="run the ROS 2 graph on one contour and record it")
    run.add_argument("--preset", default="reference")
    run.add_argument("--contour", default="star", choices=CONTOUR_NAMES)
    run.add_argument("--controller", default="afsmc", choices=CONTROLLER_NAMES)
    run.add_argument("--mode", default="lockstep", choices=("lockstep", "realtime"))
    run.add_argument("--out", type=_run_out_folder,
                     help="run folder (must not exist; default runs/<time>-...)")
    run.add_argument("--processes", action="store_true",
                     help="one OS process per node (default: all nodes in one process)")
    run.add_argument("--rerun", default="file", type=_rerun_target,
                     help="file (DIR/recording.rrd, default), none, spawn, or a viewer URL "
                          "such as rerun+http://127.0.0.1:9876/proxy")
    run.add_argument("--domain-id", type=domain_id_arg, default=None,
                     help="ROS_DOMAIN_ID, 0..232 (default: $ROS_DOMAIN_ID if set, "
                          "else a free one on this host)")
    run.add_argument("--discovery-range", default="LOCALHOST",
                     choices=("LOCALHOST", "SUBNET", "SYSTEM_DEFAULT"),
                     help="ROS_AUTOMATIC_DISCOVERY_RANGE (default LOCALHOST: this machine "
                          "only; the others warn)")
    run.add_argument("--timeout", type=_positive_seconds, default=600.0,
                     help="wall-clock limit of the contour, finite and > 0 [s] (default 600)")
    run.add_argument("--drive", default="sim", type=_drive,
                     help="sim (the simulated stage, default) or udp://HOST:PORT: the drive "
                          "bridge to a networked drive (needs --mode realtime and --drive-id)")
    run.add_argument("--drive-id", type=_drive_id,
                     help="the drive_id the bridge expects the drive to report")
    run.add_argument("--drive-timeout", type=_drive_timeout, default=None,
                     help="the bridge's watchdogs (silent drive, silent controllers), "
                          "0.001..10 [s] (default 0.2)")
    run.set_defaults(func=cmd_run)

    emu = sub.add_parser("drive-emulator", help="a networked servo drive (no ROS) on UDP")
    emu.add_argument("--port", type=_port, required=True,
                     help="UDP port to bind, 1-65535 (0: a free one, printed at the start)")
    emu.add_argument("--host", default="127.0.0.1", help="address to bind (default loopback)")
    emu.add_argument("--preset", default="reference", help="the plant of this preset's /stage")
    emu.add_argument("--contour", default="star", choices=CONTOUR_NAMES,
                     help="start the axes at this contour's start point (default star)")
    emu.add_argument("--drive-id", default="xy-emulator", type=_drive_id,
                     help="the drive_id it reports: 1-16 printable ASCII characters")
    emu.add_argument("--command-timeout", type=_seconds(0.0, 3600.0), default=0.2,
                     help="disable itself after this long without a valid command "
                          "(0 < S <= 3600) [s]")
    emu.add_argument("--duration", type=_seconds(0.0), default=None,
                     help="stop after this long, finite and > 0 [s] (default: until "
                          "Ctrl-C or SIGTERM)")
    emu.set_defaults(func=cmd_drive_emulator)

    rep = sub.add_parser("replay", help="republish a recorded bag on its original topics")
    rep.add_argument("bag", help="a rosbag2 folder or .mcap file, or a run folder (its bag/)")
    pace = rep.add_mutually_exclusive_group()
    pace.add_argument("--rate", type=float, default=None,
                      help="speed factor, finite and > 0 (default 1: real speed; 0 is --fast)")
    pace.add_argument("--fast", action="store_true", help="as fast as possible")
    rep.add_argument("--topics", type=_topics,
                     help="comma-separated topics, each once (default: all)")
    rep.add_argument("--loop", action="store_true", help="start again at the end")
    rep.add_argument("--domain-id", type=domain_id_arg, default=None,
                     help="ROS_DOMAIN_ID to publish on (default: $ROS_DOMAIN_ID if set, "
                          "else a free one; printed at the start)")
    rep.add_argument("--discovery-range", default="LOCALHOST",
                     choices=("LOCALHOST", "SUBNET", "SYSTEM_DEFAULT"),
                     help="ROS_AUTOMATIC_DISCOVERY_RANGE (default LOCALHOST: this machine only)")
    rep.set_defaults(func=lambda a: __import__("xy_stage_bringup.replay",
                                               fromlist=["cmd_replay"]).cmd_replay(a))

    resim = sub.add_parser("resim", help="re-simulate a recorded run's setpoints with another "
                                         "controller or preset (a what-if), as a new run folder")
    resim.add_argument("source", help="a run folder (runs/<run>) or a bag")
    resim.add_argument("--preset", default=None,
                       help="preset name or parameter file (default: the run's own "
                            "params.yaml; for a bare bag, reference)")
    resim.add_argument("--controller", default=None, choices=CONTROLLER_NAMES,
                       help="controller law (default: the one the run used)")
    resim.add_argument("--out", type=_new_run_folder,
                       help="new run folder (must not exist; default runs/<time>-...-resim); "
                            "written whole at the end or not at all")
    resim.add_argument("--rerun", default="file", choices=("file", "none"),
                       help="write recording.rrd (default) or not")
    resim.set_defaults(func=cmd_resim)

    from xy_stage_analysis.report import add_report_parser
    add_report_parser(sub, CONTOUR_NAMES, CONTROLLER_NAMES, _names)
    from xy_stage_analysis.sweep import add_sweep_parser
    add_sweep_parser(sub)

    conf = sub.add_parser("conformance", help="check a running drive against the drive contract")
    conf.add_argument("--drive", default="sim", type=_drive,
                      help="sim, or udp://HOST:PORT of a running drive")
    conf.add_argument("--drive-id", default="xy-emulator", type=_drive_id,
                      help="the drive_id a udp drive must report (1-16 ASCII characters)")
    conf.add_argument("--preset", default="reference")
    conf.add_argument("--domain-id", type=domain_id_arg, default=None)
    conf.set_defaults(func=cmd_conformance)

    presets = sub.add_parser("presets", help="list the presets and their files")
    presets.set_defaults(func=cmd_presets)
    return parser


def main(argv: list[str] | None = None) -> int:
    from contour_planner.contours import ContourError
    from xy_stage_analysis.files import is_no_space, no_space_message
    from xy_stage_analysis.outputs import OutputError, WriteFailed, os_error_in
    from xy_stage_analysis.presets import PresetError
    from xy_stage_bringup.ros_env import DomainError

    # SIGTERM ends a command as Ctrl-C does: its clean-up runs (run and replay set their own
    # handlers and stop in order; resim and report remove what they had started to write)
    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, _terminate_as_interrupt)
    try:
        args = build_parser().parse_args(argv)     # some option checks probe the disk
        code = args.func(args)
        _flush_stdout()
        return code
    except (PresetError, ContourError, OutputError, DomainError) as exc:
        print(f"xystage: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("xystage: interrupted", file=sys.stderr)
        return 130
    except WriteFailed as exc:          # resim, report, sweep removed what they had begun
        print(f"xystage: error: {exc}; nothing was written", file=sys.stderr)
        return 1
    except Exception as exc:            # the last resort for a full disk: one line, exit 1
        error = os_error_in(exc)
        if error is None or not is_no_space(error):
            raise
        where = error.filename or _full_stdout()
        if where is not None and where.startswith("standard output"):
            _silence_stdout()
        print(f"xystage: error: {no_space_message(error, where)}", file=sys.stderr)
        return 1
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _flush_stdout() -> None:
    """Flush the results printed, so that a standard output that cannot take them (a file
    on a full disk) fails here, inside ``main``, and not at the exit."""
    try:
        sys.stdout.flush()
    except OSError as exc:
        _silence_stdout()
        if exc.filename is None:
            exc.filename = "standard output"
        raise


def _full_stdout() -> str | None:
    """'standard output (PATH)' if standard output is a file on a full file system (a
    failed print names no file), else None."""
    try:
        fd = sys.stdout.fileno()
        if not os.path.isfile(f"/proc/self/fd/{fd}") or os.fstatvfs(fd).f_bavail > 0:
            return None
        return f"standard output ({os.readlink(f'/proc/self/fd/{fd}')})"
    except (OSError, ValueError, AttributeError):
        return None


def _silence_stdout() -> None:
    """Point standard output at /dev/null: what it still buffers is dropped at the exit
    instead of failing a second time there."""
    try:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    except (OSError, ValueError):
        pass


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl-C so every ``except KeyboardInterrupt`` clean-up runs. A
    subclass: CPython checks for KeyboardInterrupt itself where it decides to end a process
    by SIGINT (seen once as exit -2 after a clean 130), and a subclass never matches there."""


def _terminate_as_interrupt(signum, frame):
    raise Terminated


if __name__ == "__main__":
    sys.exit(main())
