"""``xystage drive-key PATH``: a new secret key for an authenticated drive link."""
from __future__ import annotations

import sys

from xy_stage_analysis.outputs import OutputError
from xy_stage_drive import auth

NAME = "drive-key"
HELP = "write a new secret key file for a drive link (mode 0600, never overwritten)"
DESCRIPTION = ("Write 32 random bytes as 64 hex digits to a new file that only you can read. "
               "Give the same file to the drive (drive-emulator --key-file) and the host "
               "(run/conformance --key-file, the bridge node's key_file parameter).")


def add_arguments(parser) -> None:
    parser.add_argument("path", help="the key file to create; an existing file is an error")


def key_file_problem(path: str) -> str:
    """Why ``path`` cannot be a drive's key file ('' if it can): ``--key-file`` of
    drive-emulator, run and conformance, checked before anything starts."""
    try:
        auth.load_key(path)
    except auth.KeyFileError as exc:
        return f"--key-file: {exc}"
    return ""


def run(args) -> int:
    try:
        auth.write_key_file(args.path)
    except FileExistsError:
        raise OutputError(f"{args.path} exists already (a key file is never overwritten)") from None
    except FileNotFoundError:
        raise OutputError(f"{args.path}: its folder does not exist") from None
    print(f"xystage: wrote a new drive key to {args.path} (mode 0600)", file=sys.stderr)
    return 0
