"""The topic contract of the xy-stage graph, in one place (design.md §3): every topic with
its name, message type and QoS, as plain data; service names and types; tick arithmetic.

SI units on the wire (REP 103). A tick k is the control sample at t_k = k * Ts; every
stamped message of the graph carries t_k, and its tick is ``tick_of(stamp_ns, Ts_ns)``.

``TOPICS`` is the table every other place reads: the recorder subscribes to it and writes
its types and QoS into the bag (``xy_stage_analysis.bag``), a re-simulation writes the
same, a replay falls back to it, and ``stage_contract.ros`` builds the rclpy profiles of
``QOS_PROFILES``. No ROS import here.
"""
from __future__ import annotations

from dataclasses import dataclass

CLOCK = "/clock"                      # stage -> all (lockstep)
JOINT_STATES = "/joint_states"        # stage -> controllers, planner
SETPOINT = "/setpoint"                # planner -> controllers
DIAGNOSTICS = "/diagnostics"          # all
ENABLE_SERVICE = "/stage/enable"      # servo on (true) / off (false)
RESET_SERVICE = "/stage/reset"        # clear a fault
START_CONTOUR_SERVICE = "/planner/start_contour"

CLOCK_TYPE = "rosgraph_msgs/msg/Clock"
JOINT_STATE_TYPE = "sensor_msgs/msg/JointState"
SETPOINT_TYPE = "stage_interfaces/msg/ContourSetpoint"
DIAGNOSTICS_TYPE = "diagnostic_msgs/msg/DiagnosticArray"
COMMAND_TYPE = "stage_interfaces/msg/AxisCommand"
CONTROLLER_STATE_TYPE = "stage_interfaces/msg/ControllerState"

AXES = ("x", "y")
DEFAULT_JOINT_NAMES = ("x", "y")

STAGE_NODE = "stage"
PLANNER_NODE = "planner"
CONTROLLER_NODE = "controller"        # one per axis, in namespace /x or /y
RECORDER_NODE = "recorder"


def command_topic(axis: str) -> str:
    """stage_interfaces/AxisCommand, controller -> stage."""
    return f"/{axis}/command"


def controller_state_topic(axis: str) -> str:
    """stage_interfaces/ControllerState, controller -> recorder."""
    return f"/{axis}/controller_state"


def controller_namespace(axis: str) -> str:
    return f"/{axis}"


@dataclass(frozen=True)
class QosSpec:
    """A QoS profile as plain data: every profile of the graph is reliable and keep-last
    ``depth``; ``transient_local`` keeps the last ``depth`` messages for late joiners."""

    depth: int
    transient_local: bool = False


# Lockstep needs every message: reliable, and a history deep enough for the planner's
# look-ahead window. State and commands are volatile (a late joiner gets the next tick);
# setpoints are transient-local so a controller or recorder that joins late still gets
# the window that was streamed before it matched. ``latest_state`` is what a node that
# acts on the state (controllers, planner) subscribes with: in lockstep only one state is
# ever outstanding, and in real time a state it could not answer in time is worth nothing,
# so a backlog after a stall is dropped instead of answered late.
QOS_PROFILES = {
    "state": QosSpec(100),
    "latest_state": QosSpec(1),
    "command": QosSpec(100),
    "setpoint": QosSpec(1000, transient_local=True),
    "clock": QosSpec(100),
    "diagnostics": QosSpec(100),
}


@dataclass(frozen=True)
class Topic:
    """One topic of the graph: its name, ROS message type (``package/msg/Name``), the QoS
    its publisher offers (a key of ``QOS_PROFILES``) and who publishes it to whom."""

    name: str
    type: str
    qos: str
    flow: str


def axis_topics(axis: str) -> tuple[Topic, ...]:
    """The topics of one axis controller."""
    return (Topic(command_topic(axis), COMMAND_TYPE, "command", "controller -> stage"),
            Topic(controller_state_topic(axis), CONTROLLER_STATE_TYPE, "command",
                  "controller -> recorder"))


# every topic of the graph, in the order a run's bag lists them (a run records them all)
TOPICS = (
    Topic(CLOCK, CLOCK_TYPE, "clock", "stage -> all (lockstep)"),
    Topic(JOINT_STATES, JOINT_STATE_TYPE, "state", "stage -> controllers, planner"),
    Topic(SETPOINT, SETPOINT_TYPE, "setpoint", "planner -> controllers, stage"),
    Topic(DIAGNOSTICS, DIAGNOSTICS_TYPE, "diagnostics", "all"),
    *(topic for axis in AXES for topic in axis_topics(axis)),
)
TOPIC = {topic.name: topic for topic in TOPICS}

# name -> ROS service type
SERVICES = {
    ENABLE_SERVICE: "std_srvs/srv/SetBool",
    RESET_SERVICE: "std_srvs/srv/Trigger",
    START_CONTOUR_SERVICE: "stage_interfaces/srv/StartContour",
}


def qos_name(topic: str, default: str = "command") -> str:
    """The ``QOS_PROFILES`` key of ``topic``; ``default`` for a topic not in the table."""
    entry = TOPIC.get(topic)
    return default if entry is None else entry.qos


def stamp_ns(stamp) -> int:
    """A builtin_interfaces/Time (``header.stamp``, a Clock's ``clock``) in integer ns."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def set_stamp(stamp, ns: int) -> None:
    """Write integer ns into a builtin_interfaces/Time, in place."""
    stamp.sec, stamp.nanosec = divmod(ns, 1_000_000_000)


def tick_of(stamp_ns: int, sample_time_ns: int) -> int:
    """The tick a stamp belongs to (stamps are whole multiples of Ts)."""
    return (stamp_ns + sample_time_ns // 2) // sample_time_ns


def seconds_to_ns(seconds: float) -> int:
    return int(round(seconds * 1e9))
