"""The axis controller node: gains as ROS parameters, NaN inputs never become commands."""
import math

import pytest
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

from afsmc_controller.controller_node import ControllerNode
from stage_contract import topics
from stage_contract.ros import COMMAND_QOS, SETPOINT_QOS, STATE_QOS
from stage_interfaces.msg import AxisCommand, ContourSetpoint

from support.ros_harness import Harness

# Wall-clock timing on a shared 2-core VM (stalls of 35-150 ms now and then): a failure
# that repeats three times is real, a single one may be the machine.
pytestmark = pytest.mark.flaky(reruns=2, reruns_delay=1)


@pytest.fixture
def harness():
    h = Harness()
    yield h
    h.close()


def controller_tester(harness, axis: str):
    """A tester node that plays planner and stage for the controller of ``axis``: the
    commands it gets, and its setpoint and state publishers (once the controller hears)."""
    tester = harness.node("tester")
    commands = []
    tester.create_subscription(AxisCommand, f"/{axis}/command", commands.append, COMMAND_QOS)
    setpoints = tester.create_publisher(ContourSetpoint, topics.SETPOINT, SETPOINT_QOS)
    states = tester.create_publisher(JointState, topics.JOINT_STATES, STATE_QOS)
    assert harness.spin_until(lambda: states.get_subscription_count() > 0)
    return commands, setpoints, states


def test_gains_can_be_set_at_run_time_within_range(harness):
    node = harness.add(ControllerNode, {"axis": "x", "controller": "sgn"}, namespace="/x")
    tester = harness.node("tester")
    client = tester.create_client(SetParameters, "/x/controller/set_parameters")
    request = SetParameters.Request(parameters=[Parameter("k1", value=25.0).to_parameter_msg()])
    assert harness.call(client, request).results[0].successful
    assert node.params.k1 == 25.0
    bad = SetParameters.Request(parameters=[Parameter("k1", value=-1.0).to_parameter_msg()])
    result = harness.call(client, bad).results[0]
    assert not result.successful and node.params.k1 == 25.0
    fixed = SetParameters.Request(parameters=[Parameter("length_unit", value=1.0).to_parameter_msg()])
    result = harness.call(client, fixed).results[0]
    assert not result.successful and "read-only" in result.reason
    assert node.params.length_unit == 1e-3


def test_nan_state_is_answered_with_zero_current(harness):
    harness.add(ControllerNode, {"axis": "y", "controller": "sgn", "theta_g_initial": 320.0,
                                 "theta_g_floor": 32.0}, namespace="/y")
    commands, setpoints, states = controller_tester(harness, "y")
    for tick in range(2):
        sp = ContourSetpoint(tick=tick, y=0.001)
        sp.header.stamp.nanosec = tick * 1_000_000
        setpoints.publish(sp)
    harness.spin_until(lambda: False, timeout=0.3)
    for tick, y in ((0, math.nan), (1, 0.0)):
        msg = JointState(name=["x", "y"], position=[0.0, y], velocity=[0.0, 0.0], effort=[0.0, 0.0])
        msg.header.stamp.nanosec = tick * 1_000_000
        states.publish(msg)
        assert harness.spin_until(lambda: len(commands) == tick + 1)
    assert commands[0].current == 0.0 and commands[0].tick == 0
    assert commands[1].current > 0.0 and commands[1].tick == 1     # lagging: push forward


def test_a_state_sent_again_gets_the_same_answer_again(harness):
    harness.add(ControllerNode, {"axis": "x", "controller": "sat"}, namespace="/x")
    commands, setpoints, states = controller_tester(harness, "x")
    setpoints.publish(ContourSetpoint(tick=0, x=0.001, last=True))
    harness.spin_until(lambda: False, timeout=0.3)
    state = JointState(name=["x", "y"], position=[0.0, 0.0], velocity=[0.0, 0.0])
    for expected in (1, 2):
        states.publish(state)
        assert harness.spin_until(lambda: len(commands) == expected)
    first, again = commands
    assert (again.tick, again.current, again.force) == (first.tick, first.current, first.force)
    assert first.current != 0.0


def test_in_lockstep_it_answers_once_its_outputs_have_their_readers(harness):
    """command_readers 2: with one reader of its command it answers nothing (what it sent
    would miss the other); once a second reader has matched, the state sent again is
    answered, and then every state."""
    node = harness.add(ControllerNode, {"axis": "x", "controller": "sat", "command_readers": 2,
                                        "controller_state_readers": 0}, namespace="/x")
    commands, setpoints, states = controller_tester(harness, "x")
    setpoints.publish(ContourSetpoint(tick=0, x=0.001))
    harness.spin_until(lambda: False, timeout=0.3)
    state = JointState(name=["x", "y"], position=[0.0, 0.0], velocity=[0.0, 0.0])
    states.publish(state)
    assert not harness.spin_until(lambda: commands, timeout=0.5)
    assert not node.outputs_matched and node.answered == -1
    second = []
    other = harness.node("second_reader")
    other.create_subscription(AxisCommand, "/x/command", second.append, COMMAND_QOS)
    assert harness.spin_until(lambda: node.command_pub.get_subscription_count() == 2)
    states.publish(state)                                       # the stage asks again
    assert harness.spin_until(lambda: commands and second)
    assert node.outputs_matched and commands[0].tick == 0 and second[0].tick == 0
