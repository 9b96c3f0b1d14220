"""Reading bags from other tools: no metadata, a truncated MCAP, missing topics, unknown types."""
import numpy as np
import pytest
from rosbags.interfaces import QosTime
from rosbags.rosbag2 import StoragePlugin, Writer

from stage_contract import ros, topics
from xy_stage_analysis.bag import BagError, BagReader, bag_qos, read_messages, typestore

JOINT_STATE = "sensor_msgs/msg/JointState"


def write_bag(path, count=3000, width=100):
    """A bag of ``count`` JointStates of ``width`` joints: several 1 MiB MCAP chunks."""
    store = typestore()
    T = store.types
    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    connection = writer.add_connection("/joint_states", JOINT_STATE, typestore=store)
    for k in range(count):
        stamp = T["builtin_interfaces/msg/Time"](sec=0, nanosec=k * 1_000_000)
        msg = T[JOINT_STATE](header=T["std_msgs/msg/Header"](stamp=stamp, frame_id=""),
                             name=[], position=np.full(width, float(k)),
                             velocity=np.zeros(0), effort=np.zeros(0))
        writer.write(connection, k * 1_000_000, store.serialize_cdr(msg, JOINT_STATE))
    writer.close()
    return path


def positions(path):
    return [int(m.position[0]) for _, _, m in read_messages(path)]


def test_direct_mcap_reading_equals_rosbags(tmp_path):
    bag = write_bag(tmp_path / "bag")
    expected = positions(bag)
    assert expected == list(range(3000))
    with BagReader(bag) as reader:
        assert not reader.truncated and reader._reader is not None   # the rosbags path
    (bag / "metadata.yaml").unlink()                   # a recorder killed before close
    with BagReader(bag) as reader:
        assert not reader.truncated and "no metadata.yaml" in reader.note
        assert [c.topic for c in reader.connections] == ["/joint_states"]
    assert positions(bag) == expected
    assert positions(bag / "bag.mcap") == expected     # the .mcap file itself


@pytest.mark.parametrize("keep_metadata", [True, False])
def test_truncated_mcap_is_read_up_to_its_last_complete_chunk(tmp_path, keep_metadata):
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader

    bag = write_bag(tmp_path / "bag")
    data = (bag / "bag.mcap").read_bytes()
    chunk_ends = []
    with open(bag / "bag.mcap", "rb") as f:
        for record in StreamReader(f, emit_chunks=True).records:
            if isinstance(record, Chunk):
                chunk_ends.append(f.tell())
    assert len(chunk_ends) >= 3
    # cut inside the third chunk: the first two survive whole
    (bag / "bag.mcap").write_bytes(data[:(chunk_ends[1] + chunk_ends[2]) // 2])
    if not keep_metadata:
        (bag / "metadata.yaml").unlink()
    with BagReader(bag) as reader:
        assert reader.truncated
        assert "last complete chunk" in reader.note
    got = positions(bag)
    assert 0 < len(got) < 3000
    assert got == list(range(len(got)))               # a prefix, in order, nothing invented


@pytest.mark.parametrize("extra", [1, 7, 30])
def test_cut_just_after_a_chunk_keeps_every_chunk_before(tmp_path, extra):
    """A killed recorder often stops inside a message index or the summary."""
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader

    bag = write_bag(tmp_path / "bag")
    with open(bag / "bag.mcap", "rb") as f:
        ends = [f.tell() for r in StreamReader(f, emit_chunks=True).records
                if isinstance(r, Chunk)]
    data = (bag / "bag.mcap").read_bytes()
    (bag / "bag.mcap").write_bytes(data[:ends[-1] + extra])
    got = positions(bag)
    assert got == list(range(3000))       # every message was in a complete chunk


def test_split_bag_with_metadata_is_read_by_rosbags(tmp_path):
    bag = write_bag(tmp_path / "bag", count=10)
    import shutil
    shutil.copy(bag / "bag.mcap", bag / "bag_1.mcap")   # an unlisted extra file
    assert positions(bag) == list(range(10))


def test_cut_before_the_first_chunk_ends_is_a_clear_error(tmp_path):
    bag = write_bag(tmp_path / "bag", count=50)
    data = (bag / "bag.mcap").read_bytes()
    (bag / "bag.mcap").write_bytes(data[:len(data) // 3])
    with pytest.raises(BagError, match="no complete MCAP chunk"):
        BagReader(bag)


def test_missing_topics_and_wrong_types_are_named(tmp_path):
    bag = write_bag(tmp_path / "bag", count=5)
    with BagReader(bag) as reader:
        with pytest.raises(BagError, match=r"missing topic\(s\) /setpoint"):
            reader.require({"/setpoint": "stage_interfaces/msg/ContourSetpoint"}, "a report")
        with pytest.raises(BagError, match="/joint_states is sensor_msgs/msg/JointState, "
                                           "expected nav_msgs/msg/Odometry"):
            reader.require({"/joint_states": "nav_msgs/msg/Odometry"}, "a report")


def test_unknown_type_is_registered_from_the_bag_or_named(tmp_path):
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    own = get_typestore(Stores.ROS2_JAZZY)
    own.register(get_types_from_msg("float64 weight\nstring label\n", "other_tool/msg/Sample"))
    writer = Writer(tmp_path / "bag", version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    connection = writer.add_connection("/sample", "other_tool/msg/Sample", typestore=own)
    msg = own.types["other_tool/msg/Sample"](weight=2.5, label="a")
    writer.write(connection, 1, own.serialize_cdr(msg, "other_tool/msg/Sample"))
    writer.close()
    [(topic, _, decoded)] = list(read_messages(tmp_path / "bag"))
    assert (topic, decoded.weight, decoded.label) == ("/sample", 2.5, "a")


def test_unknown_type_without_a_definition_is_named():
    from types import SimpleNamespace

    from xy_stage_analysis.bag import deserializer
    connection = SimpleNamespace(topic="/mystery", msgtype="nobody/msg/Knows",
                                 msgdef=SimpleNamespace(data=""))
    with pytest.raises(BagError, match="/mystery: unknown message type 'nobody/msg/Knows'"):
        deserializer(connection)


def test_not_a_bag(tmp_path):
    with pytest.raises(BagError, match="no such bag"):
        BagReader(tmp_path / "nothing")
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(BagError, match="not a readable rosbag2 bag"):
        BagReader(tmp_path / "notes.txt")


def test_damaged_chunk_in_a_bag_with_metadata_is_a_clear_error(tmp_path):
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader

    bag = write_bag(tmp_path / "bag")
    with open(bag / "bag.mcap", "rb") as f:
        starts = []
        position = f.tell()
        for record in StreamReader(f, emit_chunks=True, skip_magic=False).records:
            if isinstance(record, Chunk):
                starts.append(position)
            position = f.tell()
    data = bytearray((bag / "bag.mcap").read_bytes())
    data[starts[1]:starts[1] + 64] = b"\xff" * 64          # the second chunk's header
    (bag / "bag.mcap").write_bytes(bytes(data))
    with pytest.raises(BagError, match=r"damaged: reading stopped after \d+ messages"):
        positions(bag)


def test_a_file_that_is_not_mcap_is_named(tmp_path):
    (tmp_path / "x.mcap").write_text("hello\n")
    with pytest.raises(BagError, match="x.mcap is not an MCAP file"):
        BagReader(tmp_path / "x.mcap")


def test_truncation_note_says_how_much_was_kept(tmp_path):
    bag = write_bag(tmp_path / "bag")
    data = (bag / "bag.mcap").read_bytes()
    (bag / "bag.mcap").write_bytes(data[:len(data) // 2])
    (bag / "metadata.yaml").unlink()
    with BagReader(bag) as reader:
        kept = sum(1 for _ in reader.messages())
        assert f"after {kept} messages" in reader.note
        assert "ends in the middle of a record" in reader.note


def test_the_bag_lists_the_qos_the_ros_profiles_offer():
    """bag_qos (plain data, no rclpy) says what the recorder's rclpy profiles are."""
    for topic in [*topics.TOPICS, topics.Topic("/other", "std_msgs/msg/Empty", "command", "")]:
        profile = ros.topic_qos(topic.name)
        qos = bag_qos(topic.name)
        assert (qos.history.value, qos.depth, qos.reliability.value, qos.durability.value,
                qos.liveliness.value) == (int(profile.history), profile.depth,
                                          int(profile.reliability), int(profile.durability),
                                          int(profile.liveliness)), topic.name
        assert qos.deadline == qos.lifespan == QosTime(0, 0)


def test_stamp_of_cdr_reads_either_byte_order():
    import struct

    from xy_stage_analysis.bag import stamp_of_cdr
    for sec, nanosec in ((0, 0), (1234, 567_000_000), (-3, 999_999_999), (2**31 - 1, 1)):
        little = b"\x00\x01\x00\x00" + struct.pack("<iI", sec, nanosec) + b"\x00" * 8
        big = b"\x00\x00\x00\x00" + struct.pack(">iI", sec, nanosec) + b"\x00" * 8
        assert stamp_of_cdr(little) == stamp_of_cdr(big) == sec * 1_000_000_000 + nanosec
