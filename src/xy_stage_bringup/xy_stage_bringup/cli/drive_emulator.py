"""``xystage drive-emulator``: a networked servo drive on UDP (the drive protocol), no ROS.

Its link is authenticated with the key in ``--key-file`` (``xystage drive-key PATH``);
without one it uses the well-known loopback key, and then binds only a loopback address.
Any other address, ``0.0.0.0`` included, is reachable from beyond this machine: a warning.
"""
from __future__ import annotations

import ipaddress
import json
import signal
import socket
import sys

from contour_planner.contours import CONTOUR_NAMES
from xy_stage_analysis.presets import load_preset
from stage_contract.runtime import DEFAULT_RT_PRIORITY, realtime_thread
from xy_stage_bringup.cli.arguments import RT_PRIORITY_HELP, drive_id, port, rt_priority, seconds
from xy_stage_bringup.cli.drive_key import key_file_problem
from xy_stage_drive import auth
from xy_stage_drive.emulator import DriveEmulator

NAME = "drive-emulator"
HELP = "a networked servo drive (no ROS) on UDP"
DESCRIPTION = None


def add_arguments(parser) -> None:
    parser.add_argument("--port", type=port, required=True,
                        help="UDP port to bind, 1-65535 (0: a free one, printed at the start)")
    parser.add_argument("--host", default="127.0.0.1",
                        help="address to bind (default loopback; any other needs --key-file)")
    parser.add_argument("--key-file", default=None,
                        help="the drive's secret key (mode 0600, made by `xystage drive-key`); "
                             "default: the well-known loopback key, loopback only")
    parser.add_argument("--preset", default="reference", help="the plant of this preset's /stage")
    parser.add_argument("--contour", default="star", choices=CONTOUR_NAMES,
                        help="start the axes at this contour's start point (default star)")
    parser.add_argument("--drive-id", default="xy-emulator", type=drive_id,
                        help="the drive_id it reports: 1-16 printable ASCII characters")
    parser.add_argument("--command-timeout", type=seconds(0.0, 3600.0), default=0.2,
                        help="disable itself after this long without a valid command "
                             "(0 < S <= 3600) [s]")
    parser.add_argument("--rt-priority", type=rt_priority, default=DEFAULT_RT_PRIORITY,
                        help=RT_PRIORITY_HELP.format(default=DEFAULT_RT_PRIORITY))
    parser.add_argument("--duration", type=seconds(0.0), default=None,
                        help="stop after this long, finite and > 0 [s] (default: until "
                             "Ctrl-C or SIGTERM)")


def is_loopback(host: str) -> bool:
    """True if ``host`` (an address or a name) is on the loopback network only."""
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        pass
    try:
        return ipaddress.ip_address(socket.gethostbyname(host)).is_loopback
    except OSError:
        return False                   # not resolvable: the bind will say so


def warn(text: str) -> None:
    print(f"xystage: warning: {text}", file=sys.stderr, flush=True)


def run(args) -> int:
    key = auth.LOOPBACK_KEY
    if args.key_file:
        problem = key_file_problem(args.key_file)
        if problem:
            print(f"xystage: error: {problem}", file=sys.stderr)
            return 2
        key = auth.load_key(args.key_file)
    loopback = is_loopback(args.host)
    if not loopback and not args.key_file:
        print(f"xystage: error: --host {args.host} is not a loopback address: a drive "
              "reachable from the network needs --key-file (make one with `xystage drive-key "
              "PATH`)", file=sys.stderr)
        return 2
    if not loopback:
        print(f"xystage: warning: --host {args.host} binds beyond loopback: anyone who can "
              "reach this machine can send to the drive (only holders of the key file can "
              "command it)", file=sys.stderr)
    preset = load_preset(args.preset)
    values = dict(preset.nodes["/stage"])
    if args.contour:
        start = preset.contour(args.contour).start
        values["x.initial_position"], values["y.initial_position"] = map(float, start)
    try:
        emulator = DriveEmulator(values, args.port, args.host, args.drive_id,
                                 args.command_timeout, key=key)
    except OSError as exc:              # a port in use, an address not on this host
        print(f"xystage: error: cannot bind udp://{args.host}:{args.port} "
              f"({exc.strerror or exc})", file=sys.stderr)
        return 2
    stopping = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stopping.append(True))
    print(f"drive emulator {args.drive_id!r} on udp://{emulator.address[0]}:{emulator.address[1]}"
          f" ({preset.name} plant, 1 kHz, command timeout {args.command_timeout * 1e3:.0f} ms, "
          f"{'key file ' + args.key_file if args.key_file else 'the loopback key'})",
          file=sys.stderr, flush=True)
    try:
        with realtime_thread(args.rt_priority, warn) as scheduling:
            stats = emulator.run(args.duration, stop=lambda: bool(stopping))
    finally:
        emulator.close()
    stats["scheduling"] = scheduling
    print(json.dumps(stats, indent=2))
    return 0
