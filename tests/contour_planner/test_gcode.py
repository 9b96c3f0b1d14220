"""G-code reader and writer: the RS274 subset, its refusals with file:LINE and the word,
units, arc forms against analytic geometry, round trips."""
import math

import numpy as np
import pytest

from contour_planner.contours import Arc, Line
from contour_planner.gcode import ARC_RADIUS_TOLERANCE, parse_gcode, read_gcode, write_gcode
from contour_planner.toolpath import ToolpathError, primitive_end, primitive_start
from contour_planner.toolpath_files import read_path


def only(text):
    """The single move of a program that starts at (0, 0) and then runs ``text``."""
    path = parse_gcode("G21 G90\nG0 X0 Y0\nF600\n" + text, source="t.nc")
    assert len(path.moves) == 1
    return path.moves[0]


def assert_same_arc(a: Arc, b: Arc):
    assert np.allclose(a.centre, b.centre, atol=1e-12)
    assert a.radius == pytest.approx(b.radius, abs=1e-12)
    assert a.direction == b.direction
    assert a.sweep == pytest.approx(b.sweep, abs=1e-12)
    assert np.allclose(primitive_start(a), primitive_start(b), atol=1e-12)


def test_first_point_is_the_start_and_no_move():
    path = parse_gcode("G0 X5 Y-2\nG1 X10 F600", source="t.nc")
    assert np.allclose(path.start, (0.005, -0.002))
    assert len(path.moves) == 1
    assert path.moves[0].primitive == Line((0.005, -0.002), (0.01, -0.002))


def test_feed_is_mm_per_minute_to_metres_per_second():
    move = only("G1 X10")
    assert move.feed == pytest.approx(600 / 60 / 1000)
    assert move.source == "t.nc:4"


def test_inch_units_convert_coordinates_and_feed():
    path = parse_gcode("G20 G0 X0 Y0\nG1 X1 Y2 F60", source="t.nc")
    assert path.moves[0].primitive.end == pytest.approx((0.0254, 0.0508))
    assert path.moves[0].feed == pytest.approx(0.0254)       # 60 in/min = 1 in/s


def test_modal_motion_continues_and_rapids_are_marked():
    path = parse_gcode("G0 X0 Y0\nG1 X10 F600\nY10\nG0 X0\nY0", source="t.nc")
    assert [m.rapid for m in path.moves] == [False, False, True, True]
    assert path.moves[1].primitive == Line((0.01, 0.0), (0.01, 0.01))


def test_incremental_moves_add_to_the_position():
    path = parse_gcode("G0 X1 Y1\nG91 G1 X2 F600\nY3\nG90 X0 Y0", source="t.nc")
    ends = [primitive_end(m.primitive) for m in path.moves]
    assert np.allclose(ends, [(0.003, 0.001), (0.003, 0.004), (0.0, 0.0)])


def test_comments_line_numbers_tape_markers_and_program_end():
    text = ("%\nN10 (set up) G21 G90 ; metric\nN20 G0 X0 Y0\n(a comment line)\n"
            "N30 G1 X10 F600 (cut)\nN40 M30\nG1 Z5 (after the end: not read)\n%\n")
    path = parse_gcode(text, source="t.nc")
    assert len(path.moves) == 1
    assert path.moves[0].source == "t.nc:5"


def test_ccw_quarter_arc_ij_and_r_forms_are_the_same_analytic_arc():
    ij = only("G3 X-10 Y10 I-10 J0").primitive          # centre (-10, 0): angle 0 -> pi/2
    r = only("G3 X-10 Y10 R10").primitive
    expected = Arc((-0.01, 0.0), 0.01, 0.0, math.pi / 2)
    assert_same_arc(ij, expected)
    assert_same_arc(r, expected)


def test_cw_arc_runs_with_decreasing_angle():
    arc = only("G2 X10 Y-10 I0 J-10").primitive         # centre (0, -10): pi/2 -> 0
    assert arc.direction == -1.0
    assert_same_arc(arc, Arc((0.0, -0.01), 0.01, math.pi / 2, 0.0))


def test_negative_r_is_the_arc_of_more_than_180_degrees():
    short = only("G2 X10 Y0 R10").primitive
    long = only("G2 X10 Y0 R-10").primitive
    assert short.sweep == pytest.approx(math.pi / 3)     # chord = R: 60 deg
    assert long.sweep == pytest.approx(2 * math.pi - math.pi / 3)
    assert np.allclose(primitive_end(long), (0.01, 0.0), atol=1e-15)


def test_full_circle_by_ij_without_end_point():
    for text in ("G2 I5 J0", "G2 X0 Y0 I5 J0"):
        arc = only(text).primitive
        assert arc.sweep == pytest.approx(2 * math.pi)
        assert arc.direction == -1.0
        assert arc.length == pytest.approx(2 * math.pi * 0.005)


def test_absolute_arc_centre_mode():
    incremental = only("G3 X-10 Y10 I-10 J0").primitive
    absolute = only("G90.1 G3 X-10 Y10 I-10 J0").primitive
    assert_same_arc(incremental, absolute)
    moved = parse_gcode("G0 X5 Y0\nG90.1 G3 X-5 Y0 I0 J0 F60", source="t.nc").moves[0].primitive
    assert_same_arc(moved, Arc((0.0, 0.0), 0.005, 0.0, math.pi))


def test_small_radius_mismatch_is_made_exact():
    # end radius 1 um longer than the start radius: accepted, both ends exact
    arc = only("G3 X-10 Y10.001 I-10 J0").primitive
    assert np.allclose(primitive_start(arc), (0.0, 0.0), atol=1e-15)
    assert np.allclose(primitive_end(arc), (-0.01, 0.010001), atol=1e-15)


@pytest.mark.parametrize("block, word", [
    ("G1 X10 Z-1", "Z-1"), ("S1000 G1 X10", "S1000"), ("T1", "T1"), ("M3", "M3"),
    ("G41 G1 X10", "G41"), ("G18", "G18"), ("G19", "G19"), ("G1 X1.2.3", "X1.2.3"),
    ("G1 X", "X"), ("G1 X10 X11", "X11"), ("G0 G1 X10", "G1"), ("G1 X10 I1", "I1"),
    ("G3 X10 Y0 R4", "R"), ("G3 X-10 Y10 I-10 J0.01", "I J"), ("G3 X10 Y0 R5 I5", "R"),
    ("G64 P0.01", "G64"), ("G1 X10 N5", "N5"), ("#1=5", "#1=5"), ("G1 X10 (open", "("),
    ("G1 X10 F0", "F0"), ("G2 X10", "G2"), ("G93 G1 X10", "G93"),
])
def test_refusals_name_file_line_and_word(block, word):
    with pytest.raises(ToolpathError) as error:
        parse_gcode("G21\nG0 X0 Y0\nF600\n" + block, source="part.nc")
    message = str(error.value)
    assert message.startswith("part.nc:4: ")
    assert word in message


@pytest.mark.parametrize("text, word", [
    ("G0 X0 Y0\nG1 X10", "G1"),                       # feed move before any F
    ("G2 X10 Y0 R5 F60", "arc cannot be the first"),
    ("G91 G0 X1 Y1", "incremental"),
    ("G0 X5", "both X and Y"),
    ("X5 Y5", "no motion mode"),
])
def test_refusals_before_a_feed_or_a_start(text, word):
    with pytest.raises(ToolpathError, match=word) as error:
        parse_gcode(text, source="p.nc")
    assert str(error.value).startswith("p.nc:")


def test_default_feed_allows_feed_moves_before_f():
    path = parse_gcode("G0 X0 Y0\nG1 X10", source="t.nc", default_feed=0.015)
    assert path.moves[0].feed == 0.015


def test_arc_radius_tolerance_is_the_boundary():
    inside = 0.5 * ARC_RADIUS_TOLERANCE * 1e3        # [mm]
    outside = 2.0 * ARC_RADIUS_TOLERANCE * 1e3
    only(f"G3 X-10 Y{10 + inside:.6f} I-10 J0")      # end radius 10 mm + inside
    with pytest.raises(ToolpathError, match="radius"):
        only(f"G3 X-10 Y{10 + outside:.6f} I-10 J0")


def test_write_then_read_gives_the_same_moves():
    text = ("G0 X1 Y2\nG1 X10 Y2 F600\nG3 X-10 Y10 R12\nG2 I3 J4\nG0 X0 Y0\n"
            "G1 X-3 Y-4 F1200\nG2 X3 Y-4 R-5\nG3 X3 Y4 I-20 J4")
    original = parse_gcode(text, source="o.nc")
    again = parse_gcode(write_gcode(original), source="w.nc")
    assert len(again.moves) == len(original.moves)
    for a, b in zip(original.moves, again.moves):
        assert type(a.primitive) is type(b.primitive)
        assert a.rapid == b.rapid
        if not a.rapid:
            assert a.feed == pytest.approx(b.feed, rel=1e-12)
        if isinstance(a.primitive, Arc):
            assert_same_arc(a.primitive, b.primitive)
        else:
            assert np.allclose(a.primitive.start, b.primitive.start, atol=1e-14)
            assert np.allclose(a.primitive.end, b.primitive.end, atol=1e-14)


def test_read_gcode_file_and_read_path(tmp_path):
    file = tmp_path / "square.ngc"
    file.write_text("G0 X0 Y0\nG1 X10 F600\nY10\nX0\nY0\nM2\n")
    path = read_gcode(file)
    assert path.name == "square"
    assert path.length == pytest.approx(0.04)
    assert read_path(file).moves == path.moves
    file.write_text("G0 X0 Y0\nG1 X10 F600\nG1 Z1\n")
    with pytest.raises(ToolpathError, match=r"^square.ngc:3: word 'Z1'"):
        read_path(file)
