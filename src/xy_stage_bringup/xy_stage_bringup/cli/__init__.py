"""``xystage``: the project's command-line tool.

    xystage batch --preset reference [--contours star,circle] [--controllers afsmc,sgn] [--json FILE]
    xystage run --preset reference --contour star --controller afsmc [--mode lockstep|realtime]
                [--out DIR] [--processes] [--rerun file|none|spawn|URL] [--domain-id N]
    xystage run ... [--start X,Y]
    xystage run ... --mode realtime --drive udp://127.0.0.1:PORT --drive-id xy-emulator [--key-file K]
    xystage replay BAG [--rate R | --fast] [--topics T1,T2] [--loop]
    xystage resim RUN_OR_BAG [--preset NAME] [--controller sgn|sat|sat_phi|pid_ff|afsmc] [--out DIR]
    xystage report RUN_OR_BAG... [--out DIR] | xystage report --batch PRESET [--out DIR]
    xystage sweep --preset reference --scenarios 334 [--workers 2 | --scheduler tcp://HOST:PORT] [--out DIR]
    xystage drive-emulator --port PORT [--preset reference] [--drive-id xy-emulator] [--key-file K]
    xystage drive-key PATH
    xystage conformance --drive sim|udp://HOST:PORT [--drive-id xy-emulator] [--key-file K]
    xystage presets

One module per subcommand, each with the same parts: ``NAME``, ``HELP``, ``DESCRIPTION``
(None: argparse's default), ``add_arguments(parser)`` and ``run(args) -> int`` (the exit
code). ``SUBCOMMANDS`` lists them in the order ``xystage --help`` shows; ``main`` parses,
runs the one chosen and turns the errors every command shares into one line and an exit
code. Argument types that several subcommands take are in ``arguments``.
"""
from __future__ import annotations

import argparse
import os
import signal
import sys
import threading

from contour_planner.contours import ContourError
from xy_stage_analysis.files import is_no_space, no_space_message
from xy_stage_analysis.outputs import OutputError, WriteFailed, os_error_in
from xy_stage_analysis.presets import PresetError
from xy_stage_bringup.cli import (batch, conformance, drive_emulator, drive_key, presets, replay,
                                  report, resim, run, sweep)
from xy_stage_bringup.ros_env import DomainError

SUBCOMMANDS = (batch, run, drive_emulator, drive_key, replay, resim, report, sweep, conformance,
               presets)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="xystage", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for command in SUBCOMMANDS:
        command.add_arguments(sub.add_parser(command.NAME, help=command.HELP,
                                             description=command.DESCRIPTION))
        sub.choices[command.NAME].set_defaults(func=command.run)
    return parser


def main(argv: list[str] | None = None) -> int:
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
