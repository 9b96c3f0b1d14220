"""The stage node against the drive contract: enable, faults with reasons, reset, timeouts,
and the lifecycle (a managed node: transitions, refusals, recovery after a fault)."""
import math

import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool, Trigger

from stage_contract import topics
from stage_contract.ros import COMMAND_QOS, DIAGNOSTICS_QOS, SETPOINT_QOS, STATE_QOS
from stage_interfaces.msg import AxisCommand, ContourSetpoint
from xy_stage_sim.stage_node import StageNode

from support.ros_harness import Harness

# Wall-clock timing on a shared 2-core VM (stalls of 35-150 ms now and then): a failure
# that repeats three times is real, a single one may be the machine.
pytestmark = pytest.mark.flaky(reruns=2, reruns_delay=1)


class FakeControllers:
    """Answers every tick of the stage with a current chosen by the test."""

    def __init__(self, harness, current=lambda axis, tick: 0.0):
        self.node = harness.node("fake_controllers")
        self.current = current
        self.answer = True
        self.states: list[JointState] = []
        self.diagnostics: list[DiagnosticStatus] = []
        self.pubs = {a: self.node.create_publisher(AxisCommand, topics.command_topic(a),
                                                   COMMAND_QOS) for a in topics.AXES}
        self.node.create_subscription(JointState, topics.JOINT_STATES, self.on_state, STATE_QOS)
        self.node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS,
                                      lambda m: self.diagnostics.extend(m.status), DIAGNOSTICS_QOS)
        self.enable = self.node.create_client(SetBool, topics.ENABLE_SERVICE)
        self.reset = self.node.create_client(Trigger, topics.RESET_SERVICE)
        self.change_state = self.node.create_client(ChangeState, "/stage/change_state")
        self.get_state = self.node.create_client(GetState, "/stage/get_state")
        self.setpoint_pub = self.node.create_publisher(ContourSetpoint, topics.SETPOINT,
                                                       SETPOINT_QOS)

    def on_state(self, msg):
        self.states.append(msg)
        if not self.answer:
            return
        tick = topics.tick_of(msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec, 10**6)
        for a in topics.AXES:
            self.pubs[a].publish(AxisCommand(tick=tick, current=float(self.current(a, tick))))

    def faults(self):
        return [d.message for d in self.diagnostics if d.level == DiagnosticStatus.ERROR]


@pytest.fixture
def harness():
    h = Harness()
    yield h
    h.close()


def start(harness, current, **overrides):
    params = {"expected_subscribers": 1, "command_timeout": 0.5, **overrides}
    stage = harness.add(StageNode, params)
    fake = FakeControllers(harness, current)
    return stage, fake


def test_no_motion_until_enabled(harness):
    stage, fake = start(harness, lambda a, k: 2.0)
    assert not harness.spin_until(lambda: fake.states, timeout=0.5)      # disabled: no ticks
    assert harness.call(fake.enable, SetBool.Request(data=True)).success
    assert harness.spin_until(lambda: len(fake.states) > 200)
    assert fake.states[-1].position[0] > 0.0 and fake.states[-1].effort[0] == pytest.approx(1.92)
    assert harness.call(fake.enable, SetBool.Request(data=False)).success
    assert harness.spin_until(lambda: stage.states["x"][1] == 0.0, timeout=5.0)   # stops
    count = len(fake.states)
    harness.spin_until(lambda: len(fake.states) > count + 50)
    assert list(fake.states[-1].effort) == [0.0, 0.0]


@pytest.mark.parametrize("bad,reason", [(math.nan, "non-finite command on axis x"),
                                        (math.inf, "non-finite command on axis x"),
                                        (50.0, "command out of range on axis x")])
def test_invalid_command_faults_with_the_reason(harness, bad, reason):
    stage, fake = start(harness, lambda a, k: bad if (a == "x" and k == 100) else 1.0,
                        auto_enable=True)
    assert harness.spin_until(lambda: fake.faults())
    assert reason in fake.faults()[0]
    assert harness.spin_until(lambda: len(fake.states) > 150)
    assert list(fake.states[-1].effort) == [0.0, 0.0]                         # zero current in fault
    assert harness.call(fake.reset, Trigger.Request()).success
    assert stage.fault is None
    harness.spin_until(lambda: fake.states[-1].effort[0] != 0.0)
    assert fake.states[-1].effort[0] == pytest.approx(0.96)


def test_travel_limit_faults_and_reset_is_refused_outside(harness):
    stage, fake = start(harness, lambda a, k: 3.0 if a == "x" else 0.0, auto_enable=True,
                        **{"x.travel_max": 0.0005})
    assert harness.spin_until(lambda: fake.faults())
    assert "travel limit on axis x" in fake.faults()[0]
    harness.spin_until(lambda: stage.states["x"][1] == 0.0)
    response = harness.call(fake.reset, Trigger.Request())
    assert not response.success and "travel limit" in response.message


def test_command_timeout_in_lockstep(harness):
    stage, fake = start(harness, lambda a, k: 0.5, auto_enable=True)
    assert harness.spin_until(lambda: len(fake.states) > 50)
    fake.answer = False
    assert harness.spin_until(lambda: fake.faults(), timeout=5.0)
    assert "command timeout: no answer to tick" in fake.faults()[0]


def test_an_unanswered_state_is_sent_again(harness):
    """A lost answer (a publisher not yet matched, with one process per node) is asked for
    again, and the first state may wait longer than the command timeout for its answer."""
    stage, fake = start(harness, lambda a, k: 0.0, auto_enable=True, command_timeout=0.3)
    fake.answer = False
    assert harness.spin_until(lambda: len(fake.states) >= 3, timeout=5.0)   # tick 0, again
    assert {topics.stamp_ns(s.header.stamp) for s in fake.states} == {0}
    harness.spin_until(lambda: False, timeout=0.4)          # past the command timeout
    assert not fake.faults()
    fake.answer = True
    assert harness.spin_until(lambda: len({topics.stamp_ns(s.header.stamp)
                                           for s in fake.states}) > 50)
    assert not fake.faults()
    fake.answer = False                                    # later ticks keep the timeout
    assert harness.spin_until(lambda: fake.faults(), timeout=5.0)
    assert "command timeout: no answer to tick" in fake.faults()[0]


def test_an_unreadable_command_is_a_fault(harness):
    """Bytes on /x/command that are no little-endian AxisCommand (here: big-endian CDR,
    which this drive does not read) fault the drive; it never acts on them."""
    stage, fake = start(harness, lambda a, k: 0.0, auto_enable=True)
    assert harness.spin_until(lambda: len(fake.states) > 5)
    fake.pubs["x"].publish(b"\x00\x00\x00\x00" + bytes(40))
    assert harness.spin_until(lambda: fake.faults())
    assert "unreadable command on axis x" in fake.faults()[0]


def test_the_report_is_a_diagnostic_array_to_rclpy(harness):
    """The report goes out as CDR bytes (stage_contract.cdr): a typed subscriber reads the
    stage's status, every value as ``str(v)`` in the stage's order, stamped t_k."""
    stage, fake = start(harness, lambda a, k: 0.0)               # disabled: nothing moves
    arrays = []
    harness.node("diagnostics_reader").create_subscription(
        DiagnosticArray, topics.DIAGNOSTICS, arrays.append, DIAGNOSTICS_QOS)
    assert harness.spin_until(lambda: arrays)
    stage.publish_diagnostics()
    count = len(arrays)
    assert harness.spin_until(lambda: len(arrays) > count)
    msg = arrays[-1]
    (status,) = msg.status
    assert (topics.stamp_ns(msg.header.stamp), msg.header.frame_id) == (stage.stamp_ns(0), "")
    assert (status.level, status.name, status.message, status.hardware_id) == \
        (DiagnosticStatus.WARN, "xy_stage_sim: stage", "disabled", "xy_stage_sim")
    values = [(kv.key, kv.value) for kv in status.values]
    assert values == [(k, str(v)) for k, v in stage.diagnostics().values.items()]
    assert values[:5] == [("tick", "0"), ("mode", "lockstep"), ("enabled", "False"),
                          ("fault", ""), ("finished", "False")]


def test_stage_parameters_are_declared_with_ranges(harness):
    stage = harness.add(StageNode, {"expected_subscribers": 1})
    described = stage.describe_parameters(["x.mass", "mode", "substeps"])
    assert described[0].floating_point_range[0].from_value == pytest.approx(1e-6)
    assert described[0].read_only and "moving mass" in described[0].description
    assert "lockstep" in described[1].description
    assert described[2].integer_range[0].to_value == 1000


def test_out_of_range_parameter_file_is_refused():
    h = Harness()
    try:
        with pytest.raises(Exception, match="x.mass"):
            h.add(StageNode, {"x.mass": -1.0})
    finally:
        h.close()


# ----------------------------------------------------------------- the lifecycle
def lifecycle_state(harness, fake) -> str:
    return harness.call(fake.get_state, GetState.Request()).current_state.label


def transition(harness, fake, label: str) -> bool:
    ids = {"configure": Transition.TRANSITION_CONFIGURE,
           "activate": Transition.TRANSITION_ACTIVATE,
           "deactivate": Transition.TRANSITION_DEACTIVATE,
           "cleanup": Transition.TRANSITION_CLEANUP}
    request = ChangeState.Request(transition=Transition(id=ids[label], label=label))
    return harness.call(fake.change_state, request).success


def test_lifecycle_transitions_switch_the_servo(harness):
    stage, fake = start(harness, lambda a, k: 2.0)
    assert lifecycle_state(harness, fake) == "inactive" and not stage.enabled   # configured
    assert transition(harness, fake, "activate")
    assert lifecycle_state(harness, fake) == "active" and stage.enabled
    assert harness.spin_until(lambda: len(fake.states) > 50)                  # it ticks, moves
    assert fake.states[-1].effort[0] == pytest.approx(1.92)
    assert transition(harness, fake, "deactivate")
    assert lifecycle_state(harness, fake) == "inactive" and not stage.enabled
    count = len(fake.states)
    assert harness.spin_until(lambda: len(fake.states) > count + 20)
    assert list(fake.states[-1].effort) == [0.0, 0.0]                         # servo off
    assert transition(harness, fake, "cleanup")
    assert lifecycle_state(harness, fake) == "unconfigured"
    answer = harness.call(fake.enable, SetBool.Request(data=True))
    assert not answer.success and "configure first" in answer.message and not stage.enabled
    assert transition(harness, fake, "configure") and transition(harness, fake, "activate")
    assert stage.enabled


def test_the_enable_service_is_the_same_transitions(harness):
    stage, fake = start(harness, lambda a, k: 0.0)
    answer = harness.call(fake.enable, SetBool.Request(data=True))
    assert answer.success and answer.message == "enabled (lifecycle: active)"
    assert lifecycle_state(harness, fake) == "active" and stage.enabled
    answer = harness.call(fake.enable, SetBool.Request(data=True))              # again: no-op
    assert answer.success and lifecycle_state(harness, fake) == "active"
    answer = harness.call(fake.enable, SetBool.Request(data=False))
    assert answer.success and answer.message == "disabled: zero current (lifecycle: inactive)"
    assert lifecycle_state(harness, fake) == "inactive" and not stage.enabled
    assert harness.call(fake.enable, SetBool.Request(data=False)).success       # again: no-op


def test_auto_enable_comes_up_active(harness):
    stage, fake = start(harness, lambda a, k: 0.0, auto_enable=True)
    assert lifecycle_state(harness, fake) == "active" and stage.enabled


def test_a_transition_not_allowed_changes_nothing(harness):
    stage, fake = start(harness, lambda a, k: 0.0)
    assert not transition(harness, fake, "deactivate")          # inactive: nothing to do
    assert lifecycle_state(harness, fake) == "inactive"
    assert "deactivate is not allowed from inactive" in stage.refusal
    assert not transition(harness, fake, "configure")
    assert lifecycle_state(harness, fake) == "inactive" and not stage.enabled


def far_setpoint(fake, wire_tick: int) -> None:
    """A setpoint 10 mm from the axes (the limit is 5 mm) for one tick ahead."""
    fake.setpoint_pub.publish(ContourSetpoint(tick=wire_tick, x=0.01, y=0.0, contour="star"))


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_recovery_after_a_following_error(harness, mode):
    """A real fault (the axes 10 mm from a setpoint), then deactivate -> reset -> activate:
    active again with the fault cleared, and the commands move the axes again. Activate
    before the reset is refused and changes nothing."""
    stage, fake = start(harness, lambda a, k: 0.5, mode=mode)
    assert harness.call(fake.enable, SetBool.Request(data=True)).success
    assert harness.spin_until(lambda: len(fake.states) > 20)
    far_setpoint(fake, stage.origin_tick + stage.tick + 300)
    assert harness.spin_until(lambda: fake.faults(), timeout=20.0)
    assert "following error" in fake.faults()[0] and stage.fault
    assert lifecycle_state(harness, fake) == "active"           # a fault: zero current, active
    count = len(fake.states)
    assert harness.spin_until(lambda: len(fake.states) > count + 20)
    assert list(fake.states[-1].effort) == [0.0, 0.0]

    assert transition(harness, fake, "deactivate") and not stage.enabled
    assert not transition(harness, fake, "activate")            # in fault: reset first
    assert "reset first" in stage.refusal and stage.fault
    assert lifecycle_state(harness, fake) == "inactive" and not stage.enabled
    answer = harness.call(fake.enable, SetBool.Request(data=True))
    assert not answer.success and "reset first" in answer.message
    assert "lifecycle: inactive" in answer.message

    answer = harness.call(fake.reset, Trigger.Request())
    assert answer.success and "following error" in answer.message and stage.fault is None
    assert transition(harness, fake, "activate")
    assert lifecycle_state(harness, fake) == "active" and stage.enabled and stage.fault is None
    count = len(fake.states)
    assert harness.spin_until(lambda: len(fake.states) > count + 100)
    assert stage.fault is None and fake.states[-1].effort[0] == pytest.approx(0.48)
