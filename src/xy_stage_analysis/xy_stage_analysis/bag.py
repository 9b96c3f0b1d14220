"""rosbag2 (MCAP) bags of the xy-stage graph, written and read with rosbags.

The recorded topics, their types and QoS come from the topic table of the contract
(``stage_contract.topics.TOPICS``); the custom types are registered in a Jazzy typestore
from the ``.msg`` files that ``stage_interfaces`` installs, so the bag carries their
definitions and RIHS01 hashes.
"""
from __future__ import annotations

import os
import struct
import sys
from functools import lru_cache
from pathlib import Path

from mcap.exceptions import EndOfFile
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from rosbags.interfaces import (Connection, ConnectionExtRosbag2, MessageDefinition,
                                MessageDefinitionFormat, Qos, QosDurability, QosHistory,
                                QosLiveliness, QosReliability, QosTime)
from rosbags.rosbag2 import Reader
from rosbags.rosbag2.metadata import parse_qos
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from stage_contract import topics

# the custom message types of the topic table, in order (ContourSetpoint, AxisCommand,
# ControllerState)
STAGE_TYPES = tuple(dict.fromkeys(t.type.split("/")[-1] for t in topics.TOPICS
                                  if t.type.startswith("stage_interfaces/")))
MCAP_MAGIC = b"\x89MCAP0\r\n"


def recorded_topics() -> list[tuple[str, str]]:
    """(topic, ROS type name) of every topic a run records: the whole ``topics.TOPICS``."""
    return [(t.name, t.type) for t in topics.TOPICS]


def interface_directory() -> Path:
    """Where stage_interfaces installed its .msg files: the ament index, else this venv."""
    if os.environ.get("AMENT_PREFIX_PATH"):
        # only in an ament install (which always has it): not a dependency of this package
        from ament_index_python.packages import get_package_share_directory
        return Path(get_package_share_directory("stage_interfaces")) / "msg"
    return Path(sys.prefix) / "share" / "stage_interfaces" / "msg"


@lru_cache(maxsize=1)
def typestore():
    """A Jazzy typestore that also knows the stage_interfaces messages."""
    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for name in STAGE_TYPES:
        text = (interface_directory() / f"{name}.msg").read_text()
        types.update(get_types_from_msg(text, f"stage_interfaces/msg/{name}"))
    store.register(types)
    return store


def bag_qos(topic: str) -> Qos:
    """The QoS ``topic`` is offered with (``topics.TOPICS``; a topic not in it: the command
    profile) as rosbags' Qos, what the bag's metadata lists as offered. The same values as
    ``stage_contract.ros.topic_qos`` (reliable, keep-last, liveliness the system default),
    built without rclpy."""
    spec = topics.QOS_PROFILES[topics.qos_name(topic)]
    zero = QosTime(0, 0)
    durability = QosDurability.TRANSIENT_LOCAL if spec.transient_local else QosDurability.VOLATILE
    return Qos(history=QosHistory.KEEP_LAST, depth=spec.depth,
               reliability=QosReliability.RELIABLE, durability=durability,
               deadline=zero, lifespan=zero, liveliness=QosLiveliness.SYSTEM_DEFAULT,
               liveliness_lease_duration=zero, avoid_ros_namespace_conventions=False)


_STAMP_LE, _STAMP_BE = struct.Struct("<iI"), struct.Struct(">iI")


def stamp_of_cdr(data: bytes) -> int:
    """The leading builtin_interfaces/Time of a CDR message (every recorded type starts
    with a header stamp or, for /clock, the time itself), in ns; either byte order."""
    sec, nanosec = (_STAMP_LE if data[1] == 1 else _STAMP_BE).unpack_from(data, 4)
    return sec * 1_000_000_000 + nanosec


class BagError(RuntimeError):
    """A bag that is missing, unreadable or lacks what a run needs."""


class BagReader:
    """Read a rosbag2 bag written by this project or by other tools.

    ``path`` is a rosbag2 folder (``metadata.yaml`` plus storage), a folder that holds
    one ``.mcap`` file but no ``metadata.yaml`` (a recorder that was killed before it
    could close the bag), or an ``.mcap`` file. A folder with metadata is read with
    rosbags; if its MCAP file is cut short, or there is no metadata, the MCAP file is
    read record by record up to its last complete chunk (``truncated`` is then True and
    ``note`` says what was lost). ``connections`` are rosbags ``Connection`` tuples either
    way, and ``messages()`` yields (connection, timestamp_ns, raw CDR) in timestamp order.
    A recovered file is held in memory (a 10 s run is about 8 MB).
    """

    def __init__(self, path: Path):
        self.path = Path(path)
        self.truncated = False
        self.note = ""
        self._reader = None
        self._recovered: list | None = None
        if not self.path.exists():
            raise BagError(f"{self.path}: no such bag")
        if self.path.is_dir() and (self.path / "metadata.yaml").is_file():
            try:
                reader = Reader(self.path)
                reader.open()      # rosbags checks the metadata and the storage here
                self._reader = reader
                self.connections = list(reader.connections)
                return
            except Exception as exc:   # rosbags raises its own error for every bad bag
                mcap_file = self._mcap_file()
                if mcap_file is None:
                    raise BagError(f"{self.path}: not a readable rosbag2 bag: {exc}") from exc
                self.note = f"rosbags could not open it ({exc}); "
        else:
            mcap_file = self._mcap_file()
            if mcap_file is None:
                raise BagError(f"{self.path}: not a readable rosbag2 bag: no metadata.yaml "
                               "and no .mcap file")
            if self.path.is_dir():
                self.note = "no metadata.yaml; "
        self._recover(mcap_file)

    def _mcap_file(self) -> Path | None:
        if self.path.is_file():
            return self.path if self.path.suffix == ".mcap" else None
        files = sorted(self.path.glob("*.mcap"))
        if len(files) > 1:
            raise BagError(f"{self.path}: more than one .mcap file and no usable metadata.yaml: "
                           f"{', '.join(f.name for f in files)}")
        return files[0] if files else None

    def _recover(self, mcap_file: Path) -> None:
        """Read ``mcap_file`` sequentially, keeping every complete chunk."""
        with open(mcap_file, "rb") as f:
            magic = f.read(len(MCAP_MAGIC))
        if magic != MCAP_MAGIC:
            raise BagError(f"{self.path}: {mcap_file.name} is not an MCAP file (it does not "
                           "start with the MCAP magic bytes)")
        schemas, connections, messages = {}, {}, []
        complete = False
        try:
            with open(mcap_file, "rb") as f:
                for record in StreamReader(f, validate_crcs=True).records:
                    if isinstance(record, Schema):
                        schemas[record.id] = record
                    elif isinstance(record, Channel):
                        schema = schemas.get(record.schema_id)
                        qos = record.metadata.get("offered_qos_profiles", "")
                        connections[record.id] = Connection(
                            record.id, record.topic, schema.name if schema else "",
                            MessageDefinition(MessageDefinitionFormat.MSG,
                                              schema.data.decode() if schema else ""),
                            "", 0, ConnectionExtRosbag2(record.message_encoding,
                                                        parse_qos(qos) if qos else []), None)
                    elif isinstance(record, Message):
                        messages.append((record.log_time, record.channel_id, record.data))
            complete = True
        except Exception as exc:   # McapError, EOFError, struct.error, ...: where it was cut
            self.note += (f"the file is cut or damaged after {len(messages)} messages "
                          f"({cut_reason(exc)}); read up to its last complete chunk")
            if messages:
                span = (max(m[0] for m in messages) - min(m[0] for m in messages)) / 1e9
                self.note += f", {span:.3f} s of data"
        if not connections:
            raise BagError(f"{self.path}: no complete MCAP chunk to read ({self.note.rstrip('; ')})")
        self.truncated = not complete
        if complete:
            self.note += "read the MCAP file directly"
        messages.sort(key=lambda m: m[0])     # stable: the order rosbags gives
        self.connections = list(connections.values())
        self._recovered = messages

    def messages(self, connections=None):
        """(connection, timestamp_ns, raw CDR bytes) of ``connections`` (default: all)."""
        wanted = self.connections if connections is None else connections
        if self._reader is not None:
            count = 0
            try:
                for item in self._reader.messages(connections=wanted):
                    yield item
                    count += 1
            except Exception as exc:   # rosbags / mcap on a damaged chunk: struct, overflow...
                raise BagError(f"{self.path}: damaged: reading stopped after {count} messages "
                               f"({cut_reason(exc)})") from exc
            return
        by_id = {c.id: c for c in wanted}
        for timestamp, channel, data in self._recovered:
            connection = by_id.get(channel)
            if connection is not None:
                yield connection, timestamp, data

    def topic_types(self) -> dict[str, str]:
        return {c.topic: c.msgtype for c in self.connections}

    def require(self, needed: dict[str, str], purpose: str) -> None:
        """Raise a BagError naming every topic in ``needed`` ({topic: type}) that the bag
        lacks or records with another type."""
        have = self.topic_types()
        missing = [t for t in needed if t not in have]
        wrong = [f"{t} is {have[t]}, expected {kind}" for t, kind in needed.items()
                 if t in have and have[t] != kind]
        if missing or wrong:
            parts = ([f"missing topic(s) {', '.join(missing)}"] if missing else []) + wrong
            listing = ", ".join(f"{t} [{k}]" for t, k in sorted(have.items())) or "no topics"
            raise BagError(f"{self.path}: cannot be used for {purpose}: {'; '.join(parts)} "
                           f"(the bag has: {listing})")

    def close(self) -> None:
        if self._reader is not None:
            self._reader.close()
            self._reader = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def cut_reason(exc: Exception) -> str:
    """What a reader's exception says about the file, in words."""
    if isinstance(exc, (EOFError, EndOfFile, struct.error)):
        return "the file ends in the middle of a record"
    text = str(exc).strip()
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def deserializer(connection):
    """A function raw CDR -> message for ``connection``; types the typestore does not know
    are registered from the definition the bag carries, else a BagError names the type."""
    store = typestore()
    if connection.msgtype not in store.types:
        text = getattr(connection.msgdef, "data", "") or ""
        try:
            if not text.strip():
                raise ValueError("the bag carries no message definition")
            store.register(get_types_from_msg(text, connection.msgtype))
        except Exception as exc:
            raise BagError(f"topic {connection.topic}: unknown message type "
                           f"{connection.msgtype!r} and no usable definition in the bag "
                           f"({exc})") from exc
    return lambda data: store.deserialize_cdr(data, connection.msgtype)


def read_messages(path: Path, wanted: set[str] | None = None):
    """Yield (topic, timestamp_ns, message) from a bag, deserialised with the typestore."""
    with BagReader(path) as reader:
        connections = [c for c in reader.connections if wanted is None or c.topic in wanted]
        decode = {c.id: deserializer(c) for c in connections}
        for connection, timestamp, data in reader.messages(connections):
            yield connection.topic, timestamp, decode[connection.id](data)
