"""The networked drive's UDP protocol, declared with ``construct`` (no ROS).

One UDP datagram per packet, big-endian. Every STATE and COMMAND ends in a 32-byte tag,
HMAC-SHA256 under the session key Ks of everything before it (``auth.py``: the key file,
the HELLO/WELCOME handshake that derives Ks, ``Sealer``); a packet of another key or
another session, or a corrupted one, fails its tag. All kinds start with the magic
``XYD2`` and a kind byte (1 STATE, 2 COMMAND; 3 HELLO and 4 WELCOME are ``auth``'s):

STATE (drive -> host, every tick of the drive's own 1 kHz clock; 131 bytes)
    sequence u32      +1 per packet; the host drops one not above the last (a replay)
    tick u64          the drive's tick counter (t = tick * Ts since the drive started)
    drive_id 16 B     ASCII name of the drive, zero-padded (the host checks it)
    flags u8          bit 0 enabled, bit 1 fault
    fault u8          FaultCode: why the drive is in fault
    command_sequence u32   sequence of the last command applied
    round_trip_us u32      state sent -> its answer received, last measured [us]
    deadline_misses u32    ticks the drive served more than one period late
    rejected u32           packets dropped: malformed, a bad tag (forged, another session,
                           corrupted), a stranger's, a replayed or late command, a bad HELLO
    position f64[2], velocity f64[2], current f64[2]   x and y, SI units
    tag 32 B          HMAC-SHA256(Ks, all of the above)

COMMAND (host -> drive; 66 bytes)
    sequence u32      strictly increasing within a session; a repeat or an older one is
                      a replay: dropped
    tick u64          the state tick this command answers
    flags u8          bit 0 enable (servo on; 0 = servo off), bit 1 reset a fault
    current f64[2]    i_q* of x and y [A]
    tag 32 B          HMAC-SHA256(Ks, all of the above)

The drive sends its states to the host of its current session only, sealed with that
session's Ks. A session begins with the first COMMAND sealed with the Ks of a completed
handshake: the drive disables itself, the sequence numbering starts afresh, and that first
command may not enable. A command with a bad tag, from outside the session, with a
repeated or older sequence number, or (while enabling) answering a state more than 100
ticks old (late) is dropped and counted in ``rejected``: it changes nothing else. The drive
applies the newest valid command on each tick, disables itself (fault COMMAND_TIMEOUT) when
no valid command arrived for its timeout, and treats NaN/inf or a current beyond its limit
as a fault (BAD_COMMAND).

The ``construct`` structs below are the declaration of the wire format (build and parse
them with ``key=Ks``). Packets are built and parsed on the 1 kHz path by precompiled
``struct`` codecs of the same layout and the session's ``Sealer`` (1.5-3 us a packet, the
tag ~1 us of it, instead of 30-60 us with construct, which on a 2-core machine is a tenth of
the tick budget at both ends); the tests check that both agree byte for byte.
"""
from __future__ import annotations

import enum
import hmac
import math
import struct

from construct import (Array, Bytes, Checksum, Const, Float64b, Int8ub, Int32ub, Int64ub,
                       PaddedString, RawCopy, Struct)

from xy_stage_drive.auth import MAGIC, TAG_SIZE, AuthError, Sealer

STATE, COMMAND = 1, 2
ENABLED, FAULT = 0x01, 0x02          # STATE flags
ENABLE, RESET = 0x01, 0x02           # COMMAND flags


class FaultCode(enum.IntEnum):
    NONE = 0
    COMMAND_TIMEOUT = 1
    BAD_COMMAND = 2
    TRAVEL_LIMIT = 3


class ProtocolError(ValueError):
    """A datagram that is not a packet of its kind (wrong magic, kind or size)."""


# What a receiver drops and counts: not a packet of the kind, or not sealed for the session.
BAD_PACKET = (ProtocolError, AuthError)


def _hmac_sha256(key_and_body) -> bytes:
    key, body = key_and_body
    return hmac.digest(key, body, "sha256")


def _sealed(body):
    """``body`` followed by its HMAC-SHA256 under the ``key`` given to build/parse."""
    return Struct("body" / RawCopy(body),
                  "tag" / Checksum(Bytes(TAG_SIZE), _hmac_sha256,
                                   lambda this: (this._params.key, this.body.data)))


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
StatePacket = _sealed(StateBody)
CommandPacket = _sealed(CommandBody)


# The same layouts as StateBody and CommandBody, for the struct module (big-endian).
_STATE_BODY = struct.Struct(">4sBIQ16sBBIIII6d")
_COMMAND_BODY = struct.Struct(">4sBIQB2d")
STATE_SIZE = _STATE_BODY.size + TAG_SIZE           # 99 + 32 = 131
COMMAND_SIZE = _COMMAND_BODY.size + TAG_SIZE       # 34 + 32 = 66


class Packet:
    """A parsed packet: its fields by name, as attributes or items (like construct's
    Container). The fields are the instance's attributes: a dict subclass with
    ``__getattr__ = dict.__getitem__`` (as before) paid a failed attribute lookup, an
    AttributeError raised and caught, for every field read (~1.5 us each, ~30 us a state in
    the bridge)."""

    def __init__(self, **fields):
        self.__dict__.update(fields)

    def __getitem__(self, name: str):
        return self.__dict__[name]

    def __repr__(self) -> str:
        return f"Packet({self.__dict__!r})"


def build_state(sealer: Sealer, *, sequence, tick, drive_id, flags, fault, command_sequence,
                round_trip_us, deadline_misses, rejected, position, velocity, current) -> bytes:
    """A STATE packet sealed by ``sealer`` (the session's)."""
    return sealer.seal(state_body(
        sequence=sequence, tick=tick, drive_id=drive_id, flags=flags, fault=fault,
        command_sequence=command_sequence, round_trip_us=round_trip_us,
        deadline_misses=deadline_misses, rejected=rejected, position=position,
        velocity=velocity, current=current))


def state_body(*, sequence, tick, drive_id, flags, fault, command_sequence, round_trip_us,
               deadline_misses, rejected, position, velocity, current) -> bytes:
    """A STATE packet without its tag (the drive seals it for its current session)."""
    name = drive_id.encode("ascii")
    if len(name) > 16:
        raise ValueError(f"drive_id {drive_id!r} is longer than 16 bytes")
    return _STATE_BODY.pack(MAGIC, STATE, sequence, tick, name, flags, fault, command_sequence,
                            round_trip_us, deadline_misses, rejected, *position, *velocity,
                            *current)


def build_command(sealer: Sealer, sequence: int, tick: int, flags: int, current) -> bytes:
    """A COMMAND packet sealed by ``sealer`` (the session's)."""
    return sealer.seal(_COMMAND_BODY.pack(MAGIC, COMMAND, sequence, tick, flags, *current))


def check_format(data: bytes, kind: int) -> None:
    """``ProtocolError`` unless ``data`` has the size, magic and kind of a ``kind`` packet
    (its tag is checked by the session's ``Sealer``)."""
    size = STATE_SIZE if kind == STATE else COMMAND_SIZE
    if len(data) != size:
        raise ProtocolError(f"wrong size: {len(data)} bytes, expected {size}")
    if data[:4] != MAGIC:
        raise ProtocolError(f"malformed packet: magic {bytes(data[:4])!r}, expected {MAGIC!r}")
    if data[4] != kind:
        raise ProtocolError(f"malformed packet: kind {data[4]}, expected {kind}")


def parse_state(sealer: Sealer, data: bytes) -> Packet:
    """The fields of a STATE packet; ``ProtocolError`` if it is not one, ``AuthError`` if
    ``sealer`` did not seal it."""
    check_format(data, STATE)
    sealer.check(data)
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


def command_of(data: bytes) -> Packet:
    """The fields of a COMMAND packet whose format and tag were checked (the drive opens
    it with ``DriveSessions.open_command``)."""
    _, _, sequence, tick, flags, ix, iy = _COMMAND_BODY.unpack_from(data)
    return Packet(sequence=sequence, tick=tick, flags=flags, current=[ix, iy])


def parse_command(sealer: Sealer, data: bytes) -> Packet:
    """The fields of a COMMAND packet; ``ProtocolError`` if it is not one, ``AuthError`` if
    ``sealer`` did not seal it."""
    check_format(data, COMMAND)
    sealer.check(data)
    return command_of(data)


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
