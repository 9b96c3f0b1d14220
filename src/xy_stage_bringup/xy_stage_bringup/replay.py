"""Replay a recorded bag on its original topics (raw CDR, the recorded QoS and stamps).

    xystage replay BAG_OR_RUN [--rate R | --fast] [--topics /joint_states,/setpoint] [--loop]

Messages go out in the bag's order, paced by their bag timestamps: at real speed
(``rate`` 1), faster or slower (``rate`` R), or as fast as possible (``rate`` 0; ROS 2 has
no back-pressure, so a subscriber slower than that loses the oldest messages beyond its
QoS depth). The recorded ``/clock`` is replayed like any topic, so ``use_sim_time`` tools
follow it.
"""
from __future__ import annotations

import math
import signal
import sys
import time
from pathlib import Path

import rclpy
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from stage_contract.ros import UnknownMessageType, message_class, topic_qos
from xy_stage_analysis.bag import BagError, BagReader
from xy_stage_analysis.runs import run_folder
from xy_stage_bringup.ros_env import isolate, requested_domain


def publisher_class(type_name: str):
    """The rclpy message class of a type recorded in the bag (``ros.message_class``)."""
    try:
        return message_class(type_name)
    except UnknownMessageType as exc:
        raise BagError(f"{exc}, in the bag: it cannot be published") from exc


def qos_of(connection):
    """The QoS the bag recorded as offered for this topic (else the topic table's)."""
    offered = getattr(connection.ext, "offered_qos_profiles", None) or []
    if offered:
        q = offered[0]
        return QoSProfile(history=HistoryPolicy(q.history.value), depth=max(int(q.depth), 1),
                          reliability=ReliabilityPolicy(q.reliability.value),
                          durability=DurabilityPolicy(q.durability.value))
    return topic_qos(connection.topic)


def check_rate(rate: float) -> float:
    """A replay speed factor: finite and > 0, or 0 for as fast as possible (``--fast``)."""
    if not (math.isfinite(rate) and rate >= 0):
        raise ValueError(f"rate must be a finite number > 0 (or 0: as fast as possible), "
                         f"got {rate}")
    return rate


def bag_of(path: Path) -> Path:
    """The bag to read: the ``bag/`` of a run folder (``runs.run_folder``), else ``path``."""
    folder = run_folder(path)
    return Path(path) if folder is None else folder[1]


def replay(bag: Path, rate: float = 1.0, topics: list[str] | None = None, loop: bool = False,
           node=None, spin=None, stop=lambda: False, wait_for_subscribers: float = 0.0) -> int:
    """Publish the bag's messages; returns how many were sent. ``bag``: a bag or a run
    folder; ``node``: the rclpy node to publish from (created by the caller);
    ``spin(seconds)``: called while waiting; ``stop()``: polled at least every 10 ms, true
    ends the replay; ``wait_for_subscribers``: first wait up to this long until every topic
    has one."""
    check_rate(rate)
    bag = bag_of(bag)
    reader = BagReader(bag)
    if reader.truncated:
        print(f"xystage replay: warning: {bag}: {reader.note}", file=sys.stderr)
    try:
        connections = [c for c in reader.connections if topics is None or c.topic in topics]
        missing = sorted(set(topics or []) - {c.topic for c in reader.connections})
        if missing:
            raise BagError(f"{bag}: no such topic in the bag: {', '.join(missing)} (it has: "
                           f"{', '.join(sorted(c.topic for c in reader.connections))})")
        publishers = {c.id: node.create_publisher(publisher_class(c.msgtype), c.topic, qos_of(c))
                      for c in connections}
        deadline = time.monotonic() + wait_for_subscribers
        while time.monotonic() < deadline and \
                any(p.get_subscription_count() == 0 for p in publishers.values()):
            spin(0.01) if spin is not None else time.sleep(0.01)
        settle = time.monotonic() + (0.5 if wait_for_subscribers else 0.0)
        while time.monotonic() < settle:      # discovery completes on the subscriber side too
            spin(0.01) if spin is not None else time.sleep(0.01)
        sent = 0
        while True:
            first_stamp = None
            start = time.monotonic()
            sent_before = sent
            for connection, timestamp, data in reader.messages(connections=connections):
                if stop():
                    return sent
                if first_stamp is None:
                    first_stamp = timestamp
                if rate > 0:
                    due = start + (timestamp - first_stamp) / 1e9 / rate
                    while time.monotonic() < due:
                        if stop():
                            return sent
                        if spin is not None:
                            spin(min(0.01, due - time.monotonic()))
                        else:
                            time.sleep(max(0.0, min(0.01, due - time.monotonic())))
                publishers[connection.id].publish(bytes(data))
                sent += 1
                if rate <= 0 and spin is not None and sent % 5 == 0:
                    spin(0.0)        # let subscribers in this process drain (ROS 2 has no
                                     # back-pressure: a slow subscriber loses old messages)
            if sent == sent_before:
                raise BagError(f"{bag}: no messages to replay on "
                               f"{', '.join(sorted(c.topic for c in connections)) or 'any topic'}")
            if not loop:
                return sent
    finally:
        reader.close()


def cmd_replay(args) -> int:
    try:
        rate = 0.0 if args.fast else check_rate(1.0 if args.rate is None else args.rate)
        selected = None
        if args.topics is not None:
            selected = [t.strip() for t in args.topics.split(",")]
            if not all(selected):
                raise ValueError(f"--topics {args.topics!r}: give topic names separated by "
                                 "commas, e.g. /joint_states,/setpoint")
    except ValueError as exc:
        print(f"xystage: error: {exc}", file=sys.stderr)
        return 2
    # the domain the user's ROS tools listen on: --domain-id, else ROS_DOMAIN_ID, else a free
    # one (an id Fast DDS cannot use, from either, is refused: DomainError, exit 2)
    domain, _ = requested_domain(args.domain_id)
    domain = isolate(domain, args.discovery_range)
    print(f"replaying {args.bag} on ROS_DOMAIN_ID={domain}, discovery {args.discovery_range}",
          flush=True)
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    stopping = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stopping.append(True))
    node = rclpy.create_node("replay")
    try:
        sent = replay(Path(args.bag), rate, selected, args.loop,
                      node=node, stop=lambda: bool(stopping), wait_for_subscribers=1.0)
        if stopping:
            print(f"interrupted: replayed {sent} messages from {args.bag}")
            return 1
        print(f"replayed {sent} messages from {args.bag}")
        return 0
    except BagError as exc:
        print(f"xystage: error: {exc}", file=sys.stderr)
        return 2
    finally:
        node.destroy_node()
        rclpy.shutdown()


