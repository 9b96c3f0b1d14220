"""The ROS side of the contract: QoS profiles and message classes of the topic table
(``topics.TOPICS``), and parameters declared from a schema."""
from __future__ import annotations

import importlib
import signal
import sys
import time
from pathlib import Path

import rclpy
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.exceptions import ParameterException
from rclpy.experimental import EventsExecutor
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future

from stage_contract import topics
from stage_contract.runtime import freeze_heap  # noqa: F401  (re-exported: the nodes' name)
from stage_contract.runtime import enter_realtime, rt_priority_from_env
from stage_contract.schema import check_value


def reliable(depth: int, durability=DurabilityPolicy.VOLATILE) -> QoSProfile:
    """Reliable, keep-last ``depth``: every profile of the graph is one of these."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE, durability=durability)


def profile(spec: topics.QosSpec) -> QoSProfile:
    """The rclpy profile of a ``topics.QosSpec``."""
    return reliable(spec.depth, DurabilityPolicy.TRANSIENT_LOCAL if spec.transient_local
                    else DurabilityPolicy.VOLATILE)


# the profiles of topics.QOS_PROFILES (see there for why each is what it is)
QOS = {name: profile(spec) for name, spec in topics.QOS_PROFILES.items()}
STATE_QOS = QOS["state"]
LATEST_STATE_QOS = QOS["latest_state"]
COMMAND_QOS = QOS["command"]
SETPOINT_QOS = QOS["setpoint"]
CLOCK_QOS = QOS["clock"]
DIAGNOSTICS_QOS = QOS["diagnostics"]


def topic_qos(topic: str) -> QoSProfile:
    """The profile a topic of ``topics.TOPICS`` is offered with (a topic not in the table:
    the command profile, reliable keep-last 100)."""
    return QOS[topics.qos_name(topic)]


class UnknownMessageType(ValueError):
    """A message type name that is not ``package/msg/Name`` or that no module here provides."""


def message_class(type_name: str):
    """The rclpy message class of a ROS type name ``package/msg/Name`` (``Topic.type``)."""
    parts = type_name.split("/")
    if len(parts) != 3 or not all(parts):
        raise UnknownMessageType(f"message type {type_name!r} is not a ROS 2 type name "
                                 "(package/msg/Name)")
    package, kind, name = parts
    try:
        module = importlib.import_module(f"{package}.{kind}")
        return getattr(module, name)
    except (ImportError, AttributeError) as exc:
        raise UnknownMessageType(f"unknown message type {type_name!r}: no Python module "
                                 "provides it here") from exc


def descriptor(name: str, spec: dict) -> ParameterDescriptor:
    """A ParameterDescriptor with the description, range and read-only flag of ``spec``."""
    text = spec.get("description", "")
    if "choices" in spec:
        text += f" (one of: {', '.join(spec['choices'])})"
    d = ParameterDescriptor(name=name, description=text,
                            read_only=bool(spec.get("read_only", not spec.get("dynamic", False))))
    if "range" in spec:
        low, high = spec["range"]
        if isinstance(spec["default"], bool):
            pass
        elif isinstance(spec["default"], int):
            d.integer_range = [IntegerRange(from_value=int(low), to_value=int(high), step=0)]
        elif isinstance(spec["default"], float):
            d.floating_point_range = [FloatingPointRange(from_value=float(low),
                                                         to_value=float(high), step=0.0)]
    return d


def declare_schema(node, schema: dict) -> dict:
    """Declare every parameter of ``schema`` on ``node``; return their validated values.

    Values come from the node's parameter overrides (``--params-file``, ``-p``) or the
    defaults. A value that breaks the schema raises ``ValueError`` naming the parameter.
    Parameters marked ``dynamic`` can be set later; ``watch_schema`` validates those.
    """
    values = {}
    for name, spec in schema.items():
        value = node.declare_parameter(name, spec["default"], descriptor(name, spec)).value
        if isinstance(spec["default"], tuple):
            value = tuple(value)
        problem = check_value(value, spec)
        if problem:
            raise ValueError(f"{node.get_fully_qualified_name()}: parameter {name!r} {problem}")
        values[name] = value
    return values


def watch_schema(node, schema: dict, on_change) -> None:
    """Validate parameter sets against ``schema`` and hand accepted changes to ``on_change``."""

    def callback(params):
        changes = {}
        for p in params:
            spec = schema.get(p.name)
            if spec is None:
                continue
            problem = check_value(p.value, spec)
            if problem:
                return SetParametersResult(successful=False, reason=f"{p.name} {problem}")
            changes[p.name] = p.value
        if changes:
            on_change(changes)
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(callback)


def spin_for(executor, nodes, seconds: float) -> None:
    """Run the executor for about ``seconds``, then return.

    Without a served node, the EventsExecutor's own loop runs the whole time and
    dispatches every event in C++, with no Python turn per event (each entry into it from
    Python costs ~65 us here: a loop of ``spin_once`` per event cost more than the events
    themselves). Its ``timeout_sec`` is only looked at when it runs out of events, so a
    busy graph would keep it for good: a one-shot timer on ``nodes[0]`` ends the run.

    A node with ``next_wakeup()`` and ``service()`` (the drive bridge, which serves its
    socket from this thread) keeps the turn per event: ``spin_once``, at most until its
    next wake-up, then ``service()``. The stage's real-time ticks are a timer inside the
    loop and need no such turn.
    """
    servers = [node for node in nodes if hasattr(node, "next_wakeup")]
    if not servers:
        done = Future()
        timer = nodes[0].create_timer(seconds, lambda: done.set_result(True))
        try:
            executor.spin_until_future_complete(done, timeout_sec=seconds + 1.0)
        finally:
            nodes[0].destroy_timer(timer)
        return
    end = time.monotonic() + seconds
    while True:
        left = end - time.monotonic()
        if left <= 0:
            return
        for node in servers:
            left = min(left, node.next_wakeup())
        executor.spin_once(timeout_sec=max(left, 0.0))
        for node in servers:
            node.service()


def spin_node(node_class, args=None) -> None:
    """``main`` of a node process: init, spin on the EventsExecutor, shut down cleanly.

    SIGINT and SIGTERM end the spin; the node's ``stop()`` (if any) runs before it is
    destroyed. Spins with a timeout: this wheel's EventsExecutor burns a core without one.
    A node that refuses its parameters (``ValueError`` from ``declare_schema`` or the node,
    a parameter of the wrong type) is one line on stderr and exit status 2, no traceback.
    """
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stopping = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stopping.append(True))
    node = None
    refused = None
    try:
        try:
            priority = rt_priority_from_env()
            node = node_class()
        except (ValueError, ParameterException) as exc:
            refused = f"{Path(sys.argv[0]).name}: {exc}"
            return
        executor = EventsExecutor()
        executor.add_node(node)
        freeze_heap()
        # a real-time graph's node processes: SCHED_FIFO like its launcher (XYSTAGE_RT_PRIORITY)
        enter_realtime(priority, node.get_logger().warning)
        while rclpy.ok() and not stopping:
            spin_for(executor, [node], 0.05)
    except KeyboardInterrupt:
        pass
    finally:
        if node is not None:
            if hasattr(node, "stop"):
                node.stop()
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
        if refused is not None:
            print(refused, file=sys.stderr)
            sys.exit(2)
