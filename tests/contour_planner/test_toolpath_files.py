"""Toolpath files: read_path picks the reader by suffix and refuses what it cannot read;
load_toolpath reads and plans."""
import numpy as np
import pytest

from contour_planner.toolpath import FeedLimits, ToolpathError
from contour_planner.toolpath_files import load_toolpath, read_path


def test_read_path_refuses_unknown_suffix_and_missing_file(tmp_path):
    with pytest.raises(ToolpathError, match="no such toolpath file"):
        read_path(tmp_path / "missing.nc")
    other = tmp_path / "part.stl"
    other.write_text("solid")
    with pytest.raises(ToolpathError, match="unknown toolpath format"):
        read_path(other)


def test_load_toolpath_plans_the_file_it_reads(tmp_path):
    file = tmp_path / "square.nc"
    file.write_text("G0 X0 Y0\nG1 X10 F600\nY10\nX0\nY0\nM2\n")
    toolpath = load_toolpath(file, FeedLimits(), sample_time=0.001)
    assert toolpath.name == "square"
    assert toolpath.path.moves == read_path(file).moves
    assert np.array_equal(toolpath.table[0, :2], [0.0, 0.0])
    assert np.array_equal(toolpath.table[-1, 2:], np.zeros(4))          # at rest at the end
    assert toolpath.duration > 0.04 / 0.01                             # 40 mm at <= 10 mm/s
