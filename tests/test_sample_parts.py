"""The sample parts of config/toolpaths/: tools/make_sample_parts.py regenerates the same
bytes, and every part reads, fits the stage near the origin and is 50-250 mm long."""
import subprocess
import sys
from pathlib import Path

import pytest

from contour_planner.toolpath_files import read_path

ROOT = Path(__file__).resolve().parents[1]
PARTS = ROOT / "config" / "toolpaths"
NAMES = ("gear.dxf", "text.svg", "pocket_spiral.nc", "tight_corners.nc")


def test_script_regenerates_identical_files(tmp_path):
    subprocess.run([sys.executable, str(ROOT / "tools" / "make_sample_parts.py"), str(tmp_path)],
                   check=True, capture_output=True, timeout=120)
    for name in NAMES:
        assert (tmp_path / name).read_bytes() == (PARTS / name).read_bytes(), name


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
