"""The networked drive's UDP protocol: round trips, seals, kinds, addresses."""
import math
import random

import pytest
from construct import ChecksumError

from xy_stage_drive import auth
from xy_stage_drive import protocol as proto

KEY = bytes(range(100, 132))                 # a session key
SEALER = auth.Sealer(KEY)
STATE = dict(sequence=7, tick=123456789, drive_id="xy-emulator", flags=proto.ENABLED,
             fault=int(proto.FaultCode.NONE), command_sequence=6, round_trip_us=850,
             deadline_misses=3, rejected=1, position=[0.0125, -0.003],
             velocity=[0.016, 0.0], current=[1.25, -0.5])


def test_state_round_trip():
    packet = proto.build_state(SEALER, **STATE)
    assert len(packet) == proto.STATE_SIZE == 131 and packet[:4] == b"XYD2" and packet[4] == 1
    back = proto.parse_state(SEALER, packet)
    for key, value in STATE.items():
        assert (list(back[key]) if isinstance(value, list) else back[key]) == value


def test_command_round_trip_keeps_nan_for_the_drive_to_judge():
    packet = proto.build_command(SEALER, 42, 99, proto.ENABLE | proto.RESET, [math.nan, 2.5])
    assert len(packet) == proto.COMMAND_SIZE == 66 and packet[4] == 2
    back = proto.parse_command(SEALER, packet)
    assert back.sequence == 42 and back.tick == 99 and back.flags == 3
    assert math.isnan(back.current[0]) and back.current[1] == 2.5
    assert not proto.finite(back.current)


def test_the_tag_is_the_hmac_sha256_of_the_rest_under_the_session_key():
    packet = proto.build_command(SEALER, 1, 2, 0, [0.0, 0.0])
    assert packet == auth.seal(KEY, packet[:-32])


@pytest.mark.parametrize("flip", [0, 5, 20, 33, 34, 65])
def test_any_flipped_bit_is_rejected(flip):
    packet = bytearray(proto.build_command(SEALER, 1, 2, 0, [0.0, 0.0]))
    packet[flip] ^= 0x10
    with pytest.raises(proto.BAD_PACKET):
        proto.parse_command(SEALER, bytes(packet))


def test_another_key_or_session_is_rejected():
    for key in (auth.LOOPBACK_KEY, bytes(32), KEY[::-1]):
        with pytest.raises(auth.AuthError):
            proto.parse_state(auth.Sealer(key), proto.build_state(SEALER, **STATE))
        with pytest.raises(auth.AuthError):
            proto.parse_command(SEALER, proto.build_command(auth.Sealer(key), 1, 2, 0, [0, 0]))


def test_kinds_and_sizes_are_checked():
    with pytest.raises(proto.ProtocolError):
        proto.parse_command(SEALER, proto.build_state(SEALER, **STATE))
    with pytest.raises(proto.ProtocolError):
        proto.parse_state(SEALER, proto.build_command(SEALER, 1, 2, 0, [0.0, 0.0]))
    with pytest.raises(proto.ProtocolError):
        proto.parse_command(SEALER, b"XYD2\x02short")
    with pytest.raises(proto.ProtocolError, match="wrong size"):
        proto.parse_command(SEALER, proto.build_command(SEALER, 1, 2, 0, [0.0, 0.0]) + b"junk")
    old = bytearray(proto.build_command(SEALER, 1, 2, 0, [0.0, 0.0]))
    old[:4] = b"XYD1"                                     # the unauthenticated protocol's
    with pytest.raises(proto.ProtocolError, match="magic"):
        proto.parse_command(SEALER, bytes(old))


def test_addresses():
    assert proto.parse_address("udp://127.0.0.1:47800") == ("127.0.0.1", 47800)
    for bad in ("tcp://127.0.0.1:1", "udp://127.0.0.1", "udp://h:0", "udp://h:x"):
        with pytest.raises(ValueError, match="udp://HOST:PORT|bad port"):
            proto.parse_address(bad)


def test_the_fast_codecs_match_the_construct_declaration():
    """build_/parse_ use struct codecs and a Sealer on the 1 kHz path; the construct structs
    declare the wire format: both must agree byte for byte, every field at its full range,
    the tag included."""
    rng = random.Random(7)
    for _ in range(200):
        state = dict(sequence=rng.randrange(2**32), tick=rng.randrange(2**64),
                     drive_id="".join(rng.choice("abcxyz-0189") for _ in range(rng.randrange(17))),
                     flags=rng.randrange(256), fault=rng.randrange(256),
                     command_sequence=rng.randrange(2**32), round_trip_us=rng.randrange(2**32),
                     deadline_misses=rng.randrange(2**32), rejected=rng.randrange(2**32),
                     position=[rng.uniform(-1, 1), rng.uniform(-1e300, 1e300)],
                     velocity=[rng.uniform(-1, 1), -0.0], current=[math.inf, rng.uniform(-10, 10)])
        packet = proto.build_state(SEALER, **state)
        assert packet == proto.StatePacket.build({"body": {"value": state}}, key=KEY)
        declared = proto.StatePacket.parse(packet, key=KEY).body.value
        fast = proto.parse_state(SEALER, packet)
        for key in state:
            assert list(fast[key]) == list(declared[key]) if isinstance(state[key], list) \
                else fast[key] == declared[key] == getattr(fast, key)
        command = dict(sequence=rng.randrange(2**32), tick=rng.randrange(2**64),
                       flags=rng.randrange(256), current=[rng.uniform(-10, 10), math.nan])
        packet = proto.build_command(SEALER, **command)
        assert packet == proto.CommandPacket.build({"body": {"value": command}}, key=KEY)
        fast = proto.parse_command(SEALER, packet)
        assert (fast.sequence, fast.tick, fast.flags, fast.current[0]) == \
            (command["sequence"], command["tick"], command["flags"], command["current"][0])
        with pytest.raises(ChecksumError):        # the declaration checks the tag too
            proto.CommandPacket.parse(packet, key=auth.LOOPBACK_KEY)
    assert proto.STATE_SIZE == 131 and proto.COMMAND_SIZE == 66
    assert proto.StatePacket.sizeof() == proto.STATE_SIZE
    assert proto.CommandPacket.sizeof() == proto.COMMAND_SIZE


def test_a_drive_id_longer_than_its_field_is_refused():
    with pytest.raises(ValueError, match="longer than 16 bytes"):
        proto.build_state(SEALER, **{**STATE, "drive_id": "a-very-long-drive-name"})
