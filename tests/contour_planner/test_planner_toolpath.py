"""The planner node streaming a toolpath (parameter ``toolpath``), in its own ROS context (a
test publisher stands in for the stage): the same setpoints as the planned toolpath, under
its name; a toolpath that cannot be read or leaves the travel is refused when the node
starts."""
import numpy as np
import pytest

from contour_planner.approach import ApproachError
from contour_planner.parameters import PLANNER_PARAMETERS, planner_toolpath
from contour_planner.planner_node import PlannerNode
from stage_contract.schema import defaults


from support.planner_stream import stream
from support.ros_harness import Harness
from support.toolpaths import SLOT_GCODE



@pytest.fixture
def harness():
    h = Harness()
    yield h
    h.close()


def test_a_missing_toolpath_file_is_refused_when_the_planner_starts(harness, tmp_path):
    with pytest.raises(ApproachError, match="no such toolpath file"):
        harness.add(PlannerNode, {"toolpath": str(tmp_path / "gone.nc")})


def test_the_planner_streams_the_planned_toolpath_under_its_name(harness, tmp_path):
    file = tmp_path / "slot.nc"
    file.write_text(SLOT_GCODE)
    overrides = {"toolpath": str(file)}
    toolpath = planner_toolpath({**defaults(PLANNER_PARAMETERS), **overrides})
    n = toolpath.table.shape[0] - 1
    _, got = stream(harness, overrides, (0.0, 0.0))
    assert sorted(got) == list(range(n + 1))
    assert {m.contour for m in got.values()} == {"slot"}
    recorded = np.array([[got[k].x, got[k].y, got[k].vx, got[k].vy, got[k].ax, got[k].ay]
                         for k in range(n + 1)])
    np.testing.assert_array_equal(recorded, toolpath.table)       # bit for bit
    assert got[n].last and not any(got[k].last for k in range(n))


def test_a_toolpath_outside_the_travel_is_refused_when_the_planner_starts(harness, tmp_path):
    file = tmp_path / "slot.nc"
    file.write_text(SLOT_GCODE)
    with pytest.raises(ApproachError, match=r"slot spans x = 0.000 .. 3.0\d\d mm, outside "
                                            r"the travel of axis x \(-130 .. 2 mm\)"):
        harness.add(PlannerNode, {"toolpath": str(file), "x.travel_max": 0.002})
