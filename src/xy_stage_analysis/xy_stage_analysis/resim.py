"""Re-simulation: a recorded run's setpoints through another controller or preset.

    xystage resim RUN_OR_BAG [--preset NAME|FILE] [--controller sgn|sat|afsmc] [--out DIR]

The ``/setpoint`` messages of the bag (every tick, as the planner sent them) become the
reference of the batch engine, which runs the same controller and plant cores as the ROS
graph (a lockstep graph run and the batch engine give the same trajectory bit for bit,
and a test checks it). The result is a new run folder, like ``xystage run`` writes:

    <out>/params.yaml     the parameters of the re-simulation (ROS 2 parameter file)
    <out>/bag/            rosbag2 MCAP: the original setpoints, and /clock, /joint_states,
                          /x|y/command and /x|y/controller_state as the nodes publish them
    <out>/recording.rrd   the Rerun recording, built from that bag
    <out>/summary.json    metrics, next to the source run's

so ``xystage report``, ``xystage replay`` and Rerun take it like any other run. Fields the
batch engine does not compute are written as NaN (the theta norms of ControllerState) or
0 (its compute_time); there is no /diagnostics topic.
"""
from __future__ import annotations

import dataclasses
import shutil
import sys
from pathlib import Path

import numpy as np

from contour_planner.contours import APPROACH_CONTOUR, CONTOUR_NAMES
from stage_contract import topics
from xy_stage_analysis.bag import BagError, BagReader, bag_qos, deserializer, typestore
from xy_stage_analysis.bag_writer import open_bag_writer
from xy_stage_analysis.batch import COLUMN, column, simulate_reference
from xy_stage_analysis.files import write_json_atomic
from xy_stage_analysis.metrics import METRIC, SUMMARY_METRICS
from xy_stage_analysis.outputs import (RUNS_FOLDER, check_new_folder, dated_folder, staged_folder,
                                       writing)
from xy_stage_analysis.presets import (TOOLPATH_FOLDER, Preset, load_preset,
                                       write_parameter_file)
from xy_stage_analysis.runs import bag_run_metrics, run_folder, run_folder_preset, trace_from_bag


REFERENCE_VELOCITY = {"x": 2, "y": 3}     # columns of the reference array


@dataclasses.dataclass
class RecordedSetpoints:
    """The setpoints of a bag, one per tick, in tick order."""

    ticks: np.ndarray          # (n+1,)
    stamps_ns: np.ndarray      # (n+1,) header stamps
    reference: np.ndarray      # (n+1, 6): x, y, vx, vy, ax, ay as the batch engine takes them
    contour: str
    raw: list                  # (bag timestamp, CDR bytes) of each, to copy into the new bag


def read_setpoints(reader: BagReader) -> RecordedSetpoints:
    """Every ``/setpoint`` of the bag; ticks must follow each other without a gap."""
    reader.require({topics.SETPOINT: topics.SETPOINT_TYPE}, "re-simulation")
    connections = [c for c in reader.connections if c.topic == topics.SETPOINT]
    decode = deserializer(connections[0])
    by_tick = {}
    for _, timestamp, data in reader.messages(connections):
        msg = decode(data)
        by_tick[int(msg.tick)] = (msg, timestamp, bytes(data))
    ticks = np.array(sorted(by_tick), dtype=np.int64)
    if ticks.size < 2:
        raise BagError(f"{reader.path}: fewer than two setpoints: nothing to re-simulate")
    gaps = np.flatnonzero(np.diff(ticks) != 1)
    if gaps.size:
        where = ", ".join(f"{ticks[g]}..{ticks[g + 1]}" for g in gaps[:5])
        raise BagError(f"{reader.path}: the setpoints skip ticks ({where}"
                       f"{' ...' if gaps.size > 5 else ''}): a re-simulation needs every tick")
    msgs = [by_tick[k][0] for k in ticks]
    reference = np.array([(m.x, m.y, m.vx, m.vy, m.ax, m.ay) for m in msgs], dtype=np.float64)
    if not np.isfinite(reference).all():
        bad = int(ticks[np.flatnonzero(~np.isfinite(reference).all(axis=1))[0]])
        raise BagError(f"{reader.path}: setpoint of tick {bad} is not finite")
    stamps = np.array([topics.stamp_ns(m.header.stamp) for m in msgs], dtype=np.int64)
    contour = next((m.contour for m in msgs if m.contour != APPROACH_CONTOUR), msgs[0].contour)
    return RecordedSetpoints(ticks, stamps, reference, contour,
                             [(by_tick[k][1], by_tick[k][2]) for k in ticks])


def setpoints_up_to(setpoints: RecordedSetpoints, last_tick: int) -> RecordedSetpoints:
    """The setpoints of ticks <= ``last_tick``."""
    keep = setpoints.ticks <= last_tick
    return RecordedSetpoints(setpoints.ticks[keep], setpoints.stamps_ns[keep],
                             setpoints.reference[keep], setpoints.contour,
                             [raw for raw, k in zip(setpoints.raw, keep) if k])


def measured_velocity(trace: np.ndarray, axis: str, plant, sample_time: float) -> np.ndarray:
    """The velocity the stage publishes: exact, or the encoder's backward difference."""
    if plant.encoder_resolution > 0.0:
        meas = column(trace, f"meas_{axis}")
        return np.diff(meas, prepend=meas[0]) / sample_time
    return column(trace, f"v{axis}")


def write_trace_bag(bag_path: Path, trace: np.ndarray, setpoints: RecordedSetpoints,
                    preset: Preset, controller: str) -> None:
    """A rosbag2 MCAP with the topics, types and QoS of a recorded run, from a trace."""
    store = typestore()
    T = store.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    names = list(joint_names_of(preset))
    ts = preset.sample_time
    plants = {a: preset.plant(a) for a in topics.AXES}
    velocity = {a: measured_velocity(trace, a, plants[a], ts) for a in topics.AXES}
    units = {a: preset.controller(a, controller).length_unit for a in topics.AXES}
    writer = open_bag_writer(bag_path)
    try:
        conn = {t.name: writer.add_connection(t.name, t.type, typestore=store,
                                              offered_qos_profiles=[bag_qos(t.name)])
                for t in topics.TOPICS if t.name != topics.DIAGNOSTICS}
        nan = float("nan")
        for i, (tick, stamp_ns) in enumerate(zip(setpoints.ticks, setpoints.stamps_ns)):
            stamp = Time(0, 0)
            topics.set_stamp(stamp, int(stamp_ns))
            header = Header(stamp=stamp, frame_id="")
            row = trace[i]

            def put(topic, msg, kind):
                writer.write(conn[topic], int(stamp_ns), store.serialize_cdr(msg, kind))

            put(topics.CLOCK, T["rosgraph_msgs/msg/Clock"](clock=stamp), "rosgraph_msgs/msg/Clock")
            effort = [plants[a].force_constant * row[COLUMN[f"iq_{a}"]] for a in topics.AXES]
            put(topics.JOINT_STATES, T["sensor_msgs/msg/JointState"](
                header=header, name=names,
                position=np.array([row[COLUMN["meas_x"]], row[COLUMN["meas_y"]]]),
                velocity=np.array([velocity["x"][i], velocity["y"][i]]),
                effort=np.array(effort)), "sensor_msgs/msg/JointState")
            writer.write(conn[topics.SETPOINT], *setpoints.raw[i])
            for a in topics.AXES:
                u = float(row[COLUMN[f"u_{a}"]])
                put(topics.command_topic(a), T["stage_interfaces/msg/AxisCommand"](
                    header=header, tick=int(tick), current=u,
                    force=plants[a].force_constant * u), "stage_interfaces/msg/AxisCommand")
                # e and e' as control_step forms them, in controller units, then in SI
                unit = units[a]
                e = (row[COLUMN[f"ref_{a}"]] / unit - row[COLUMN[f"meas_{a}"]] / unit) * unit
                e_dot = (setpoints.reference[i, REFERENCE_VELOCITY[a]] / unit
                         - velocity[a][i] / unit) * unit
                put(topics.controller_state_topic(a), T["stage_interfaces/msg/ControllerState"](
                    header=header, tick=int(tick), axis=a, controller=controller,
                    reference=float(row[COLUMN[f"ref_{a}"]]), e=float(e),
                    e_dot=float(e_dot),
                    s=float(row[COLUMN[f"s_{a}"]]), f_hat=float(row[COLUMN[f"f_hat_{a}"]]),
                    g_hat=float(row[COLUMN[f"g_hat_{a}"]]),
                    u_switch=float(row[COLUMN[f"u_p_{a}"]]), current=u,
                    theta_f_norm=nan, theta_g_norm=nan, theta_p_norm=nan, compute_time=0.0),
                    "stage_interfaces/msg/ControllerState")
    finally:
        writer.close()


def joint_names_of(preset: Preset) -> tuple[str, str]:
    return tuple(preset.nodes["/stage"]["joint_names"])


def source_parameters(source: Path) -> Preset | None:
    """The preset a run folder ran with (None for a bare bag)."""
    folder = run_folder(source)
    return None if folder is None else run_folder_preset(source, folder[0])[0]


def resimulate(source: str | Path, preset: str | Path | Preset | None = None,
               controller: str | None = None, out: str | Path | None = None,
               rerun: bool = True) -> dict:
    """Re-simulate ``source`` (a run folder or a bag); returns the new run's summary.

    ``preset`` defaults to the source run's parameters (a bare bag: reference), and
    ``controller`` to the one the source ran.
    """
    source = Path(source)
    if not source.exists():
        raise BagError(f"{source}: no such run folder or bag")
    original = source_parameters(source)
    folder = run_folder(source)
    bag_path = source if folder is None else folder[1]
    if preset is None:
        preset = original or load_preset("reference")
    elif not isinstance(preset, Preset):
        preset = load_preset(preset)
    comparison_problem = ""
    with BagReader(bag_path) as reader:
        setpoints = read_setpoints(reader)
        recorded = None
        try:
            recorded = trace_from_bag(reader, preset.sample_time,
                                      joint_names=joint_names_of(original or preset))
        except Exception as exc:              # setpoints are all a re-simulation needs
            comparison_problem = f"no comparison with the recorded run: {exc}"
        if reader.truncated:
            cut = f"the source bag is cut ({reader.note})"
            if recorded is not None and recorded.ticks[-1] < setpoints.ticks[-1]:
                # compare like with like: only the ticks the recording has states for
                setpoints = setpoints_up_to(setpoints, int(recorded.ticks[-1]))
                cut += f"; re-simulated its first {len(setpoints.ticks)} ticks, those it recorded states for"
            if len(setpoints.ticks) < 2:
                raise BagError(f"{bag_path}: {cut}: fewer than two setpoints are left")
            print(f"xystage resim: warning: {cut}", file=sys.stderr)
            comparison_problem = "; ".join(p for p in (cut, comparison_problem) if p)
    if controller is None:
        controller = (recorded.controller if recorded and recorded.controller else
                      preset.nodes["/x/controller"]["controller"])
    preset.controller("x", controller)         # a clear error for an unknown law
    stamp_ts = (setpoints.stamps_ns[-1] - setpoints.stamps_ns[0]) / 1e9 / (len(setpoints.ticks) - 1)
    if abs(stamp_ts - preset.sample_time) > 1e-9:
        raise BagError(f"{bag_path}: setpoints are {stamp_ts * 1e3:g} ms apart but the "
                       f"{preset.name} preset has Ts = {preset.sample_time * 1e3:g} ms")
    out = Path(out) if out else dated_folder(RUNS_FOLDER, setpoints.contour or "bag", controller,
                                             "resim")
    try:
        check_new_folder(out, "--out", empty_ok=False)
    except ValueError as exc:
        raise BagError(str(exc)) from exc
    trace = simulate_reference(preset, setpoints.reference, controller)
    column(trace, "t")[:] = (setpoints.ticks - setpoints.ticks[0]) * preset.sample_time
    # build the folder beside its final place and move it there whole: a failure (a full
    # disk, a signal) leaves nothing under the name the user gave (outputs.staged_folder)
    with writing(out):                  # a full disk: WriteFailed
        with staged_folder(out) as work:
            nodes = {node: dict(values) for node, values in preset.nodes.items()}
            for axis in topics.AXES:
                nodes[f"/{axis}/controller"]["controller"] = controller
            if original is not None:     # the recorded path: its contour error stays measurable
                nodes["/planner"] = dict(original.nodes["/planner"])
            if setpoints.contour in CONTOUR_NAMES:     # (a toolpath's name is its file's)
                nodes["/planner"]["contour"] = setpoints.contour
            measured_nodes = nodes
            toolpath = nodes["/planner"].get("toolpath", "")
            if toolpath and Path(toolpath).is_file():
                # a toolpath run: the new folder keeps its own copy of the file, as a run
                # folder does (graph.toolpath_copy), and names it in params.yaml
                name = Path(toolpath).name
                (work / TOOLPATH_FOLDER).mkdir()
                shutil.copyfile(toolpath, work / TOOLPATH_FOLDER / name)
                nodes["/planner"]["toolpath"] = str((out / TOOLPATH_FOLDER / name).absolute())
                measured_nodes = {**nodes, "/planner": {
                    **nodes["/planner"], "toolpath": str(work / TOOLPATH_FOLDER / name)}}
            write_parameter_file(work / "params.yaml", nodes)
            write_trace_bag(work / "bag", trace, setpoints, preset, controller)
            summary = {"outcome": "finished", "mode": "resim", "preset": preset.name,
                       "contour": setpoints.contour, "controller": controller,
                       "source": str(source), "bag": str(out / "bag"),
                       "params": str(out / "params.yaml"),
                       "rrd": str(out / "recording.rrd") if rerun else None}
            with BagReader(work / "bag") as reader:      # measured as every recorded run is
                written = trace_from_bag(reader, preset.sample_time,
                                         joint_names=joint_names_of(preset))
            metrics, note = bag_run_metrics(written,
                                            dataclasses.replace(preset, nodes=measured_nodes))
            summary.update(metrics)
            notes = [n for n in (note, comparison_problem) if n]
            if notes:
                summary["note"] = "; ".join(notes)
            if recorded is not None:
                base = original or preset
                metrics, source_note = bag_run_metrics(recorded, base)
                summary["source_metrics"] = metrics
                if source_note:
                    summary["source_note"] = source_note
            if rerun:
                # imported here: rerun takes a second to import, and --rerun none needs none
                from xy_stage_analysis.rerun_sink import rrd_from_bag
                rrd_from_bag(work / "bag", work / "recording.rrd", recording_name=out.name)
            write_json_atomic(work / "summary.json", summary)
    return summary


def format_comparison(summary: dict) -> str:
    """The re-simulation's metrics (``metrics.SUMMARY_METRICS``) beside the recorded run's."""
    source = summary.get("source_metrics", {})
    lines = [f"re-simulated {summary['source']} with {summary['preset']} / "
             f"{summary['controller']}: {summary['bag']}",
             f"{'':<22}{'recorded':>12}{'re-simulated':>14}"]
    for key in SUMMARY_METRICS:
        title = METRIC[key].short_label
        if key in summary:
            old = source.get(key)
            lines.append(f"{title:<22}{(f'{old:.3f}' if old is not None else '-'):>12}"
                         f"{summary[key]:>14.3f}")
    if summary.get("note"):
        lines.append(f"note: {summary['note']}")
    if summary.get("source_note"):
        lines.append(f"note on the recorded run: {summary['source_note']}")
    return "\n".join(lines)


def cmd_resim(args) -> int:
    try:       # Ctrl-C, and SIGTERM (cli.main makes it one), clean up in resimulate
        summary = resimulate(args.source, args.preset, args.controller, args.out,
                             rerun=args.rerun != "none")
    except BagError as exc:
        print(f"xystage: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("xystage resim: interrupted; nothing was written", file=sys.stderr)
        return 130
    print(format_comparison(summary))
    return 0
