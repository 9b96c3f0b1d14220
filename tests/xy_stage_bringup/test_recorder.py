"""The recorder node: what it records from publishers in this process (delivered by
``local_delivery``) and from subscriptions (every other publisher), read back from the bag."""

from stage_contract import topics
from stage_contract.ros import topic_qos
from xy_stage_analysis.bag import read_messages
from xy_stage_bringup.local_delivery import LocalDelivery, connect_publishers
from xy_stage_bringup.recorder import RecorderNode
from stage_interfaces.msg import AxisCommand

from support.ros_harness import command_bytes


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
