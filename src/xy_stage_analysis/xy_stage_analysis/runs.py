"""Runs as data: a run folder, a bag or a batch case, as one trace in the batch layout.

Everything that looks at finished runs (``xystage report``, re-simulation, the graph's
own summary) goes through here, so a recorded run and a batch case are read into the
same columns (``batch.COLUMNS``) and measured by the same ``trace_metrics``. No ROS.

A bag's messages are keyed by their tick (stamp / Ts). The trace holds the ticks from
the planner's first setpoint on that have both a state and a setpoint; a tick an axis did
not answer holds that axis's previous command, as the drive does. Signals a source did
not record are NaN. A bag that was cut (a killed run) ends at the last tick that every axis
answered: the ticks after it have no commands because of the cut, not because of the run.
"""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from contour_planner.contours import APPROACH_CONTOUR
from stage_contract import topics
from xy_stage_analysis.bag import BagError, BagReader, deserializer
from xy_stage_analysis.batch import COLUMN, CaseResult, column, columns, empty_trace, trace_metrics
from xy_stage_analysis.presets import Preset, PresetError, load_preset, run_folder_toolpath

CONTOUR_MATCH_TOLERANCE = 1e-9     # [m]: the preset's contour is the recorded one


@dataclass
class Run:
    """One run ready for a report: what ran, under which parameters, and its trace."""

    label: str              # e.g. "star / afsmc (lockstep)"
    source: str             # the run folder, the bag, or "batch"
    kind: str               # lockstep, realtime, resim or batch
    preset: Preset          # the parameters it ran with
    contour: str
    controller: str
    trace: np.ndarray       # (n+1, len(COLUMNS)); NaN where the source has no signal
    metrics: dict
    note: str = ""          # what the reader had to assume or recover
    path: object = None     # the contour or toolpath it followed (None: not known)

    def column(self, name: str) -> np.ndarray:
        return column(self.trace, name)


@dataclass
class BagTrace:
    trace: np.ndarray
    ticks: np.ndarray       # the tick of every row
    contour: str            # from the setpoints ('' if they do not say)
    controller: str         # from the controller states ('' if not recorded)
    sample_time: float
    missing_ticks: int = 0  # ticks after the first setpoint without a state or setpoint
    largest_gap: int = 0    # the longest run of such ticks
    non_finite_ticks: int = 0   # ticks left out for NaN/inf values
    non_finite: str = ""        # a note saying which, and from when ('' if none)


def infer_sample_time(reader: BagReader) -> float:
    """Ts from the setpoints: the stamps of two ticks differ by (tick difference) x Ts,
    whatever the time origin (lockstep from 0, realtime on the wall clock)."""
    connections = [c for c in reader.connections if c.topic == topics.SETPOINT]
    if not connections:
        raise BagError(f"{reader.path}: no {topics.SETPOINT} topic to read the sample time from")
    decode = deserializer(connections[0])
    first = None
    for _, _, data in reader.messages(connections):
        msg = decode(data)
        tick, stamp = int(msg.tick), topics.stamp_ns(msg.header.stamp)
        if first is None:
            first = (tick, stamp)
        elif tick != first[0]:
            return round((stamp - first[1]) / (tick - first[0])) / 1e9
    raise BagError(f"{reader.path}: the setpoints do not give the sample time "
                   "(fewer than two ticks)")


def joint_indices(msg, joint_names: tuple[str, str], topic: str) -> tuple[int, int]:
    """Where the x and y joints are in a JointState: by name, or the first two if unnamed."""
    names = list(msg.name)
    if all(j in names for j in joint_names):
        return names.index(joint_names[0]), names.index(joint_names[1])
    if not names and len(msg.position) >= 2:
        return 0, 1
    raise BagError(f"{topic}: JointState names {names} and {len(msg.position)} position(s): "
                   f"cannot find the joints {list(joint_names)}")


def _pick(values, i: int, j: int) -> tuple[float, float]:
    """values[i], values[j], NaN where a JointState leaves the field short (it may)."""
    n = len(values)
    return (values[i] if i < n else np.nan), (values[j] if j < n else np.nan)


def trace_from_bag(reader: BagReader, sample_time: float,
                   force_constants: tuple[float, float] | None = None,
                   joint_names: tuple[str, str] = ("x", "y")) -> BagTrace:
    """The recorded run as a trace of ``COLUMNS`` (see the module docstring)."""
    needed = {topics.JOINT_STATES: topics.JOINT_STATE_TYPE, topics.SETPOINT: topics.SETPOINT_TYPE,
              **{topics.command_topic(a): topics.COMMAND_TYPE for a in topics.AXES}}
    reader.require(needed, "a report or metrics")
    optional = {topics.controller_state_topic(a): topics.CONTROLLER_STATE_TYPE
                for a in topics.AXES}
    types = reader.topic_types()
    wanted = set(needed) | {t for t, k in optional.items() if types.get(t) == k}
    connections = [c for c in reader.connections if c.topic in wanted]
    decode = {c.id: deserializer(c) for c in connections}
    ts_ns = topics.seconds_to_ns(sample_time)
    states, setpoints = {}, {}
    commands = {a: {} for a in topics.AXES}
    internals = {a: {} for a in topics.AXES}
    contour = controller = ""
    for connection, _, data in reader.messages(connections):
        msg = decode[connection.id](data)
        topic = connection.topic
        if topic == topics.JOINT_STATES:
            states[topics.tick_of(topics.stamp_ns(msg.header.stamp), ts_ns)] = msg
        elif topic == topics.SETPOINT:
            setpoints[int(msg.tick)] = msg
        elif topic in optional:
            internals[topic.split("/")[1]][int(msg.tick)] = msg
            controller = controller or msg.controller
        else:
            commands[topic.split("/")[1]][int(msg.tick)] = msg.current
    setpoints = contour_setpoints(setpoints)
    contour = next((s.contour for _, s in sorted(setpoints.items()) if s.contour), "")
    ticks = [k for k in sorted(states) if k in setpoints]
    if reader.truncated:
        ticks = ticks_before_the_cut(ticks, commands)
    if len(ticks) < 2:
        raise BagError(f"{reader.path}: fewer than two ticks with both a state and a setpoint")
    trace = empty_trace(len(ticks), np.nan)
    # t = 0 at the planner's first setpoint (the contour's start), also when the stage
    # missed that tick in real time
    column(trace, "t")[:] = (np.array(ticks) - min(setpoints)) * sample_time
    indices = {}
    for i, k in enumerate(ticks):
        state, setpoint = states[k], setpoints[k]
        names = tuple(state.name)
        if names not in indices:
            indices[names] = joint_indices(state, joint_names, topics.JOINT_STATES)
        jx, jy = indices[names]
        row = trace[i]
        row[COLUMN["ref_x"]], row[COLUMN["ref_y"]] = setpoint.x, setpoint.y
        position = _pick(state.position, jx, jy)                    # measured positions
        row[COLUMN["x"]], row[COLUMN["y"]] = position
        row[COLUMN["meas_x"]], row[COLUMN["meas_y"]] = position
        row[COLUMN["vx"]], row[COLUMN["vy"]] = _pick(state.velocity, jx, jy)
        if force_constants is not None:
            effort = _pick(state.effort, jx, jy)
            row[COLUMN["iq_x"]] = effort[0] / force_constants[0]
            row[COLUMN["iq_y"]] = effort[1] / force_constants[1]
    for axis in topics.AXES:
        held = 0.0
        u = column(trace, f"u_{axis}")
        for i, k in enumerate(ticks):
            held = commands[axis].get(k, held)
            u[i] = held
            internal = internals[axis].get(k)
            if internal is not None:
                trace[i, COLUMN[f"s_{axis}"]] = internal.s
                trace[i, COLUMN[f"f_hat_{axis}"]] = internal.f_hat
                trace[i, COLUMN[f"g_hat_{axis}"]] = internal.g_hat
                trace[i, COLUMN[f"u_p_{axis}"]] = internal.u_switch
    span = ticks[-1] - min(setpoints) + 1
    gaps = np.diff(np.array([min(setpoints) - 1, *ticks])) - 1
    trace, kept, non_finite = drop_non_finite_ticks(trace, np.array(ticks))
    if len(kept) < 2:
        raise BagError(f"{reader.path}: {non_finite}: fewer than two ticks with finite values")
    return BagTrace(trace, kept, contour, controller, sample_time,
                    missing_ticks=int(span - len(ticks)), largest_gap=int(gaps.max()),
                    non_finite_ticks=len(ticks) - len(kept), non_finite=non_finite)


def contour_setpoints(setpoints: dict) -> dict:
    """The setpoints (by tick) of the contour: those of the planner's approach move
    (``contour == "approach"``, streamed before the contour from wherever the stage was)
    are left out, so the trace, its t = 0 and every metric cover the contour only."""
    return {k: s for k, s in setpoints.items() if s.contour != APPROACH_CONTOUR}


# the recorded signals every metric is made of, and where a bag has them
CHECKED_SIGNALS = {"ref_x": "/setpoint x", "ref_y": "/setpoint y",
                   "x": "/joint_states position x", "y": "/joint_states position y",
                   "u_x": f"{topics.command_topic('x')} current",
                   "u_y": f"{topics.command_topic('y')} current"}


def drop_non_finite_ticks(trace: np.ndarray, ticks: np.ndarray
                          ) -> tuple[np.ndarray, np.ndarray, str]:
    """The rows of ``trace`` whose setpoint, position and command are all finite, their
    ticks, and a note naming what was left out (count, signals, first time; '' if none).

    A NaN or inf sample is never averaged into a metric: its tick is left out like a tick
    the recording does not have.
    """
    bad = ~np.isfinite(columns(trace, *CHECKED_SIGNALS))
    rows = bad.any(axis=1)
    if not rows.any():
        return trace, ticks, ""
    signals = [label for label, hit in zip(CHECKED_SIGNALS.values(), bad.any(axis=0)) if hit]
    first = float(column(trace, "t")[np.flatnonzero(rows)[0]])
    note = (f"{int(rows.sum())} tick(s) with non-finite values ({', '.join(signals)}; the "
            f"first at t = {first:.3f} s) are left out of the metrics")
    return trace[~rows], ticks[~rows], note


def ticks_before_the_cut(ticks: list[int], commands: dict[str, dict]) -> list[int]:
    """The ticks of a cut recording up to the last one that every axis answered.

    A bag cut at an arbitrary byte keeps the state of a tick whose commands were written
    after the cut. Holding the previous command there (as for a command the drive really
    missed) would invent a sample the run never had, so those trailing ticks are dropped:
    the trace then ends where the recording is complete, whatever byte the cut fell on.
    """
    answered = [max(c) for c in commands.values() if c]
    if len(answered) < len(commands):
        return []
    last = min(answered)
    return [k for k in ticks if k <= last]


def recorded_contour_matches(preset: Preset, name: str, bag_trace: BagTrace) -> bool:
    """True if the preset's contour ``name`` is the path the setpoints followed."""
    try:
        path = preset.contour(name, within_travel=False)   # a recording, analysed
    except Exception:
        return False
    expected = path.sample(column(bag_trace.trace, "t"))[:, :2]
    recorded = columns(bag_trace.trace, "ref_x", "ref_y")
    return bool(np.max(np.abs(expected - recorded)) <= CONTOUR_MATCH_TOLERANCE)


def recorded_path(bag_trace: BagTrace, preset: Preset):
    """The preset's contour or toolpath that the recorded setpoints followed (by their
    name, and checked sample by sample: ``recorded_contour_matches``), else None."""
    if bag_trace.contour and recorded_contour_matches(preset, bag_trace.contour, bag_trace):
        return preset.contour(bag_trace.contour, within_travel=False)
    return None


def bag_run_metrics(bag_trace: BagTrace, preset: Preset) -> tuple[dict, str]:
    """The metrics of a recorded trace; the contour error only if the preset's contour
    (or toolpath: the distance to its programmed path) is the one recorded (else a note
    says why it is missing)."""
    contour, note = recorded_path(bag_trace, preset), ""
    if contour is None:
        note = (f"contour error left out: the {preset.name} preset's "
                f"{bag_trace.contour or 'unnamed'} contour is not the path in the bag")
    metrics = trace_metrics(bag_trace.trace, bag_trace.sample_time, contour)
    metrics["ticks"] = len(bag_trace.ticks) - 1
    if bag_trace.non_finite:
        metrics["non_finite_ticks"] = bag_trace.non_finite_ticks
        note = "; ".join(n for n in (note, bag_trace.non_finite) if n)
    if bag_trace.missing_ticks:
        metrics["missing_ticks"] = bag_trace.missing_ticks
        note = "; ".join(n for n in (note, (
            f"{bag_trace.missing_ticks} tick(s) have no state or setpoint (largest gap "
            f"{bag_trace.largest_gap}): the metrics are over the recorded ticks, so TV and HF "
            "are approximate")) if n)
    return metrics, note


def run_folder_preset(folder: Path, summary: dict,
                      fallback: str | Path | Preset | None = None) -> tuple[Preset, str]:
    """The preset a run folder ran with: its params.yaml; else ``fallback``, else the
    preset of its name (with a note saying so)."""
    name = summary.get("preset") or folder.name
    params = folder / "params.yaml"
    if params.is_file():
        try:
            preset = load_preset(params)
            toolpath = preset.nodes["/planner"]["toolpath"]
            if toolpath:                # the run folder's own copy of the file it streamed
                nodes = dict(preset.nodes)
                nodes["/planner"] = {**nodes["/planner"],
                                     "toolpath": run_folder_toolpath(folder, toolpath)}
                preset = dataclasses.replace(preset, nodes=nodes)
            return dataclasses.replace(preset, name=name), ""
        except PresetError as exc:
            first = str(exc).split(" (known:")[0]
            problem = (f"params.yaml is not a simulated stage's ({first}): a drive-bridge run?")
    else:
        problem = "no params.yaml"
    try:
        if fallback is not None:
            chosen = fallback if isinstance(fallback, Preset) else load_preset(fallback)
        else:
            chosen = load_preset(name)
    except PresetError as exc:
        raise BagError(f"{folder}: cannot tell the run's parameters: {problem}; {exc}") from exc
    return chosen, f"parameters from preset {chosen.name!r}: {problem}"


def run_folder(path: Path) -> tuple[dict, Path] | None:
    """(summary, bag path) if ``path`` is a run folder, else None. A run that was killed
    leaves params.yaml and bag/ but no summary.json: the summary is then empty."""
    path = Path(path)
    summary_file = path / "summary.json"
    if summary_file.is_file():
        return json.loads(summary_file.read_text()), path / "bag"
    if (path / "params.yaml").is_file() and (path / "bag").is_dir():
        return {}, path / "bag"
    return None


def load_run(path: str | Path, preset: str | Path | Preset | None = None) -> Run:
    """A run folder (``summary.json``, ``params.yaml``, ``bag/``) or a bare bag as a Run.

    A run folder uses its own ``params.yaml``; ``preset`` is used only where that is
    missing or unreadable. For a bare bag the parameters come from ``preset`` (default:
    reference). The sample time must be the bag's.
    """
    path = Path(path)
    if not path.exists():
        raise BagError(f"{path}: no such run folder or bag")
    notes = []
    folder = run_folder(path)
    if folder is not None:
        summary, bag_path = folder
        if not summary:
            notes.append("no summary.json (the run did not finish)")
        run_preset, note = run_folder_preset(path, summary, fallback=preset)
        notes.append(note)
        kind = summary.get("mode") or run_preset.nodes["/stage"].get("mode", "run")
    else:
        summary, bag_path, kind = {}, path, "bag"
        run_preset = preset if isinstance(preset, Preset) else load_preset(preset or "reference")
        if preset is None:
            notes.append("parameters assumed from the reference preset (give --preset)")
    with BagReader(bag_path) as reader:
        if reader.note:
            notes.append(reader.note)
        ts = infer_sample_time(reader)
        if abs(ts - run_preset.sample_time) > 1e-12:
            raise BagError(f"{bag_path}: recorded at Ts = {ts * 1e3:g} ms but the "
                           f"{run_preset.name} preset has Ts = {run_preset.sample_time * 1e3:g} ms")
        kts = (run_preset.plant("x").force_constant, run_preset.plant("y").force_constant)
        bag_trace = trace_from_bag(reader, ts, kts,
                                   tuple(run_preset.nodes["/stage"]["joint_names"]))
    metrics, note = bag_run_metrics(bag_trace, run_preset)
    notes.append(note)
    contour = summary.get("contour") or bag_trace.contour or "unknown"
    controller = summary.get("controller") or bag_trace.controller or "unknown"
    return Run(f"{contour} / {controller} ({kind})", str(path), kind, run_preset, contour,
               controller, bag_trace.trace, metrics, "; ".join(n for n in notes if n),
               recorded_path(bag_trace, run_preset))


def run_of_case(case: CaseResult, preset: Preset) -> Run:
    """A batch case as a Run."""
    return Run(f"{case.contour} / {case.controller} (batch)", "batch", "batch", preset,
               case.contour, case.controller, case.trace, case.metrics,
               path=preset.contour(case.contour, within_travel=False))
