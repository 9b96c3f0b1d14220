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
- ``LeanMcapWriter.close_chunk`` packs each message index record at once where rosbags
  writes it field by field, message by message (most of the cost of a chunk close).

Measured with ``bench/bench_bag_writer.py`` (the project's 7 messages a tick, 20 000
ticks, 2-core machine, both interleaved): rosbags 4.0-4.3 µs a message, its worst single
write (a 1 MiB chunk close, every ~1250 ticks) 7-14 ms; this writer 1.5 µs a message, its
worst write 0.4-1 ms (a 64 KiB chunk close, every ~80 ticks, typically 0.12 ms). In a
real-time run rosbags' chunk closes had been seven of its eight deadline misses.

The output equals rosbags' writer byte for byte, given the same chunk threshold (the
tests compare the files). This subclasses rosbags internals: ``McapWriter``'s ``bio``,
``chunk`` (``PendingChunk``), ``chunks``, ``channel_stats``, ``compression``,
``compressor``, ``message_start_time``/``message_end_time``, and ``Writer``'s
``storage``, ``counts``, ``compression_mode``, ``min_timestamp``/``max_timestamp``. That
is safe only because rosbags is pinned (``rosbags==0.11.9`` in requirements.txt); a
rosbags update that changes them fails tests/xy_stage_analysis/test_bag_writer.py, which
compares the bytes with rosbags' own writer.
"""
from __future__ import annotations

import struct
import sys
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
RECORD_HEADER = struct.Struct("<BQ")               # opcode, record length
UINT32, UINT64 = struct.Struct("<I"), struct.Struct("<Q")


class LeanMcapWriter(McapWriter):
    """rosbags' MCAP storage writer, with one pack per message and chunks of CHUNK_BYTES."""

    def write(self, connection: Connection, timestamp: int, data: bytes | memoryview) -> None:
        """The message record into the open chunk (sequence 0, publish time = log time, as
        rosbags writes it), with rosbags' bookkeeping for the chunk index and statistics."""
        cid = connection.id
        chunk = self.chunk
        bio = chunk.bio
        if timestamp < self.message_start_time:
            self.message_start_time = timestamp
        if timestamp > self.message_end_time:
            self.message_end_time = timestamp
        if timestamp < chunk.message_start_time:
            chunk.message_start_time = timestamp
        if timestamp > chunk.message_end_time:
            chunk.message_end_time = timestamp
        self.channel_stats[cid] += 1
        chunk.msgs[cid].append((timestamp, bio.tell()))
        bio.write(MESSAGE_HEADER.pack(MESSAGE_OPCODE, MESSAGE_FIELDS_BYTES + len(data), cid, 0,
                                      timestamp, timestamp))
        bio.write(data)
        size = bio.tell()
        if size > CHUNK_BYTES and (not self.defer_chunk_close or size > MAX_CHUNK_BYTES):
            self.close_chunk()

    defer_chunk_close = False

    def close_full_chunk(self) -> None:
        """Close the open chunk if it holds more than CHUNK_BYTES (``defer_chunk_close``)."""
        if self.chunk.bio.tell() > CHUNK_BYTES:
            self.close_chunk()

    def close_chunk(self) -> None:
        """The open chunk, its message index records (one per channel) and its chunk index
        entry, the bytes of rosbags' ``close_chunk`` packed a record at a time instead of
        a field at a time (its per-message index loop was most of a chunk close)."""
        chunk, out = self.chunk, self.bio
        records = chunk.bio.getvalue()
        compressed = self.compressor(records)
        compression = self.compression.encode()
        # Chunk: start, end, uncompressed size, crc 0 (none), compression, records
        head = (struct.pack("<QQQI", chunk.message_start_time, chunk.message_end_time,
                            len(records), 0)
                + UINT32.pack(len(compression)) + compression + UINT64.pack(len(compressed)))
        chunk_start = out.tell()
        out.write(RECORD_HEADER.pack(CHUNK_OPCODE, len(head) + len(compressed)))
        out.write(head)
        out.write(compressed)
        chunk_end = out.tell()
        # MessageIndex per channel: channel id, then (log time, offset) of each message
        offsets = []
        for cid, entries in chunk.msgs.items():
            offsets.append((cid, out.tell()))
            n = len(entries)
            out.write(struct.pack(f"<BQHI{2 * n}Q", MESSAGE_INDEX_OPCODE, 6 + 16 * n, cid,
                                  16 * n, *chain.from_iterable(entries)))
        # ChunkIndex, kept for the summary as rosbags keeps it (a BytesIO at its end)
        index = BytesIO()
        index.write(struct.pack("<QQQQI", chunk.message_start_time, chunk.message_end_time,
                                chunk_start, chunk_end - chunk_start, 10 * len(offsets)))
        for cid, offset in offsets:
            index.write(struct.pack("<HQ", cid, offset))
        index.write(UINT64.pack(out.tell() - chunk_end) + UINT32.pack(len(compression))
                    + compression + struct.pack("<QQ", len(compressed), len(records)))
        self.chunks.append(index)
        self.chunk = PendingChunk(2**63 - 1, 0, BytesIO(), defaultdict(list))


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
