"""The bag writer: rosbags' ``Writer`` against the project's ``BagWriter``, per message.

    .venv/bin/python bench/bench_bag_writer.py [--ticks 20000] [--repeats 3]

Each run writes ``ticks`` ticks of the project's seven messages per tick (/clock,
/joint_states, /setpoint, /x|y/command, /x|y/controller_state: the same types, QoS and
CDR sizes as a run's, serialised once with the project's typestore) into a fresh MCAP bag,
timing every ``write`` call. The two writers run interleaved (A B A B ...), so both see
the same machine load; the table gives the medians over the repeats of the mean per
message, of the 99.9th percentile and of the worst single write (a chunk close), the
worst write of all repeats, and the number of chunks. Compare the two rows of one run, not
runs of different machines.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer

from stage_contract import topics
from xy_stage_analysis.bag import bag_qos, typestore
from xy_stage_analysis.bag_writer import BagWriter

WRITERS = {"rosbags Writer": Writer, "BagWriter": BagWriter}


def project_messages() -> list[tuple[str, str, bytes]]:
    """(topic, type, CDR bytes) of one tick, as the nodes publish them (the stamps and
    values do not change the sizes)."""
    store = typestore()
    T = store.types
    stamp = T["builtin_interfaces/msg/Time"](sec=12, nanosec=345_000_000)
    header = T["std_msgs/msg/Header"](stamp=stamp, frame_id="")
    pair = np.array([0.1, 0.2])
    messages = {
        topics.CLOCK: T["rosgraph_msgs/msg/Clock"](clock=stamp),
        topics.JOINT_STATES: T["sensor_msgs/msg/JointState"](
            header=header, name=["x", "y"], position=pair, velocity=pair, effort=pair),
        topics.SETPOINT: T["stage_interfaces/msg/ContourSetpoint"](
            header=header, tick=12345, x=0.1, y=0.2, vx=0.0, vy=0.0, ax=0.0, ay=0.0,
            contour="star", last=False)}
    for axis in topics.AXES:
        messages[topics.command_topic(axis)] = T["stage_interfaces/msg/AxisCommand"](
            header=header, tick=12345, current=0.5, force=1.0)
        messages[topics.controller_state_topic(axis)] = T["stage_interfaces/msg/ControllerState"](
            header, 12345, axis, "afsmc", *([0.25] * 12))
    types = {t.name: t.type for t in topics.TOPICS}
    return [(topic, types[topic], store.serialize_cdr(msg, types[topic]))
            for topic, msg in messages.items()]


def write_run(writer_class, folder: Path, ticks: int, messages) -> dict:
    """Write ``ticks`` ticks; the time of every write call [ns], and the bag's chunk count."""
    store = typestore()
    writer = writer_class(folder / "bag", version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    plan = [(writer.add_connection(topic, msgtype, typestore=store,
                                   offered_qos_profiles=[bag_qos(topic)]), data)
            for topic, msgtype, data in messages]
    durations = np.empty(ticks * len(plan), dtype=np.int64)
    clock = time.perf_counter_ns
    write = writer.write
    i = 0
    for tick in range(ticks):
        timestamp = tick * 1_000_000
        for connection, data in plan:
            start = clock()
            write(connection, timestamp, data)
            durations[i] = clock() - start
            i += 1
    chunks = len(writer.storage.chunks) + (writer.storage.chunk.bio.tell() > 0)
    writer.close()
    return {"mean_us": durations.mean() / 1e3,
            "p999_us": np.percentile(durations, 99.9) / 1e3,
            "worst_us": durations.max() / 1e3, "chunks": chunks}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=20000)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    messages = project_messages()
    results = {name: [] for name in WRITERS}
    with tempfile.TemporaryDirectory(prefix="xystage-bagwriter-") as work:
        for repeat in range(args.repeats):
            for name, writer_class in WRITERS.items():     # A B A B ...
                folder = Path(work) / f"{repeat}-{writer_class.__name__}"
                folder.mkdir()
                results[name].append(write_run(writer_class, folder, args.ticks, messages))

    sizes = ", ".join(f"{topic} {len(data)} B" for topic, _, data in messages)
    print(f"$ {' '.join([Path(sys.executable).name] + sys.argv)}")
    print(f"{args.ticks} ticks x {len(messages)} messages ({sizes}); "
          f"{args.repeats} repeats interleaved, {os.cpu_count()} cores")
    print(f"{'writer':<16}{'us/message':>12}{'p99.9 us':>10}{'worst us':>10}{'max us':>10}"
          f"{'chunks':>8}   (medians of the repeats; max: the worst write of all)")
    for name, runs in results.items():
        print(f"{name:<16}{statistics.median(r['mean_us'] for r in runs):>12.2f}"
              f"{statistics.median(r['p999_us'] for r in runs):>10.1f}"
              f"{statistics.median(r['worst_us'] for r in runs):>10.0f}"
              f"{max(r['worst_us'] for r in runs):>10.0f}{runs[0]['chunks']:>8}")
    base, lean = ([statistics.median(r["mean_us"] for r in results[n]) for n in WRITERS])
    print(f"BagWriter / rosbags per message: {lean / base:.2f}")


if __name__ == "__main__":
    main()
