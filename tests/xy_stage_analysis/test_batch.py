"""Batch engine: the compiled loop equals plain Python, the presets behave as documented."""
import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from afsmc_controller.controller import CONTROLLER_NAMES
from contour_planner.contours import CONTOUR_NAMES
from xy_stage_analysis.batch import (COLUMN, COLUMNS, ClosedLoop, Column, column, columns,
                                     run_batch, run_case, run_contour)
from xy_stage_analysis.presets import load_preset

@pytest.mark.parametrize("which", ["short_preset", "smooth_sensing_preset"])
def test_compiled_engine_equals_plain_python(which, request, tmp_path):
    # with sensing: seeded noise, a delay and the observer, but no encoder step: rounding
    # to a step is discontinuous, so the last-bit differences between compiled and plain
    # Python maths (exp, log) would flip a reading somewhere and the runs part ways; the
    # compiled sensor itself equals its plain-Python original (tests/xy_stage_sim)
    preset_path = request.getfixturevalue(which)
    script = textwrap.dedent(f"""
        import json, sys
        from afsmc_controller.controller import CONTROLLER_NAMES
        from xy_stage_analysis.batch import run_case
        from xy_stage_analysis.presets import load_preset
        preset = load_preset({str(preset_path)!r})
        out = {{c: run_case(preset, "four_leaf", c).trace.tolist() for c in CONTROLLER_NAMES}}
        json.dump(out, open(sys.argv[1], "w"))
    """)
    out = tmp_path / "plain.json"
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    subprocess.run([sys.executable, "-c", script, str(out)], check=True, env=env, timeout=600)
    plain = json.loads(out.read_text())
    preset = load_preset(preset_path)
    assert set(plain) == set(CONTROLLER_NAMES)
    for controller, trace in plain.items():
        compiled = run_case(preset, "four_leaf", controller).trace
        np.testing.assert_allclose(compiled, np.array(trace), rtol=1e-12, atol=1e-15)


def test_sensing_preset_reads_noisy_delayed_positions_and_estimates(sensing_preset):
    result = run_case(load_preset(sensing_preset), "circle", "afsmc")
    x, meas, est = result.column("x"), result.column("meas_x"), result.column("est_x")
    steps = meas / 1e-7
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-6)    # whole encoder steps
    lag = np.abs(meas[1:] - x[:-1]).max()          # one sample late, within a step or so
    assert lag < 1.5e-7 < np.abs(meas[1:] - x[1:]).max()
    assert np.abs(est - x)[50:].max() < np.abs(meas - x)[50:].max()  # the observer does better
    assert np.all(result.column("est_dx")[3:] != 0.0)   # (the first readings say nothing)


def test_difference_estimator_records_the_reading(short_preset):
    result = run_case(load_preset(short_preset), "star", "pid_ff")
    np.testing.assert_array_equal(result.column("est_x"), result.column("meas_x"))
    np.testing.assert_array_equal(result.column("est_vx"), result.column("vx"))   # exact
    assert np.all(result.column("est_dx") == 0.0)


def test_runs_are_deterministic(short_preset):
    preset = load_preset(short_preset)
    a = run_case(preset, "star", "afsmc").trace
    b = run_case(preset, "star", "afsmc").trace
    np.testing.assert_array_equal(a, b)


def test_trace_starts_on_the_trajectory_at_rest(short_preset):
    preset = load_preset(short_preset)
    result = run_case(preset, "circle", "sgn")
    first = result.trace[0]
    radius = preset.nodes["/planner"]["circle_radius"]
    assert first[COLUMN["x"]] == first[COLUMN["ref_x"]] == pytest.approx(radius)
    assert first[COLUMN["vx"]] == 0.0 and first[COLUMN["vy"]] == 0.0
    assert result.trace.shape[0] == 301 and result.metrics["samples"] == 300   # 0.3 s


@pytest.fixture(scope="module")
def reference_results():
    results, _ = run_batch(load_preset("reference"))
    return {(r.contour, r.controller): r for r in results}


def test_reference_tracks_every_contour(reference_results):
    assert len(reference_results) == len(CONTOUR_NAMES) * len(CONTROLLER_NAMES)   # 4 x 5
    for result in reference_results.values():
        m = result.metrics
        assert all(np.isfinite(v) for v in m.values())
        assert m["max_error_um"] < 1000.0                 # the stage follows: below 1 mm
        assert m["contour_error_um"] <= m["ATE_um"] + 1e-9
        assert m["peak_current_A"] < 10.0                # the current limit never binds


def test_afsmc_chatters_less_than_sgn_and_sat(reference_results):
    for contour in ("star", "circle", "four_leaf", "window"):
        afsmc = reference_results[(contour, "afsmc")].metrics
        for other in ("sgn", "sat"):
            m = reference_results[(contour, other)].metrics
            assert afsmc["TV_A_per_s"] < m["TV_A_per_s"]
            assert afsmc["HF_mA"] < m["HF_mA"]


def test_paper_preset_never_breaks_away():
    # the paper's laws, taken literally (pid_ff's integral, not in the paper, breaks away)
    results, _ = run_batch(load_preset("paper"), contours=("star", "window"),
                           controllers=("sgn", "sat", "afsmc"))
    for result in results:
        for axis in "xy":
            position = result.column(axis)
            assert np.all(position == position[0]), (result.contour, result.controller)
        assert result.metrics["ATE_um"] > 1000.0


def test_every_contour_is_checked_before_the_first_case(make_preset):
    from xy_stage_analysis.presets import PresetError
    path = make_preset()
    path.write_text(path.read_text().replace("    window_side: ", "    window_side: 0.4 #"))
    preset = load_preset(path)
    done = []
    with pytest.raises(PresetError, match="contour window spans x = -200.000 .. 200.000 mm"):
        run_batch(preset, ("star", "window"), ("sgn",), progress=lambda *a: done.append(a))
    assert done == []                               # star did not run first


def test_the_engine_runs_on_core_objects_without_a_preset(short_preset):
    """A ClosedLoop of plants and controllers and a Contour are all the engine takes;
    the preset only builds them."""
    preset = load_preset(short_preset)
    loop = ClosedLoop(preset.plant("x"), preset.plant("y"), preset.controller("x", "sat"),
                      preset.controller("y", "sat"), preset.sample_time, preset.substeps)
    assert loop == preset.closed_loop("sat") and loop.law == "sat"
    trace, metrics = run_contour(loop, preset.contour("circle"))
    case = run_case(preset, "circle", "sat")
    np.testing.assert_array_equal(trace, case.trace)
    assert metrics == case.metrics


def test_the_trace_has_one_column_table():
    assert [c.name for c in Column] == list(COLUMNS) and [int(c) for c in Column] == list(
        range(len(COLUMNS)))
    assert all(COLUMN[name] == Column[name] for name in COLUMNS)
    trace = np.arange(3.0 * len(COLUMNS)).reshape(3, len(COLUMNS))
    assert np.shares_memory(columns(trace, "ref_x", "ref_y"), trace)     # neighbours: a view
    np.testing.assert_array_equal(columns(trace, "u_y", "t"),
                                  trace[:, [COLUMN["u_y"], COLUMN["t"]]])
    np.testing.assert_array_equal(column(trace, "s_x"), trace[:, Column.s_x])
