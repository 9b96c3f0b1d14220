"""Recorder node: every topic of a run into a rosbag2 MCAP bag, from the raw CDR bytes.

Records every topic of ``stage_contract.topics.TOPICS`` and writes the bytes unchanged (no
deserialisation on the hot path), with the offered QoS profiles and the message
definitions. The bag timestamp of a message is its own stamp (t_k), so a lockstep run
gives the same bag contents every time. How the bytes reach it:

- **Publishers in this process** (``local``: the graph's own nodes when it runs in one
  process, wired by ``local_delivery``): their messages reach it from the publisher's
  call, as a rosbag2 recorder composed into the same process gets its messages by
  intra-process delivery, after the messages that answer the drive (``later``). The
  topics still go out on DDS (``ros2 topic echo`` sees the same messages); what is saved
  is a DDS delivery and an executor event per message, 7 a tick, on the one thread that
  runs the graph.
- **Every other topic** (all of them when the nodes run in processes of their own): a
  raw subscription with the topic's QoS.

``close()`` finishes the bag; the entrypoint calls it on SIGINT and SIGTERM too, so an
interrupted run still leaves a readable bag. An existing output path is an error, never
overwritten. An optional ``sink`` (the Rerun stream) gets the raw bytes of the topics it
asks for. ``publisher_counts()`` counts every publisher of each topic on the graph, in
this process or not, for the run's checks.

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
    def __init__(self, bag_path: Path, sink=None, local=None, **kwargs):
        super().__init__(topics.RECORDER_NODE, **kwargs)
        self.bag_path = Path(bag_path)
        # chunks close after /diagnostics came: the drives send it in the quiet time after a
        # tick's answers, so a chunk close (0.1-0.5 ms) never sits between a state and them.
        # Not in the publisher's call (a drive here publishes it from its own callback):
        # a task of the executor, which runs it after the events queued before it (this
        # rclpy's EventsExecutor has no guard conditions)
        self.writer = open_bag_writer(self.bag_path, defer_chunk_close=True)
        self.sink = sink
        self.counts: dict[str, int] = {}
        self.closed = False
        self.error: OSError | None = None   # the first failed write (then nothing more)
        store = typestore()
        self.record = {}                    # topic -> its recording callback (bytes)
        for entry in topics.TOPICS:
            connection = self.writer.add_connection(entry.name, entry.type, typestore=store,
                                                    offered_qos_profiles=[bag_qos(entry.name)])
            wants = sink is not None and entry.name in sink.topics
            self.record[entry.name] = self.recording_callback(connection, entry.name, wants)
            self.counts[entry.name] = 0
        # topics published in this process: delivered by ``local`` (no DDS subscription)
        self.local_topics: set[str] = set()
        if local is not None:
            for topic, record in self.record.items():
                if topic in local.published:
                    local.subscribe(topic, record, later=True)
                    self.local_topics.add(topic)
        self.subscriptions_by_topic = {
            entry.name: self.create_subscription(message_class(entry.type), entry.name,
                                                 self.record[entry.name],
                                                 topic_qos(entry.name), raw=True)
            for entry in topics.TOPICS if entry.name not in self.local_topics}

    def recording_callback(self, connection, topic: str, to_sink: bool):
        """What records one topic's messages (CDR bytes): into the bag under their own stamp,
        and to the sink if it asked for the topic. One closure per topic, with what it
        needs at hand: it runs 7 times a tick."""
        write, counts = self.writer.write, self.counts
        quiet = topic == topics.DIAGNOSTICS

        def on_message(data: bytes) -> None:
            if self.closed or self.error is not None:
                return
            try:
                write(connection, stamp_of_cdr(data), data)
            except OSError as exc:
                self.fail(exc)
                return
            if quiet:
                self.close_chunk_soon()
            counts[topic] += 1
            if to_sink:
                self.sink.add(topic, data)
        return on_message

    def publisher_counts(self) -> dict[str, int]:
        """Publishers of each recorded topic on the graph (this process's and others')."""
        return {topic: self.count_publishers(topic) for topic in self.record}

    def close_chunk_soon(self) -> None:
        """Close the open chunk if it is full, once the executor has run what is queued
        (at once when this node is not in an executor)."""
        executor = self.executor
        if executor is None:
            self.close_full_chunk()
        else:
            executor.create_task(self.close_full_chunk)

    def close_full_chunk(self) -> None:
        """Close the open chunk if it is full (deferred: ``close_chunk_soon``)."""
        if self.closed or self.error is not None:
            return
        try:
            self.writer.close_full_chunk()
        except OSError as exc:
            self.fail(exc)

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
