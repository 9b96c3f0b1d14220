"""The networked drive's UDP protocol: round trips, CRC, kinds, addresses."""
import math

import pytest

from xy_stage_sim import drive_protocol as proto

STATE = dict(sequence=7, tick=123456789, drive_id="xy-emulator", flags=proto.ENABLED,
             fault=int(proto.FaultCode.NONE), command_sequence=6, round_trip_us=850,
             deadline_misses=3, rejected=1, position=[0.0125, -0.003],
             velocity=[0.016, 0.0], current=[1.25, -0.5])


def test_state_round_trip():
    packet = proto.build_state(**STATE)
    assert len(packet) == 103 and packet[:4] == b"XYD1"
    back = proto.parse_state(packet)
    for key, value in STATE.items():
        assert (list(back[key]) if isinstance(value, list) else back[key]) == value


def test_command_round_trip_keeps_nan_for_the_drive_to_judge():
    packet = proto.build_command(42, 99, proto.ENABLE | proto.RESET, [math.nan, 2.5])
    back = proto.parse_command(packet)
    assert back.sequence == 42 and back.tick == 99 and back.flags == 3
    assert math.isnan(back.current[0]) and back.current[1] == 2.5
    assert not proto.finite(back.current)


@pytest.mark.parametrize("flip", [0, 5, 20, 37])
def test_any_flipped_bit_is_rejected(flip):
    packet = bytearray(proto.build_command(1, 2, 0, [0.0, 0.0]))
    packet[flip] ^= 0x10
    with pytest.raises(proto.ProtocolError):
        proto.parse_command(bytes(packet))


def test_kinds_and_sizes_are_checked():
    with pytest.raises(proto.ProtocolError):
        proto.parse_command(proto.build_state(**STATE))
    with pytest.raises(proto.ProtocolError):
        proto.parse_state(proto.build_command(1, 2, 0, [0.0, 0.0]))
    with pytest.raises(proto.ProtocolError):
        proto.parse_command(b"XYD1\x02short")
    with pytest.raises(proto.ProtocolError, match="wrong size"):
        proto.parse_command(proto.build_command(1, 2, 0, [0.0, 0.0]) + b"junk")


def test_addresses():
    assert proto.parse_address("udp://127.0.0.1:47800") == ("127.0.0.1", 47800)
    for bad in ("tcp://127.0.0.1:1", "udp://127.0.0.1", "udp://h:0", "udp://h:x"):
        with pytest.raises(ValueError, match="udp://HOST:PORT|bad port"):
            proto.parse_address(bad)
