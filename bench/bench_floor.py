"""The floor: what a lockstep tick of the project's graph shape costs in rclpy itself.

    .venv/bin/python bench/bench_floor.py [--ticks 5000] [--repeats 3] [--processes]

A minimal rclpy graph with the project's topology and nothing else:

    stage      -> /clock, /joint_states        (on both commands of the tick before)
    planner    -> /setpoint                    (one per state, 200 ticks ahead)
    controller -> /x/command, /x/controller_state   (and /y/...: on each state)
    recorder   <- all seven topics, raw, written to MCAP with rosbags

The same message types and QoS profiles as the project (``stage_contract.ros``), the same
counts per tick (7 messages, 15 deliveries: recorder 7, each controller state and setpoint,
the stage both commands and the setpoint, the planner the state), the EventsExecutor
spinning in its own C++ loop, and callbacks that only fill and publish typed messages.
F0 is the wall time per tick with every node in one process, F0p with one process per
node. ``bench_graph.py`` measures the project against it in the same run.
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


def build_nodes(names, ticks: int, bag: Path | None, context=None):
    """The floor's nodes of ``names`` (all of them in one process, or one)."""
    from builtin_interfaces.msg import Time
    from rclpy.node import Node
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState

    from stage_contract import topics
    from stage_contract.ros import (CLOCK_QOS, COMMAND_QOS, LATEST_STATE_QOS, SETPOINT_QOS,
                                    STATE_QOS, message_class, topic_qos)
    from stage_interfaces.msg import AxisCommand, ContourSetpoint, ControllerState
    from xy_stage_analysis.bag import bag_qos, stamp_of_cdr, typestore

    def stamp(tick: int) -> Time:
        return Time(sec=tick // 1000, nanosec=(tick % 1000) * 1_000_000)

    class Stage(Node):
        def __init__(self):
            super().__init__("stage", context=context)
            self.clock_pub = self.create_publisher(Clock, topics.CLOCK, CLOCK_QOS)
            self.state_pub = self.create_publisher(JointState, topics.JOINT_STATES, STATE_QOS)
            for axis in topics.AXES:
                self.create_subscription(AxisCommand, topics.command_topic(axis),
                                         lambda m, a=axis: self.on_command(a, m), COMMAND_QOS)
            self.create_subscription(ContourSetpoint, topics.SETPOINT, lambda m: None,
                                     SETPOINT_QOS)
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
            t = stamp(self.tick)
            self.clock_pub.publish(Clock(clock=t))
            msg = JointState(name=["x", "y"], position=[0.0, 0.0], velocity=[0.0, 0.0],
                             effort=[0.0, 0.0])
            msg.header.stamp = t
            self.state_pub.publish(msg)

        def on_command(self, axis: str, msg) -> None:
            if msg.tick != self.tick:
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
                                     LATEST_STATE_QOS)
            self.next_tick = 0
            self.publish_until(WINDOW)

        def publish_until(self, last: int) -> None:
            while self.next_tick <= min(last, ticks):
                msg = ContourSetpoint(tick=self.next_tick, contour="floor")
                msg.header.stamp = stamp(self.next_tick)
                self.pub.publish(msg)
                self.next_tick += 1

        def on_state(self, msg) -> None:
            tick = round((msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec) / 1e6)
            self.publish_until(tick + WINDOW)

    class Controller(Node):
        def __init__(self, axis: str):
            super().__init__("controller", namespace=f"/{axis}", context=context)
            self.axis = axis
            self.command_pub = self.create_publisher(AxisCommand, topics.command_topic(axis),
                                                     COMMAND_QOS)
            self.state_pub = self.create_publisher(
                ControllerState, topics.controller_state_topic(axis), COMMAND_QOS)
            self.create_subscription(ContourSetpoint, topics.SETPOINT, lambda m: None,
                                     SETPOINT_QOS)
            self.create_subscription(JointState, topics.JOINT_STATES, self.on_state,
                                     LATEST_STATE_QOS)

        def on_state(self, msg) -> None:
            tick = round((msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec) / 1e6)
            command = AxisCommand(tick=tick, current=0.0, force=0.0)
            command.header.stamp = msg.header.stamp
            self.command_pub.publish(command)
            state = ControllerState(tick=tick, axis=self.axis, controller="floor")
            state.header.stamp = msg.header.stamp
            self.state_pub.publish(state)

    class Recorder(Node):
        def __init__(self):
            super().__init__("recorder", context=context)
            self.writer = Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP)
            self.writer.open()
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


def floor_one_process(ticks: int, work: Path) -> dict:
    """F0: every node in one process on one EventsExecutor."""
    import rclpy
    from rclpy.experimental import EventsExecutor

    context = rclpy.Context()
    rclpy.init(context=context)
    executor = EventsExecutor(context=context)
    nodes = build_nodes(NODE_NAMES, ticks, work / "bag", context)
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


def run_node_process(name: str, ticks: int, bag: str) -> None:
    """One node of F0p in this process; the stage prints the result as JSON."""
    import rclpy
    from rclpy.experimental import EventsExecutor

    rclpy.init()
    executor = EventsExecutor()
    node = build_nodes([name], ticks, Path(bag))[name]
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


def floor_process_per_node(ticks: int, work: Path) -> dict:
    """F0p: each node in its own process, over DDS on this machine."""
    bag = work / "bag"
    children = {}
    for name in NODE_NAMES:
        children[name] = subprocess.Popen(
            [sys.executable, __file__, "--node", name, "--ticks", str(ticks), "--bag", str(bag)],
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


def measure_floor(processes: bool, ticks: int) -> dict:
    with tempfile.TemporaryDirectory(prefix="xystage-floor-") as work:
        run = floor_process_per_node if processes else floor_one_process
        return run(ticks, Path(work))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=5000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--processes", action="store_true", help="F0p instead of F0")
    parser.add_argument("--node", choices=NODE_NAMES, help=argparse.SUPPRESS)
    parser.add_argument("--bag", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.node:
        run_node_process(args.node, args.ticks, args.bag)
        return
    from xy_stage_bringup.ros_env import isolate
    isolate()
    name = "F0p (one process per node)" if args.processes else "F0 (one process)"
    costs = [measure_floor(args.processes, args.ticks)["tick_us"] for _ in range(args.repeats)]
    print(f"{name}: {statistics.median(costs):.0f} us per tick (median of {args.repeats}: "
          + ", ".join(f"{c:.0f}" for c in costs) + f"), {args.ticks} ticks, "
          f"{os.cpu_count()} cores")


if __name__ == "__main__":
    main()
