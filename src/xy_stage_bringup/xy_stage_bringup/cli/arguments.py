"""Argument types that more than one ``xystage`` subcommand takes (argparse ``type=``).

Each refuses a bad value with ``argparse.ArgumentTypeError``, so argparse prints
``xystage CMD: error: argument --OPTION: <why>`` and exits 2 before any work starts.
Types that only one subcommand takes live in its own module.
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path

from contour_planner.toolpath import TOOLPATH_SUFFIXES
from xy_stage_analysis.outputs import OutputError, check_new_folder
from xy_stage_drive.protocol import parse_address

DRIVE_ID_BYTES = 16         # drive_protocol: drive_id is 16 ASCII bytes, zero-padded


def names(text: str, valid: tuple[str, ...], what: str) -> tuple[str, ...]:
    """A comma-separated selection of ``valid`` names, each at most once."""
    selection = tuple(n.strip() for n in text.split(",") if n.strip())
    unknown = [n for n in selection if n not in valid]
    if unknown or not selection:
        raise argparse.ArgumentTypeError(
            f"unknown {what} {', '.join(unknown) or '(none given)'}; valid: {', '.join(valid)}")
    twice = list(dict.fromkeys(n for n in selection if selection.count(n) > 1))
    if twice:
        raise argparse.ArgumentTypeError(
            f"{what} {', '.join(twice)} given twice; name each {what} once")
    return selection


def name_list(valid: tuple[str, ...], what: str):
    """The type of ``--contours``/``--controllers``: ``names`` of ``valid``."""
    return lambda text: names(text, valid, what)


def seconds(low: float, high: float | None = None):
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


def port(text: str) -> int:
    """A UDP port to bind: 1-65535, or 0 for a free one (the address is printed)."""
    if not text.strip().isdigit() or not 0 <= int(text) <= 65535:
        raise argparse.ArgumentTypeError(f"expected a port 0-65535 (0: a free one), got {text!r}")
    return int(text)


def rt_priority(text: str) -> int:
    """A SCHED_FIFO priority for a real-time loop: 1-99, or 0 for normal scheduling."""
    if not text.strip().isdigit() or not 0 <= int(text) <= 99:
        raise argparse.ArgumentTypeError(
            f"expected a real-time priority 1-99 (0: normal scheduling), got {text!r}")
    return int(text)


RT_PRIORITY_HELP = ("SCHED_FIFO priority of the 1 kHz loop's thread, 1-99 (default {default}, "
                    "as ros2_control's controller manager; 0: normal scheduling); refused "
                    "without CAP_SYS_NICE or an rtprio limit: then a warning and normal "
                    "scheduling")


def drive_id(text: str) -> str:
    """A drive_id as the drive protocol carries it: 1-16 printable ASCII characters."""
    if not 1 <= len(text) <= DRIVE_ID_BYTES or not all(" " <= c <= "~" for c in text):
        raise argparse.ArgumentTypeError(
            f"expected 1-{DRIVE_ID_BYTES} printable ASCII characters (the drive protocol's "
            f"drive_id), got {text!r}")
    return text


def drive(text: str) -> str:
    """``sim`` or ``udp://HOST:PORT`` (port 1-65535)."""
    if text == "sim":
        return text
    try:
        host, _ = parse_address(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"{exc} (or sim)") from None
    if not host:
        raise argparse.ArgumentTypeError(f"no host in drive address {text!r}")
    return text


def new_run_folder(text: str) -> Path:
    """``run --out``, ``resim --out``: a folder that does not exist yet, where one can be
    made (``outputs.check_new_folder``: runs are never overwritten)."""
    try:
        check_new_folder(Path(text), "--out", empty_ok=False)
    except OutputError as exc:
        raise argparse.ArgumentTypeError(str(exc).removeprefix("--out: ")) from None
    return Path(text)


def toolpath_file(text: str) -> Path:
    """``--toolpath``: an existing G-code, DXF or SVG file, by its suffix (case-insensitive).
    What is in it is read (and refused, naming the line) when the command starts."""
    path = Path(text)
    if path.suffix.lower() not in TOOLPATH_SUFFIXES:
        raise argparse.ArgumentTypeError(
            f"{text}: unknown toolpath format {path.suffix or '(no suffix)'!r}; known: "
            f"{', '.join(TOOLPATH_SUFFIXES)}")
    if not path.is_file():
        raise argparse.ArgumentTypeError(f"{text}: no such toolpath file")
    return path
