"""Intra-process delivery: the per-tick topics between the nodes of one process.

When the graph runs in one process, its nodes hand each other the messages of the topics
they publish directly, as rclcpp's intra-process communication does: the publisher's call
still puts every message on DDS, for every reader outside (``ros2 topic echo``, a bag
recorder, another process), and calls the subscribers in this process with the same CDR
bytes. Their DDS subscriptions to those topics are removed, so nothing is delivered twice.
What it saves is a DDS delivery and an executor event per message and subscriber: 30-65 us
each on a slow 2-core machine, five of them between a drive's state and its commands
(docs/drive_timing.md).

The order is the executor's: first in, first out, each message to its subscribers in the
order they subscribed, and (but for a drive's inputs, below) a subscriber's callback never
runs inside another's. A publish made while nothing is being delivered delivers at once,
in the publisher's call (so the publisher's code after it runs after its subscribers);
one made during a delivery is queued behind the others. Two queues: ``urgent``
subscribers first, ``later`` ones (the recorder, the planner's top-up) only once no
urgent message waits, so that nothing which does not answer the drive sits between its
state and the commands. And one
exception to first in, first out: a drive's inputs (``at_once``: the stage's or the
bridge's command subscriptions) are called in the publisher's call, as a write to a drive
is, so the y controller's command is out before the rest of its callback (its
ControllerState) runs; whatever they publish meanwhile is queued, so they never nest.

A graph that answers itself (lockstep: the stage steps as soon as both commands came,
and publishes the next state) would never return to the executor: after ``budget``
messages the rest is handed to ``defer`` (the executor's ``create_task``), which delivers
it once the executor has run the events queued meanwhile (timers, services, /diagnostics).
While such a continuation is pending, publishes only queue.

A publisher holding a lock its subscribers take must publish after releasing it (the drive
bridge does). ``LocalDelivery`` is plain Python; ``connect_publishers`` and
``connect_subscribers`` do the wiring on rclpy objects (rclpy imported there).
"""
from __future__ import annotations

from collections import deque
from typing import Callable

Callback = Callable[[bytes], object]


class LocalDelivery:
    """The subscribers in this process of each topic, and the queues between them."""

    def __init__(self, defer: Callable[[Callable[[], None]], object] | None = None,
                 budget: int = 256):
        self.at_once: dict[str, list[Callback]] = {}
        self.urgent: dict[str, list[Callback]] = {}
        self.later: dict[str, list[Callback]] = {}
        self.urgent_queue: deque = deque()         # (callbacks, bytes)
        self.later_queue: deque = deque()
        self.defer = defer
        self.budget = budget
        self.delivering = False
        self.continuation_pending = False
        self.published: set[str] = set()          # topics with a publisher here

    # ------------------------------------------------------------------ wiring
    def add_publisher(self, topic: str) -> None:
        self.published.add(topic)
        for subscribers in (self.at_once, self.urgent, self.later):
            subscribers.setdefault(topic, [])

    def subscribe(self, topic: str, callback: Callback, later: bool = False,
                  at_once: bool = False) -> None:
        """``callback(bytes)`` gets every message published on ``topic`` in this process:
        queued (urgent or ``later``), or ``at_once`` in the publisher's call."""
        if topic not in self.published:
            raise ValueError(f"{topic}: no publisher in this process to deliver from")
        if later and at_once:
            raise ValueError(f"{topic}: a subscriber is called later or at once, not both")
        kind = self.at_once if at_once else self.later if later else self.urgent
        kind[topic].append(callback)

    # ------------------------------------------------------------------ delivery
    def deliver(self, topic: str, data: bytes) -> None:
        """A message just published on ``topic``: to its subscribers here."""
        now, urgent, later = self.at_once[topic], self.urgent[topic], self.later[topic]
        if urgent:
            self.urgent_queue.append((urgent, data))
        if later:
            self.later_queue.append((later, data))
        if now:
            delivering, self.delivering = self.delivering, True   # what they publish: queued
            try:
                for callback in now:
                    callback(data)
            finally:
                self.delivering = delivering
        if not self.delivering and not self.continuation_pending:
            self.run()

    def run(self) -> None:
        """Deliver what is queued, urgent first, at most ``budget`` messages; the rest is
        deferred (or, without ``defer``, delivered too)."""
        self.continuation_pending = False
        self.delivering = True
        urgent_queue, later_queue = self.urgent_queue, self.later_queue
        left = self.budget
        try:
            while True:
                if urgent_queue:
                    callbacks, data = urgent_queue.popleft()
                elif later_queue:
                    callbacks, data = later_queue.popleft()
                else:
                    return
                for callback in callbacks:
                    callback(data)
                left -= 1
                if left == 0 and self.defer is not None:
                    break
        finally:
            self.delivering = False
            # after ``budget`` messages, or a callback that raised (as the executor would,
            # the others still get theirs)
            if (urgent_queue or later_queue) and self.defer is not None:
                self.continuation_pending = True
                self.defer(self.run)

    def close(self, keep=()) -> None:
        """No more deliveries here (the run is over; publishes still go out on DDS). What
        is still queued goes to the callbacks in ``keep`` alone (the recorder's, so the bag
        holds every message that went out), in order; the rest is dropped: a node that got
        it now would only answer it."""
        keep = set(keep)
        queued = list(self.later_queue)
        self.urgent_queue.clear()
        self.later_queue.clear()
        for subscribers in (self.at_once, self.urgent, self.later):
            for topic in subscribers:
                subscribers[topic] = []
        for callbacks, data in queued:
            for callback in callbacks:
                if callback in keep:
                    callback(data)

    @property
    def idle(self) -> bool:
        return not (self.urgent_queue or self.later_queue or self.delivering)


def connect_publishers(local: LocalDelivery, nodes, recorded: set[str]) -> None:
    """Every plain publisher of ``nodes`` on a topic of ``recorded`` also delivers here.

    Bytes go straight to the publisher handle's ``publish_raw`` (what rclpy's ``publish``
    calls for bytes after its type checks and the guard against a concurrent destroy,
    ~2 us a call: the graph's publishers live until nothing spins any more); a typed
    message (lifecycle transitions, the rare case) is published as before and serialised
    for the subscribers here. A LifecyclePublisher is left alone: it may drop what it is
    given, and its subscribers then hear it on DDS."""
    # rclpy here, not at the top: graph.py imports this module, and every xystage command
    # imports graph.py, the ones without ROS too
    from rclpy.publisher import Publisher
    from rclpy.serialization import serialize_message

    for node in nodes:
        for publisher in node.publishers:
            topic = publisher.topic_name
            if topic not in recorded or type(publisher) is not Publisher:
                continue
            local.add_publisher(topic)
            publish, publish_raw, deliver = (publisher.publish, publisher.handle.publish_raw,
                                             local.deliver)

            def publish_here(msg, topic=topic, publish=publish, publish_raw=publish_raw,
                             deliver=deliver) -> None:
                if type(msg) is bytes:
                    publish_raw(msg)
                    deliver(topic, msg)
                else:
                    publish(msg)
                    deliver(topic, serialize_message(msg))

            publisher.publish = publish_here
            publisher.delivers_here = True


def connect_subscribers(local: LocalDelivery, nodes, later=frozenset(), at_once=frozenset()
                        ) -> list[str]:
    """Every raw subscription of ``nodes`` to a topic published here becomes a local one:
    its callback subscribes to ``local`` and the DDS subscription is destroyed (nothing
    twice). ``later`` and ``at_once``: (node's full name, topic) pairs delivered after the
    urgent ones, or in the publisher's call. Typed subscriptions stay on DDS. Returns the
    topics connected, as ``node:topic``."""
    connected = []
    for node in nodes:
        name = node.get_fully_qualified_name()
        for subscription in list(node.subscriptions):
            topic = subscription.topic_name
            if topic not in local.published or not subscription.raw:
                continue
            local.subscribe(topic, subscription.callback, later=(name, topic) in later,
                            at_once=(name, topic) in at_once)
            node.destroy_subscription(subscription)
            connected.append(f"{name}:{topic}")
    return connected
