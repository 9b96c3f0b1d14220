"""CDR bytes of the graph's per-tick messages, without message objects (design.md §3.1).

Every tick carries seven messages and fifteen deliveries; building and reading an rclpy
message object per delivery is most of what a tick costs in Python. The nodes therefore
subscribe raw (``create_subscription(..., raw=True)`` hands over the CDR bytes) and publish
bytes (``Publisher.publish(bytes)``), encoded and decoded here with ``struct``.

The layouts follow the message definitions (``stage_interfaces/msg/*.msg``, ``Clock``,
``JointState``) and the rules of CDR as ROS 2 writes it (XCDR1, little-endian): a 4-byte
encapsulation header ``00 01 00 00``, then each field aligned to its own size (counted
from the end of that header), a string as uint32 length (with its NUL), its bytes and the
NUL, a sequence as uint32 count and its elements. ``FIELDS`` lists the fields of each
type in order; ``tests/stage_contract/test_cdr.py`` checks that list against the rclpy
message classes and every encoder and decoder against ``rclpy.serialization`` field by
field, so a layout cannot drift from the types.

Encoders are made once per fixed part (a JointState's joint names, a setpoint's contour
name, a controller state's axis and controller) and then cost one ``struct.pack`` per
message. Decoders read any valid little-endian message of their type (any ``frame_id``,
any joint names); a JointState decoder caches the layout of the names it saw last.
Padding bytes are written as zeros (rclpy leaves them as they were in memory), so compare
messages decoded, never bytewise against rclpy's. No ROS import here.

``/diagnostics`` is not per tick, but a drive's report (one DiagnosticStatus of ~30
KeyValues) comes in one burst every 100 ticks, and as a message object plus rclpy's
(de)serialisation it took ~0.2 ms of the spinning thread before a 1 kHz deadline: it goes
the same way. Its strings vary, so ``CdrWriter`` writes it field by field
(``encode_diagnostics``) and ``decode_diagnostics`` reads it field by field into plain
values; ``DIAGNOSTICS_FIELDS`` is its field list, checked as ``FIELDS`` is.
"""
from __future__ import annotations

import struct
from typing import NamedTuple

NS_PER_S = 1_000_000_000
ENCAPSULATION = b"\x00\x01\x00\x00"      # CDR, little-endian, no options
HEADER_BYTES = len(ENCAPSULATION)

# the fields of each type, in the order of its definition (nested headers flattened)
STAMP_FIELDS = (("header.stamp.sec", "int32"), ("header.stamp.nanosec", "uint32"),
                ("header.frame_id", "string"))
FIELDS = {
    "rosgraph_msgs/msg/Clock": (("clock.sec", "int32"), ("clock.nanosec", "uint32")),
    "sensor_msgs/msg/JointState": (*STAMP_FIELDS, ("name", "string[]"),
                                   ("position", "float64[]"), ("velocity", "float64[]"),
                                   ("effort", "float64[]")),
    "stage_interfaces/msg/AxisCommand": (*STAMP_FIELDS, ("tick", "uint64"),
                                         ("current", "float64"), ("force", "float64")),
    "stage_interfaces/msg/ContourSetpoint": (
        *STAMP_FIELDS, ("tick", "uint64"),
        *((name, "float64") for name in ("x", "y", "vx", "vy", "ax", "ay")),
        ("contour", "string"), ("last", "boolean")),
    "stage_interfaces/msg/ControllerState": (
        *STAMP_FIELDS, ("tick", "uint64"), ("axis", "string"), ("controller", "string"),
        *((name, "float64") for name in (
            "reference", "e", "e_dot", "s", "f_hat", "g_hat", "u_switch", "current",
            "theta_f_norm", "theta_g_norm", "theta_p_norm", "compute_time"))),
}
SCALARS = {"int32": "i", "uint32": "I", "uint64": "Q", "float64": "d", "boolean": "?"}

_STAMP = struct.Struct("<iII")           # sec, nanosec, length of frame_id (at HEADER_BYTES)
_UINT32 = struct.Struct("<I")


class CdrError(ValueError):
    """Bytes that are not a little-endian CDR message of the expected type."""


def split_stamp(stamp_ns: int) -> tuple[int, int]:
    """builtin_interfaces/Time (sec, nanosec) of integer ns."""
    return divmod(stamp_ns, NS_PER_S)


def cdr_string(text: str) -> bytes:
    """A string's bytes in CDR: UTF-8 and its terminating NUL (the length goes before)."""
    return text.encode() + b"\0"


class Layout:
    """A ``struct`` format for one whole message whose strings and sequence lengths are
    fixed, built field by field with CDR's alignment: ``Layout().stamp("").scalar("Q")``."""

    def __init__(self):
        self.codes = ["<4s"]
        self.offset = 0                  # bytes after the encapsulation header

    def _pad_to(self, size: int) -> None:
        pad = -self.offset % size
        if pad:
            self.codes.append(f"{pad}x")
            self.offset += pad

    def scalar(self, code: str, count: int = 1) -> Layout:
        size = struct.calcsize(code)
        self._pad_to(size)
        self.codes.append(f"{count}{code}" if count != 1 else code)
        self.offset += size * count
        return self

    def string(self, text: str) -> Layout:
        """A string of fixed content (pack its ``(length, bytes)``: ``string_value``)."""
        self.scalar("I")
        size = len(cdr_string(text))
        self.codes.append(f"{size}s")
        self.offset += size
        return self

    def doubles(self, count: int) -> Layout:
        """A float64[] of ``count`` elements (pack the count, then the elements)."""
        self.scalar("I")
        if count:
            self.scalar("d", count)
        return self

    def stamp(self, frame_id: str) -> Layout:
        """std_msgs/Header: stamp (sec, nanosec) and ``frame_id``."""
        return self.scalar("i").scalar("I").string(frame_id)

    def struct(self) -> struct.Struct:
        return struct.Struct("".join(self.codes))


def string_value(text: str) -> tuple[int, bytes]:
    """What ``Layout.string`` packs: the CDR length and bytes of ``text``."""
    data = cdr_string(text)
    return len(data), data


# ---------------------------------------------------------------------------- encoders
class ClockEncoder:
    """rosgraph_msgs/Clock."""

    def __init__(self):
        self.struct = Layout().scalar("i").scalar("I").struct()

    def encode(self, stamp_ns: int) -> bytes:
        return self.struct.pack(ENCAPSULATION, *divmod(stamp_ns, NS_PER_S))


class JointStateEncoder:
    """sensor_msgs/JointState of the joints ``names``: position, velocity and effort of
    each, in that order."""

    def __init__(self, names, frame_id: str = ""):
        self.names = tuple(names)
        n = len(self.names)
        layout = Layout().stamp(frame_id).scalar("I")
        for name in self.names:
            layout.string(name)
        self.struct = layout.doubles(n).doubles(n).doubles(n).struct()
        self.frame_id = string_value(frame_id)
        self.name_values = (n, *(v for name in self.names for v in string_value(name)))
        self.count = n

    def encode(self, stamp_ns: int, position, velocity, effort) -> bytes:
        n = self.count
        return self.struct.pack(ENCAPSULATION, *divmod(stamp_ns, NS_PER_S), *self.frame_id,
                                *self.name_values, n, *position, n, *velocity, n, *effort)


class CommandEncoder:
    """stage_interfaces/AxisCommand."""

    def __init__(self, frame_id: str = ""):
        self.struct = Layout().stamp(frame_id).scalar("Q").scalar("d", 2).struct()
        self.frame_id = string_value(frame_id)

    def encode(self, stamp_ns: int, tick: int, current: float, force: float) -> bytes:
        return self.struct.pack(ENCAPSULATION, *divmod(stamp_ns, NS_PER_S), *self.frame_id,
                                tick, current, force)


class SetpointEncoder:
    """stage_interfaces/ContourSetpoint of the contour named ``contour``."""

    def __init__(self, contour: str, frame_id: str = ""):
        self.contour = contour
        self.struct = (Layout().stamp(frame_id).scalar("Q").scalar("d", 6).string(contour)
                       .scalar("?").struct())
        self.frame_id = string_value(frame_id)
        self.contour_value = string_value(contour)

    def encode(self, stamp_ns: int, tick: int, x: float, y: float, vx: float, vy: float,
               ax: float, ay: float, last: bool) -> bytes:
        return self.struct.pack(ENCAPSULATION, *divmod(stamp_ns, NS_PER_S), *self.frame_id,
                                tick, x, y, vx, vy, ax, ay, *self.contour_value, last)


CONTROLLER_STATE_VALUES = ("reference", "e", "e_dot", "s", "f_hat", "g_hat", "u_switch",
                           "current", "theta_f_norm", "theta_g_norm", "theta_p_norm",
                           "compute_time")


class ControllerStateEncoder:
    """stage_interfaces/ControllerState of one axis and controller; the twelve float64 of
    ``CONTROLLER_STATE_VALUES`` in that order."""

    def __init__(self, axis: str, controller: str, frame_id: str = ""):
        self.axis, self.controller = axis, controller
        self.struct = (Layout().stamp(frame_id).scalar("Q").string(axis).string(controller)
                       .scalar("d", len(CONTROLLER_STATE_VALUES)).struct())
        self.frame_id = string_value(frame_id)
        self.names = (*string_value(axis), *string_value(controller))

    def encode(self, stamp_ns: int, tick: int, *values: float) -> bytes:
        return self.struct.pack(ENCAPSULATION, *divmod(stamp_ns, NS_PER_S), *self.frame_id,
                                tick, *self.names, *values)


# ---------------------------------------------------------------------------- decoders
def _aligned(offset: int, size: int) -> int:
    """``offset`` (in the buffer, header included) moved up to CDR alignment ``size``."""
    return offset + (-(offset - HEADER_BYTES) % size)


def header_of(data) -> tuple[int, int]:
    """(stamp in ns, buffer offset after ``frame_id``) of a message that starts with a
    std_msgs/Header; a Clock's time reads the same way (its offset is then meaningless)."""
    if data[0] != 0 or data[1] != 1:
        raise CdrError(f"not little-endian CDR (encapsulation {bytes(data[:4]).hex()})")
    try:
        sec, nanosec, frame = _STAMP.unpack_from(data, HEADER_BYTES)
    except struct.error as exc:
        raise CdrError(f"a message of {len(data)} bytes has no header: {exc}") from None
    return sec * NS_PER_S + nanosec, HEADER_BYTES + 12 + frame


def stamp_of(data) -> int:
    """The stamp of a message that starts with a Header (or a Clock's time), in ns."""
    if data[0] != 0 or data[1] != 1:
        raise CdrError(f"not little-endian CDR (encapsulation {bytes(data[:4]).hex()})")
    sec, nanosec = struct.unpack_from("<iI", data, HEADER_BYTES)
    return sec * NS_PER_S + nanosec


_COMMAND = struct.Struct("<Q2d")
_SETPOINT = struct.Struct("<Q6d")
_BOOL = struct.Struct("<?")


def _unpack(body: struct.Struct, data, offset: int, what: str) -> tuple:
    try:
        return body.unpack_from(data, offset)
    except struct.error:
        raise CdrError(f"{what}: {len(data)} bytes are too short") from None


def decode_command(data) -> tuple[int, int, float, float]:
    """stage_interfaces/AxisCommand: (stamp ns, tick, current, force)."""
    stamp, offset = header_of(data)
    return (stamp, *_unpack(_COMMAND, data, _aligned(offset, 8), "AxisCommand"))


def _string_at(data, offset: int) -> tuple[str, int]:
    """A CDR string at ``offset`` (aligned here): its text and the offset after it."""
    offset = _aligned(offset, 4)
    (size,) = _unpack(_UINT32, data, offset, "string")
    end = offset + 4 + size
    if size == 0 or end > len(data):
        raise CdrError(f"a string of length {size} at byte {offset} does not fit")
    return bytes(data[offset + 4:end - 1]).decode(), end


def decode_setpoint(data) -> tuple:
    """stage_interfaces/ContourSetpoint: (stamp ns, tick, x, y, vx, vy, ax, ay, contour,
    last)."""
    stamp, offset = header_of(data)
    offset = _aligned(offset, 8)
    values = _unpack(_SETPOINT, data, offset, "ContourSetpoint")
    contour, offset = _string_at(data, offset + _SETPOINT.size)
    (last,) = _unpack(_BOOL, data, offset, "ContourSetpoint")
    return (stamp, *values, contour, last)


class JointStateDecoder:
    """sensor_msgs/JointState: ``decode(data)`` gives (stamp ns, names, position, velocity,
    effort), the last four as tuples. The layout after the header depends only on the
    frame_id, the names and the three lengths: it is kept for the message seen last, so
    a stream of states with the same joints costs one ``unpack_from`` each. Bytes after
    the last field are allowed (rclpy's serialised messages may have a few)."""

    def __init__(self):
        self.prefix = b""         # the bytes from the frame_id's length to the last name
        self.names: tuple[str, ...] = ()
        self.size = 0             # the bytes up to its last field
        self.counts = ()
        self.body: struct.Struct | None = None

    def decode(self, data) -> tuple:
        stamp, _ = header_of(data)
        start = HEADER_BYTES + 8
        values = None
        if self.body is not None and len(data) >= self.size \
                and data.startswith(self.prefix, start):
            values = self.body.unpack_from(data, start + len(self.prefix))
            n0, n1, _ = self.counts
            if (values[0], values[1 + n0], values[2 + n0 + n1]) != self.counts:
                values = None                 # the same joints, other lengths
        if values is None:
            self._learn(data)
            values = self.body.unpack_from(data, start + len(self.prefix))
        a = 1 + self.counts[0]
        b = a + 1 + self.counts[1]
        return (stamp, self.names, values[1:a], values[a + 1:b], values[b + 1:])

    def _learn(self, data) -> None:
        """Read the layout of ``data`` field by field (any frame_id, names and lengths)."""
        _, offset = header_of(data)
        offset = _aligned(offset, 4)
        (count,) = _unpack(_UINT32, data, offset, "JointState")
        offset += 4
        names = []
        for _ in range(count):
            name, offset = _string_at(data, offset)
            names.append(name)
        start = HEADER_BYTES + 8
        counts, codes, position = [], ["<"], offset

        def pad_to(size: int) -> int:
            aligned = _aligned(position, size)
            if aligned > position:
                codes.append(f"{aligned - position}x")
            return aligned

        for _ in range(3):                       # position, velocity, effort
            position = pad_to(4)
            (n,) = _unpack(_UINT32, data, position, "JointState")
            codes.append("I")
            position += 4
            if n:
                position = pad_to(8)
                codes.append(f"{n}d")
                position += 8 * n
            counts.append(n)
        if position > len(data):     # (rclpy may leave a few bytes after the last field)
            raise CdrError(f"JointState: {len(data)} bytes are too short, its fields end "
                           f"at {position}")
        self.prefix = bytes(data[start:offset])
        self.names, self.counts, self.size = tuple(names), tuple(counts), len(data)
        self.body = struct.Struct("".join(codes))


# ---------------------------------------------------------------------------- diagnostics
# diagnostic_msgs/DiagnosticArray (see the module docstring): strings of any length in
# nested sequences, so no fixed layout.
DIAGNOSTICS_FIELDS = {
    "diagnostic_msgs/msg/DiagnosticArray": (*STAMP_FIELDS,
                                            ("status", "diagnostic_msgs/msg/DiagnosticStatus[]")),
    "diagnostic_msgs/msg/DiagnosticStatus": (("level", "byte"), ("name", "string"),
                                             ("message", "string"), ("hardware_id", "string"),
                                             ("values", "diagnostic_msgs/msg/KeyValue[]")),
    "diagnostic_msgs/msg/KeyValue": (("key", "string"), ("value", "string")),
}
# DiagnosticStatus.level (a byte): its constants
DIAGNOSTIC_LEVELS = {"OK": 0, "WARN": 1, "ERROR": 2, "STALE": 3}

_PADDING = tuple(bytes(n) for n in range(8))
_TIME = struct.Struct("<iI")
# pad zeros, then a uint32: _PACK_PADDED_UINT32[pad](value)
_PACK_PADDED_UINT32 = tuple(struct.Struct(f"<{pad}xI").pack for pad in range(4))


class CdrWriter:
    """CDR bytes written field by field, for messages whose strings and sequences vary:
    ``CdrWriter().stamp(ns, "").uint32(2).strings(["a", "b"]).bytes()``. Each field is
    aligned to its own size counted from the end of the encapsulation header (zero
    padding), as in the module docstring."""

    def __init__(self):
        self.buffer = bytearray(ENCAPSULATION)

    def align(self, size: int) -> CdrWriter:
        self.buffer += _PADDING[-(len(self.buffer) - HEADER_BYTES) % size]
        return self

    def octet(self, value: int) -> CdrWriter:
        """A byte, octet or uint8 (no alignment)."""
        self.buffer.append(value)
        return self

    def uint32(self, value: int) -> CdrWriter:
        """A uint32, also the count before a sequence's elements."""
        self.align(4)
        self.buffer += _UINT32.pack(value)
        return self

    def strings(self, texts) -> CdrWriter:
        """Strings one after the other, each: uint32 length (its UTF-8 bytes and the NUL)
        aligned to 4, the bytes, the NUL."""
        buffer = self.buffer
        for text in texts:
            data = text.encode()
            buffer += _PACK_PADDED_UINT32[-(len(buffer) - HEADER_BYTES) % 4](len(data) + 1)
            buffer += data
            buffer.append(0)
        return self

    def string_pairs(self, mapping) -> CdrWriter:
        """Each key and ``str(value)`` of ``mapping`` as two strings (a KeyValue[]'s
        elements; ``strings`` unrolled: this is the loop a report spends its time in)."""
        buffer = self.buffer
        for key, value in mapping.items():
            data = key.encode()
            buffer += _PACK_PADDED_UINT32[-(len(buffer) - HEADER_BYTES) % 4](len(data) + 1)
            buffer += data
            buffer.append(0)
            data = str(value).encode()
            buffer += _PACK_PADDED_UINT32[-(len(buffer) - HEADER_BYTES) % 4](len(data) + 1)
            buffer += data
            buffer.append(0)
        return self

    def stamp(self, stamp_ns: int, frame_id: str = "") -> CdrWriter:
        """std_msgs/Header: stamp (sec, nanosec) of integer ns and ``frame_id``."""
        self.align(4)
        self.buffer += _TIME.pack(*divmod(stamp_ns, NS_PER_S))
        return self.strings((frame_id,))

    def bytes(self) -> bytes:
        return bytes(self.buffer)


class DiagnosticStatusValues(NamedTuple):
    """One diagnostic_msgs/DiagnosticStatus as plain values; ``values``: its KeyValues as
    key -> value (a key given twice: its last value)."""
    level: int
    name: str
    message: str
    hardware_id: str
    values: dict


def encode_diagnostics(stamp_ns: int, statuses, frame_id: str = "") -> bytes:
    """diagnostic_msgs/DiagnosticArray of ``statuses``: each (level, name, message,
    hardware_id, values), level an int 0..255 (``DIAGNOSTIC_LEVELS``), values a mapping
    key -> value, every value written as ``str(value)`` (a KeyValue each, in its order)."""
    statuses = list(statuses)
    writer = CdrWriter().stamp(stamp_ns, frame_id).uint32(len(statuses))
    for level, name, message, hardware_id, values in statuses:
        writer.octet(level).strings((name, message, hardware_id))
        writer.uint32(len(values)).string_pairs(values)
    return writer.bytes()


def decode_diagnostics(data) -> tuple[int, str, list[DiagnosticStatusValues]]:
    """diagnostic_msgs/DiagnosticArray: (stamp ns, frame_id, statuses). Bytes after the
    last field are allowed; anything else that is not such a message is a CdrError."""
    data = bytes(data)
    if len(data) < HEADER_BYTES + 12 or data[0] != 0 or data[1] != 1:
        raise CdrError(f"not a little-endian CDR DiagnosticArray ({len(data)} bytes, "
                       f"encapsulation {data[:4].hex()})")
    unpack_uint32 = _UINT32.unpack_from

    def strings_at(offset: int, count: int) -> tuple[list[str], int]:
        """``count`` strings from ``offset`` on, and the offset after them."""
        texts = []
        for _ in range(count):
            offset += -(offset - HEADER_BYTES) % 4
            size = unpack_uint32(data, offset)[0]         # with its NUL
            start, offset = offset + 4, offset + 4 + size
            if size == 0 or data[offset - 1] != 0:        # (IndexError past the end)
                raise CdrError(f"no string of length {size} at byte {start - 4}")
            texts.append(data[start:offset - 1].decode())
        return texts, offset

    def uint32_at(offset: int) -> tuple[int, int]:
        offset += -(offset - HEADER_BYTES) % 4
        return unpack_uint32(data, offset)[0], offset + 4

    try:
        sec, nanosec = _TIME.unpack_from(data, HEADER_BYTES)
        (frame_id,), offset = strings_at(HEADER_BYTES + 8, 1)
        count, offset = uint32_at(offset)
        statuses = []
        for _ in range(count):
            level = data[offset]
            (name, message, hardware_id), offset = strings_at(offset + 1, 3)
            pairs, offset = uint32_at(offset)
            texts, offset = strings_at(offset, 2 * pairs)
            keys_and_values = iter(texts)
            statuses.append(DiagnosticStatusValues(level, name, message, hardware_id,
                                                   dict(zip(keys_and_values, keys_and_values))))
    except (struct.error, IndexError, UnicodeDecodeError) as exc:
        raise CdrError(f"not a DiagnosticArray of {len(data)} bytes: {exc}") from None
    return sec * NS_PER_S + nanosec, frame_id, statuses
