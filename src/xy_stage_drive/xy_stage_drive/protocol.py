"""The networked drive's UDP protocol, declared with ``construct`` (no ROS).

One UDP datagram per packet, big-endian, each ending in a CRC-32 of everything before it.
Both kinds start with the magic ``XYD1`` and a kind byte:

STATE (drive -> host, every tick of the drive's own 1 kHz clock)
    sequence u32      +1 per packet
    tick u64          the drive's tick counter (t = tick * Ts since the drive started)
    drive_id 16 B     ASCII name of the drive, zero-padded (the host checks it)
    flags u8          bit 0 enabled, bit 1 fault
    fault u8          FaultCode: why the drive is in fault
    command_sequence u32   sequence of the last command applied
    round_trip_us u32      state sent -> its answer received, last measured [us]
    deadline_misses u32    ticks the drive served more than one period late
    rejected u32           command packets dropped: bad CRC, stale or repeated sequence
    position f64[2], velocity f64[2], current f64[2]   x and y, SI units

COMMAND (host -> drive)
    sequence u32      strictly increasing; a repeat or an older one is dropped
    tick u64          the state tick this command answers
    flags u8          bit 0 enable (servo on; 0 = servo off), bit 1 reset a fault
    current f64[2]    i_q* of x and y [A]

A command from a new host address opens a new session: the drive disables itself and its
sequence numbering starts afresh. A command with a bad CRC, a repeated or older sequence
number, or (while enabling) answering a state more than 100 ticks old (late) is dropped and
counted in ``rejected``. The drive applies the newest valid command on each tick, disables
itself (fault COMMAND_TIMEOUT) when no valid command arrived for its timeout, and treats
NaN/inf or a current beyond its limit as a fault (BAD_COMMAND).

The ``construct`` structs below are the declaration of the wire format. Packets are built
and parsed on the 1 kHz path by precompiled ``struct`` codecs of the same layout (about
2 us a packet instead of 30-60 us with construct, which on a 2-core machine is a tenth of
the tick budget at both ends); the tests check that both agree byte for byte.
"""
from __future__ import annotations

import enum
import math
import struct
import zlib

from construct import (Array, Checksum, Const, Float64b, Int8ub, Int32ub, Int64ub, PaddedString,
                       RawCopy, Struct, this)

MAGIC = b"XYD1"
STATE, COMMAND = 1, 2
ENABLED, FAULT = 0x01, 0x02          # STATE flags
ENABLE, RESET = 0x01, 0x02           # COMMAND flags


class FaultCode(enum.IntEnum):
    NONE = 0
    COMMAND_TIMEOUT = 1
    BAD_COMMAND = 2
    TRAVEL_LIMIT = 3


class ProtocolError(ValueError):
    """A datagram that is not a valid packet (wrong magic or kind, bad CRC, wrong size)."""


def _framed(body):
    return Struct("body" / RawCopy(body),
                  "crc" / Checksum(Int32ub, lambda data: zlib.crc32(data), this.body.data))


StateBody = Struct(
    "magic" / Const(MAGIC), "kind" / Const(STATE, Int8ub),
    "sequence" / Int32ub, "tick" / Int64ub, "drive_id" / PaddedString(16, "ascii"),
    "flags" / Int8ub, "fault" / Int8ub, "command_sequence" / Int32ub,
    "round_trip_us" / Int32ub, "deadline_misses" / Int32ub, "rejected" / Int32ub,
    "position" / Array(2, Float64b), "velocity" / Array(2, Float64b),
    "current" / Array(2, Float64b))
CommandBody = Struct(
    "magic" / Const(MAGIC), "kind" / Const(COMMAND, Int8ub),
    "sequence" / Int32ub, "tick" / Int64ub, "flags" / Int8ub, "current" / Array(2, Float64b))
StatePacket = _framed(StateBody)
CommandPacket = _framed(CommandBody)


# The same layouts as StateBody and CommandBody, for the struct module (big-endian).
_STATE_BODY = struct.Struct(">4sBIQ16sBBIIII6d")
_COMMAND_BODY = struct.Struct(">4sBIQB2d")
_CRC = struct.Struct(">I")
STATE_SIZE = _STATE_BODY.size + _CRC.size          # 103
COMMAND_SIZE = _COMMAND_BODY.size + _CRC.size      # 38


class Packet(dict):
    """A parsed packet: its fields by name, as attributes or items (like construct's
    Container)."""
    __getattr__ = dict.__getitem__


def _frame(body: bytes) -> bytes:
    return body + _CRC.pack(zlib.crc32(body))


def build_state(*, sequence, tick, drive_id, flags, fault, command_sequence, round_trip_us,
                deadline_misses, rejected, position, velocity, current) -> bytes:
    name = drive_id.encode("ascii")
    if len(name) > 16:
        raise ValueError(f"drive_id {drive_id!r} is longer than 16 bytes")
    return _frame(_STATE_BODY.pack(MAGIC, STATE, sequence, tick, name, flags, fault,
                                   command_sequence, round_trip_us, deadline_misses, rejected,
                                   *position, *velocity, *current))


def build_command(sequence: int, tick: int, flags: int, current) -> bytes:
    return _frame(_COMMAND_BODY.pack(MAGIC, COMMAND, sequence, tick, flags, *current))


def _check(data: bytes, size: int, kind: int) -> None:
    if len(data) != size:
        raise ProtocolError(f"wrong size: {len(data)} bytes, expected {size}")
    if data[:4] != MAGIC:
        raise ProtocolError(f"malformed packet: magic {bytes(data[:4])!r}, expected {MAGIC!r}")
    if data[4] != kind:
        raise ProtocolError(f"malformed packet: kind {data[4]}, expected {kind}")
    if _CRC.unpack_from(data, size - 4)[0] != zlib.crc32(data[:size - 4]):
        raise ProtocolError("bad CRC")


def parse_state(data: bytes) -> Packet:
    _check(data, STATE_SIZE, STATE)
    (_, _, sequence, tick, name, flags, fault, command_sequence, round_trip_us, deadline_misses,
     rejected, x, y, vx, vy, ix, iy) = _STATE_BODY.unpack_from(data)
    try:
        drive_id = name.rstrip(b"\0").decode("ascii")
    except UnicodeDecodeError as exc:
        raise ProtocolError("malformed packet: drive_id is not ASCII") from exc
    return Packet(sequence=sequence, tick=tick, drive_id=drive_id, flags=flags, fault=fault,
                  command_sequence=command_sequence, round_trip_us=round_trip_us,
                  deadline_misses=deadline_misses, rejected=rejected, position=[x, y],
                  velocity=[vx, vy], current=[ix, iy])


def parse_command(data: bytes) -> Packet:
    _check(data, COMMAND_SIZE, COMMAND)
    _, _, sequence, tick, flags, ix, iy = _COMMAND_BODY.unpack_from(data)
    return Packet(sequence=sequence, tick=tick, flags=flags, current=[ix, iy])


def finite(values) -> bool:
    return all(math.isfinite(v) for v in values)


def parse_address(text: str) -> tuple[str, int]:
    """``udp://HOST:PORT`` -> (HOST, PORT)."""
    if not text.startswith("udp://") or ":" not in text[6:]:
        raise ValueError(f"drive address must look like udp://HOST:PORT, got {text!r}")
    host, _, port = text[6:].rpartition(":")
    if not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"bad port in drive address {text!r}")
    return host, int(port)
