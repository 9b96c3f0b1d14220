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
"""
from __future__ import annotations

import enum
import math
import zlib

from construct import (Array, Checksum, ChecksumError, Const, ConstructError, Float64b, Int8ub,
                       Int32ub, Int64ub, PaddedString, RawCopy, Struct, this)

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


def build_state(**fields) -> bytes:
    return StatePacket.build({"body": {"value": fields}})


def build_command(sequence: int, tick: int, flags: int, current) -> bytes:
    return CommandPacket.build({"body": {"value": dict(sequence=sequence, tick=tick, flags=flags,
                                                       current=list(current))}})


def _parse(packet, data: bytes):
    size = STATE_SIZE if packet is StatePacket else COMMAND_SIZE
    if len(data) != size:
        raise ProtocolError(f"wrong size: {len(data)} bytes, expected {size}")
    try:
        return packet.parse(data).body.value
    except ChecksumError as exc:
        raise ProtocolError("bad CRC") from exc
    except ConstructError as exc:
        raise ProtocolError(f"malformed packet: {exc.__class__.__name__}") from exc


STATE_SIZE = len(build_state(sequence=0, tick=0, drive_id="", flags=0, fault=0, command_sequence=0,
                             round_trip_us=0, deadline_misses=0, rejected=0, position=[0, 0],
                             velocity=[0, 0], current=[0, 0]))
COMMAND_SIZE = len(build_command(0, 0, 0, [0.0, 0.0]))


def parse_state(data: bytes):
    return _parse(StatePacket, data)


def parse_command(data: bytes):
    return _parse(CommandPacket, data)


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
