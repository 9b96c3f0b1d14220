"""The project's bag writer (xy_stage_analysis.bag_writer) against rosbags' own ``Writer``:
the same bytes, readable with rosbags and with the mcap package, chunks of about
CHUNK_BYTES, and rosbags' errors. It subclasses rosbags internals, so these tests are what
catches a rosbags update that changes them."""
import random
import re
import struct
from importlib.metadata import version
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.records import Chunk, MessageIndex
from mcap.stream_reader import StreamReader
from rosbags.rosbag2 import CompressionFormat, CompressionMode, Reader, StoragePlugin, Writer
from rosbags.rosbag2 import WriterError
from rosbags.rosbag2.storage_mcap import McapWriter

from stage_contract import topics
from xy_stage_analysis.bag import bag_qos, typestore
from xy_stage_analysis.bag_writer import (
    CHUNK_BYTES,
    MAX_CHUNK_BYTES,
    MESSAGE_HEADER,
    BagWriter,
    open_bag_writer,
)

REQUIREMENTS = Path(__file__).resolve().parents[2] / "requirements.txt"
RECORDED = [t for t in topics.TOPICS if t.name != topics.DIAGNOSTICS]


class RosbagsMcapAtChunkBytes(McapWriter):
    """rosbags' own MCAP writer and chunk close, closing its chunks at CHUNK_BYTES (its
    own threshold, 1 MiB, is never reached then): the reference for many chunks."""

    def write(self, connection, timestamp, data):
        super().write(connection, timestamp, data)
        if self.chunk.bio.tell() > CHUNK_BYTES:
            self.close_chunk()


class RosbagsWriterAtChunkBytes(Writer):
    STORAGE_PLUGINS = {**Writer.STORAGE_PLUGINS, StoragePlugin.MCAP: RosbagsMcapAtChunkBytes}


class RosbagsMcapDeferred(McapWriter):
    """rosbags' own MCAP writer and chunk close with the lean writer's deferral: a chunk
    past CHUNK_BYTES closes at ``close_full_chunk()``, or past MAX_CHUNK_BYTES."""

    defer_chunk_close = True

    def write(self, connection, timestamp, data):
        super().write(connection, timestamp, data)
        if self.chunk.bio.tell() > MAX_CHUNK_BYTES:
            self.close_chunk()

    def close_full_chunk(self):
        if self.chunk.bio.tell() > CHUNK_BYTES:
            self.close_chunk()


class RosbagsWriterDeferred(Writer):
    STORAGE_PLUGINS = {**Writer.STORAGE_PLUGINS, StoragePlugin.MCAP: RosbagsMcapDeferred}


def assert_same_bags(ours: Path, theirs: Path) -> None:
    assert mcap_file(ours).read_bytes() == mcap_file(theirs).read_bytes()
    assert (ours / "metadata.yaml").read_text() == (theirs / "metadata.yaml").read_text()


def run_messages(count: int, large: bool = True, seed: int = 1):
    """(topic, timestamp, data) of ``count`` messages, seven topics in turn as a run writes
    them: sizes from 0 bytes to a few hundred, with ``large`` now and then a large one
    (12 KB, and one larger than a chunk), the setpoints stamped 200 ticks ahead (out of
    time order)."""
    rng = random.Random(seed)
    messages = []
    for i in range(count):
        entry = RECORDED[i % len(RECORDED)]
        tick = i // len(RECORDED)
        size = rng.choice((0, 12, 44, 86, 108, 148, rng.randrange(300)))
        if large and i % 997 == 996:
            size = 12_000
        if large and i == count // 2:
            size = CHUNK_BYTES + 5000
        ahead = 200 if entry.name == topics.SETPOINT else 0
        messages.append((entry.name, (tick + ahead) * 1_000_000, rng.randbytes(size)))
    return messages


def write_bag(writer_class, path: Path, messages, compression=CompressionMode.NONE,
              defer_chunk_close=False, quiet_every=0) -> Path:
    """The bag of ``messages``; with ``defer_chunk_close``, ``close_full_chunk()`` after
    every ``quiet_every`` messages and ``close_chunk()`` after the last one (``close()``
    then finds the open chunk empty; without, it closes the last chunk)."""
    store = typestore()
    writer = writer_class(path, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.set_compression(compression, CompressionFormat.ZSTD)
    writer.open()
    if defer_chunk_close:
        writer.storage.defer_chunk_close = True     # (rosbags' deferring twin always defers)
    connections = {t.name: writer.add_connection(t.name, t.type, typestore=store,
                                                 offered_qos_profiles=[bag_qos(t.name)])
                   for t in RECORDED}
    for i, (topic, timestamp, data) in enumerate(messages, start=1):
        writer.write(connections[topic], timestamp, data)
        if defer_chunk_close and i % quiet_every == 0:
            writer.storage.close_full_chunk()
    if defer_chunk_close:
        writer.storage.close_chunk()
        assert writer.storage.chunk.bio.tell() == 0
    writer.close()
    return path


def mcap_file(bag: Path) -> Path:
    return bag / f"{bag.name}.mcap"


def chunks_of(path: Path) -> list[Chunk]:
    with path.open("rb") as f:
        return [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]


def test_rosbags_is_the_pinned_version():
    """The lean writer was checked against this rosbags: another one must be checked anew
    (the byte comparisons below would tell)."""
    pinned = re.search(r"^rosbags==(\S+)$", REQUIREMENTS.read_text(), re.M).group(1)
    assert version("rosbags") == pinned


def test_a_bag_of_one_chunk_equals_rosbags_byte_for_byte(tmp_path):
    messages = run_messages(300, large=False)
    assert sum(len(d) for _, _, d in messages) < CHUNK_BYTES / 2
    # the same bag name: it is in metadata.yaml and in the MCAP's metadata record
    ours = write_bag(BagWriter, tmp_path / "ours" / "bag", messages)
    theirs = write_bag(Writer, tmp_path / "theirs" / "bag", messages)
    data = mcap_file(ours).read_bytes()
    assert len(chunks_of(mcap_file(ours))) == 1
    # the one varying part of a bag is the library string in the MCAP header: rosbags'
    # version, the same for both writers (BagWriter keeps rosbags' header)
    assert f"rosbags-{version('rosbags')}".encode() in data[:64]
    assert data == mcap_file(theirs).read_bytes()
    assert (ours / "metadata.yaml").read_text() == (theirs / "metadata.yaml").read_text()


def test_a_bag_of_many_chunks_equals_rosbags_with_the_same_chunk_size(tmp_path):
    messages = run_messages(20_000)
    ours = write_bag(BagWriter, tmp_path / "ours" / "bag", messages)
    theirs = write_bag(RosbagsWriterAtChunkBytes, tmp_path / "theirs" / "bag", messages)
    assert len(chunks_of(mcap_file(ours))) > 20
    assert_same_bags(ours, theirs)


def sparse_messages():
    """Messages where a chunk lacks channels: /clock in every tick, /joint_states only in
    the first 300 ticks, a chunk of /clock alone (a message larger than a chunk), then
    /clock alone for several chunks; the other topics have a connection and no message."""
    clock, joints = RECORDED[0].name, RECORDED[1].name
    assert (clock, joints) == (topics.CLOCK, topics.JOINT_STATES)
    rng = random.Random(2)
    messages = []
    for tick in range(6000):
        messages.append((clock, tick * 1_000_000, rng.randbytes(rng.randrange(100))))
        if tick < 300:
            messages.append((joints, tick * 1_000_000 + 5, rng.randbytes(108)))
        if tick == 1000:
            messages.append((clock, tick * 1_000_000 + 7, rng.randbytes(CHUNK_BYTES + 1)))
    return messages


def test_chunks_without_some_channels_equal_rosbags(tmp_path):
    """A message index record only for the channels with messages in the chunk, in the
    order of their first message; none for a connection without messages."""
    messages = sparse_messages()
    ours = write_bag(BagWriter, tmp_path / "ours" / "bag", messages)
    theirs = write_bag(RosbagsWriterAtChunkBytes, tmp_path / "theirs" / "bag", messages)
    with mcap_file(ours).open("rb") as f:
        records = list(StreamReader(f, emit_chunks=True).records)
    indexed = [r.channel_id for r in records if isinstance(r, MessageIndex)]
    chunks = sum(isinstance(r, Chunk) for r in records)
    assert chunks > 5 and len(set(indexed)) == 2 and chunks < len(indexed) < 2 * chunks
    assert_same_bags(ours, theirs)


@pytest.mark.parametrize("quiet_every", [7, 700, 10_000])
def test_deferred_chunk_closes_equal_rosbags_closing_at_the_same_moments(tmp_path,
                                                                         quiet_every):
    """close_full_chunk() every tick (7 messages), every 100 ticks, and so rarely that
    chunks close at MAX_CHUNK_BYTES: the bytes of rosbags' close at the same moments, and
    close() after the last chunk closed writes no empty chunk."""
    messages = run_messages(20_000)
    ours = write_bag(BagWriter, tmp_path / "ours" / "bag", messages,
                     defer_chunk_close=True, quiet_every=quiet_every)
    theirs = write_bag(RosbagsWriterDeferred, tmp_path / "theirs" / "bag", messages,
                       defer_chunk_close=True, quiet_every=quiet_every)
    assert len(chunks_of(mcap_file(ours))) > 1
    assert_same_bags(ours, theirs)


def test_storage_compressed_chunks_equal_rosbags(tmp_path):
    """zstd chunks (rosbags' storage compression): the compressor gets the chunk's buffer."""
    messages = run_messages(5000)
    ours = write_bag(BagWriter, tmp_path / "ours" / "bag", messages,
                     compression=CompressionMode.STORAGE)
    theirs = write_bag(RosbagsWriterAtChunkBytes, tmp_path / "theirs" / "bag", messages,
                       compression=CompressionMode.STORAGE)
    assert {c.compression for c in chunks_of(mcap_file(ours))} == {"zstd"}
    assert len(chunks_of(mcap_file(ours))) > 3
    assert_same_bags(ours, theirs)


@pytest.fixture(scope="module")
def many_chunks(tmp_path_factory):
    messages = run_messages(20_000)
    return write_bag(BagWriter, tmp_path_factory.mktemp("bag") / "bag", messages), messages


def test_rosbags_reads_every_message_connection_and_timestamp(many_chunks):
    bag, messages = many_chunks
    with Reader(bag) as reader:
        assert [(c.topic, c.msgtype, c.ext.offered_qos_profiles) for c in reader.connections] \
            == [(t.name, t.type, [bag_qos(t.name)]) for t in RECORDED]
        store = typestore()
        for c in reader.connections:
            assert c.digest == store.hash_rihs01(c.msgtype)
            assert c.msgcount == sum(1 for m in messages if m[0] == c.topic)
        assert reader.message_count == len(messages)
        assert reader.start_time == min(t for _, t, _ in messages)
        assert reader.end_time == max(t for _, t, _ in messages) + 1
        got = [(c.topic, t, bytes(d)) for c, t, d in reader.messages()]
        assert [t for _, t, _ in got] == sorted(t for _, t, _ in got)   # in time order
        assert sorted(got) == sorted(messages)
        # a time window: rosbags picks the chunks by their index's time span
        start, stop = 1_000_000_000, 1_300_000_000
        window = [(c.topic, t, bytes(d)) for c, t, d in reader.messages(start=start, stop=stop)]
        assert sorted(window) == sorted(m for m in messages if start <= m[1] < stop)
        assert window


def test_the_mcap_package_reads_it_with_its_summary_and_indexes(many_chunks):
    bag, messages = many_chunks
    with mcap_file(bag).open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary.statistics.message_count == len(messages)
        assert summary.statistics.chunk_count == len(summary.chunk_indexes) > 1
        by_id = {c.id: c.topic for c in summary.channels.values()}
        assert {by_id[cid]: n for cid, n in summary.statistics.channel_message_counts.items()} \
            == {t.name: sum(1 for m in messages if m[0] == t.name) for t in RECORDED}
        assert summary.statistics.message_start_time == min(t for _, t, _ in messages)
        assert summary.statistics.message_end_time == max(t for _, t, _ in messages)
        # in file order the messages are exactly as written, through the chunk indexes
        got = [(channel.topic, m.log_time, m.publish_time, m.data)
               for _, channel, m in reader.iter_messages(log_time_order=False)]
    assert got == [(topic, t, t, data) for topic, t, data in messages]


def test_every_message_index_entry_points_at_its_message(many_chunks):
    bag, messages = many_chunks
    entries, chunk = 0, None
    with mcap_file(bag).open("rb") as f:
        for record in StreamReader(f, emit_chunks=True).records:
            if isinstance(record, Chunk):
                chunk = record
                assert chunk.compression == "" and len(chunk.data) == chunk.uncompressed_size
            elif isinstance(record, MessageIndex):
                for log_time, offset in record.records:
                    opcode, _, channel_id, _, stamp, _ = MESSAGE_HEADER.unpack_from(chunk.data,
                                                                                   offset)
                    assert (opcode, channel_id, stamp) == (0x05, record.channel_id, log_time)
                    assert chunk.message_start_time <= log_time <= chunk.message_end_time
                    entries += 1
    assert entries == len(messages)


def test_chunks_hold_about_chunk_bytes(many_chunks):
    bag, messages = many_chunks
    largest_record = MESSAGE_HEADER.size + max(len(d) for _, _, d in messages)
    sizes = [c.uncompressed_size for c in chunks_of(mcap_file(bag))]
    assert len(sizes) > 20
    # the first chunk also holds the schema and channel records
    assert all(CHUNK_BYTES < s <= CHUNK_BYTES + largest_record + 20_000 for s in sizes[:1])
    assert all(CHUNK_BYTES < s <= CHUNK_BYTES + largest_record for s in sizes[1:-1])
    # a chunk closes on the first message past CHUNK_BYTES: most hold less than one more
    # small message beyond it (the large ones are the exception)
    assert sum(s <= CHUNK_BYTES + MESSAGE_HEADER.size + 300 for s in sizes[1:-1]) \
        > 0.8 * len(sizes[1:-1])
    assert 0 < sizes[-1] <= CHUNK_BYTES + largest_record


def test_open_bag_writer_gives_a_version_9_mcap_bag(tmp_path):
    writer = open_bag_writer(tmp_path / "bag")
    assert isinstance(writer, BagWriter)
    writer.add_connection(topics.CLOCK, "rosgraph_msgs/msg/Clock", typestore=typestore())
    writer.close()
    assert mcap_file(tmp_path / "bag").read_bytes()[:8] == b"\x89MCAP0\r\n"
    assert "version: 9" in (tmp_path / "bag" / "metadata.yaml").read_text()
    with pytest.raises(WriterError, match="exists already"):
        open_bag_writer(tmp_path / "bag")


@pytest.mark.parametrize("writer_class", [Writer, BagWriter])
def test_writes_that_rosbags_refuses_are_refused(tmp_path, writer_class):
    """The lean check by id keeps rosbags' errors: before open, after close, and for a
    connection of another writer (even with the same id); an equal copy of a connection is
    known, as in rosbags' list test."""
    store = typestore()
    writer = writer_class(tmp_path / "bag", version=9, storage_plugin=StoragePlugin.MCAP)
    other = writer_class(tmp_path / "other", version=9, storage_plugin=StoragePlugin.MCAP)
    other.open()
    foreign = other.add_connection(topics.CLOCK, "rosgraph_msgs/msg/Clock", typestore=store)
    with pytest.raises(WriterError, match="not opened"):
        writer.write(foreign, 1, b"")
    writer.open()
    clock = writer.add_connection(topics.CLOCK, "rosgraph_msgs/msg/Clock", typestore=store)
    assert clock.id == foreign.id
    with pytest.raises(WriterError, match="unknown connection"):
        writer.write(foreign, 1, b"")
    with pytest.raises(WriterError, match="unknown connection"):
        writer.write(clock._replace(id=2), 1, b"")
    writer.write(clock._replace(), 5, struct.pack("<I", 7))
    writer.close()
    with pytest.raises(WriterError, match="not opened"):
        writer.write(clock, 6, b"")
    other.close()
    with Reader(tmp_path / "bag") as reader:
        assert [(c.topic, t, bytes(d)) for c, t, d in reader.messages()] \
            == [(topics.CLOCK, 5, struct.pack("<I", 7))]


def test_a_deferred_chunk_closes_when_asked_or_at_the_maximum(tmp_path):
    """With defer_chunk_close a full chunk stays open until close_full_chunk() (a quiet
    moment the recorder picks), and closes on its own once it holds MAX_CHUNK_BYTES; the
    bag reads back whole either way."""
    writer = open_bag_writer(tmp_path / "bag", defer_chunk_close=True)
    store = typestore()
    connection = writer.add_connection("/x/command", topics.COMMAND_TYPE, typestore=store)
    payload = bytes(100)
    written = 0
    for k in range(int(1.5 * CHUNK_BYTES / 130)):            # past CHUNK_BYTES
        writer.write(connection, k, payload)
        written += 1
    assert writer.storage.chunks == []                       # full, still open
    writer.close_full_chunk()
    assert len(writer.storage.chunks) == 1
    writer.close_full_chunk()                                # nothing full: nothing closed
    assert len(writer.storage.chunks) == 1
    k0 = written
    for k in range(k0, k0 + int(1.1 * MAX_CHUNK_BYTES / 130)):   # never asked: the maximum
        writer.write(connection, k, payload)
        written += 1
    assert len(writer.storage.chunks) == 2
    writer.close()
    sizes = [c.uncompressed_size for c in chunks_of(mcap_file(tmp_path / "bag"))]
    assert sizes[0] > CHUNK_BYTES and MAX_CHUNK_BYTES < sizes[1] < MAX_CHUNK_BYTES + 200
    with Reader(tmp_path / "bag") as reader:
        assert [t for _, t, _ in reader.messages()] == list(range(written))
