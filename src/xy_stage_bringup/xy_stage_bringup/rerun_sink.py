"""Rerun stream of a run: live to a viewer or into an ``.rrd`` file, batched.

Messages arrive as raw CDR from the recorder; they are decoded with the rosbags typestore,
buffered as columns and sent with ``rr.send_columns`` every ``flush_every`` ticks, so a
1 kHz run costs a few calls per 100 ms instead of thousands of ``rr.log`` calls.
The blueprint shows the XY contour (reference and actual), per-axis position, error and
current over time, and s with the theta norms.
"""
from __future__ import annotations

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from stage_contract import topics
from xy_stage_bringup.bag import typestore

TIMELINE = "sim_time"


def blueprint() -> rrb.Blueprint:
    everything = rrb.VisibleTimeRange(TIMELINE, start=rrb.TimeRangeBoundary.infinite(),
                                      end=rrb.TimeRangeBoundary.infinite())
    return rrb.Blueprint(rrb.Horizontal(
        rrb.Spatial2DView(origin="/xy", name="XY contour [mm]", time_ranges=[everything]),
        rrb.Vertical(
            rrb.TimeSeriesView(origin="/position", name="position [mm]"),
            rrb.TimeSeriesView(origin="/error", name="tracking error [um]"),
            rrb.TimeSeriesView(origin="/current", name="current command i_q* [A]"),
            rrb.TimeSeriesView(origin="/adaptation", name="s and |theta|"),
        ),
        column_shares=[2, 3]))


class RerunSink:
    """Collect decoded samples; send them in columns. ``target``: an .rrd path, 'spawn', or
    a gRPC url of a running viewer (rerun+http://HOST:PORT/proxy)."""

    def __init__(self, target: str, application_id: str = "xy_stage", flush_every: int = 250,
                 recording_name: str | None = None):
        self.topics = {topics.JOINT_STATES, topics.SETPOINT,
                       *(topics.command_topic(a) for a in topics.AXES),
                       *(topics.controller_state_topic(a) for a in topics.AXES)}
        self.stream = rr.RecordingStream(application_id, recording_id=recording_name)
        if target == "spawn":
            self.stream.spawn(default_blueprint=blueprint())
        elif target.startswith("rerun") or target.startswith("http"):
            self.stream.connect_grpc(target, default_blueprint=blueprint())
        else:
            self.stream.save(target, default_blueprint=blueprint())
        self.store = typestore()
        self.flush_every = flush_every
        self.buffers: dict[str, dict[str, list]] = {}
        self.setpoints: dict[int, tuple[float, float]] = {}
        self.sample_ns = None
        self.pending = 0

    def _buffer(self, entity: str) -> dict[str, list]:
        return self.buffers.setdefault(entity, {"t": [], "v": []})

    def _scalar(self, entity: str, t: float, value: float) -> None:
        b = self._buffer(entity)
        b["t"].append(t)
        b["v"].append(value)

    def add(self, topic: str, data: bytes) -> None:
        if topic == topics.JOINT_STATES:
            msg = self.store.deserialize_cdr(data, "sensor_msgs/msg/JointState")
        elif topic == topics.SETPOINT:
            msg = self.store.deserialize_cdr(data, "stage_interfaces/msg/ContourSetpoint")
        elif topic.endswith("/command"):
            msg = self.store.deserialize_cdr(data, "stage_interfaces/msg/AxisCommand")
        else:
            msg = self.store.deserialize_cdr(data, "stage_interfaces/msg/ControllerState")
        t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        if topic == topics.JOINT_STATES:
            x, y = msg.position[0], msg.position[1]
            self._buffer("/xy/actual")["t"].append(t)
            self._buffer("/xy/actual")["v"].append((x * 1e3, y * 1e3))
            self._scalar("/position/x/actual", t, x * 1e3)
            self._scalar("/position/y/actual", t, y * 1e3)
            self.pending += 1
        elif topic == topics.SETPOINT:
            self._buffer("/xy/reference")["t"].append(t)
            self._buffer("/xy/reference")["v"].append((msg.x * 1e3, msg.y * 1e3))
            self._scalar("/position/x/reference", t, msg.x * 1e3)
            self._scalar("/position/y/reference", t, msg.y * 1e3)
        elif topic.endswith("/command"):
            axis = topic.split("/")[1]
            self._scalar(f"/current/{axis}", t, msg.current)
        else:
            axis = msg.axis
            self._scalar(f"/error/{axis}", t, msg.e * 1e6)
            self._scalar(f"/adaptation/{axis}/s", t, msg.s)
            self._scalar(f"/adaptation/{axis}/theta_f_norm", t, msg.theta_f_norm)
            self._scalar(f"/adaptation/{axis}/theta_g_norm", t, msg.theta_g_norm)
            self._scalar(f"/adaptation/{axis}/theta_p_norm", t, msg.theta_p_norm)
        if self.pending >= self.flush_every:
            self.flush()

    def flush(self) -> None:
        for entity, b in self.buffers.items():
            if not b["t"]:
                continue
            times = rr.TimeColumn(TIMELINE, duration=np.asarray(b["t"]))
            if entity.startswith("/xy/"):
                radius = 0.05 if entity.endswith("actual") else 0.03
                columns = rr.Points2D.columns(positions=np.asarray(b["v"]),
                                              radii=np.full(len(b["v"]), radius, np.float32))
            else:
                columns = rr.Scalars.columns(scalars=np.asarray(b["v"], dtype=float))
            rr.send_columns(entity, indexes=[times], columns=columns, recording=self.stream)
            b["t"].clear()
            b["v"].clear()
        self.pending = 0

    def close(self) -> None:
        self.flush()
        self.stream.flush()
        self.stream.disconnect()


def rrd_from_bag(bag_path, rrd_path, recording_name: str | None = None,
                 stop=lambda: False) -> int | None:
    """Write the Rerun recording of a bag (all its ticks in a few ``send_columns`` calls);
    returns the number of messages converted, or None when ``stop()`` (polled every 1000
    messages) said to give up. The file is written under a temporary name beside
    ``rrd_path`` and renamed when complete, so a stopped or failed conversion leaves no
    ``.rrd`` (Rerun reports a failed write, e.g. a full disk, as a RuntimeError on close)."""
    import os
    from pathlib import Path

    from rosbags.rosbag2 import Reader

    rrd_path = Path(rrd_path)
    temporary = rrd_path.with_name(f".{rrd_path.name}.part")
    count = 0
    try:
        sink = RerunSink(str(temporary), flush_every=10**9, recording_name=recording_name)
        try:
            with Reader(bag_path) as reader:
                connections = [c for c in reader.connections if c.topic in sink.topics]
                for connection, _, data in reader.messages(connections=connections):
                    sink.add(connection.topic, bytes(data))
                    count += 1
                    if count % 1000 == 0 and stop():
                        return None
        finally:
            sink.close()
        if stop():
            return None
        os.replace(temporary, rrd_path)
        temporary = None
    finally:
        if temporary is not None:
            temporary.unlink(missing_ok=True)
    return count
