"""The sample parts of config/toolpaths/: tools/make_sample_parts.py regenerates the same
files (the same text, every number to 1e-12), and every part reads, fits the stage near the
origin and is 50-250 mm long."""
import math
import re
import subprocess
import sys
from pathlib import Path

import pytest

from contour_planner.toolpath_files import read_path

ROOT = Path(__file__).resolve().parents[1]
PARTS = ROOT / "config" / "toolpaths"
NAMES = ("gear.dxf", "text.svg", "pocket_spiral.nc", "tight_corners.nc")


NUMBER = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")


def same_but_last_digits(made: str, kept: str) -> bool:
    """The same text, and every number in it equal to 1e-12 (relative, or absolute near 0).
    Not bytes: ezdxf fits the gear's splines by a linear solve in numpy, whose BLAS kernels
    depend on the CPU, and the last digit of a control point differs between machines."""
    if NUMBER.sub("#", made) != NUMBER.sub("#", kept):
        return False
    return all(math.isclose(float(a), float(b), rel_tol=1e-12, abs_tol=1e-12)
               for a, b in zip(NUMBER.findall(made), NUMBER.findall(kept)))


def test_same_but_last_digits_tells_a_changed_part():
    assert same_but_last_digits("10\n1.6452865120060185\n", "10\n1.645286512006018\n")
    assert not same_but_last_digits("10\n1.6452865\n", "10\n1.6452866\n")
    assert not same_but_last_digits("10\n1.0\nARC\n", "10\n1.0\nLINE\n")
    assert not same_but_last_digits("G2 X1", "G3 X1")


def test_script_regenerates_the_same_files(tmp_path):
    subprocess.run([sys.executable, str(ROOT / "tools" / "make_sample_parts.py"), str(tmp_path)],
                   check=True, capture_output=True, timeout=120)
    for name in NAMES:
        made, kept = (tmp_path / name).read_text(), (PARTS / name).read_text()
        assert same_but_last_digits(made, kept), name


@pytest.mark.parametrize("name", NAMES)
def test_part_reads_and_fits_near_the_origin(name):
    path = read_path(PARTS / name)
    xmin, ymin, xmax, ymax = path.bounds()
    assert -0.04 <= xmin and xmax <= 0.04 and -0.04 <= ymin and ymax <= 0.04
    assert 0.05 <= path.length <= 0.25


def test_parts_exercise_their_formats():
    gear = (PARTS / "gear.dxf").read_text()
    assert "SPLINE" in gear and "LWPOLYLINE" in gear and "\nARC\n" in gear
    text = (PARTS / "text.svg").read_text()
    assert " Q " in text or " C " in text
    spiral = (PARTS / "pocket_spiral.nc").read_text()
    assert " R-" in spiral and " I" in spiral and "G2" in spiral and "G3" in spiral
    corners = (PARTS / "tight_corners.nc").read_text()
    assert "G91" in corners and "N10 " in corners and "(" in corners
