"""The graph as the ros2 CLI sees it, through the same rclpy graph calls it makes:
`ros2 node list`, `ros2 topic list -t`, `ros2 topic info -v`, `ros2 param list`."""

import pytest
from rcl_interfaces.srv import DescribeParameters, ListParameters
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

from afsmc_controller.controller_node import ControllerNode
from contour_planner.planner_node import PlannerNode
from xy_stage_analysis.bag import recorded_topics
from xy_stage_bringup.recorder import RecorderNode
from xy_stage_sim.stage_node import StageNode

from support.ros_harness import Harness

# Wall-clock timing on a shared 2-core VM (stalls of 35-150 ms now and then): a failure
# that repeats three times is real, a single one may be the machine.
pytestmark = pytest.mark.flaky(reruns=2, reruns_delay=1)

TYPES = {
    "/clock": "rosgraph_msgs/msg/Clock", "/joint_states": "sensor_msgs/msg/JointState",
    "/setpoint": "stage_interfaces/msg/ContourSetpoint",
    "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
    "/x/command": "stage_interfaces/msg/AxisCommand", "/y/command": "stage_interfaces/msg/AxisCommand",
    "/x/controller_state": "stage_interfaces/msg/ControllerState",
    "/y/controller_state": "stage_interfaces/msg/ControllerState",
}


@pytest.fixture(scope="module")
def graph(tmp_path_factory):
    h = Harness()
    h.add(StageNode)
    h.add(PlannerNode)
    h.add(ControllerNode, {"axis": "x"}, namespace="/x")
    h.add(ControllerNode, {"axis": "y"}, namespace="/y")
    h.add(RecorderNode, bag_path=tmp_path_factory.mktemp("bag") / "bag")
    observer = h.node("observer")
    yield h, observer
    h.close()


def test_node_list(graph):
    h, observer = graph
    expected = {("stage", "/"), ("planner", "/"), ("controller", "/x"), ("controller", "/y"),
                ("recorder", "/")}
    assert h.spin_until(lambda: expected <= set(observer.get_node_names_and_namespaces()))


def test_topic_list_with_types(graph):
    h, observer = graph
    def listed():
        return dict((n, t) for n, t in observer.get_topic_names_and_types())
    assert h.spin_until(lambda: set(TYPES) <= set(listed()))
    topics = listed()
    for name, type_name in TYPES.items():
        assert topics[name] == [type_name], name
    assert {t for t, _ in recorded_topics()} == set(TYPES)


def test_topic_info_verbose(graph):
    h, observer = graph
    assert h.spin_until(lambda: len(observer.get_subscriptions_info_by_topic("/x/command")) >= 2)
    (publisher,) = observer.get_publishers_info_by_topic("/x/command")
    assert publisher.node_name == "controller" and publisher.node_namespace == "/x"
    assert publisher.qos_profile.reliability == ReliabilityPolicy.RELIABLE
    subscribers = {i.node_name for i in observer.get_subscriptions_info_by_topic("/x/command")}
    assert subscribers == {"stage", "recorder"}
    (setpoints,) = observer.get_publishers_info_by_topic("/setpoint")
    assert setpoints.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert str(setpoints.topic_type_hash).startswith("RIHS01_")


def test_param_list_and_describe(graph):
    h, observer = graph
    listing = observer.create_client(ListParameters, "/x/controller/list_parameters")
    names = h.call(listing, ListParameters.Request()).result.names
    for name in ("controller", "k1", "r1", "r2", "r3", "eta", "length_unit", "use_sim_time"):
        assert name in names
    describe = observer.create_client(DescribeParameters, "/stage/describe_parameters")
    (d,) = h.call(describe, DescribeParameters.Request(names=["y.static_friction"])).descriptors
    assert "static" in d.description and d.floating_point_range[0].to_value == 1e4


def test_typed_subscribers_see_the_messages_the_nodes_write_as_bytes(graph):
    """What `ros2 topic echo` does: a typed subscription on each per-tick topic gets
    messages that make sense (the nodes publish CDR bytes from stage_contract.cdr)."""
    from sensor_msgs.msg import JointState
    from std_srvs.srv import SetBool

    from stage_contract import topics
    from stage_contract.ros import COMMAND_QOS, SETPOINT_QOS, STATE_QOS
    from stage_interfaces.msg import AxisCommand, ContourSetpoint, ControllerState
    h, observer = graph
    got = {name: [] for name in ("state", "setpoint", "command", "controller_state")}
    observer.create_subscription(JointState, topics.JOINT_STATES, got["state"].append, STATE_QOS)
    observer.create_subscription(ContourSetpoint, topics.SETPOINT, got["setpoint"].append,
                                 SETPOINT_QOS)
    observer.create_subscription(AxisCommand, "/y/command", got["command"].append, COMMAND_QOS)
    observer.create_subscription(ControllerState, "/y/controller_state",
                                 got["controller_state"].append, COMMAND_QOS)
    enable = observer.create_client(SetBool, topics.ENABLE_SERVICE)
    assert h.call(enable, SetBool.Request(data=True)).success
    assert h.spin_until(lambda: all(len(v) > 20 for v in got.values()))
    state, setpoint = got["state"][-1], got["setpoint"][0]
    assert list(state.name) == ["x", "y"] and len(state.position) == len(state.effort) == 2
    assert setpoint.tick == 0 and setpoint.contour == "star" and not setpoint.last
    ticks = [c.tick for c in got["command"][:20]]
    assert ticks == list(range(ticks[0], ticks[0] + 20))
    last = got["controller_state"][-1]
    assert (last.axis, last.controller) == ("y", "afsmc") and last.g_hat > 0
    assert last.current == next(c.current for c in got["command"] if c.tick == last.tick)
