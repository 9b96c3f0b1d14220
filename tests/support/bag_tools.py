"""Test helpers for bags: copy one leaving out some messages (a bag with gaps, or without a
topic), rewrite one, check a real-time bag's time base."""
import time

from rosbags.rosbag2 import Reader, StoragePlugin, Writer

from xy_stage_analysis.bag import typestore


def copy_bag_without(source, target, topic, drop=None):
    """A copy of ``source`` without ``topic``, or without only its messages for which
    ``drop(message)`` is true."""
    store = typestore()
    with Reader(source) as reader:
        writer = Writer(target, version=9, storage_plugin=StoragePlugin.MCAP)
        writer.open()
        out = {c.id: writer.add_connection(c.topic, c.msgtype, typestore=store)
               for c in reader.connections if drop is not None or c.topic != topic}
        for c, t, data in reader.messages():
            if c.id not in out:
                continue
            if c.topic == topic and drop(store.deserialize_cdr(data, c.msgtype)):
                continue
            writer.write(out[c.id], t, data)
        writer.close()
    return target


def rewrite_bag(source, target, topic, change):
    """A copy of ``source`` with every message of ``topic`` replaced by ``change(message)``."""
    store = typestore()
    with Reader(source) as reader:
        writer = Writer(target, version=9, storage_plugin=StoragePlugin.MCAP)
        writer.open()
        out = {c.id: writer.add_connection(c.topic, c.msgtype, typestore=store)
               for c in reader.connections}
        for c, t, data in reader.messages():
            if c.topic == topic:
                data = store.serialize_cdr(change(store.deserialize_cdr(data, c.msgtype)),
                                           c.msgtype)
            writer.write(out[c.id], t, data)
        writer.close()
    return target


def assert_one_wall_clock_time_base(bag):
    """Every message of a real-time bag is stamped on the wall clock (a diagnostic stamped 0
    before the start once made the bag span 57 years and froze replay)."""
    with Reader(bag) as reader:
        assert abs(reader.start_time / 1e9 - time.time()) < 3600
        assert reader.duration < 60e9


def rechunk_mcap(source, target, chunk_size: int):
    """A copy of the MCAP file ``source`` written in chunks of about ``chunk_size`` bytes
    (no compression), so that cutting it keeps some chunks whole."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType
    from mcap.writer import Writer as McapWriter

    with open(source, "rb") as f_in, open(target, "wb") as f_out:
        reader = make_reader(f_in)
        writer = McapWriter(f_out, chunk_size=chunk_size, compression=CompressionType.NONE)
        writer.start(profile="ros2")
        schemas, channels = {}, {}
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            if schema.id not in schemas:
                schemas[schema.id] = writer.register_schema(schema.name, schema.encoding,
                                                            schema.data)
            if channel.id not in channels:
                channels[channel.id] = writer.register_channel(
                    channel.topic, channel.message_encoding, schemas[schema.id], channel.metadata)
            writer.add_message(channels[channel.id], message.log_time, message.data,
                               message.publish_time, message.sequence)
        writer.finish()
