"""DXF reader: entities to lines and arcs (bulges, splines within the chord tolerance),
units, refusals naming type and handle, chaining and greedy nearest ordering."""
import math

import ezdxf
import numpy as np
import pytest
from scipy.spatial import cKDTree

from contour_planner.contours import Arc, Line
from contour_planner.dxf import read_dxf
from contour_planner.toolpath import ToolpathError, primitive_end, primitive_start


def write(tmp_path, draw, units=4, name="part.dxf"):
    document = ezdxf.new("R2010")
    document.header["$INSUNITS"] = units
    draw(document.modelspace())
    file = tmp_path / name
    document.saveas(file)
    return file


def test_line_arc_circle_in_mm(tmp_path):
    def draw(msp):
        msp.add_line((0, 0), (10, 0))
        msp.add_arc((10, 5), 5, -90, 90)                  # ccw from (10, 0) to (10, 10)
        msp.add_circle((30, 30), 2)
    path = read_dxf(write(tmp_path, draw), chord_tolerance=1e-6, feed=0.01)
    kinds = [(type(m.primitive).__name__, m.rapid) for m in path.moves]
    assert kinds == [("Line", False), ("Arc", False), ("Line", True), ("Arc", False)]
    arc = path.moves[1].primitive
    assert arc.centre == pytest.approx((0.01, 0.005))
    assert arc.radius == pytest.approx(0.005)
    assert arc.direction == 1.0 and arc.sweep == pytest.approx(math.pi)
    assert path.moves[3].primitive.length == pytest.approx(2 * math.pi * 0.002)
    assert all(m.feed == 0.01 for m in path.moves)
    assert path.name == "part"


@pytest.mark.parametrize("units, metres", [(0, 1e-3), (1, 0.0254), (5, 0.01), (6, 1.0)])
def test_insunits_scale(tmp_path, units, metres):
    path = read_dxf(write(tmp_path, lambda msp: msp.add_line((0, 0), (3, 4)), units=units),
                    chord_tolerance=1e-6, feed=0.01)
    assert path.length == pytest.approx(5 * metres)


def test_unknown_units_refused(tmp_path):
    with pytest.raises(ToolpathError, match=r"\$INSUNITS 3"):             # miles
        read_dxf(write(tmp_path, lambda msp: msp.add_line((0, 0), (1, 0)), units=3),
                 chord_tolerance=1e-6, feed=0.01)


def test_bulges_are_arcs_with_analytic_centre_and_sweep(tmp_path):
    # bulge 1: a counter-clockwise half circle; bulge -tan(pi/8): a clockwise quarter
    def draw(msp):
        msp.add_lwpolyline([(0, 0, 1.0), (10, 0, -math.tan(math.pi / 8)), (20, 10, 0.0)],
                           format="xyb")
    path = read_dxf(write(tmp_path, draw), chord_tolerance=1e-6, feed=0.01)
    half, quarter = path.moves[0].primitive, path.moves[1].primitive
    assert half.centre == pytest.approx((0.005, 0.0), abs=1e-15)
    assert half.radius == pytest.approx(0.005) and half.direction == 1.0
    assert half.sweep == pytest.approx(math.pi)
    # ccw half circle from (0, 0) to (10, 0) runs below the chord
    assert primitive_bounds_y_min(half) == pytest.approx(-0.005)
    assert quarter.direction == -1.0 and quarter.sweep == pytest.approx(math.pi / 2)
    assert quarter.centre == pytest.approx((0.02, 0.0), abs=1e-15)
    assert np.allclose(primitive_end(quarter), (0.02, 0.01))


def primitive_bounds_y_min(arc):
    return arc.point(np.linspace(0, arc.length, 1001))[:, 1].min()


def test_closed_polyline_returns_to_its_first_vertex(tmp_path):
    path = read_dxf(write(tmp_path, lambda msp: msp.add_lwpolyline(
        [(0, 0), (10, 0), (10, 10)], close=True)), chord_tolerance=1e-6, feed=0.01)
    assert len(path.moves) == 3
    assert np.allclose(path.end, path.start)
    assert path.length == pytest.approx(0.02 + math.sqrt(2) * 0.01)


def test_entities_are_chained_end_to_start_reversed_as_needed(tmp_path):
    # a square drawn as four lines, out of order and two of them backwards
    def draw(msp):
        msp.add_line((10, 10), (10, 0))           # backwards (the square runs 0 -> x -> ...)
        msp.add_line((0, 0), (10, 0))
        msp.add_line((0, 10), (0, 0))
        msp.add_line((10, 10), (0, 10))
    path = read_dxf(write(tmp_path, draw), chord_tolerance=1e-6, feed=0.01)
    assert not any(m.rapid for m in path.moves)
    assert np.allclose(path.start, (0, 0)) and np.allclose(path.end, (0, 0))
    assert path.length == pytest.approx(0.04)


def test_chains_ordered_greedy_nearest_from_origin_joined_by_rapids(tmp_path):
    def draw(msp):
        msp.add_line((50, 0), (60, 0))            # far
        msp.add_line((5, 0), (1, 0))              # nearest the origin at its end (1, 0)
        msp.add_line((20, 0), (30, 0))            # middle
    path = read_dxf(write(tmp_path, draw), chord_tolerance=1e-6, feed=0.01)
    assert np.allclose(path.start, (0.001, 0.0))
    starts = [primitive_start(m.primitive)[0] for m in path.moves if not m.rapid]
    assert starts == pytest.approx([0.001, 0.02, 0.05])
    assert [m.rapid for m in path.moves] == [False, True, False, True, False]


def test_gap_within_chain_tolerance_is_bridged(tmp_path):
    def draw(msp):
        msp.add_line((0, 0), (10, 0))
        msp.add_line((10.0005, 0), (10, 10))          # 0.5 um gap
    path = read_dxf(write(tmp_path, draw), chord_tolerance=1e-6, feed=0.01)
    assert [m.rapid for m in path.moves] == [False, False, False]
    assert path.moves[1].primitive.length == pytest.approx(5e-7)


@pytest.mark.parametrize("tolerance", [1e-6, 1e-5])
def test_spline_within_chord_tolerance_with_few_arcs(tmp_path, tolerance):
    fit = [(0, 0), (10, 8), (20, -5), (35, 10), (40, 0)]
    file = write(tmp_path, lambda msp: msp.add_spline_control_frame(fit, degree=3))
    path = read_dxf(file, chord_tolerance=tolerance, feed=0.01)
    spline = ezdxf.readfile(file).modelspace()[0].construction_tool()
    true_points = np.array([(v[0], v[1]) for v in
                            spline.points(np.linspace(0, spline.max_t, 5000))]) * 1e-3
    assert path.distance(true_points).max() <= tolerance
    # and the other way: the arcs stay near the spline (samples of the path)
    samples = np.concatenate([p.point(np.linspace(0, p.length, 20)) for p in path.primitives])
    dense = np.array([(v[0], v[1]) for v in
                      spline.points(np.linspace(0, spline.max_t, 200_000))]) * 1e-3
    spacing = np.linalg.norm(np.diff(dense, axis=0), axis=1).max()
    nearest, _ = cKDTree(dense).query(samples)
    assert nearest.max() <= tolerance + 0.5 * spacing
    flattened = len(list(spline.flattening(0.1 * tolerance * 1e3, segments=16)))
    assert len(path.moves) < flattened / 3
    assert any(isinstance(m.primitive, Arc) for m in path.moves)
    assert np.allclose(path.start, (0, 0), atol=1e-12)
    assert np.allclose(path.end, (0.04, 0), atol=1e-12)


def test_straight_spline_is_one_line(tmp_path):
    file = write(tmp_path, lambda msp: msp.add_spline_control_frame(
        [(0, 0), (5, 5), (10, 10), (15, 15)], degree=3))
    path = read_dxf(file, chord_tolerance=1e-6, feed=0.01)
    assert [type(m.primitive) for m in path.moves] == [Line]


@pytest.mark.parametrize("add, kind", [
    (lambda msp: msp.add_text("hello"), "TEXT"),
    (lambda msp: msp.add_point((1, 1)), "POINT"),
    (lambda msp: msp.add_polyline2d([(0, 0), (1, 1)]), "POLYLINE"),
    (lambda msp: msp.add_ellipse((0, 0), (2, 0), 0.5), "ELLIPSE"),
])
def test_other_entities_refused_with_type_and_handle(tmp_path, add, kind):
    handles = []

    def draw(msp):
        msp.add_line((0, 0), (1, 0))
        handles.append(add(msp).dxf.handle)
    with pytest.raises(ToolpathError) as error:
        read_dxf(write(tmp_path, draw), chord_tolerance=1e-6, feed=0.01)
    assert str(error.value).startswith(f"part.dxf: {kind} #{handles[0]}: ")


def test_entity_outside_the_xy_plane_refused(tmp_path):
    file = write(tmp_path, lambda msp: msp.add_circle((0, 0), 1, dxfattribs={
        "extrusion": (0, 1, 0)}))
    with pytest.raises(ToolpathError, match="x-y plane"):
        read_dxf(file, chord_tolerance=1e-6, feed=0.01)


def test_empty_drawing_refused(tmp_path):
    with pytest.raises(ToolpathError, match="no lines or curves"):
        read_dxf(write(tmp_path, lambda msp: None), chord_tolerance=1e-6, feed=0.01)
