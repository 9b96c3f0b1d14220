"""The CDR codecs against rclpy's own serialisation, field by field, for every type."""
import math
import random

import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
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


# ---------------------------------------------------------------------------- diagnostics
def test_diagnostics_field_lists_match_the_message_definitions():
    """Each of the three types: its fields in order, a nested sequence as ``pkg/msg/T[]``."""
    kinds = {"byte": "octet", "string": "string"}
    for type_name, fields in cdr.DIAGNOSTICS_FIELDS.items():
        expected = [(name, kinds.get(kind) or ROS_TYPES.get(kind)
                     or f"sequence<{kind[:-2].replace('/msg/', '/')}>") for name, kind in fields]
        cls = message_class(type_name)
        own = [(name, kind) for name, kind in cls.get_fields_and_field_types().items()
               if name != "header"]
        header = flat_fields(message_class("std_msgs/msg/Header"), "header.") \
            if "header" in cls.get_fields_and_field_types() else []
        assert header + own == expected, type_name


def test_diagnostic_levels_are_the_message_constants():
    assert cdr.DIAGNOSTIC_LEVELS == {name: getattr(DiagnosticStatus, name)[0]
                                     for name in ("OK", "WARN", "ERROR", "STALE")}


TEXTS = ["", "a", "ok", "xy_stage_sim", "x.position_m", "0.012345678901234", "True",
         "fault: travel limit x", "äöü", "1 µm", "✓", "𝛑 = 3.14159", "tab\tand\nnewline"]


def text():
    """A string of 0 to 60 bytes from TEXTS (empty, ASCII, 2-, 3- and 4-byte UTF-8)."""
    return RNG.choice(TEXTS) + RNG.choice(TEXTS) * RNG.randrange(0, 3)


def status():
    values = {}
    for _ in range(RNG.randrange(0, 41)):
        values[f"{text()}{len(values)}"] = text()           # keys unique: a dict
    return cdr.DiagnosticStatusValues(RNG.randrange(0, 4), text(), text(), text(), values)


def plain(msg):
    """(stamp ns, frame_id, statuses) of a typed DiagnosticArray, as decode gives them."""
    return (topics.stamp_ns(msg.header.stamp), msg.header.frame_id,
            [cdr.DiagnosticStatusValues(s.level[0], s.name, s.message, s.hardware_id,
                                        {kv.key: kv.value for kv in s.values})
             for s in msg.status])


def typed(stamp_ns, frame_id, statuses):
    msg = with_stamp(DiagnosticArray(), stamp_ns)
    msg.header.frame_id = frame_id
    msg.status = [DiagnosticStatus(level=bytes([s.level]), name=s.name, message=s.message,
                                   hardware_id=s.hardware_id,
                                   values=[KeyValue(key=k, value=v) for k, v in s.values.items()])
                  for s in statuses]
    return msg


@pytest.mark.parametrize("count", [0, 1, 3])
def test_diagnostics_encode_as_rclpy_reads_them(count):
    for _ in range(30):
        ns, frame_id, statuses = stamp(), text(), [status() for _ in range(count)]
        msg = deserialize_message(cdr.encode_diagnostics(ns, statuses, frame_id),
                                  DiagnosticArray)
        assert plain(msg) == (ns, frame_id, statuses)
        assert [[(kv.key, kv.value) for kv in s.values] for s in msg.status] == \
            [list(s.values.items()) for s in statuses]            # in order


@pytest.mark.parametrize("count", [0, 1, 3])
def test_diagnostics_decode_what_rclpy_writes(count):
    for _ in range(30):
        msg = typed(stamp(), text(), [status() for _ in range(count)])
        assert cdr.decode_diagnostics(serialize_message(msg)) == plain(msg)


def test_every_diagnostic_level_and_value_type_survives():
    values = {"tick": 12, "enabled": True, "rate": 0.1 + 0.2, "none": None, "text": "x"}
    statuses = [(level, "n", "m", "h", values) for level in cdr.DIAGNOSTIC_LEVELS.values()]
    ns, frame_id, decoded = cdr.decode_diagnostics(cdr.encode_diagnostics(7, statuses))
    assert (ns, frame_id) == (7, "")
    assert [s.level for s in decoded] == [0, 1, 2, 3]
    assert decoded[0].values == {k: str(v) for k, v in values.items()}
    assert decoded[0].values["rate"] == "0.30000000000000004"


def test_diagnostics_decoder_allows_bytes_after_the_last_field():
    data = cdr.encode_diagnostics(5, [status()])
    assert cdr.decode_diagnostics(data + bytes(3)) == cdr.decode_diagnostics(data)
    assert cdr.decode_diagnostics(memoryview(data)) == cdr.decode_diagnostics(data)


def test_truncated_diagnostics_are_a_cdr_error():
    for statuses in ([], [(1, "", "", "", {})], [status(), status()]):
        data = cdr.encode_diagnostics(5, statuses, "map")
        for cut in range(len(data)):
            with pytest.raises(cdr.CdrError):
                cdr.decode_diagnostics(data[:cut])


def invalid_diagnostics():
    """Wrong bytes in a valid report: the status count at byte 20, the text of ``name``
    at ``at``, the count of values at ``values``."""
    data = cdr.encode_diagnostics(5, [(0, "name", "msg", "hw", {"key": "value"})])
    at, values = data.index(b"name"), data.index(b"key") - 8
    assert data[20:24] == data[values:values + 4] == b"\x01\x00\x00\x00"
    return {
        "big-endian": b"\x00\x00" + data[2:],
        "not UTF-8": data[:at] + b"\xff" + data[at + 1:],
        "no NUL after a string": data[:at + 4] + b"!" + data[at + 5:],
        "a string of length 0": data[:at - 4] + bytes(4) + data[at:],
        "a string longer than the message": data[:at - 4] + b"\xff\xff\xff\x7f" + data[at:],
        "more statuses than bytes": data[:20] + b"\xff\xff\xff\xff" + data[24:],
        "more values than bytes": data[:values] + b"\xff\xff\xff\x00" + data[values + 4:],
    }


@pytest.mark.parametrize("why", sorted(invalid_diagnostics()))
def test_invalid_diagnostics_are_a_cdr_error(why):
    with pytest.raises(cdr.CdrError):
        cdr.decode_diagnostics(invalid_diagnostics()[why])
