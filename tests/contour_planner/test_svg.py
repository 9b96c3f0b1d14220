"""SVG reader: units (width/height + viewBox, px, none = mm), the y flip, circular arcs,
Béziers within the chord tolerance, transforms, subpaths joined by rapids, refusals."""
import math

import numpy as np
import pytest
from svgpathtools import parse_path

from contour_planner.contours import Arc, Line
from contour_planner.svg import read_svg
from contour_planner.toolpath import ToolpathError

NS = 'xmlns="http://www.w3.org/2000/svg"'


def write(tmp_path, body, attributes="", name="drawing.svg"):
    file = tmp_path / name
    file.write_text(f'<svg {NS} {attributes}>{body}</svg>')
    return file


def read(file, tolerance=1e-6):
    return read_svg(file, chord_tolerance=tolerance, feed=0.01)


@pytest.mark.parametrize("attributes, metres_per_unit", [
    ("", 1e-3),                                                   # none: 1 unit = 1 mm
    ('width="100mm" height="50mm" viewBox="0 0 200 100"', 0.5e-3),
    ('width="4in" height="2in" viewBox="0 0 4 2"', 0.0254),
    ('width="10cm" height="10cm" viewBox="-5 -5 10 10"', 0.01),
    ('width="96" height="96"', 0.0254 / 96),                      # no viewBox: px
    ('width="96px" height="48px" viewBox="0 0 96 48"', 0.0254 / 96),
])
def test_units(tmp_path, attributes, metres_per_unit):
    path = read(write(tmp_path, '<path d="M 0 0 L 3 4"/>', attributes))
    assert path.length == pytest.approx(5 * metres_per_unit)


def test_y_is_flipped(tmp_path):
    path = read(write(tmp_path, '<path d="M 1 2 L 5 7"/>'))
    assert path.moves[0].primitive == Line((0.001, -0.002), (0.005, -0.007))


def test_uneven_viewbox_scale_refused(tmp_path):
    with pytest.raises(ToolpathError, match="differently"):
        read(write(tmp_path, '<path d="M 0 0 L 1 1"/>',
                   'width="100mm" height="100mm" viewBox="0 0 100 50"'))


def test_bad_length_refused(tmp_path):
    with pytest.raises(ToolpathError, match="width='50%'"):
        read(write(tmp_path, '<path d="M 0 0 L 1 1"/>', 'width="50%" height="10mm"'))


def test_circular_arc_direction_after_the_flip(tmp_path):
    # SVG sweep-flag 1 runs with increasing angle in y-down coordinates: clockwise on the
    # stage after the flip. Half circle from (10, 0) to (-10, 0) about the origin.
    cw = read(write(tmp_path, '<path d="M 10 0 A 10 10 0 0 1 -10 0"/>')).moves[0].primitive
    ccw = read(write(tmp_path, '<path d="M 10 0 A 10 10 0 0 0 -10 0"/>')).moves[0].primitive
    for arc in (cw, ccw):
        assert isinstance(arc, Arc)
        assert arc.centre == pytest.approx((0.0, 0.0), abs=1e-15)
        assert arc.radius == pytest.approx(0.01)
        assert arc.sweep == pytest.approx(math.pi)
    assert cw.direction == -1.0 and ccw.direction == 1.0
    # y-down sweep 1 from (10, 0) passes y_svg = +10: y_stage = -10
    assert cw.point(np.array([cw.length / 2]))[0] == pytest.approx((0.0, -0.01), abs=1e-12)


def test_circle_element_is_arcs_of_one_turn(tmp_path):
    path = read(write(tmp_path, '<circle cx="5" cy="5" r="3"/>'))
    assert all(isinstance(m.primitive, Arc) for m in path.moves)
    assert path.length == pytest.approx(2 * math.pi * 0.003)
    assert sum(m.primitive.sweep for m in path.moves) == pytest.approx(2 * math.pi)


def test_transforms_of_groups_and_paths_apply(tmp_path):
    body = ('<g transform="translate(10 0)"><path transform="scale(2)" d="M 0 0 L 1 0"/></g>')
    path = read(write(tmp_path, body))
    assert path.moves[0].primitive.start == pytest.approx((0.01, 0.0))
    assert path.moves[0].primitive.end == pytest.approx((0.012, 0.0))


def test_subpaths_and_paths_joined_by_rapids_in_document_order(tmp_path):
    body = ('<path d="M 0 0 L 1 0 M 5 0 L 6 0"/>'
            '<g><path d="M 10 0 L 11 0"/></g><path d="M 20 0 L 21 0"/>')
    path = read(write(tmp_path, body))
    xs = [m.primitive.start[0] for m in path.moves]
    assert [m.rapid for m in path.moves] == [False, True, False, True, False, True, False]
    assert xs == pytest.approx([0, 0.001, 0.005, 0.006, 0.01, 0.011, 0.02])


@pytest.mark.parametrize("d", [
    "M 0 0 C 10 20 30 -20 40 0",                    # cubic, with an inflection
    "M 0 0 Q 20 30 40 0",                           # quadratic
    "M 0 0 A 20 8 30 0 1 30 10",                    # elliptical arc
])
@pytest.mark.parametrize("tolerance", [1e-6, 1e-5])
def test_curves_within_chord_tolerance(tmp_path, d, tolerance):
    path = read(write(tmp_path, f'<path d="{d}"/>'), tolerance)
    curve = parse_path(d)
    true = np.array([(z.real, -z.imag) for z in
                     (curve.point(t) for t in np.linspace(0, 1, 4001))]) * 1e-3
    assert path.distance(true).max() <= tolerance
    assert any(isinstance(m.primitive, Arc) for m in path.moves)
    assert len(path.moves) < 60


def test_text_refused(tmp_path):
    with pytest.raises(ToolpathError, match="convert text to paths"):
        read(write(tmp_path, '<path d="M 0 0 L 1 0"/><g><text x="0" y="0">hi</text></g>'))


@pytest.mark.parametrize("element", ['<use href="#a"/>', '<image href="a.png"/>',
                                     '<svg><path d="M 0 0 L 1 1"/></svg>'])
def test_elements_that_would_be_missed_are_refused(tmp_path, element):
    with pytest.raises(ToolpathError, match="is not supported"):
        read(write(tmp_path, '<path id="a" d="M 0 0 L 1 0"/>' + element))


def test_not_drawn_elements_are_skipped(tmp_path):
    body = ('<title>t</title><defs><path id="p" d="M 0 0 L 9 9"/></defs>'
            '<path d="M 0 0 L 1 0"/>')
    path = read(write(tmp_path, body))
    assert len(path.moves) == 1


def test_no_svg_namespace_refused(tmp_path):
    file = tmp_path / "plain.svg"
    file.write_text('<svg><path d="M 0 0 L 1 0"/></svg>')
    with pytest.raises(ToolpathError, match="not an SVG"):
        read(file)


def test_empty_drawing_refused(tmp_path):
    with pytest.raises(ToolpathError, match="no lines or curves"):
        read(write(tmp_path, '<title>nothing</title>'))
