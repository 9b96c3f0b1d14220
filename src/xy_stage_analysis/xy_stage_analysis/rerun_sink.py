"""Rerun view of a run: live to a viewer (``--rerun spawn|URL``), or an ``.rrd`` file from
the bag (``rrd_from_bag``: ``xystage run`` and ``xystage resim``). docs/rerun.md shows it.

The blueprint (``blueprint``), the same for all three:

    XY contour [mm]        the stage frame with y up: Rerun's 2D views draw y down, so the
                           entities live under /xy/stage, whose transform mirrors y (the
                           logged values stay the stage's own coordinates); a grid with
                           labelled lines, a margin, the reference as a grey line, the
                           actual path coloured by its contour error, and the colour bar
    XY contour error       the reference and the actual path with its contour error
      (magnified)          magnified (the factor is written in the view)
    time series            position, tracking error e = y_m - x per axis, contour error,
                           current command i_q*, the sliding variable s, the change of
                           |theta_f|, |theta_g|, |theta_p| since t = 0 (AFSMC), and in
                           real-time runs the command latency, the drive's round trip and
                           the late / missing command counts from /diagnostics

Every series has a static name and colour: x is blue and y orange in every view, and a
reference is the lighter, wider line behind its axis. Timelines: ``time`` (s since the
contour's start, as the trace of ``runs`` and the report count it) and ``tick``.

The contour error is ``Contour.distance`` of contour_planner, the function
``batch.trace_metrics`` uses, on the same positions: its mean over k = 1..n is the summary's
``contour_error_um``.

Messages arrive as raw CDR (from the recorder while a run goes, or from a bag). A
``Collector`` turns them into rows by tick: a tick that has a state and a setpoint, where an
axis that sent no command for it holds its previous one (as the drive does, and as
``runs.trace_from_bag`` reads a bag). Rows go out with ``rr.send_columns`` in blocks of
``flush_every`` ticks, so a 1 kHz run costs a few calls per 250 ms instead of thousands of
``rr.log`` calls.
"""
from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
import yaml
from rosbags.rosbag2 import Reader

from afsmc_controller.controller import LAW
from afsmc_controller.parameters import CONTROLLER_PARAMETERS
from contour_planner.contours import APPROACH_CONTOUR, Arc
from contour_planner.parameters import PLANNER_PARAMETERS, planner_contour, planner_toolpath
from contour_planner.paths import sampled
from stage_contract import topics
from xy_stage_analysis.bag import BagError, typestore
from xy_stage_analysis.files import write_bytes_atomic
from xy_stage_analysis.metrics import METRIC
from xy_stage_analysis.presets import run_folder_toolpath, toolpath_name
from xy_stage_analysis.runs import CONTOUR_MATCH_TOLERANCE, joint_indices

TIMELINE = "time"              # s since the contour's start (the first setpoint)
TICK_TIMELINE = "tick"
AXIS_COLOUR = {"x": (40, 140, 255), "y": (255, 135, 20)}
REFERENCE_COLOUR = {"x": (150, 195, 255), "y": (255, 200, 150)}
PATH_REFERENCE_COLOUR = (150, 150, 150)
GRID_COLOUR = (128, 128, 128)      # mid tones: readable in the light and the dark theme
LABEL_COLOUR = (110, 110, 110)
CONTOUR_ERROR_COLOUR = (230, 50, 90)
# the actual path's colour: contour error from 0 (green) over half the scale (amber) to
# the top of the scale and above (red)
ERROR_COLOUR_STOPS = ((0.0, (30, 180, 90)), (0.5, (235, 165, 0)), (1.0, (225, 30, 45)))
LIVE_ERROR_SCALE_UM = 250.0    # a live stream cannot know its largest error in advance
ERROR_SHARE = 0.15             # the magnified view draws the largest contour error at no
                               # more than 15 % of the path's size (the report: 10 %)
MARGIN_SHARE = 0.15            # the XY views' margin around the path, of its size; below
BOTTOM_MARGINS = 3.6           # it, this many margins (tick labels, colour bar, note)
ROW_LAG_TICKS = 5              # live: a tick's row goes out once a state 5 ticks newer came
ACTUAL_RADIUS = rr.Radius.ui_points(1.5)
REFERENCE_RADIUS = rr.Radius.ui_points(3.0)
THETA_NORMS = ("theta_f", "theta_g", "theta_p")

# /diagnostics keys of a real-time run (stage node and drive bridge: see their
# ``summary(live=True)``) -> (entity, series name, colour)
TIMING_SERIES = {
    "latency_p50_us": ("/timing/delay/latency_p50", "command latency p50", (0, 190, 190)),
    "latency_p99_us": ("/timing/delay/latency_p99", "command latency p99", (140, 230, 230)),
    "drive_round_trip_p50_us": ("/timing/delay/round_trip_p50", "drive round trip p50",
                                (170, 110, 255)),
    "drive_round_trip_p99_us": ("/timing/delay/round_trip_p99", "drive round trip p99",
                                (210, 185, 255)),
    "late_commands": ("/timing/count/late_commands", "late commands", (235, 40, 50)),
    "missing_commands": ("/timing/count/missing_commands", "missing commands", (200, 200, 200)),
    "deadline_misses": ("/timing/count/deadline_misses", "deadline misses", (245, 215, 40)),
}

UNIT_NAMES = {1.0: "m", 1e-3: "mm", 1e-6: "µm"}


# ------------------------------------------------------------------ functional core

@dataclass(frozen=True)
class Layout:
    """What the blueprint shows, known before the data is.

    box_mm: (x0, x1, y0, y1) of what the XY views draw, in the stage frame (None: Rerun
    fits the data); adaptation: the theta views (AFSMC with its norms recorded); timing:
    the views of /diagnostics timing (real-time runs); s_unit: the unit of s.
    """

    box_mm: tuple[float, float, float, float] | None = None
    adaptation: bool = True
    timing: bool = False
    s_unit: str = "mm/s"

    @property
    def margin_mm(self) -> float:
        x0, x1, y0, y1 = self.box_mm
        return MARGIN_SHARE * max(x1 - x0, y1 - y0, 1e-3)

    @property
    def bounds_mm(self) -> tuple[float, float, float, float] | None:
        """The XY views' extent: the box with a margin, and more below it."""
        if self.box_mm is None:
            return None
        x0, x1, y0, y1 = self.box_mm
        m = self.margin_mm
        return (x0 - m, x1 + m, y0 - BOTTOM_MARGINS * m, y1 + m)


@dataclass
class Rows:
    """Samples k of a run, one row per tick: SI units, NaN where a signal is missing."""

    tick: np.ndarray          # (n,) int
    t: np.ndarray             # (n,) s since the contour's start
    reference: np.ndarray     # (n, 2) y_m of x, y [m]
    position: np.ndarray      # (n, 2) measured x, y [m]
    current: np.ndarray       # (n, 2) i_q* [A] (held where an axis did not answer)
    s: np.ndarray             # (n, 2) controller units
    theta: np.ndarray         # (n, 2, 3) |theta_f|, |theta_g|, |theta_p| of x, y

    def __len__(self) -> int:
        return self.tick.size


def unit_name(length_unit: float) -> str:
    return UNIT_NAMES.get(length_unit, f"{length_unit:g} m")


def nice_ceiling(value: float) -> float:
    """The smallest 1, 2, 2.5 or 5 x 10^k at or above ``value`` (> 0)."""
    decade = 10.0 ** math.floor(math.log10(value))
    for m in (1.0, 2.0, 2.5, 5.0, 10.0):
        if m * decade >= value * (1 - 1e-12):
            return m * decade
    return 10.0 * decade


def grid_step(size: float) -> float:
    """A round grid spacing that gives 4-10 lines across ``size`` (same unit)."""
    return nice_ceiling(size / 8.0)


def error_magnification(size: float, worst: float) -> float:
    """The factor of the magnified view: the largest round factor (1, 2 or 5 x 10^k, at
    least 1) that draws ``worst`` at no more than ``ERROR_SHARE`` of ``size`` (the same
    rule as ``report.error_magnification``, on the contour error)."""
    if worst <= 0.0 or size <= 0.0:
        return 1.0
    wanted = ERROR_SHARE * size / worst
    decade = 10.0 ** math.floor(math.log10(wanted))
    return float(max(1.0, max(m * decade for m in (1, 2, 5) if m * decade <= wanted)))


def error_colours(error_um: np.ndarray, scale_um: float) -> np.ndarray:
    """(n, 3) uint8 colours of contour errors on the scale 0..``scale_um`` (clipped)."""
    u = np.clip(np.nan_to_num(np.asarray(error_um, dtype=float) / scale_um, nan=0.0), 0.0, 1.0)
    stops = np.array([s for s, _ in ERROR_COLOUR_STOPS])
    colours = np.array([c for _, c in ERROR_COLOUR_STOPS], dtype=float)
    out = np.column_stack([np.interp(u, stops, colours[:, i]) for i in range(3)])
    return np.round(out).astype(np.uint8)


def _closest_on(primitive, points: np.ndarray) -> np.ndarray:
    """The point of one Line or Arc nearest to each row of ``points`` [m]."""
    if isinstance(primitive, Arc):
        p = primitive
        rel = points - np.asarray(p.centre)
        rho = np.maximum(np.linalg.norm(rel, axis=1), 1e-300)
        along = np.mod(p.direction * (np.arctan2(rel[:, 1], rel[:, 0]) - p.phi_start),
                       2.0 * math.pi)
        inside = (along <= p.sweep) | (p.sweep >= 2.0 * math.pi - 1e-12)
        on_circle = np.asarray(p.centre) + p.radius * rel / rho[:, None]
        start, end = p.point(np.zeros(1))[0], p.point(np.array([p.length]))[0]
        nearer_start = (np.linalg.norm(points - start, axis=1)
                        <= np.linalg.norm(points - end, axis=1))
        return np.where(inside[:, None], on_circle, np.where(nearer_start[:, None], start, end))
    start = np.asarray(primitive.start)
    unit = (np.asarray(primitive.end) - start) / primitive.length
    along = np.clip((points - start) @ unit, 0.0, primitive.length)
    return start + along[:, None] * unit


def closest_points(contour, points: np.ndarray, reference: np.ndarray | None = None
                   ) -> np.ndarray:
    """The point of ``contour`` nearest to each row of ``points`` [m]: its distance to the
    row is ``contour.distance``, the contour error.

    With ``reference`` (the setpoints of the same rows), only the primitive the setpoint is
    on and its two neighbours count: where the star's lines cross, the nearest point of the
    whole path jumps to the other line (the contour error dips to ~0 there), which would
    draw spikes in the magnified view; the segment being followed does not.
    """
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    primitives = contour.primitives
    candidates = np.array([_closest_on(p, points) for p in primitives])   # (P, n, 2)
    distance = np.linalg.norm(candidates - points[None], axis=2)           # (P, n)
    if reference is not None:
        on = np.argmin([p.distance(np.asarray(reference, dtype=float).reshape(-1, 2))
                        for p in primitives], axis=0)
        gap = np.abs(np.arange(len(primitives))[:, None] - on[None])
        if np.allclose(contour.start, contour.end):       # a closed path: the ends meet
            gap = np.minimum(gap, len(primitives) - gap)
        distance = np.where(gap <= 1, distance, np.inf)
    best = np.argmin(distance, axis=0)
    return candidates[best, np.arange(len(points))]


def xy_box(points_mm: np.ndarray) -> tuple[float, float, float, float] | None:
    """(x0, x1, y0, y1) [mm] of the finite rows of ``points_mm``."""
    finite = points_mm[np.all(np.isfinite(points_mm), axis=1)]
    if finite.size == 0:
        return None
    lo, hi = finite.min(axis=0), finite.max(axis=0)
    return (float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1]))


def reference_path(contour, sample_time: float) -> np.ndarray:
    """The contour (or toolpath) as the planner samples it (every Ts) [m], (n, 2)."""
    return sampled(contour, sample_time)[:, :2]


# ------------------------------------------------------------------ blueprint

THETA_TITLES = {"theta_f": "|θ_f| − |θ_f(0)|", "theta_g": "|θ_g| − |θ_g(0)|",
                "theta_p": "|θ_p| − |θ_p(0)|"}
# the legend of each time series in the corner its data leaves free on the paper's star
# (every contour starts at rest: the first second or two are quiet in every view)
LEGEND_CORNER = {
    "/position": rrb.Corner2D.RightTop, "/tracking_error": rrb.Corner2D.LeftBottom,
    "/contour_error": rrb.Corner2D.LeftTop, "/current": rrb.Corner2D.LeftBottom,
    "/adaptation/s": rrb.Corner2D.LeftTop, "/adaptation/theta_f": rrb.Corner2D.LeftTop,
    "/adaptation/theta_g": rrb.Corner2D.LeftBottom, "/adaptation/theta_p": rrb.Corner2D.LeftTop,
    "/timing/delay": rrb.Corner2D.LeftTop, "/timing/count": rrb.Corner2D.LeftTop}


def _series_view(origin: str, name: str) -> rrb.TimeSeriesView:
    legend = rrb.PlotLegend(corner=LEGEND_CORNER[origin], visible=True)
    return rrb.TimeSeriesView(origin=origin, name=name, plot_legend=legend)


def blueprint(layout: Layout = Layout()) -> rrb.Blueprint:
    """The views of a run (see the module docstring)."""
    everything = rrb.VisibleTimeRange(TIMELINE, start=rrb.TimeRangeBoundary.infinite(),
                                      end=rrb.TimeRangeBoundary.infinite())
    bounds = None
    if layout.bounds_mm is not None:
        x0, x1, y0, y1 = layout.bounds_mm
        # the view's own frame is y down: the stage's y range, mirrored
        bounds = rrb.VisualBounds2D(x_range=[x0, x1], y_range=[-y1, -y0])
    xy = rrb.Vertical(
        rrb.Spatial2DView(origin="/xy", name="XY contour [mm], actual coloured by contour error",
                          time_ranges=[everything], visual_bounds=bounds),
        rrb.Spatial2DView(origin="/xy_magnified", name="XY contour error, magnified",
                          time_ranges=[everything], visual_bounds=bounds))
    signals = rrb.Vertical(
        _series_view("/position", "position [mm]"),
        _series_view("/tracking_error", "tracking error e = y_m − x [µm]"),
        _series_view("/contour_error", METRIC["contour_error_um"].label),
        _series_view("/current", "current command i_q* [A]"))
    adaptation = [_series_view("/adaptation/s", f"sliding variable s [{layout.s_unit}]")]
    if layout.adaptation:
        adaptation += [_series_view(f"/adaptation/{norm}", THETA_TITLES[norm])
                       for norm in THETA_NORMS]
    root = rrb.Horizontal(xy, signals, rrb.Vertical(*adaptation), column_shares=[4, 4, 3])
    if layout.timing:        # a row of its own below, as wide as the window
        root = rrb.Vertical(root, rrb.Horizontal(
            _series_view("/timing/delay", "command latency, drive round trip [µs] "
                                          "(p50, p99 of the last 1000 ticks)"),
            _series_view("/timing/count", "late / missing commands, deadline misses (count)")),
            row_shares=[3, 1])
    return rrb.Blueprint(
        root, rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed"))


# ------------------------------------------------------------------ collecting messages

class Collector:
    """Raw CDR messages of a run -> ``Rows`` by tick, and timing values of /diagnostics.

    ``sample_time`` [s]: Ts; None infers it from the first two setpoints (stamps differ by
    the tick difference x Ts). ``joint_names``: the x and y joints of the JointState.
    """

    topics = {t.name for t in topics.TOPICS if t.name != topics.CLOCK}

    def __init__(self, sample_time: float | None = None, joint_names=("x", "y")):
        self.store = typestore()
        self.sample_time = sample_time
        self.joint_names = tuple(joint_names)
        self.states: dict[int, tuple[float, float]] = {}       # stamp [ns] -> x, y
        self.setpoints: dict[int, tuple[float, float]] = {}    # tick -> y_m of x, y
        self.setpoint_stamps: list[tuple[int, int]] = []       # (tick, stamp ns), first two
        self.commands = {a: {} for a in topics.AXES}           # tick -> i_q*
        self.internals = {a: {} for a in topics.AXES}          # tick -> s, theta norms
        self.diagnostics: list[tuple[int, dict]] = []          # (stamp ns, {key: value})
        self.held = {a: 0.0 for a in topics.AXES}
        self.first_setpoint: int | None = None
        self.last_row_tick: int | None = None
        self.contour = ""
        self.controller = ""
        self.timing_seen = False
        self._joints = None

    def add(self, topic: str, data: bytes) -> None:
        store = self.store
        if topic == topics.JOINT_STATES:
            msg = store.deserialize_cdr(data, topics.JOINT_STATE_TYPE)
            if self._joints is None:
                try:
                    self._joints = joint_indices(msg, self.joint_names, topic)
                except BagError:          # never fail a run over a picture: the first two
                    self._joints = (0, 1)
            i, j = self._joints
            self.states[topics.stamp_ns(msg.header.stamp)] = (msg.position[i], msg.position[j])
        elif topic == topics.SETPOINT:
            msg = store.deserialize_cdr(data, topics.SETPOINT_TYPE)
            tick = int(msg.tick)
            self.setpoints[tick] = (msg.x, msg.y)
            if self.first_setpoint is None:
                self.first_setpoint = tick
            if not self.contour and msg.contour != APPROACH_CONTOUR:
                self.contour = msg.contour       # the contour's name, not the approach's
            if len(self.setpoint_stamps) < 2 and all(tick != k for k, _ in self.setpoint_stamps):
                self.setpoint_stamps.append((tick, topics.stamp_ns(msg.header.stamp)))
        elif topic == topics.DIAGNOSTICS:
            msg = store.deserialize_cdr(data, topics.DIAGNOSTICS_TYPE)
            values = {}
            for status in msg.status:
                for kv in status.values:
                    if kv.key in TIMING_SERIES:
                        try:
                            values[kv.key] = float(kv.value)
                        except ValueError:
                            pass
            if values:
                self.timing_seen = True
                self.diagnostics.append((topics.stamp_ns(msg.header.stamp), values))
        elif topic.endswith("/command"):
            msg = store.deserialize_cdr(data, topics.COMMAND_TYPE)
            self.commands[topic.split("/")[1]][int(msg.tick)] = msg.current
        else:
            msg = store.deserialize_cdr(data, topics.CONTROLLER_STATE_TYPE)
            self.controller = self.controller or msg.controller
            self.internals[msg.axis][int(msg.tick)] = (msg.s, msg.theta_f_norm,
                                                       msg.theta_g_norm, msg.theta_p_norm)

    def _ts_ns(self) -> int | None:
        if self.sample_time is None and len(self.setpoint_stamps) == 2:
            (k0, s0), (k1, s1) = self.setpoint_stamps
            self.sample_time = round((s1 - s0) / (k1 - k0)) / 1e9
        return None if self.sample_time is None else topics.seconds_to_ns(self.sample_time)

    def take(self, final: bool = False) -> Rows | None:
        """The rows ready to go out (all of them if ``final``), forgotten here after."""
        ts_ns = self._ts_ns()
        if ts_ns is None or self.first_setpoint is None or not self.states:
            return None
        by_tick = {topics.tick_of(stamp, ts_ns): xy for stamp, xy in self.states.items()}
        newest = max(by_tick)
        ticks = sorted(k for k in by_tick if k in self.setpoints
                       and (final or k <= newest - ROW_LAG_TICKS))
        if not ticks:
            return None
        n = len(ticks)
        rows = Rows(tick=np.array(ticks, dtype=np.int64),
                    t=(np.array(ticks) - self.first_setpoint) * self.sample_time,
                    reference=np.array([self.setpoints[k] for k in ticks], dtype=float),
                    position=np.array([by_tick[k] for k in ticks], dtype=float),
                    current=np.zeros((n, 2)), s=np.full((n, 2), np.nan),
                    theta=np.full((n, 2, 3), np.nan))
        for a, axis in enumerate(topics.AXES):
            held = self.held[axis]
            for i, k in enumerate(ticks):
                held = self.commands[axis].get(k, held)
                rows.current[i, a] = held
                internal = self.internals[axis].get(k)
                if internal is not None:
                    rows.s[i, a] = internal[0]
                    rows.theta[i, a] = internal[1:]
            self.held[axis] = held
        last = ticks[-1]
        self.last_row_tick = last
        self.states = {s: xy for s, xy in self.states.items() if topics.tick_of(s, ts_ns) > last}
        self.setpoints = {k: v for k, v in self.setpoints.items() if k > last}
        for axis in topics.AXES:
            self.commands[axis] = {k: v for k, v in self.commands[axis].items() if k > last}
            self.internals[axis] = {k: v for k, v in self.internals[axis].items() if k > last}
        return rows

    def take_diagnostics(self) -> list[tuple[int, float, dict]]:
        """(tick, t, values) of the diagnostics collected so far, forgotten here after."""
        ts_ns = self._ts_ns()
        if ts_ns is None or self.first_setpoint is None:
            return []
        out = []
        for stamp, values in self.diagnostics:
            tick = topics.tick_of(stamp, ts_ns)
            out.append((tick, (tick - self.first_setpoint) * self.sample_time, values))
        self.diagnostics = []
        return out


# ------------------------------------------------------------------ the Rerun stream

class RerunSink:
    """A run's Rerun stream. ``target``: an .rrd path, 'spawn', or the gRPC url of a running
    viewer (rerun+http://HOST:PORT/proxy). ``add`` takes the raw CDR of the topics in
    ``topics``; every ``flush_every`` states the rows collected so far go out.

    ``contour`` (contour_planner Contour): the path, drawn at once and measured against
    (without it: the recorded setpoints are drawn and there is no contour error).
    ``error_scale_um``: the top of the colour scale; ``magnification``: the magnified
    view's factor (default: ``error_magnification`` with ``error_scale_um`` as the worst).
    """

    def __init__(self, target: str, application_id: str = "xy_stage", flush_every: int = 250,
                 recording_name: str | None = None, *, contour=None,
                 layout: Layout | None = None, sample_time: float | None = None,
                 joint_names=("x", "y"), error_scale_um: float = LIVE_ERROR_SCALE_UM,
                 magnification: float | None = None, note: str = ""):
        self.collector = Collector(sample_time, joint_names)
        self.topics = self.collector.topics
        self.contour = contour
        self.path = (reference_path(contour, sample_time or 1e-3) if contour is not None
                     else None)
        if layout is None:
            layout = Layout(box_mm=xy_box(self.path * 1e3) if self.path is not None
                            else None)
        self.layout = layout
        self.error_scale_um = float(error_scale_um)
        if magnification is None:
            size = (float(np.max(np.ptp(self.path, axis=0))) if self.path is not None else 0.0)
            magnification = error_magnification(size, self.error_scale_um * 1e-6)
        self.magnification = float(magnification)
        self.note = note or ("colour: contour error" if contour is not None else "")
        self.stream = rr.RecordingStream(application_id, recording_id=recording_name)
        self.memory = self.file = None
        if target == "spawn":
            self.stream.spawn(default_blueprint=blueprint(layout))
        elif target.startswith("rerun") or target.startswith("http"):
            self.stream.connect_grpc(target, default_blueprint=blueprint(layout))
        else:
            # a file: recorded in memory and written whole at close() (write_bytes_atomic).
            # Rerun's own file sink hangs in close() once the disk is full, and would leave
            # a truncated .rrd behind
            self.memory = self.stream.memory_recording()
            self.stream.send_blueprint(blueprint(layout), make_active=True, make_default=True)
            self.file = Path(target)
        self.flush_every = flush_every
        self.pending = 0
        self.theta0 = {}                      # axis -> the first recorded theta norms
        self.last_point = None                # the previous row's actual and magnified [mm]
        self.drawn_setpoints: list[np.ndarray] = []
        self._log_static()

    @classmethod
    def for_run(cls, opts, recording_name: str | None = None) -> "RerunSink":
        """The live sink of a graph run (``graph.RunOptions``): its contour, Ts, joints,
        controller and mode decide what is drawn."""
        preset = opts.preset
        toolpath = opts.toolpath
        contour = (preset.with_toolpaths(toolpath).contour(toolpath_name(toolpath))
                   if toolpath is not None else preset.contour(opts.contour))
        path = reference_path(contour, preset.sample_time)
        layout = Layout(box_mm=xy_box(path * 1e3), adaptation=opts.controller == "afsmc",
                        timing=opts.mode == "realtime",
                        s_unit=unit_name(preset.controller("x").length_unit) + "/s")
        return cls(opts.rerun, recording_name=recording_name, contour=contour, layout=layout,
                   sample_time=preset.sample_time,
                   joint_names=tuple(preset.nodes["/stage"]["joint_names"]))

    # ---- static content
    def _log(self, entity: str, archetype, static: bool = True) -> None:
        self.stream.log(entity, archetype, static=static)

    def _log_static(self) -> None:
        for axis in topics.AXES:
            # (a time series view draws its entities in the order of their paths: the
            # reference first, its axis on top)
            self._log(f"/position/reference/{axis}",
                      rr.SeriesLines(colors=[REFERENCE_COLOUR[axis]], widths=[4.0],
                                     names=[f"{axis} reference"]))
            self._log(f"/position/{axis}",
                      rr.SeriesLines(colors=[AXIS_COLOUR[axis]], widths=[1.5],
                                     names=[f"{axis} actual"]))
            self._log(f"/tracking_error/{axis}",
                      rr.SeriesLines(colors=[AXIS_COLOUR[axis]], widths=[1.5], names=[f"{axis}"]))
            self._log(f"/current/{axis}",
                      rr.SeriesLines(colors=[AXIS_COLOUR[axis]], widths=[1.0],
                                     names=[f"{axis} i_q*"]))
            self._log(f"/adaptation/s/{axis}",
                      rr.SeriesLines(colors=[AXIS_COLOUR[axis]], widths=[1.5],
                                     names=[f"{axis} s"]))
            for norm in THETA_NORMS:
                self._log(f"/adaptation/{norm}/{axis}",
                          rr.SeriesLines(colors=[AXIS_COLOUR[axis]], widths=[1.5],
                                         names=[f"{axis}"]))
        self._log("/contour_error", rr.SeriesLines(colors=[CONTOUR_ERROR_COLOUR], widths=[1.5],
                                                   names=["contour error"]))
        for entity, name, colour in TIMING_SERIES.values():
            self._log(entity, rr.SeriesLines(colors=[colour], widths=[1.5], names=[name]))
        for view in ("/xy", "/xy_magnified"):
            # Rerun's 2D views draw y down: the stage frame below this transform has y up
            self._log(f"{view}/stage", rr.Transform3D(scale=[1.0, -1.0, 1.0]))
        if self.layout.bounds_mm is not None:
            self._log_frame_decorations()
        if self.path is not None:
            self._log_reference(self.path)

    def _text(self, entity: str, spots, labels) -> None:
        self._log(entity, rr.Points2D(spots, labels=labels, colors=[LABEL_COLOUR], radii=[0.0],
                                      show_labels=True, draw_order=30.0))

    def _log_frame_decorations(self) -> None:
        """Grid, tick labels and axis names (mm) in both XY views; the colour bar of the
        contour error; the note and the magnification in the margins."""
        bx0, bx1, by0, by1 = self.layout.box_mm
        m = self.layout.margin_mm
        step = grid_step(max(bx1 - bx0, by1 - by0))
        xs = np.arange(math.ceil((bx0 - m) / step), math.floor((bx1 + m) / step) + 1) * step
        ys = np.arange(math.ceil((by0 - m) / step), math.floor((by1 + m) / step) + 1) * step
        lines = ([[[x, by0 - m], [x, by1 + m]] for x in xs]
                 + [[[bx0 - m, y], [bx1 + m, y]] for y in ys])
        x_ticks = [x for x in xs if bx0 - 0.2 * m <= x <= bx1 + 0.2 * m]
        y_ticks = [y for y in ys if by0 - 0.2 * m <= y <= by1 + 0.2 * m]
        spots = ([[x, by0 - 1.3 * m] for x in x_ticks] + [[bx0 - 0.55 * m, y] for y in y_ticks]
                 + [[bx0 - 1.1 * m, by0 - 1.3 * m], [bx0 - 0.55 * m, by1 + 0.6 * m]])
        labels = [f"{x:g}" for x in x_ticks] + [f"{y:g}" for y in y_ticks] + ["x [mm]", "y [mm]"]
        for view in ("/xy", "/xy_magnified"):
            self._log(f"{view}/stage/grid", rr.LineStrips2D(
                lines, colors=[GRID_COLOUR], radii=[rr.Radius.ui_points(0.35)], draw_order=1.0))
            self._text(f"{view}/stage/grid_labels", spots, labels)
        # the colour bar of the actual path, in the margin below the tick labels
        bar_y = by0 - 2.2 * m
        width = bx1 - bx0
        bar = np.linspace(bx0 + 0.15 * width, bx1 - 0.15 * width, 26)
        segments = [[[bar[i], bar_y], [bar[i + 1], bar_y]] for i in range(len(bar) - 1)]
        values = (np.arange(len(segments)) + 0.5) / len(segments) * self.error_scale_um
        self._log("/xy/stage/colour_bar", rr.LineStrips2D(
            segments, colors=error_colours(values, self.error_scale_um),
            radii=[rr.Radius.ui_points(5.0)], draw_order=20.0))
        self._text("/xy/stage/colour_bar_labels", [[bar[0], bar_y], [bar[-1], bar_y]],
                   ["0", f"{self.error_scale_um:g} µm"])
        self._text("/xy_magnified/stage/legend", [[bx0 + 0.5 * width, bar_y]],
                   [f"grey: reference; red: actual, contour error ×{self.magnification:g}"])
        if self.note:
            self._text("/xy/stage/note", [[bx0 + 0.5 * width, by0 - 3.0 * m]], [self.note])

    def _log_reference(self, path_m: np.ndarray) -> None:
        strip = rr.LineStrips2D([path_m * 1e3], colors=[PATH_REFERENCE_COLOUR],
                                radii=[REFERENCE_RADIUS], draw_order=5.0)
        self._log("/xy/stage/reference", strip)
        self._log("/xy_magnified/stage/reference", strip)

    # ---- streamed content
    def add(self, topic: str, data: bytes) -> None:
        self.collector.add(topic, data)
        if topic == topics.JOINT_STATES:
            self.pending += 1
            if self.pending >= self.flush_every:
                self.flush()

    def flush(self, final: bool = False) -> None:
        rows = self.collector.take(final)
        if rows is not None:
            self.write(rows)
        diagnostics = self.collector.take_diagnostics()
        if diagnostics:
            if not self.layout.timing:      # a real-time run the sink was not told about
                self.layout = dataclasses.replace(self.layout, timing=True)
                self.stream.send_blueprint(blueprint(self.layout))
            self.write_diagnostics(diagnostics)
        self.pending = 0

    def _send(self, entity: str, rows_index, columns) -> None:
        rr.send_columns(entity, indexes=rows_index, columns=columns, recording=self.stream)

    def write(self, rows: Rows) -> None:
        """Send one block of rows."""
        n = len(rows)
        index = [rr.TimeColumn(TIMELINE, duration=rows.t),
                 rr.TimeColumn(TICK_TIMELINE, sequence=rows.tick)]

        def scalars(entity, values):
            self._send(entity, index, rr.Scalars.columns(scalars=np.asarray(values, dtype=float)))

        for a, axis in enumerate(topics.AXES):
            scalars(f"/position/reference/{axis}", rows.reference[:, a] * 1e3)
            scalars(f"/position/{axis}", rows.position[:, a] * 1e3)
            scalars(f"/tracking_error/{axis}", (rows.reference[:, a] - rows.position[:, a]) * 1e6)
            scalars(f"/current/{axis}", rows.current[:, a])
            scalars(f"/adaptation/s/{axis}", rows.s[:, a])
            if self.layout.adaptation:
                theta0 = self.theta0.setdefault(axis, np.full(3, np.nan))
                for i, norm in enumerate(THETA_NORMS):
                    values = rows.theta[:, a, i]
                    if np.isnan(theta0[i]) and np.isfinite(values).any():
                        # theta(0): the first recorded norm (a real-time run may miss a
                        # controller state or two at the start)
                        theta0[i] = values[np.isfinite(values)][0]
                    scalars(f"/adaptation/{norm}/{axis}", values - theta0[i])
        actual_mm = rows.position * 1e3
        if self.path is None:            # no contour: draw what the setpoints followed
            self.drawn_setpoints.append(rows.reference)
            self._log_reference(np.concatenate(self.drawn_setpoints))
            colours = np.tile(np.array(AXIS_COLOUR["x"], dtype=np.uint8), (n, 1))
            magnified_mm = None
        else:
            error = self.contour.distance(rows.position)
            scalars("/contour_error", error * 1e6)
            colours = error_colours(error * 1e6, self.error_scale_um)
            nearest = closest_points(self.contour, rows.position, rows.reference)
            magnified_mm = (nearest + self.magnification * (rows.position - nearest)) * 1e3
        previous = self.last_point
        starts = np.vstack([actual_mm[:1] if previous is None else previous[0][None],
                            actual_mm[:-1]])
        self._send("/xy/stage/actual", index, rr.LineStrips2D.columns(
            strips=np.stack([starts, actual_mm], axis=1), colors=colours,
            radii=np.full(n, ACTUAL_RADIUS, np.float32), draw_order=np.full(n, 10.0, np.float32)))
        if magnified_mm is not None:
            starts = np.vstack([magnified_mm[:1] if previous is None else previous[1][None],
                                magnified_mm[:-1]])
            self._send("/xy_magnified/stage/actual", index, rr.LineStrips2D.columns(
                strips=np.stack([starts, magnified_mm], axis=1),
                colors=np.tile(np.array(CONTOUR_ERROR_COLOUR, np.uint8), (n, 1)),
                radii=np.full(n, ACTUAL_RADIUS, np.float32),
                draw_order=np.full(n, 10.0, np.float32)))
        self.last_point = (actual_mm[-1], None if magnified_mm is None else magnified_mm[-1])

    def write_diagnostics(self, diagnostics: list[tuple[int, float, dict]]) -> None:
        for key, (entity, _, _) in TIMING_SERIES.items():
            samples = [(tick, t, values[key]) for tick, t, values in diagnostics if key in values]
            if not samples:
                continue
            ticks, ts, values = (np.array(c) for c in zip(*samples))
            self._send(entity, [rr.TimeColumn(TIMELINE, duration=ts),
                                rr.TimeColumn(TICK_TIMELINE, sequence=ticks.astype(np.int64))],
                       rr.Scalars.columns(scalars=values.astype(float)))

    def close(self) -> None:
        self.flush(final=True)
        self.stream.flush()
        try:
            self.write_file()
        finally:
            self.stream.disconnect()

    def write_file(self) -> None:
        """For a file target: the recording so far, written whole (temporary name, then
        rename); an OSError such as a full disk leaves no file."""
        if self.memory is not None:
            write_bytes_atomic(self.file, self.memory.drain_as_bytes())


# ------------------------------------------------------------------ from a bag

@dataclass(frozen=True)
class RunParameters:
    """What the params.yaml of a run folder says about drawing its bag."""

    sample_time: float | None = None
    joint_names: tuple[str, str] = topics.DEFAULT_JOINT_NAMES
    planner: dict | None = None          # the /planner values (defaults filled in)
    length_unit: float | None = None     # of the x controller [m]


def run_parameters(bag_path: Path) -> RunParameters:
    """The parameters in the params.yaml beside ``bag_path`` (any run folder: a simulated
    stage's or a drive bridge's); the defaults without one, or if it cannot be read."""
    params = Path(bag_path).parent / "params.yaml"
    try:
        nodes = yaml.safe_load(params.read_text())
        node = {name: (values or {}).get("ros__parameters", {}) for name, values in nodes.items()}
    except (OSError, yaml.YAMLError, AttributeError):
        return RunParameters()
    planner = {k: v["default"] for k, v in PLANNER_PARAMETERS.items()}
    planner.update(node.get("/planner", {}))
    # a toolpath run: the run folder's own copy of its file, wherever the folder is now
    planner["toolpath"] = run_folder_toolpath(Path(bag_path).parent, planner["toolpath"])
    stage = node.get("/stage", {})
    unit = node.get("/x/controller", {}).get("length_unit",
                                             CONTROLLER_PARAMETERS["length_unit"]["default"])
    joints = tuple(stage.get("joint_names", topics.DEFAULT_JOINT_NAMES))
    return RunParameters(sample_time=stage.get("sample_time", planner["sample_time"]),
                         joint_names=joints if len(joints) == 2 else topics.DEFAULT_JOINT_NAMES,
                         planner=planner, length_unit=unit)


def recorded_contour(params: RunParameters, name: str, rows: Rows):
    """The planner's contour ``name`` (from the run's parameters), or its toolpath if
    ``name`` is the toolpath's, if it is the path the setpoints followed (as
    ``runs.recorded_contour_matches`` checks a preset's), else None."""
    if params.planner is None or not name:
        return None
    try:
        toolpath = params.planner.get("toolpath", "")
        if toolpath and name == toolpath_name(toolpath):
            contour = planner_toolpath(params.planner)
        else:
            contour = planner_contour(params.planner, name)
    except Exception:
        return None
    expected = contour.sample(rows.t)[:, :2]
    finite = np.all(np.isfinite(rows.reference), axis=1)
    if np.max(np.abs(expected[finite] - rows.reference[finite])) > CONTOUR_MATCH_TOLERANCE:
        return None
    return contour


def rrd_from_bag(bag_path, rrd_path, recording_name: str | None = None,
                 stop=lambda: False) -> int | None:
    """Write the Rerun recording of a bag (all its ticks in a few ``send_columns`` calls);
    returns the number of messages converted, or None when ``stop()`` (polled every 1000
    messages) said to give up. Ts, the joints and the contour come from the params.yaml
    beside the bag if there is one (else Ts from the setpoints, no contour).

    The file is written under a temporary name beside ``rrd_path`` and renamed when
    complete, so a stopped or failed conversion leaves no ``.rrd`` (Rerun reports a failed
    write, e.g. a full disk, as a RuntimeError on close)."""
    rrd_path = Path(rrd_path)
    temporary = rrd_path.with_name(f".{rrd_path.name}.part")
    try:
        count = _write_rrd(bag_path, temporary, recording_name, stop)
        if count is None or stop():
            return None
        os.replace(temporary, rrd_path)
        temporary = None
        return count
    finally:
        if temporary is not None:
            temporary.unlink(missing_ok=True)


def _write_rrd(bag_path, rrd_path: Path, recording_name, stop) -> int | None:
    params = run_parameters(Path(bag_path))
    collector = Collector(params.sample_time, params.joint_names)
    count = 0
    with Reader(bag_path) as reader:
        connections = [c for c in reader.connections if c.topic in collector.topics]
        for connection, _, data in reader.messages(connections=connections):
            collector.add(connection.topic, bytes(data))
            count += 1
            if count % 1000 == 0 and stop():
                return None
    rows = collector.take(final=True)
    diagnostics = collector.take_diagnostics()
    contour = recorded_contour(params, collector.contour, rows) if rows is not None else None
    s_unit = (unit_name(params.length_unit) + "/s" if params.length_unit is not None
              else "controller units")
    scale, magnification = LIVE_ERROR_SCALE_UM, 1.0
    if rows is None:
        layout = Layout(timing=bool(diagnostics), s_unit=s_unit)
        note = "no tick with both a state and a setpoint"
    else:
        path = reference_path(contour, collector.sample_time) if contour is not None else None
        drawn = np.vstack([rows.reference, rows.position] + ([path] if path is not None else []))
        theta = rows.theta.reshape(len(rows), -1)
        law = LAW.get(collector.controller)
        adaptation = law is not None and law.adaptive_switch and bool(np.isfinite(theta).any())
        layout = Layout(box_mm=xy_box(drawn * 1e3), adaptation=adaptation,
                        timing=bool(diagnostics), s_unit=s_unit)
        if contour is not None:
            error = contour.distance(rows.position)
            worst = float(np.nanmax(error)) if error.size else 0.0
            scale = nice_ceiling(worst * 1e6) if worst > 0 else 1.0
            magnification = error_magnification(float(np.max(np.ptp(path, axis=0))), worst)
            samples = error[1:] if error.size > 1 else error     # k = 1..n, as the metrics
            note = (f"colour: contour error (mean {samples.mean() * 1e6:.1f} µm, "
                    f"max {samples.max() * 1e6:.1f} µm)")
        else:
            note = "no contour error: the run's contour is not known (no params.yaml?)"
    sink = RerunSink(str(rrd_path), flush_every=10**9, recording_name=recording_name,
                     contour=contour, layout=layout, sample_time=collector.sample_time,
                     joint_names=params.joint_names, error_scale_um=scale,
                     magnification=magnification, note=note)
    try:
        if rows is not None:
            sink.write(rows)
        if diagnostics:
            sink.write_diagnostics(diagnostics)
        sink.stream.flush()
        sink.write_file()
    finally:
        sink.stream.disconnect()
    return count
