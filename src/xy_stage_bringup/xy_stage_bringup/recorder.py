"""Recorder node: every topic of a run into a rosbag2 MCAP bag, from the raw CDR bytes.

Subscribes to every topic of ``stage_contract.topics.TOPICS`` with ``raw=True`` and its
QoS, and writes the received bytes unchanged (no deserialisation on the hot path), with
the offered QoS profiles and the message definitions. The bag timestamp of a message is
its own stamp (t_k), so a lockstep run gives the same bag contents every time.
``close()`` finishes the bag; the entrypoint calls it on SIGINT and SIGTERM too, so an
interrupted run still leaves a readable bag. An existing output path is an error, never
overwritten. An optional ``sink`` (the Rerun stream) gets the raw bytes
of the topics it asks for.

A write that fails (a full disk) does not raise inside the executor: the recorder stops
recording, keeps the error in ``error`` and the run that owns it ends on it. The bag then
stays as it is on disk (a partial bag, without its metadata if closing fails too).
"""
from __future__ import annotations

from pathlib import Path

from rclpy.node import Node

from stage_contract import topics
from stage_contract.ros import message_class, topic_qos
from xy_stage_analysis.bag import bag_qos, stamp_of_cdr, typestore
from xy_stage_analysis.bag_writer import open_bag_writer


class RecorderNode(Node):
    def __init__(self, bag_path: Path, sink=None, **kwargs):
        super().__init__(topics.RECORDER_NODE, **kwargs)
        self.bag_path = Path(bag_path)
        # chunks close when /diagnostics comes: the drives send it in the quiet time after a
        # tick's answers, so a chunk close (0.1-0.5 ms) never sits between a state and them
        self.writer = open_bag_writer(self.bag_path, defer_chunk_close=True)
        self.sink = sink
        self.counts: dict[str, int] = {}
        self.closed = False
        self.error: OSError | None = None   # the first failed write (then nothing more)
        store = typestore()
        self.subscriptions_by_topic = {}
        for entry in topics.TOPICS:
            topic = entry.name
            connection = self.writer.add_connection(topic, entry.type, typestore=store,
                                                    offered_qos_profiles=[bag_qos(topic)])
            wants = sink is not None and topic in sink.topics
            self.subscriptions_by_topic[topic] = self.create_subscription(
                message_class(entry.type), topic, self.recording_callback(connection, topic, wants),
                topic_qos(topic), raw=True)
            self.counts[topic] = 0

    def recording_callback(self, connection, topic: str, to_sink: bool):
        """The raw callback of one topic: its bytes into the bag under their own stamp
        (and to the sink if it asked for the topic). One closure per topic, with what it
        needs at hand: it runs 7 times a tick."""
        write, counts = self.writer.write, self.counts
        quiet = topic == topics.DIAGNOSTICS

        def on_message(data: bytes) -> None:
            if self.closed or self.error is not None:
                return
            try:
                write(connection, stamp_of_cdr(data), data)
                if quiet:
                    self.writer.close_full_chunk()
            except OSError as exc:
                self.fail(exc)
                return
            counts[topic] += 1
            if to_sink:
                self.sink.add(topic, data)
        return on_message

    def publisher_counts(self) -> dict[str, int]:
        return {t: s.get_publisher_count() for t, s in self.subscriptions_by_topic.items()}

    def fail(self, exc: OSError) -> None:
        """Stop recording after a failed write (``close`` still tries to finish the bag)."""
        if self.error is None:
            self.error = exc

    def close(self) -> None:
        """Finish the bag (a failed close is kept in ``error``) and the sink."""
        if not self.closed:
            self.closed = True
            try:
                self.writer.close()
            except OSError as exc:
                self.error = self.error or exc
        if self.sink is not None:
            sink, self.sink = self.sink, None
            sink.close()
