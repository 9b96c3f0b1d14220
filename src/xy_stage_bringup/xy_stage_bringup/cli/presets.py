"""``xystage presets``: the presets and their parameter files."""
from __future__ import annotations

from xy_stage_analysis import presets

NAME = "presets"
HELP = "list the presets and their files"
DESCRIPTION = None


def add_arguments(parser) -> None:
    """No options."""


def run(args) -> int:
    for name in presets.available_presets():
        print(f"{name:<12} {presets.find_preset(name)}")
    return 0
