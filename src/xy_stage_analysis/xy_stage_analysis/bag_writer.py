"""The bag writer of the project: rosbags' rosbag2 ``Writer`` with a leaner MCAP hot path.

The bag is rosbags' own format (rosbag2 version 9, MCAP storage: the same header, schema,
channel, chunk, message index, summary and footer records, and the same metadata.yaml)
with three changes, all for the 1 kHz loop that records every message of a run (7 a tick):

- ``LeanMcapWriter.write`` appends a message record as one ``struct`` pack of its header
  plus the data to the open chunk, where rosbags builds a ``BytesIO`` per record from five
  small writes; ``BagWriter.write`` finds the connection by id in a dict where rosbags
  scans its list of connections with tuple equality.
- Chunks are closed once they hold more than ``CHUNK_BYTES`` (64 KiB) instead of 1 MiB;
  optionally (``defer_chunk_close``) only when the owner says the loop is quiet.
- ``LeanMcapWriter.close_chunk`` writes the chunk record and its message index records as
  one joined byte string (one ``write`` to the file, where rosbags makes ~10 and a
  ``tell`` system call per record): the message index of each channel is an
  ``array('Q')`` of (log time, offset) pairs appended by ``write``, which are already the
  record's bytes; the chunk's buffer is read through a view (``getbuffer``), so the
  records are copied once, into the joined string. The bag's statistics are counted per
  chunk at its close, not per message.

Measured with ``bench/bench_bag_writer.py --no-rosbags --against c8d8eb0`` (the writer
before the array index and the one-write close; the project's 7 messages a tick, 20 000
ticks, ``close_full_chunk()`` every 100 ticks as the recorder does, chunks of ~80 KiB;
the writers take turns every 100 ticks; a shared 2-core VM whose speed changed up to 2x
between runs; three runs, each number the run's own percentile): a write 1.22-1.26 µs
p50 (before 1.23-1.28), 1.6-2.1 µs p90 (before 1.5-2.2); a chunk close 95-104 µs p50
(before 186-200), 152-167 µs p90 (before 259-312), worst 300-800 µs (before 430-520:
the worst of 200 closes is the machine's). About half of a close now is the one
``write`` of the ~85 KiB into the page cache (the system call), which no packing saves.
In the same bench with rosbags' ``Writer`` (``--against c8d8eb0``, a slower moment):
rosbags 5.3 µs a write p50 and 11.6 ms p50 for its 1 MiB chunk close; this writer
1.9 µs and 0.24 ms (before: 2.0 µs, 0.34 ms). Earlier, in a real-time run, rosbags'
chunk closes had been seven of its eight deadline misses.

The output equals rosbags' writer byte for byte, given the same chunk threshold (the
tests compare the files). This subclasses rosbags internals: ``McapWriter``'s ``bio``,
``chunk`` (``PendingChunk``, whose ``msgs`` this writer fills with arrays: rosbags reads
them only in the ``write`` and ``close_chunk`` replaced here), ``chunks``,
``channel_stats``, ``compression``, ``compressor``,
``message_start_time``/``message_end_time`` (rosbags reads ``chunks``, ``channel_stats``
and the message times in ``close()``, after it closed the open chunk), and ``Writer``'s
``storage``, ``counts``, ``compression_mode``, ``min_timestamp``/``max_timestamp``. That
is safe only because rosbags is pinned (``rosbags==0.11.9`` in requirements.txt); a
rosbags update that changes them fails tests/xy_stage_analysis/test_bag_writer.py, which
compares the bytes with rosbags' own writer.
"""
from __future__ import annotations

import struct
import sys
from array import array
from collections import defaultdict
from io import BytesIO
from itertools import chain
from pathlib import Path

from rosbags.interfaces import Connection
from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
from rosbags.rosbag2.enums import CompressionMode
from rosbags.rosbag2.storage_mcap import McapWriter, PendingChunk

if sys.version_info >= (3, 14):   # zstd for message compression, as rosbags imports it
    from compression import zstd
else:
    from backports import zstd

CHUNK_BYTES = 64 * 1024        # an MCAP chunk is closed once it holds more than this
# ... or, with ``defer_chunk_close``, at the next ``close_full_chunk()`` (a quiet moment of
# the loop), and at the latest once it holds more than MAX_CHUNK_BYTES (rosbags' own size)
MAX_CHUNK_BYTES = 1024 * 1024
MESSAGE_OPCODE = 0x05
# an MCAP Message record up to its data: opcode, record length, channel id, sequence,
# log time, publish time (https://mcap.dev/spec#message-op0x05)
MESSAGE_HEADER = struct.Struct("<BQHIQQ")
MESSAGE_FIELDS_BYTES = MESSAGE_HEADER.size - 9     # what the record length counts before data
CHUNK_OPCODE, MESSAGE_INDEX_OPCODE = 0x06, 0x07
# a Chunk record up to its compression string: opcode, record length, message start time,
# message end time, uncompressed size, crc (0: none), compression string length
CHUNK_HEAD = struct.Struct("<BQQQQII")
CHUNK_FIELDS_BYTES = 8 + 8 + 8 + 4 + 4 + 8         # record length without compression, data
# a MessageIndex record up to its entries: opcode, record length, channel id, entries length
MESSAGE_INDEX_HEAD = struct.Struct("<BQHI")
UINT32, UINT64 = struct.Struct("<I"), struct.Struct("<Q")


def new_pending_chunk() -> PendingChunk:
    """An empty open chunk as rosbags makes one (``PendingChunk``), except that the message
    index of a channel (``msgs[channel id]``) is an ``array('Q')`` of log time, offset,
    log time, offset, ... (rosbags: a list of (log time, offset) tuples): the bytes of the
    MessageIndex record's entries as they are, with nothing to pack at the chunk close."""
    return PendingChunk(2**63 - 1, 0, BytesIO(), defaultdict(new_message_index))


def new_message_index() -> array:
    return array("Q")


class LeanMcapWriter(McapWriter):
    """rosbags' MCAP storage writer, with one pack per message and chunks of CHUNK_BYTES."""

    def __init__(self, path: Path, compression: CompressionMode) -> None:
        super().__init__(path, compression)
        self.chunk = new_pending_chunk()     # nothing is in rosbags' first chunk yet

    def write(self, connection: Connection, timestamp: int, data: bytes | memoryview) -> None:
        """The message record into the open chunk (sequence 0, publish time = log time, as
        rosbags writes it), its (log time, offset) into the chunk's message index, and the
        chunk's time span. The bag's statistics (``channel_stats``, ``message_start_time``,
        ``message_end_time``) count it at the chunk close (rosbags: here), once a chunk:
        rosbags reads them only in ``close()``, after it closed the open chunk."""
        cid = connection.id
        chunk = self.chunk
        bio = chunk.bio
        if timestamp < chunk.message_start_time:
            chunk.message_start_time = timestamp
        if timestamp > chunk.message_end_time:
            chunk.message_end_time = timestamp
        offset = bio.tell()
        index = chunk.msgs[cid]
        index.append(timestamp)
        index.append(offset)
        bio.write(MESSAGE_HEADER.pack(MESSAGE_OPCODE, MESSAGE_FIELDS_BYTES + len(data), cid, 0,
                                      timestamp, timestamp))
        bio.write(data)
        size = offset + MESSAGE_HEADER.size + len(data)
        if size > CHUNK_BYTES and (not self.defer_chunk_close or size > MAX_CHUNK_BYTES):
            self.close_chunk()

    defer_chunk_close = False

    def close_full_chunk(self) -> None:
        """Close the open chunk if it holds more than CHUNK_BYTES (``defer_chunk_close``)."""
        if self.chunk.bio.tell() > CHUNK_BYTES:
            self.close_chunk()

    def close_chunk(self) -> None:
        """The open chunk and its message index records (one per channel with messages in
        it, in the order of their first message) as one byte string in one write to the
        file, and its chunk index entry for the summary: the bytes of rosbags'
        ``close_chunk``, which writes them field by field and message by message.

        The records are copied once (into the joined string), through a view of the
        chunk's buffer (``getbuffer``, released before the chunk is dropped); the offsets
        are counted from one ``tell()`` of the file (each ``tell`` is a system call)."""
        chunk, out = self.chunk, self.bio
        compression = self.compression.encode()
        chunk_start = out.tell()
        with chunk.bio.getbuffer() as records:
            uncompressed_size = len(records)
            compressed = self.compressor(records)    # the view itself when not compressed
            compressed_size = len(compressed)
            # Chunk: start, end, uncompressed size, crc 0 (none), compression, records
            parts = [CHUNK_HEAD.pack(CHUNK_OPCODE, CHUNK_FIELDS_BYTES + len(compression)
                                     + compressed_size, chunk.message_start_time,
                                     chunk.message_end_time, uncompressed_size, 0,
                                     len(compression)),
                     compression, UINT64.pack(compressed_size), compressed]
            chunk_end = chunk_start + sum(len(part) for part in parts)
            # MessageIndex per channel: channel id, then its (log time, offset) pairs
            index_offsets = []
            index_start = chunk_end
            for cid, entries in chunk.msgs.items():
                if sys.byteorder != "little":         # MCAP is little-endian
                    entries = array("Q", entries)
                    entries.byteswap()
                entries_bytes = len(entries) * entries.itemsize
                parts.append(MESSAGE_INDEX_HEAD.pack(MESSAGE_INDEX_OPCODE, 6 + entries_bytes,
                                                     cid, entries_bytes))
                parts.append(entries)
                index_offsets.append((cid, index_start))
                index_start += MESSAGE_INDEX_HEAD.size + entries_bytes
            tail = b"".join(parts)                   # the one copy of the records
        out.write(tail)
        # the bag's statistics, once the chunk is in the file (a write that fails leaves
        # the chunk open and uncounted)
        for cid, entries in chunk.msgs.items():
            self.channel_stats[cid] += len(entries) // 2
        if chunk.message_start_time < self.message_start_time:
            self.message_start_time = chunk.message_start_time
        if chunk.message_end_time > self.message_end_time:
            self.message_end_time = chunk.message_end_time
        # ChunkIndex, kept for the summary as rosbags keeps it (a BytesIO at its end): start,
        # end, chunk offset and length, (channel id, message index offset) per channel,
        # message index length, compression, compressed and uncompressed size
        index = BytesIO()
        index.write(struct.pack(f"<QQQQI{'HQ' * len(index_offsets)}QI{len(compression)}sQQ",
                                chunk.message_start_time, chunk.message_end_time,
                                chunk_start, chunk_end - chunk_start, 10 * len(index_offsets),
                                *chain.from_iterable(index_offsets), index_start - chunk_end,
                                len(compression), compression, compressed_size,
                                uncompressed_size))
        self.chunks.append(index)
        self.chunk = new_pending_chunk()


class BagWriter(Writer):
    """rosbags' ``Writer`` on ``LeanMcapWriter``, finding a connection by its id."""

    STORAGE_PLUGINS = {**Writer.STORAGE_PLUGINS, StoragePlugin.MCAP: LeanMcapWriter}

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.connection_by_id: dict[int, Connection] = {}

    def add_connection(self, *args, **kwargs) -> Connection:
        connection = super().add_connection(*args, **kwargs)
        self.connection_by_id[connection.id] = connection
        return connection

    def write(self, connection: Connection, timestamp: int, data: bytes | memoryview) -> None:
        """As rosbags' ``Writer.write``: the same errors (a connection is known if it equals
        one this writer added, as in rosbags' list test), counts and time span."""
        storage = self.storage
        if not storage:
            raise WriterError("Bag was not opened.")
        cid = connection.id
        known = self.connection_by_id.get(cid)
        if known is not connection and known != connection:
            raise WriterError(f"Tried to write to unknown connection {connection!r}.")
        if self.compression_mode == CompressionMode.MESSAGE:
            data = zstd.compress(data)
        storage.write(connection, timestamp, data)
        self.counts[cid] += 1
        if timestamp < self.min_timestamp:
            self.min_timestamp = timestamp
        if timestamp > self.max_timestamp:
            self.max_timestamp = timestamp


    def close_full_chunk(self) -> None:
        """Close the open chunk if it is full: the writer's owner says when the loop is quiet
        (``open_bag_writer(..., defer_chunk_close=True)``)."""
        self.storage.close_full_chunk()


def open_bag_writer(path: Path | str, defer_chunk_close: bool = False) -> BagWriter:
    """A new rosbag2 bag (version 9, MCAP) at ``path``, opened; rosbags' ``WriterError`` if
    ``path`` exists. ``defer_chunk_close``: a full chunk stays open until
    ``close_full_chunk()`` (or until it holds MAX_CHUNK_BYTES): a chunk close costs the
    loop ~0.1-0.5 ms, and the recorder closes them when the drive's diagnostics come,
    which the drives send in the quiet time between a tick's answers and the next tick."""
    writer = BagWriter(path, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    writer.storage.defer_chunk_close = defer_chunk_close
    return writer
