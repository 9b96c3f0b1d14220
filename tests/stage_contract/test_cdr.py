"""The CDR codecs against rclpy's own serialisation, field by field, for every type."""
import math
import random

import pytest
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from stage_contract import cdr, topics
from stage_contract.ros import message_class
from stage_interfaces.msg import AxisCommand, ContourSetpoint, ControllerState

RNG = random.Random(7)
ROS_TYPES = {"int32": "int32", "uint32": "uint32", "uint64": "uint64", "float64": "double",
             "boolean": "boolean", "string": "string", "string[]": "sequence<string>",
             "float64[]": "sequence<double>"}


def flat_fields(cls, prefix=""):
    """(name, rosidl type) of every leaf field of an rclpy message class, in order."""
    out = []
    for name, kind in cls.get_fields_and_field_types().items():
        if "/" in kind:
            out += flat_fields(message_class(kind.replace("/", "/msg/", 1)), f"{prefix}{name}.")
        else:
            out.append((f"{prefix}{name}", kind))
    return out


@pytest.mark.parametrize("type_name", sorted(cdr.FIELDS))
def test_field_lists_match_the_message_definitions(type_name):
    expected = [(name, ROS_TYPES[kind]) for name, kind in cdr.FIELDS[type_name]]
    assert flat_fields(message_class(type_name)) == expected


def test_every_per_tick_topic_has_a_codec():
    assert {t.type for t in topics.TOPICS if t.name != topics.DIAGNOSTICS} == set(cdr.FIELDS)


def value():
    """A float64 with every bit pattern class: signs, tiny, huge, integers."""
    return RNG.choice([RNG.uniform(-1, 1), RNG.uniform(-1e6, 1e6), 0.0, -0.0, 1e-300,
                       float(RNG.randrange(-10, 10)), RNG.gauss(0, 1e-6)])


def stamp():
    return RNG.randrange(0, 2**31) * cdr.NS_PER_S + RNG.randrange(0, cdr.NS_PER_S)


def with_stamp(msg, ns):
    topics.set_stamp(msg.header.stamp, ns)
    return msg


def test_clock_encodes_as_rclpy_does():
    for _ in range(50):
        ns = stamp()
        decoded = deserialize_message(cdr.ClockEncoder().encode(ns), Clock)
        assert topics.stamp_ns(decoded.clock) == ns
        assert cdr.stamp_of(serialize_message(decoded)) == ns


@pytest.mark.parametrize("names", [("x", "y"), ("x",), ("axis_x", "y", "zz"), ()])
def test_joint_state_round_trips_through_rclpy(names):
    encoder = cdr.JointStateEncoder(names)
    decoder = cdr.JointStateDecoder()
    for _ in range(30):
        ns = stamp()
        position, velocity, effort = ([value() for _ in names] for _ in range(3))
        data = encoder.encode(ns, position, velocity, effort)
        msg = deserialize_message(data, JointState)
        assert topics.stamp_ns(msg.header.stamp) == ns and msg.header.frame_id == ""
        assert tuple(msg.name) == names
        assert [list(msg.position), list(msg.velocity), list(msg.effort)] == \
            [position, velocity, effort]
        assert decoder.decode(serialize_message(msg)) == (ns, names, tuple(position),
                                                         tuple(velocity), tuple(effort))
        assert decoder.decode(data) == decoder.decode(serialize_message(msg))


@pytest.mark.parametrize("frame_id", ["", "a", "base_link", "abcdefg"])
def test_joint_state_decoder_reads_any_layout_rclpy_writes(frame_id):
    """Other frame_ids, other lengths per field (an empty effort), one after the other:
    the cached layout must never be used for a message it does not fit."""
    decoder = cdr.JointStateDecoder()
    for names, counts in [(["x", "y"], (2, 2, 2)), (["x", "y"], (2, 2, 0)),
                          (["x", "y"], (2, 0, 2)), (["yy", "x"], (2, 2, 2)),
                          (["x", "y"], (2, 1, 3)), (["x", "y"], (3, 2, 1)),
                          (["x", "y"], (2, 2, 2))]:
        msg = with_stamp(JointState(name=names), stamp())
        msg.header.frame_id = frame_id
        msg.position, msg.velocity, msg.effort = ([value() for _ in range(n)] for n in counts)
        got = decoder.decode(serialize_message(msg))
        assert got == (topics.stamp_ns(msg.header.stamp), tuple(names), tuple(msg.position),
                       tuple(msg.velocity), tuple(msg.effort))


@pytest.mark.parametrize("frame_id", ["", "map", "abc"])
def test_command_round_trips_through_rclpy(frame_id):
    encoder = cdr.CommandEncoder(frame_id)
    for _ in range(50):
        ns, tick, current, force = stamp(), RNG.randrange(0, 2**64), value(), value()
        msg = deserialize_message(encoder.encode(ns, tick, current, force), AxisCommand)
        assert (topics.stamp_ns(msg.header.stamp), msg.header.frame_id, msg.tick, msg.current,
                msg.force) == (ns, frame_id, tick, current, force)
        assert cdr.decode_command(serialize_message(msg)) == (ns, tick, current, force)


@pytest.mark.parametrize("contour", ["star", "approach", "four_leaf", "", "window"])
@pytest.mark.parametrize("frame_id", ["", "map"])
def test_setpoint_round_trips_through_rclpy(contour, frame_id):
    encoder = cdr.SetpointEncoder(contour, frame_id)
    for last in (False, True) * 20:
        ns, tick = stamp(), RNG.randrange(0, 2**64)
        values = [value() for _ in range(6)]
        msg = deserialize_message(encoder.encode(ns, tick, *values, last), ContourSetpoint)
        assert (topics.stamp_ns(msg.header.stamp), msg.header.frame_id, msg.tick,
                [msg.x, msg.y, msg.vx, msg.vy, msg.ax, msg.ay], msg.contour, msg.last) == \
            (ns, frame_id, tick, values, contour, last)
        assert cdr.decode_setpoint(serialize_message(msg)) == (ns, tick, *values, contour, last)


@pytest.mark.parametrize("axis, controller", [("x", "afsmc"), ("y", "sat"), ("x", "sgn"),
                                              ("long_axis", "c")])
def test_controller_state_encodes_as_rclpy_reads_it(axis, controller):
    encoder = cdr.ControllerStateEncoder(axis, controller)
    for _ in range(30):
        ns, tick = stamp(), RNG.randrange(0, 2**64)
        values = [value() for _ in cdr.CONTROLLER_STATE_VALUES]
        msg = deserialize_message(encoder.encode(ns, tick, *values), ControllerState)
        assert (topics.stamp_ns(msg.header.stamp), msg.tick, msg.axis, msg.controller) == \
            (ns, tick, axis, controller)
        assert [getattr(msg, name) for name in cdr.CONTROLLER_STATE_VALUES] == values


def test_encoded_bytes_equal_rclpy_bytes_where_rclpy_writes_no_padding():
    """AxisCommand with an empty frame_id pads three bytes after it: those aside, the
    bytes are rclpy's."""
    data = cdr.CommandEncoder().encode(1_500_000_000, 1500, 0.25, -3.5)
    theirs = serialize_message(with_stamp(AxisCommand(tick=1500, current=0.25, force=-3.5),
                                          1_500_000_000))
    assert len(data) == len(theirs)
    pad = slice(17, 20)
    assert data[:17] + data[20:] == theirs[:17] + theirs[20:] and data[pad] == b"\0\0\0"


def test_non_finite_values_survive():
    encoder = cdr.CommandEncoder()
    stamp_ns, tick, current, force = cdr.decode_command(encoder.encode(0, 0, math.nan, math.inf))
    assert math.isnan(current) and force == math.inf


@pytest.mark.parametrize("bad", [b"", b"\x00", b"\x01\x00\x00\x00" + bytes(40),
                                 b"\x00\x01\x00\x00" + bytes(6)])
def test_bad_bytes_are_a_cdr_error(bad):
    for decode in (cdr.decode_command, cdr.decode_setpoint, cdr.JointStateDecoder().decode):
        with pytest.raises((cdr.CdrError, IndexError)):
            decode(bad)


def test_truncated_messages_are_a_cdr_error():
    joint = cdr.JointStateEncoder(("x", "y")).encode(5, (1.0, 2.0), (3.0, 4.0), (5.0, 6.0))
    setpoint = cdr.SetpointEncoder("star").encode(5, 1, *range(6), True)
    command = cdr.CommandEncoder().encode(5, 1, 1.0, 2.0)
    for data, decode in [(joint, cdr.JointStateDecoder().decode), (setpoint, cdr.decode_setpoint),
                         (command, cdr.decode_command)]:
        for cut in range(12, len(data)):
            with pytest.raises(cdr.CdrError):
                decode(data[:cut])
