"""A graph run from a stage left off the contour's start: the planner's approach move first.

``graph.resolved_parameters`` places the simulated stage on the contour's start and stops
it after the contour's ticks; here it is wrapped to place the stage elsewhere and to add
the approach's ticks (what the graph itself would do for a stage started anywhere).
"""
import numpy as np
import pytest

from contour_planner.approach import plan_approach
from contour_planner.contours import APPROACH_CONTOUR
from contour_planner.parameters import planner_approach_limits, planner_travel
from stage_contract import topics
from xy_stage_analysis.bag import BagReader, read_messages
from xy_stage_analysis.batch import COLUMN, trace_metrics
from xy_stage_analysis.presets import load_preset
from xy_stage_analysis.runs import load_run, trace_from_bag
from xy_stage_bringup.graph import RunOptions, run_graph

OFFSET = (0.004, -0.003)        # where the stage is left, from the contour's start [m]


def approach_ticks(preset, contour_name: str, start) -> int:
    """The ticks the planner streams before the contour from ``start`` (its plan, less
    the last row: that is the contour's first)."""
    planner = preset.nodes["/planner"]
    rows = plan_approach(start, (0.0, 0.0), preset.contour(contour_name).start,
                         planner_approach_limits(planner), preset.sample_time,
                         planner_travel(planner))
    return max(len(rows) - 1, 0)


@pytest.fixture(scope="module")
def approach_run(short_preset, tmp_path_factory):
    preset = load_preset(short_preset)
    contour = preset.contour("circle")
    start = contour.start + np.array(OFFSET)
    ticks = approach_ticks(preset, "circle", start)
    out = tmp_path_factory.mktemp("approach") / "run"
    summary = run_graph(RunOptions(preset=preset, contour="circle", controller="afsmc",
                                   out=out, rerun=None, progress=False,
                                   start=tuple(map(float, start))))
    return summary, out, preset, start, ticks


def setpoints_of(bag):
    return {int(m.tick): m for _, _, m in read_messages(bag, {topics.SETPOINT})}


def positions_of(bag, sample_time):
    """The measured (x, y) of every tick of the bag."""
    return {topics.tick_of(topics.stamp_ns(m.header.stamp),
                           topics.seconds_to_ns(sample_time)): np.array(m.position)
            for _, _, m in read_messages(bag, {topics.JOINT_STATES})}


def test_the_run_finishes_from_off_the_start(approach_run):
    summary, _, _, _, ticks = approach_run
    assert ticks > 100                                      # a real move: 5 mm
    assert summary["outcome"] == "finished", summary
    assert not summary["fault"]


def test_the_bag_marks_the_approach_then_the_contour(approach_run):
    summary, out, preset, start, ticks = approach_run
    setpoints = setpoints_of(out / "bag")
    ordered = [setpoints[k] for k in sorted(setpoints)]
    assert sorted(setpoints) == list(range(len(setpoints)))          # every tick from 0
    names = [m.contour for m in ordered]
    assert names == [APPROACH_CONTOUR] * ticks + ["circle"] * (len(names) - ticks)
    first, contour_first = ordered[0], ordered[ticks]
    assert (first.x, first.y) == tuple(start)                        # from where it is
    circle = preset.contour("circle")
    assert (contour_first.x, contour_first.y) == tuple(circle.start)  # to where it starts
    assert (contour_first.vx, contour_first.vy) == (0.0, 0.0)
    assert not any(m.last for m in ordered[:ticks]) and ordered[-1].last
    # the stage followed the approach (a 5 mm move, its start 5 mm off the contour's; the
    # reference AFSMC lags ~0.2 mm at 20 mm/s) and is at the contour's start when it starts
    positions = positions_of(out / "bag", preset.sample_time)
    np.testing.assert_array_equal(positions[0], start)
    lag = [np.hypot(positions[k][0] - setpoints[k].x, positions[k][1] - setpoints[k].y)
           for k in range(ticks + 1)]
    assert max(lag) < 0.5e-3
    assert np.hypot(*(positions[ticks] - circle.start)) < 0.5e-3


def test_the_metrics_cover_the_contour_only(approach_run):
    summary, out, preset, _, ticks = approach_run
    contour_ticks = int(round(preset.nodes["/planner"]["duration"] / preset.sample_time))
    assert summary["ticks"] == contour_ticks
    with BagReader(out / "bag") as reader:
        recorded = trace_from_bag(reader, preset.sample_time)
    assert recorded.contour == "circle"
    assert recorded.ticks[0] == ticks and recorded.trace[0, COLUMN["t"]] == 0.0
    expected = trace_metrics(recorded.trace, preset.sample_time, preset.contour("circle"))
    for key, value in expected.items():
        assert summary[key] == value, key
    report = load_run(out)                     # what `xystage report` reads
    assert report.contour == "circle" and report.metrics["ticks"] == contour_ticks
    assert report.metrics["ATE_um"] == summary["ATE_um"]


def test_with_the_approach_ticks_the_metrics_would_differ(approach_run):
    """The filter matters: the approach's ticks (5 mm of travel at up to 20 mm/s, tracked
    with lag) would change the numbers if they were counted."""
    summary, out, preset, _, ticks = approach_run
    positions = positions_of(out / "bag", preset.sample_time)
    setpoints = setpoints_of(out / "bag")
    error = [np.linalg.norm(positions[k] - (setpoints[k].x, setpoints[k].y))
             for k in sorted(setpoints) if k in positions]
    all_ticks_ate = float(np.mean(error)) * 1e6
    assert all_ticks_ate != pytest.approx(summary["ATE_um"], rel=1e-3)
