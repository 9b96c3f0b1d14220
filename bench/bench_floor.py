"""The floor: what a lockstep tick of the project's graph shape costs in rclpy itself.

    .venv/bin/python bench/bench_floor.py [--ticks 5000] [--repeats 3] [--processes] [--raw]

A minimal rclpy graph with the project's topology and nothing else:

    stage      -> /clock, /joint_states        (on both commands of the tick before)
    planner    -> /setpoint                    (one per state, 200 ticks ahead)
    controller -> /x/command, /x/controller_state   (and /y/...: on each state)
    recorder   <- all seven topics, raw, written to MCAP as the project's recorder writes
                  them (xy_stage_analysis.bag_writer)

The same message types and QoS profiles as the project (``stage_contract.ros``), the same
counts per tick (7 messages, 15 deliveries: recorder 7, each controller state and setpoint,
the stage both commands and the setpoint, the planner the state), the EventsExecutor
spinning in its own C++ loop, and callbacks that only fill and publish typed messages.
F0 is the wall time per tick with every node in one process, F0p with one process per
node. ``--raw`` runs the same graph on CDR bytes (``RawMessages``: raw subscriptions, each
message serialised once and only its stamp and tick rewritten): F0raw is what the
topology costs in rclpy and DDS without message objects, the floor under a project that
keeps its hot paths off them. ``bench_graph.py`` measures the project against it in the same run.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

WINDOW = 200          # the planner's look-ahead [ticks], as the project's default
NODE_NAMES = ("stage", "planner", "x_controller", "y_controller", "recorder")


class TypedMessages:
    """The floor as the issue defines it: typed rclpy messages built and read per delivery."""
    raw = False

    def __init__(self):
        from builtin_interfaces.msg import Time
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState
        from stage_interfaces.msg import AxisCommand, ContourSetpoint, ControllerState
        self.Time, self.Clock, self.JointState = Time, Clock, JointState
        self.AxisCommand, self.ContourSetpoint = AxisCommand, ContourSetpoint
        self.ControllerState = ControllerState

    def stamp(self, tick: int):
        return self.Time(sec=tick // 1000, nanosec=(tick % 1000) * 1_000_000)

    def clock(self, tick: int):
        return self.Clock(clock=self.stamp(tick))

    def joint_state(self, tick: int):
        msg = self.JointState(name=["x", "y"], position=[0.0, 0.0], velocity=[0.0, 0.0],
                              effort=[0.0, 0.0])
        msg.header.stamp = self.stamp(tick)
        return msg

    def setpoint(self, tick: int):
        msg = self.ContourSetpoint(tick=tick, contour="floor")
        msg.header.stamp = self.stamp(tick)
        return msg

    def command(self, tick: int):
        msg = self.AxisCommand(tick=tick, current=0.0, force=0.0)
        msg.header.stamp = self.stamp(tick)
        return msg

    def controller_state(self, tick: int, axis: str):
        msg = self.ControllerState(tick=tick, axis=axis, controller="floor")
        msg.header.stamp = self.stamp(tick)
        return msg

    def state_tick(self, msg) -> int:
        return round((msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec) / 1e6)

    def command_tick(self, msg) -> int:
        return msg.tick


class RawMessages(TypedMessages):
    """The same messages as CDR bytes: raw subscriptions, and each message serialised once
    by rclpy at start-up, then only its stamp and tick written in place per delivery
    (``struct``). The offsets are those of CDR (4-byte encapsulation header, then
    ``header.stamp`` at 4, and after an empty frame_id the uint64 ``tick`` at 20); the
    constructor checks every template against ``rclpy.serialization`` with marker values."""
    raw = True
    STAMP_AT, TICK_AT = 4, 20

    def __init__(self):
        import struct

        from rclpy.serialization import deserialize_message, serialize_message
        super().__init__()
        self.stamp_struct, self.tick_struct = struct.Struct("<iI"), struct.Struct("<Q")
        typed = TypedMessages()
        self.templates = {
            "clock": bytearray(serialize_message(typed.clock(0))),
            "joint_state": bytearray(serialize_message(typed.joint_state(0))),
            "setpoint": bytearray(serialize_message(typed.setpoint(0))),
            "command": bytearray(serialize_message(typed.command(0))),
            "x": bytearray(serialize_message(typed.controller_state(0, "x"))),
            "y": bytearray(serialize_message(typed.controller_state(0, "y")))}
        tick = 1_234_567          # t = 1234.567 s: both stamp fields and the tick non-zero
        checks = [(self.clock(tick), typed.clock(tick)),
                  (self.joint_state(tick), typed.joint_state(tick)),
                  (self.setpoint(tick), typed.setpoint(tick)),
                  (self.command(tick), typed.command(tick)),
                  (self.controller_state(tick, "y"), typed.controller_state(tick, "y"))]
        for data, expected in checks:
            if deserialize_message(data, type(expected)) != expected:
                raise RuntimeError(f"the raw {type(expected).__name__} does not match rclpy's")
        assert self.state_tick(self.joint_state(tick)) == tick
        assert self.command_tick(self.command(tick)) == tick

    def _stamped(self, name: str, tick: int, with_tick: bool = True) -> bytes:
        buf = self.templates[name]
        self.stamp_struct.pack_into(buf, self.STAMP_AT, tick // 1000, (tick % 1000) * 1_000_000)
        if with_tick:
            self.tick_struct.pack_into(buf, self.TICK_AT, tick)
        return bytes(buf)

    def clock(self, tick: int) -> bytes:
        return self._stamped("clock", tick, with_tick=False)

    def joint_state(self, tick: int) -> bytes:
        return self._stamped("joint_state", tick, with_tick=False)

    def setpoint(self, tick: int) -> bytes:
        return self._stamped("setpoint", tick)

    def command(self, tick: int) -> bytes:
        return self._stamped("command", tick)

    def controller_state(self, tick: int, axis: str) -> bytes:
        return self._stamped(axis, tick)

    def state_tick(self, data: bytes) -> int:
        sec, nanosec = self.stamp_struct.unpack_from(data, self.STAMP_AT)
        return (sec * 1_000_000_000 + nanosec + 500_000) // 1_000_000

    def command_tick(self, data: bytes) -> int:
        return self.tick_struct.unpack_from(data, self.TICK_AT)[0]


def build_nodes(names, ticks: int, bag: Path | None, context=None, raw: bool = False):
    """The floor's nodes of ``names`` (all of them in one process, or one); ``raw``: on
    CDR bytes (``RawMessages``) instead of typed messages."""
    from rclpy.node import Node
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState

    from stage_contract import topics
    from stage_contract.ros import (CLOCK_QOS, COMMAND_QOS, LATEST_STATE_QOS, SETPOINT_QOS,
                                    STATE_QOS, message_class, topic_qos)
    from stage_interfaces.msg import AxisCommand, ContourSetpoint, ControllerState
    from xy_stage_analysis.bag import bag_qos, stamp_of_cdr, typestore
    from xy_stage_analysis.bag_writer import open_bag_writer

    codec = RawMessages() if raw else TypedMessages()

    class Stage(Node):
        def __init__(self):
            super().__init__("stage", context=context)
            self.clock_pub = self.create_publisher(Clock, topics.CLOCK, CLOCK_QOS)
            self.state_pub = self.create_publisher(JointState, topics.JOINT_STATES, STATE_QOS)
            for axis in topics.AXES:
                self.create_subscription(AxisCommand, topics.command_topic(axis),
                                         lambda m, a=axis: self.on_command(a, m), COMMAND_QOS, raw=codec.raw)
            self.create_subscription(ContourSetpoint, topics.SETPOINT, lambda m: None,
                                     SETPOINT_QOS, raw=codec.raw)
            self.tick = -1
            self.answered = set()
            self.started = self.finished_at = None

        def step(self) -> None:
            self.tick += 1
            if self.tick == 1:
                self.started = time.perf_counter()
            if self.tick > ticks:
                self.finished_at = time.perf_counter()
                return
            self.clock_pub.publish(codec.clock(self.tick))
            self.state_pub.publish(codec.joint_state(self.tick))

        def on_command(self, axis: str, msg) -> None:
            if codec.command_tick(msg) != self.tick:
                return
            self.answered.add(axis)
            if len(self.answered) == 2:
                self.answered.clear()
                self.step()

    class Planner(Node):
        def __init__(self):
            super().__init__("planner", context=context)
            self.pub = self.create_publisher(ContourSetpoint, topics.SETPOINT, SETPOINT_QOS)
            self.create_subscription(JointState, topics.JOINT_STATES, self.on_state,
                                     LATEST_STATE_QOS, raw=codec.raw)
            self.next_tick = 0
            self.publish_until(WINDOW)

        def publish_until(self, last: int) -> None:
            while self.next_tick <= min(last, ticks):
                self.pub.publish(codec.setpoint(self.next_tick))
                self.next_tick += 1

        def on_state(self, msg) -> None:
            self.publish_until(codec.state_tick(msg) + WINDOW)

    class Controller(Node):
        def __init__(self, axis: str):
            super().__init__("controller", namespace=f"/{axis}", context=context)
            self.axis = axis
            self.command_pub = self.create_publisher(AxisCommand, topics.command_topic(axis),
                                                     COMMAND_QOS)
            self.state_pub = self.create_publisher(
                ControllerState, topics.controller_state_topic(axis), COMMAND_QOS)
            self.create_subscription(ContourSetpoint, topics.SETPOINT, lambda m: None,
                                     SETPOINT_QOS, raw=codec.raw)
            self.create_subscription(JointState, topics.JOINT_STATES, self.on_state,
                                     LATEST_STATE_QOS, raw=codec.raw)

        def on_state(self, msg) -> None:
            tick = codec.state_tick(msg)
            self.command_pub.publish(codec.command(tick))
            self.state_pub.publish(codec.controller_state(tick, self.axis))

    class Recorder(Node):
        def __init__(self):
            super().__init__("recorder", context=context)
            self.writer = open_bag_writer(bag)
            store = typestore()
            for entry in topics.TOPICS:
                if entry.name == topics.DIAGNOSTICS:
                    continue
                connection = self.writer.add_connection(entry.name, entry.type, typestore=store,
                                                        offered_qos_profiles=[bag_qos(entry.name)])
                self.create_subscription(
                    message_class(entry.type), entry.name,
                    lambda data, c=connection: self.writer.write(c, stamp_of_cdr(data), data),
                    topic_qos(entry.name), raw=True)

        def close(self) -> None:
            self.writer.close()

    makers = {"stage": Stage, "planner": Planner, "recorder": Recorder,
              "x_controller": lambda: Controller("x"), "y_controller": lambda: Controller("y")}
    return {name: makers[name]() for name in names}


def spin_until(executor, predicate, seconds: float) -> None:
    """The executor's own C++ loop, woken every 50 ms to look at ``predicate``. This wheel's
    EventsExecutor burns a core and runs no timers without a timeout: always pass one."""
    from rclpy.task import Future
    deadline = time.monotonic() + seconds
    while not predicate() and time.monotonic() < deadline:
        executor.spin_until_future_complete(Future(), timeout_sec=0.05)


def floor_one_process(ticks: int, work: Path, raw: bool = False) -> dict:
    """F0: every node in one process on one EventsExecutor."""
    import rclpy
    from rclpy.experimental import EventsExecutor

    context = rclpy.Context()
    rclpy.init(context=context)
    executor = EventsExecutor(context=context)
    nodes = build_nodes(NODE_NAMES, ticks, work / "bag", context, raw)
    for node in nodes.values():
        executor.add_node(node)
    stage = nodes["stage"]
    try:
        spin_until(executor, lambda: wait_connected(stage), 30.0)
        stage.step()
        spin_until(executor, lambda: stage.finished_at is not None, 600.0)
    finally:
        nodes["recorder"].close()
        for node in nodes.values():
            executor.remove_node(node)
            node.destroy_node()
        executor.shutdown()
        rclpy.shutdown(context=context)
    return result(stage, ticks)


def wait_connected(stage) -> bool:
    from stage_contract import topics
    return (stage.count_subscribers(topics.JOINT_STATES) >= 4
            and stage.count_subscribers(topics.CLOCK) >= 1
            and all(stage.count_publishers(topics.command_topic(a)) >= 1 for a in topics.AXES)
            and all(stage.count_subscribers(topics.controller_state_topic(a)) >= 1
                    for a in topics.AXES)
            and stage.count_publishers(topics.SETPOINT) >= 1)


def result(stage, ticks: int) -> dict:
    if stage.finished_at is None:
        raise RuntimeError(f"the floor graph stopped at tick {stage.tick} of {ticks}")
    seconds = stage.finished_at - stage.started
    return {"ticks": ticks, "seconds": seconds, "tick_us": seconds / ticks * 1e6}


def run_node_process(name: str, ticks: int, bag: str, raw: bool = False) -> None:
    """One node of F0p in this process; the stage prints the result as JSON."""
    import rclpy
    from rclpy.experimental import EventsExecutor

    rclpy.init()
    executor = EventsExecutor()
    node = build_nodes([name], ticks, Path(bag), raw=raw)[name]
    executor.add_node(node)
    try:
        if name == "stage":
            spin_until(executor, lambda: wait_connected(node), 60.0)
            node.step()
            spin_until(executor, lambda: node.finished_at is not None, 600.0)
            print(json.dumps(result(node, ticks)), flush=True)
        else:
            stop = Path(bag).with_suffix(".stop")
            spin_until(executor, stop.exists, 900.0)
    finally:
        if name == "recorder":
            node.close()
        node.destroy_node()
        rclpy.shutdown()


def floor_process_per_node(ticks: int, work: Path, raw: bool = False) -> dict:
    """F0p: each node in its own process, over DDS on this machine."""
    bag = work / "bag"
    children = {}
    for name in NODE_NAMES:
        children[name] = subprocess.Popen(
            [sys.executable, __file__, "--node", name, "--ticks", str(ticks), "--bag", str(bag)]
            + (["--raw"] if raw else []),
            stdout=subprocess.PIPE if name == "stage" else subprocess.DEVNULL, text=True)
    try:
        out, _ = children["stage"].communicate(timeout=900)
    finally:
        bag.with_suffix(".stop").touch()
        for child in children.values():
            try:
                child.wait(timeout=30)
            except subprocess.TimeoutExpired:
                child.kill()
    if children["stage"].returncode != 0:
        raise RuntimeError("the floor's stage process failed")
    return json.loads(out.strip().splitlines()[-1])


def measure_floor(processes: bool, ticks: int, raw: bool = False) -> dict:
    with tempfile.TemporaryDirectory(prefix="xystage-floor-") as work:
        run = floor_process_per_node if processes else floor_one_process
        return run(ticks, Path(work), raw)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=5000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--processes", action="store_true", help="F0p instead of F0")
    parser.add_argument("--raw", action="store_true",
                        help="on raw CDR bytes (raw subscriptions, pre-serialised publishing): "
                             "what the floor's topology costs without message objects")
    parser.add_argument("--node", choices=NODE_NAMES, help=argparse.SUPPRESS)
    parser.add_argument("--bag", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.node:
        run_node_process(args.node, args.ticks, args.bag, args.raw)
        return
    from xy_stage_bringup.ros_env import isolate
    isolate()
    name = ("F0p" if args.processes else "F0") + (" raw" if args.raw else "") \
        + (" (one process per node)" if args.processes else " (one process)")
    costs = [measure_floor(args.processes, args.ticks, args.raw)["tick_us"]
             for _ in range(args.repeats)]
    print(f"{name}: {statistics.median(costs):.0f} us per tick (median of {args.repeats}: "
          + ", ".join(f"{c:.0f}" for c in costs) + f"), {args.ticks} ticks, "
          f"{os.cpu_count()} cores")


if __name__ == "__main__":
    main()
