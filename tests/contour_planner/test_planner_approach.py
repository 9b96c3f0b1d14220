"""The planner node's approach: from the measured position of its first state, in its own
ROS context (a test publisher stands in for the stage)."""
import numpy as np
import pytest
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from contour_planner.approach import ApproachError, plan_approach
from contour_planner.contours import APPROACH_CONTOUR
from contour_planner.parameters import (PLANNER_PARAMETERS, planner_approach_limits,
                                        planner_contour, planner_travel)
from contour_planner.planner_node import RESTART_SERVICE, PlannerNode
from stage_contract import topics
from stage_contract.ros import SETPOINT_QOS, STATE_QOS
from stage_contract.schema import defaults
from stage_interfaces.msg import ContourSetpoint

from support.planner_stream import TS_NS, stream
from support.ros_harness import Harness

SHORT = {"duration": 0.3, "ramp_time": 0.1, "star_side": 0.00075, "circle_radius": 0.00075}


@pytest.fixture
def harness():
    h = Harness()
    yield h
    h.close()


def plan(overrides: dict, position):
    values = {**defaults(PLANNER_PARAMETERS), **overrides}
    values = {k: tuple(v) if isinstance(v, list) else v for k, v in values.items()}
    contour = planner_contour(values)
    rows = plan_approach(position, (0.0, 0.0), contour.start, planner_approach_limits(values),
                         values["sample_time"], planner_travel(values))
    return contour, rows


def test_at_the_contour_start_no_approach_and_the_setpoints_of_today(harness):
    contour, _ = plan(SHORT, (0.0, 0.0))
    _, got = stream(harness, SHORT, (0.0, 0.0))
    assert sorted(got) == list(range(301))
    assert {m.contour for m in got.values()} == {"star"}
    table = contour.sample(np.arange(301) * 1e-3)
    recorded = np.array([[got[k].x, got[k].y, got[k].vx, got[k].vy, got[k].ax, got[k].ay]
                         for k in range(301)])
    np.testing.assert_array_equal(recorded, table)           # bit for bit the contour
    assert got[300].last and not any(got[k].last for k in range(300))


def test_the_contour_table_is_made_when_the_planner_starts_not_on_the_first_state(harness):
    """Its ~5 ms (a 10 s contour) on the first state's callback stalled the first real-time
    deadline: the streamed segment shares the table made at start, rows and all."""
    planner, got = stream(harness, SHORT, (0.0, 0.0))
    made_at_start = planner.contour_segment
    assert planner.segments[-1].rows is made_at_start.rows and len(made_at_start.rows) == 301
    assert planner.segments[-1].start_tick == 0 and made_at_start.start_tick == 0
    assert sorted(got) == list(range(301))


def test_within_the_tolerance_no_approach(harness):
    _, got = stream(harness, SHORT, (3e-6, -3e-6))            # 3 um < 10 um
    assert {m.contour for m in got.values()} == {"star"} and sorted(got)[0] == 0


def test_off_the_start_the_approach_comes_first(harness):
    position = (0.01, 0.02)
    contour, rows = plan(SHORT, position)
    _, got = stream(harness, SHORT, position)
    n = len(rows) - 1
    assert sorted(got) == list(range(n + 301))
    assert [got[k].contour for k in range(n)] == [APPROACH_CONTOUR] * n
    assert {got[k].contour for k in range(n, n + 301)} == {"star"}
    streamed = np.array([[got[k].x, got[k].y, got[k].vx, got[k].vy, got[k].ax, got[k].ay]
                         for k in range(n + 1)])
    np.testing.assert_array_equal(streamed, rows)   # the plan, its last row the contour's first
    assert (got[0].x, got[0].y) == position
    assert got[n + 300].last and not any(got[k].last for k in range(n + 300))


def test_approach_off_starts_the_contour_at_once(harness):
    _, got = stream(harness, {**SHORT, "approach": False}, (0.01, 0.02))
    assert {m.contour for m in got.values()} == {"star"} and sorted(got)[0] == 0


def test_joints_are_found_by_name(harness):
    position = (0.01, 0.02)
    _, rows = plan(SHORT, position)
    _, got = stream(harness, SHORT, position[::-1], names=("y", "x"))
    assert (got[0].x, got[0].y) == position and len(
        [m for m in got.values() if m.contour == APPROACH_CONTOUR]) == len(rows) - 1


def test_a_stage_outside_the_travel_gets_no_setpoint(harness):
    planner, got = stream(harness, SHORT, (0.14, 0.0))
    assert got == {}
    assert "stage's position x = 140.000 mm is outside the travel" in planner.refused


def test_a_contour_start_outside_the_travel_is_refused_when_the_planner_starts(harness):
    with pytest.raises(ApproachError, match=r"star's start x = 200.000 mm is outside the "
                                            r"travel of axis x \(-130 .. 130 mm\)"):
        harness.add(PlannerNode, {**SHORT, "offset_x": 0.2})
    with pytest.raises(ApproachError, match="circle's start y = -10.000 mm is outside"):
        harness.add(PlannerNode, {**SHORT, "contour": "circle",
                                  "y.travel_min": 0.0, "y.travel_max": 0.1,
                                  "offset_y": -0.01})


def test_restart_approaches_from_where_the_stage_is_and_streams_the_contour_again(harness):
    """``/planner/restart`` (the recovery after a fault): the next state schedules an
    approach from its measured position to the contour's start, then the contour, from the
    tick after it on, over the setpoints streamed before for those ticks."""
    overrides = {**SHORT, "window": 50}
    planner = harness.add(PlannerNode, overrides)
    stage = harness.node("fake_stage")
    pub = stage.create_publisher(JointState, topics.JOINT_STATES, STATE_QOS)
    restart = stage.create_client(Trigger, RESTART_SERVICE)
    got: dict[int, ContourSetpoint] = {}
    stage.create_subscription(ContourSetpoint, topics.SETPOINT,
                              lambda m: got.__setitem__(int(m.tick), m), SETPOINT_QOS)
    assert harness.spin_until(lambda: pub.get_subscription_count() > 0
                              and planner.pub.get_subscription_count() > 0)

    def state(tick, position):
        msg = JointState(name=["x", "y"], position=list(position), velocity=[0.0, 0.0])
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(tick * TS_NS, 1_000_000_000)
        pub.publish(msg)

    answer = harness.call(restart, Trigger.Request())
    assert not answer.success and "nothing to restart" in answer.message
    state(0, (0.0, 0.0))
    assert harness.spin_until(lambda: 50 in got)
    state(40, (0.0, 0.0))
    assert harness.spin_until(lambda: 90 in got)
    assert got[60].contour == "star"                       # streamed before the restart
    answer = harness.call(restart, Trigger.Request())
    assert answer.success and "restart of the star" in answer.message
    where = (0.002, -0.001)                                # the stage after a fault
    state(41, where)
    assert harness.spin_until(lambda: got[42].contour == APPROACH_CONTOUR)
    contour, rows = plan(overrides, where)
    tick = 41
    while not any(m.last for m in got.values()):
        tick += 50
        state(tick, contour.start)
        assert harness.spin_until(lambda: (tick + 50) in got or any(m.last for m in got.values()))
    assert got[41].contour == "star"                       # up to the restart's state: as was
    approach = np.array([[got[42 + i].x, got[42 + i].y] for i in range(len(rows) - 1)])
    np.testing.assert_array_equal(approach, rows[:-1, 0:2])
    start = 42 + len(rows) - 1
    assert {got[k].contour for k in range(42, start)} == {APPROACH_CONTOUR}
    table = contour.sample(np.arange(301) * 1e-3)
    streamed = np.array([[got[start + k].x, got[start + k].y] for k in range(301)])
    np.testing.assert_array_equal(streamed, table[:, 0:2])
    assert got[start + 300].last and max(got) == start + 300
