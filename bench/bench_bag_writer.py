"""The bag writer: rosbags' ``Writer`` against the project's ``BagWriter``, per message
and per chunk close.

    .venv/bin/python bench/bench_bag_writer.py [--ticks 20000] [--close-every 100]
        [--against REV] [--no-rosbags]

Each writer writes ``ticks`` ticks of the project's seven messages per tick (/clock,
/joint_states, /setpoint, /x|y/command, /x|y/controller_state: the same types, QoS and
CDR sizes as a run's, serialised once with the project's typestore) into a fresh MCAP bag
of its own, timing every ``write`` call. ``BagWriter`` closes its chunks as the recorder
does (``defer_chunk_close``, ``close_full_chunk()`` every ``close-every`` ticks, timed on
its own; 0: inside ``write`` at CHUNK_BYTES); rosbags' ``Writer`` closes its 1 MiB chunks
inside ``write`` (``--no-rosbags`` leaves it out: it takes most of the time).
``--against REV`` (repeatable) adds the ``BagWriter`` of bag_writer.py at git revision REV
(or of a bag_writer.py file), to compare a change with what it changes.

The writers take turns every ``close-every`` ticks (A B C, B C A, ...; 100 ticks if 0), so
all see the same machine load, which on a shared machine changes within a second. The
table gives the mean per message (chunk closes included), the p50, p90 and worst of the
writes that closed no chunk, and the p50, p90 and worst of the chunk closes (a
``close_full_chunk()`` that closed one, or a ``write`` that did). Each timed call includes
the clock's own cost (two ``perf_counter_ns``, ~0.1-0.3 us). Compare the rows of one run,
not runs of different machines.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
import types
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer

from stage_contract import topics
from xy_stage_analysis.bag import bag_qos, typestore
from xy_stage_analysis.bag_writer import BagWriter

REPO = Path(__file__).resolve().parents[1]
BAG_WRITER_SOURCE = "src/xy_stage_analysis/xy_stage_analysis/bag_writer.py"


def bag_writer_at(revision: str) -> type:
    """``BagWriter`` of bag_writer.py at a git revision of this repository (or of a file),
    loaded as a module of its own next to the current one."""
    if Path(revision).is_file():
        source = Path(revision).read_text()
    else:
        source = subprocess.run(["git", "show", f"{revision}:{BAG_WRITER_SOURCE}"], cwd=REPO,
                                capture_output=True, text=True, check=True).stdout
    module = types.ModuleType(f"bag_writer_at_{Path(revision).name}")
    exec(compile(source, f"bag_writer.py@{revision}", "exec"), module.__dict__)
    return module.BagWriter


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


class Run:
    """One writer's bag: its connections, the times of its writes and chunk closes [ns]
    (in arrays made at the start: the bench allocates nothing the garbage collector
    tracks while it writes, so a collection that comes is the writer's)."""

    def __init__(self, writer_class, folder: Path, messages, close_every: int, ticks: int):
        store = typestore()
        self.writer = writer_class(folder / "bag", version=9, storage_plugin=StoragePlugin.MCAP)
        self.writer.open()
        self.deferred = close_every > 0 and hasattr(self.writer, "close_full_chunk")
        self.writer.storage.defer_chunk_close = self.deferred
        self.plan = [(self.writer.add_connection(topic, msgtype, typestore=store,
                                                 offered_qos_profiles=[bag_qos(topic)]), data)
                     for topic, msgtype, data in messages]
        calls = ticks * len(self.plan) + ticks       # the writes, and at most one close a tick
        self.durations = np.zeros(calls, dtype=np.int64)
        self.closed = np.zeros(calls, dtype=bool)    # the call closed a chunk
        self.is_write = np.zeros(calls, dtype=bool)
        self.calls = 0

    def write_ticks(self, ticks: range) -> None:
        """The messages of ``ticks``, each write timed, then (deferred) ``close_full_chunk``."""
        clock = time.perf_counter_ns
        write, chunks = self.writer.write, self.writer.storage.chunks
        durations, closed, is_write = self.durations, self.closed, self.is_write
        i = self.calls
        for tick in ticks:
            timestamp = tick * 1_000_000
            for connection, data in self.plan:
                count = len(chunks)
                start = clock()
                write(connection, timestamp, data)
                durations[i] = clock() - start
                closed[i] = len(chunks) > count
                is_write[i] = True
                i += 1
        if self.deferred:
            count = len(chunks)
            start = clock()
            self.writer.close_full_chunk()
            durations[i] = clock() - start
            closed[i] = len(chunks) > count
            i += 1
        self.calls = i

    def finish(self) -> dict:
        """Close the bag; statistics of the writes and closes [us] and the chunk count."""
        storage = self.writer.storage
        chunk_count = len(storage.chunks) + (storage.chunk.bio.tell() > 0)
        self.writer.close()
        durations = self.durations[:self.calls] / 1e3
        closed, is_write = self.closed[:self.calls], self.is_write[:self.calls]
        writes, closes = durations[is_write & ~closed], durations[closed]
        return {"mean": durations.sum() / is_write.sum(),
                "write p50": np.percentile(writes, 50), "write p90": np.percentile(writes, 90),
                "write max": writes.max(),
                "close p50": np.percentile(closes, 50), "close p90": np.percentile(closes, 90),
                "close max": closes.max(), "closes": len(closes), "chunks": chunk_count}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=20000)
    parser.add_argument("--close-every", type=int, default=100,
                        help="ticks between BagWriter's close_full_chunk() (0: in write)")
    parser.add_argument("--against", metavar="REV", action="append", default=[],
                        help="also BagWriter of bag_writer.py at this git revision (or file);"
                             " may be given more than once")
    parser.add_argument("--no-rosbags", action="store_true",
                        help="without rosbags' Writer (its 1 MiB chunks take the most time)")
    args = parser.parse_args()
    writers = {"BagWriter": BagWriter} if args.no_rosbags \
        else {"rosbags Writer": Writer, "BagWriter": BagWriter}
    for revision in args.against:
        writers[f"BagWriter@{Path(revision).name}"] = bag_writer_at(revision)
    messages = project_messages()
    block = args.close_every or 100
    with tempfile.TemporaryDirectory(prefix="xystage-bagwriter-") as work:
        runs = {}
        for k, (name, writer_class) in enumerate(writers.items()):
            (Path(work) / str(k)).mkdir()
            runs[name] = Run(writer_class, Path(work) / str(k), messages, args.close_every,
                             args.ticks)
        names = list(runs)
        for b, first in enumerate(range(0, args.ticks, block)):
            ticks = range(first, min(first + block, args.ticks))
            for name in names[b % len(names):] + names[:b % len(names)]:   # A B C, B C A, ...
                runs[name].write_ticks(ticks)
        results = {name: run.finish() for name, run in runs.items()}

    sizes = ", ".join(f"{topic} {len(data)} B" for topic, _, data in messages)
    print(f"$ {' '.join([Path(sys.executable).name] + sys.argv)}")
    print(f"{args.ticks} ticks x {len(messages)} messages ({sizes}); the writers take turns "
          f"every {block} ticks; {os.cpu_count()} cores")
    columns = ["mean", "write p50", "write p90", "write max", "close p50", "close p90",
               "close max"]
    print(f"{'[us]':<22}" + "".join(f"{c:>11}" for c in columns) + f"{'closes':>8}{'chunks':>8}")
    for name, r in results.items():
        print(f"{name:<22}" + "".join(f"{r[c]:>11.2f}" if r[c] < 10 else f"{r[c]:>11.0f}"
                                      for c in columns)
              + f"{r['closes']:>8}{r['chunks']:>8}")


if __name__ == "__main__":
    main()
