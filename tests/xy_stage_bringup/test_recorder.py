"""The recorder node: what it records from publishers in this process (delivered by
``local_delivery``) and from subscriptions (every other publisher), read back from the bag."""
import pytest

from stage_contract import cdr, topics
from stage_contract.ros import topic_qos
from xy_stage_analysis.bag import read_messages
from xy_stage_bringup.local_delivery import LocalDelivery, connect_publishers
import os

from xy_stage_bringup.recorder import RECORDING_DEPTH, RecorderNode, RecorderThread
from stage_interfaces.msg import AxisCommand

from support.ros_harness import Harness


@pytest.fixture
def ros():
    harness = Harness()
    yield harness
    harness.close()


def command_bytes(tick: int) -> bytes:
    return cdr.CommandEncoder().encode(tick * 1_000_000, tick, 0.25 * tick, 0.5 * tick)


def here_delivery(*nodes) -> LocalDelivery:
    local = LocalDelivery()
    connect_publishers(local, nodes, {t.name for t in topics.TOPICS})
    return local


def test_topics_published_here_are_not_subscribed_and_both_ways_end_in_the_bag(ros, tmp_path):
    here = ros.node("here")
    command_pub = here.create_publisher(AxisCommand, topics.command_topic("x"),
                                        topic_qos(topics.command_topic("x")))
    recorder = ros.add(RecorderNode, bag_path=tmp_path / "bag", local=here_delivery(here))
    elsewhere = ros.node("elsewhere")                 # not here: reaches it on DDS
    other_pub = elsewhere.create_publisher(AxisCommand, topics.command_topic("y"),
                                           topic_qos(topics.command_topic("y")))
    assert recorder.local_topics == {topics.command_topic("x")}
    assert set(recorder.subscriptions_by_topic) == ({t.name for t in topics.TOPICS}
                                                    - recorder.local_topics)
    assert ros.spin_until(lambda: other_pub.get_subscription_count() == 1)
    assert recorder.publisher_counts()[topics.command_topic("x")] == 1   # here, still counted
    for tick in range(5):
        command_pub.publish(command_bytes(tick))
        other_pub.publish(command_bytes(100 + tick))
    assert ros.spin_until(lambda: recorder.counts[topics.command_topic("y")] == 5)
    assert recorder.counts[topics.command_topic("x")] == 5
    recorder.close()
    by_topic = {}
    for topic, stamp, message in read_messages(tmp_path / "bag"):
        by_topic.setdefault(topic, []).append((stamp, message.tick))
    assert by_topic[topics.command_topic("x")] == [(t * 1_000_000, t) for t in range(5)]
    assert by_topic[topics.command_topic("y")] == [((100 + t) * 1_000_000, 100 + t)
                                                   for t in range(5)]
    command_pub.publish(command_bytes(9))             # after close: published, not recorded
    assert recorder.counts[topics.command_topic("x")] == 5


def test_a_full_chunk_closes_after_diagnostics_once_the_executor_gets_to_it(ros, tmp_path):
    """The chunk close waits for the executor (a guard condition), not in the publish of
    the report: after it, the bag's chunks hold every message written before."""
    from stage_contract import cdr as codec
    from diagnostic_msgs.msg import DiagnosticArray
    here = ros.node("drive")
    commands = here.create_publisher(AxisCommand, topics.command_topic("x"),
                                     topic_qos(topics.command_topic("x")))
    reports = here.create_publisher(DiagnosticArray, topics.DIAGNOSTICS,
                                    topic_qos(topics.DIAGNOSTICS))
    recorder = ros.add(RecorderNode, bag_path=tmp_path / "bag", local=here_delivery(here))
    for tick in range(1500):                          # > 64 KiB of commands
        commands.publish(command_bytes(tick))
    storage = recorder.writer.storage
    assert storage.chunk.bio.tell() > 64 * 1024 and not storage.chunks   # deferred: still open
    reports.publish(codec.encode_diagnostics(1500 * 1_000_000, [(0, "drive", "ok", "hw", {})]))
    assert not storage.chunks                         # not in the publisher's call
    assert ros.spin_until(lambda: len(storage.chunks) == 1)
    assert storage.chunk.bio.tell() == 0
    recorder.close()
    assert [m.tick for t, _, m in read_messages(tmp_path / "bag")
            if t == topics.command_topic("x")] == list(range(1500))


def test_a_lifecycle_publisher_is_subscribed(ros, tmp_path):
    """A LifecyclePublisher drops what it is given while inactive: the recorder must see
    what went out, so it subscribes to it instead."""
    from rclpy.lifecycle import LifecycleNode
    managed = ros.add(LifecycleNode, node_name="managed")
    managed.create_lifecycle_publisher(AxisCommand, topics.command_topic("x"),
                                       topic_qos(topics.command_topic("x")))
    recorder = ros.add(RecorderNode, bag_path=tmp_path / "bag", local=here_delivery(managed))
    assert topics.command_topic("x") not in recorder.local_topics
    assert topics.command_topic("x") in recorder.subscriptions_by_topic
    recorder.close()


def test_its_own_thread_records_below_the_nodes_priority_and_keeps_a_deep_history(ros, tmp_path):
    """One process per node: the recorder on a thread of its own at nice +3 records what
    a node of the same process publishes on DDS while the caller's thread keeps its
    priority; its subscriptions keep RECORDING_DEPTH messages, so a burst of 600 commands
    published before it runs at all is recorded whole."""
    topic = topics.command_topic("x")
    node = ros.node("elsewhere")
    command_pub = node.create_publisher(AxisCommand, topic, topic_qos(topic))
    recorder = RecorderNode(tmp_path / "bag", context=ros.context)   # not in ros's executor
    assert recorder.subscriptions_by_topic[topic].qos_profile.depth == RECORDING_DEPTH
    assert ros.spin_until(lambda: command_pub.get_subscription_count() == 1)
    for tick in range(600):
        command_pub.publish(command_bytes(tick))
    caller = os.getpriority(os.PRIO_PROCESS, 0)
    thread = RecorderThread(recorder, niceness=3)
    try:
        assert ros.spin_until(lambda: recorder.counts[topic] == 600, timeout=20)
        assert thread.refused is None
        assert os.getpriority(os.PRIO_PROCESS, thread.thread.native_id) == min(19, caller + 3)
        assert os.getpriority(os.PRIO_PROCESS, 0) == caller
    finally:
        thread.stop()
    assert not thread.thread.is_alive()
    assert thread.failure is None
    recorder.close()
    recorder.destroy_node()
    assert [m.tick for t, _, m in read_messages(tmp_path / "bag") if t == topic] == list(range(600))


def test_a_callback_that_raises_ends_its_thread_and_is_kept(ros, tmp_path):
    topic = topics.command_topic("x")
    node = ros.node("elsewhere")
    command_pub = node.create_publisher(AxisCommand, topic, topic_qos(topic))
    recorder = RecorderNode(tmp_path / "bag", context=ros.context)

    def broken(data):
        raise RuntimeError("a broken recording callback")

    recorder.subscriptions_by_topic[topic].callback = broken
    assert ros.spin_until(lambda: command_pub.get_subscription_count() == 1)
    thread = RecorderThread(recorder, niceness=1)
    try:
        command_pub.publish(command_bytes(1))
        assert ros.spin_until(lambda: not thread.thread.is_alive(), timeout=10)
        assert isinstance(thread.failure, RuntimeError)
    finally:
        thread.stop()
        recorder.close()
        recorder.destroy_node()
