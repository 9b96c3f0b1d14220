"""Toolpaths on the batch engine (made in code here; the sample parts under
config/toolpaths/ run in tests/xy_stage_bringup/test_toolpath_run.py): a Table 1 contour as a
toolpath of its own time law gives the contour's results; the contour error of a toolpath
is the distance to its programmed path; a toolpath outside the travel is refused."""
import numpy as np
import pytest

from afsmc_controller.controller import CONTROLLER_NAMES
from contour_planner.contours import CONTOUR_NAMES, Line
from contour_planner.toolpath import Move, ProgrammedPath
from xy_stage_analysis.batch import columns, run_batch, run_case
from xy_stage_analysis.presets import PresetError, load_preset
from xy_stage_analysis.runs import run_of_case

from support.toolpaths import contour_as_toolpath, slot_path, toolpath_of


@pytest.mark.parametrize("contour", CONTOUR_NAMES)
def test_a_contour_as_a_toolpath_of_its_own_time_law_gives_its_results(short_preset, contour):
    preset = load_preset(short_preset)
    original = preset.contour(contour)
    toolpath = contour_as_toolpath(original, preset.sample_time)
    # the name of a contour stays the contour's: the toolpath goes under another name
    renamed = type(toolpath)(f"{contour}_path", toolpath.path, toolpath.sample_time,
                             toolpath.table, toolpath.arc_length)
    carrying = preset.carrying(renamed)
    for controller in ("afsmc", "sat"):
        expected = run_case(preset, contour, controller)
        got = run_case(carrying, f"{contour}_path", controller)
        np.testing.assert_array_equal(got.trace, expected.trace)   # the same run, bit for bit
        contour_keys = ("contour_error_um", "max_contour_error_um")
        assert {k: v for k, v in got.metrics.items() if k not in contour_keys} == \
            {k: v for k, v in expected.metrics.items() if k not in contour_keys}
        # the programmed path's distance (PathDistanceIndex) is the contour's to rounding
        for key in contour_keys:
            assert got.metrics[key] == pytest.approx(expected.metrics[key], rel=1e-12)


def test_the_contour_error_of_a_toolpath_is_the_distance_to_its_programmed_path(short_preset):
    preset = load_preset(short_preset)
    toolpath = toolpath_of(slot_path(size=0.001, feed=0.004), 0.6, preset.sample_time)
    results, _ = run_batch(preset.carrying(toolpath), ("slot",), CONTROLLER_NAMES)
    assert [r.contour for r in results] == ["slot"] * len(CONTROLLER_NAMES)
    for case in results:
        actual = columns(case.trace, "x", "y")[1:]
        distance = toolpath.path.distance(actual)
        assert case.metrics["contour_error_um"] == pytest.approx(distance.mean() * 1e6, rel=1e-12)
        assert case.metrics["max_contour_error_um"] == pytest.approx(distance.max() * 1e6,
                                                                    rel=1e-12)
        # the distance is to the lines and the arc (the rapid included), and at most the
        # distance to the reference point of the same tick
        to_reference = np.linalg.norm(actual - columns(case.trace, "ref_x", "ref_y")[1:], axis=1)
        assert np.all(distance <= to_reference + 1e-15)
        assert run_of_case(case, preset.carrying(toolpath)).path is toolpath


def test_a_toolpath_outside_the_travel_is_refused_before_a_case_runs(short_preset):
    preset = load_preset(short_preset)
    high = preset.nodes["/stage"]["y.travel_max"]
    far = ProgrammedPath("far", (Move(Line((0.0, 0.0), (0.0, high + 0.001)), 0.01),))
    with pytest.raises(PresetError, match=r"toolpath far spans y = .* outside the travel of axis y"):
        run_batch(preset.carrying(toolpath_of(far, 0.5)), ("far",), ("afsmc",))


def test_a_toolpath_name_is_not_a_contour_name(short_preset, tmp_path):
    preset = load_preset(short_preset)
    file = tmp_path / "star.nc"
    file.write_text("G1 X1 F100\n")
    with pytest.raises(PresetError, match="its name 'star' is taken"):
        preset.with_toolpaths(file)

