"""The planner node's top-up: queued behind the callbacks the state started, so a
controller's command for a tick is out before the setpoints of that tick's top-up."""
import pytest
from sensor_msgs.msg import JointState

from contour_planner.planner_node import PlannerNode
from stage_contract import cdr, topics
from stage_contract.ros import COMMAND_QOS, LATEST_STATE_QOS, SETPOINT_QOS, STATE_QOS
from stage_interfaces.msg import AxisCommand, ContourSetpoint

from support.planner_stream import TS_NS
from support.ros_harness import Harness

SHORT = {"duration": 0.3, "ramp_time": 0.1, "window": 50}


@pytest.fixture
def harness():
    h = Harness()
    yield h
    h.close()


def state(tick: int) -> JointState:
    msg = JointState(name=["x", "y"], position=[0.0, 0.0], velocity=[0.0, 0.0])
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(tick * TS_NS, 1_000_000_000)
    return msg


def test_the_top_up_runs_after_the_command_answering_the_state(harness):
    """A stand-in controller answers each state with a command; the planner's top-up for
    that state (its publishing) runs after the command was delivered, every tick. (The
    planner's state callback itself comes after the controller's: a process's subscriptions
    of one topic are served in the order they were made, and the graph makes its planner
    after the controllers.)"""
    events = []
    stage = harness.node("fake_stage")
    state_pub = stage.create_publisher(JointState, topics.JOINT_STATES, STATE_QOS)
    controller = harness.node("fake_controller")      # before the planner, as in the graph
    command_pub = controller.create_publisher(AxisCommand, topics.command_topic("x"), COMMAND_QOS)
    encoder = cdr.CommandEncoder()

    def answer(data: bytes) -> None:
        tick = topics.tick_of(cdr.stamp_of(data), TS_NS)
        command_pub.publish(encoder.encode(tick * TS_NS, tick, 0.0, 0.0))

    controller.create_subscription(JointState, topics.JOINT_STATES, answer, LATEST_STATE_QOS,
                                   raw=True)
    planner = harness.add(PlannerNode, SHORT)
    publish_until = planner.publish_until
    planner.publish_until = lambda horizon: (events.append(("top-up", horizon)),
                                             publish_until(horizon))
    stage.create_subscription(AxisCommand, topics.command_topic("x"),
                              lambda m: events.append(("command", int(m.tick))), COMMAND_QOS)
    setpoints = {}
    stage.create_subscription(ContourSetpoint, topics.SETPOINT,
                              lambda m: setpoints.__setitem__(int(m.tick), m), SETPOINT_QOS)
    assert harness.spin_until(lambda: state_pub.get_subscription_count() == 2
                              and command_pub.get_subscription_count() == 1
                              and planner.pub.get_subscription_count() == 1)
    for tick in range(5):
        state_pub.publish(state(tick))
        assert harness.spin_until(lambda: ("top-up", tick + 50) in events
                                  and ("command", tick) in events)
    for tick in range(5):
        assert events.index(("command", tick)) < events.index(("top-up", tick + 50)), events
    assert harness.spin_until(lambda: max(setpoints, default=-1) == 54)
    assert sorted(setpoints) == list(range(55))


def test_states_that_come_before_the_top_up_ran_queue_one_top_up_to_the_newest(harness):
    planner = harness.add(PlannerNode, SHORT)
    calls = []
    publish_until = planner.publish_until
    planner.publish_until = lambda horizon: (calls.append(horizon), publish_until(horizon))
    encoder = cdr.JointStateEncoder(("x", "y"))
    for tick in range(3):                  # three states before the executor runs anything
        planner.on_state(encoder.encode(tick * TS_NS, (0.0, 0.0), (0.0, 0.0), (0.0, 0.0)))
    assert calls == []
    assert harness.spin_until(lambda: calls)
    harness.spin_until(lambda: False, timeout=0.1)
    assert calls == [2 + 50] and planner.next_tick == 53


def test_outside_an_executor_the_top_up_is_at_once():
    import rclpy
    from rclpy.parameter import Parameter
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        planner = PlannerNode(context=context, parameter_overrides=[
            Parameter(k, value=v) for k, v in SHORT.items()])
        encoder = cdr.JointStateEncoder(("x", "y"))
        planner.on_state(encoder.encode(0, (0.0, 0.0), (0.0, 0.0), (0.0, 0.0)))
        assert planner.next_tick == 51 and planner.horizon is None
        planner.destroy_node()
    finally:
        rclpy.shutdown(context=context)
