"""``xystage conformance``: check a running drive against the drive contract."""
from __future__ import annotations

import sys

from xy_stage_bringup.cli.arguments import drive, drive_id
from xy_stage_bringup.cli.drive_key import key_file_problem
from xy_stage_bringup.ros_env import domain_id_arg, isolate

NAME = "conformance"
HELP = "check a running drive against the drive contract"
DESCRIPTION = None


def add_arguments(parser) -> None:
    parser.add_argument("--drive", default="sim", type=drive,
                        help="sim, or udp://HOST:PORT of a running drive")
    parser.add_argument("--drive-id", default="xy-emulator", type=drive_id,
                        help="the drive_id a udp drive must report (1-16 ASCII characters)")
    parser.add_argument("--key-file", default=None,
                        help="the drive's secret key file for a udp drive (mode 0600, "
                             "`xystage drive-key`; default: the well-known loopback key)")
    parser.add_argument("--preset", default="reference")
    parser.add_argument("--domain-id", type=domain_id_arg, default=None)


def run(args) -> int:
    problem = ""
    if args.key_file is not None:
        problem = "--key-file only applies to a networked drive (--drive udp://HOST:PORT)" \
            if args.drive == "sim" else key_file_problem(args.key_file)
    if problem:
        print(f"xystage conformance: error: {problem}", file=sys.stderr)
        return 2
    isolate(args.domain_id)             # before run_conformance starts ROS
    # the conformance suite imports rclpy: loaded here, so the commands without ROS start
    # without it
    from xy_stage_drive.conformance import format_report, run_conformance
    results = run_conformance(args.drive, drive_id=args.drive_id, preset=args.preset,
                              key_file=args.key_file or "")
    print(format_report(results))
    return 0 if all(r.passed for r in results) else 1
