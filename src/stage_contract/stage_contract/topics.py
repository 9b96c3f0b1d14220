"""Topic and service names of the xy-stage graph, in one place (design.md §3).

SI units on the wire (REP 103). A tick k is the control sample at t_k = k * Ts; every
stamped message of the graph carries t_k, and its tick is ``tick_of(stamp_ns, Ts_ns)``.
"""
from __future__ import annotations

CLOCK = "/clock"                      # rosgraph_msgs/Clock        stage -> all (lockstep)
JOINT_STATES = "/joint_states"        # sensor_msgs/JointState     stage -> controllers, planner
SETPOINT = "/setpoint"                # stage_interfaces/ContourSetpoint  planner -> controllers
DIAGNOSTICS = "/diagnostics"          # diagnostic_msgs/DiagnosticArray   all
ENABLE_SERVICE = "/stage/enable"      # std_srvs/SetBool: servo on (true) / off (false)
RESET_SERVICE = "/stage/reset"        # std_srvs/Trigger: clear a fault
START_CONTOUR_SERVICE = "/planner/start_contour"   # stage_interfaces/StartContour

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


def stamp_to_ns(sec: int, nanosec: int) -> int:
    return sec * 1_000_000_000 + nanosec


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
