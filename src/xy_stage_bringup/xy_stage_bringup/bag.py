"""rosbag2 (MCAP) bags of the xy-stage graph, written and read with rosbags.

The recorded topics, their types and QoS come from the drive contract; the custom types
are registered in a Jazzy typestore from the ``.msg`` files that ``stage_interfaces``
installs, so the bag carries their definitions and RIHS01 hashes.
"""
from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from stage_contract import topics

STAGE_TYPES = ("ContourSetpoint", "AxisCommand", "ControllerState")


def recorded_topics() -> list[tuple[str, str]]:
    """(topic, ROS type name) of every topic a run records."""
    entries = [(topics.CLOCK, "rosgraph_msgs/msg/Clock"),
               (topics.JOINT_STATES, "sensor_msgs/msg/JointState"),
               (topics.SETPOINT, "stage_interfaces/msg/ContourSetpoint"),
               (topics.DIAGNOSTICS, "diagnostic_msgs/msg/DiagnosticArray")]
    for axis in topics.AXES:
        entries.append((topics.command_topic(axis), "stage_interfaces/msg/AxisCommand"))
        entries.append((topics.controller_state_topic(axis),
                        "stage_interfaces/msg/ControllerState"))
    return entries


def interface_directory() -> Path:
    """Where stage_interfaces installed its .msg files: the ament index, else this venv."""
    import os
    import sys
    if os.environ.get("AMENT_PREFIX_PATH"):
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


def to_bag_qos(profile) -> Qos:
    """An rclpy QoSProfile as rosbags' Qos (what the bag's metadata lists as offered)."""
    zero = QosTime(0, 0)
    return Qos(history=QosHistory(int(profile.history)), depth=int(profile.depth),
               reliability=QosReliability(int(profile.reliability)),
               durability=QosDurability(int(profile.durability)),
               deadline=zero, lifespan=zero, liveliness=QosLiveliness(int(profile.liveliness)),
               liveliness_lease_duration=zero, avoid_ros_namespace_conventions=False)


def stamp_of_cdr(data: bytes) -> int:
    """The leading builtin_interfaces/Time of a CDR message (every recorded type starts
    with a header stamp or, for /clock, the time itself), in ns."""
    little = data[1] == 1
    order = "little" if little else "big"
    sec = int.from_bytes(data[4:8], order, signed=True)
    nanosec = int.from_bytes(data[8:12], order)
    return sec * 1_000_000_000 + nanosec


class BagError(RuntimeError):
    """A bag that is missing, unreadable or lacks what a run needs."""


def read_messages(path: Path, wanted: set[str] | None = None):
    """Yield (topic, timestamp_ns, message) from a bag, deserialised with the typestore."""
    from rosbags.rosbag2 import Reader
    store = typestore()
    with Reader(path) as reader:
        connections = [c for c in reader.connections if wanted is None or c.topic in wanted]
        for connection, timestamp, data in reader.messages(connections=connections):
            yield connection.topic, timestamp, store.deserialize_cdr(data, connection.msgtype)
