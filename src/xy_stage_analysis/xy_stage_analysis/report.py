"""``xystage report``: runs turned into the paper's comparison, as Markdown with PNG figures.

    xystage report RUN_OR_BAG... [--out DIR] [--preset NAME]      recorded runs
    xystage report --batch PRESET [--contours ...] [--controllers ...] [--out DIR]

Writes into DIR (default ``reports/<time>``):

    report.md        the conditions, the Table-2-style table (ATE and TESD per contour x
                     controller, plus contour error, TV and HF of the current command),
                     notes, and the figures
    table.json       every number of the table, per run
    <contour>.png    Fig. 4-11 style: X and Y response, the XY path with the error
                     magnified (``error_magnification``: the largest error drawn at 4-10 %
                     of the path's size), the tracking error, and the current command in
                     full and zoomed in on 100 ms where the chattering shows
    <toolpath>_path.png   a toolpath's runs (``plot_path``): the programmed path with the
                     measured one (its contour error magnified), the feed along it (path
                     speed of the reference and of the stage, with the programmed feed of
                     each move) and the contour error, the distance to the programmed path

Every number comes from ``batch.trace_metrics`` on the run's trace (``runs``), the same
function the batch engine uses, so a report of a lockstep run equals the batch table.
"""
from __future__ import annotations

import datetime
import itertools
import json
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

from afsmc_controller.controller import CONTROLLER_NAMES, LAW, LAWS
from contour_planner.contours import CONTOUR_NAMES, Contour
from contour_planner.paths import programmed_path
from xy_stage_analysis.bag import BagError
from xy_stage_analysis.batch import run_batch
from xy_stage_analysis.files import write_text_atomic
from xy_stage_analysis.metrics import METRIC, REPORT_METRICS
from xy_stage_analysis.outputs import (REPORTS_FOLDER, check_new_folder, dated_folder, staged_folder,
                                       writing)
from xy_stage_analysis.presets import NODE_SCHEMAS, load_preset, toolpath_name
from xy_stage_analysis.runs import Run, load_run, run_of_case
from xy_stage_sim.plant import AxisPlant

COLOURS = {law.name: law.colour for law in LAWS}
SPARE_COLOURS = ("tab:purple", "tab:brown", "tab:pink", "tab:cyan", "tab:gray")
ERROR_SHARE = 0.1          # the XY figure magnifies the largest error to at most 10 % of the
                           # path's size (a round factor: it shows at 4-10 %)
ZOOM_WINDOW = 0.1          # [s] of the current command shown in the zoomed panel
BREAKAWAY_DISPLACEMENT = 1e-6   # [m]: a stage that moved less never broke away


def column_key(run: Run, runs: list[Run]) -> str:
    """The table column of a run: its controller, qualified only where runs differ."""
    kinds = {r.kind for r in runs}
    presets = {r.preset.name for r in runs}
    key = run.controller
    extra = ([run.kind] if len(kinds) > 1 else []) + ([run.preset.name] if len(presets) > 1 else [])
    return f"{key} ({', '.join(extra)})" if extra else key


def column_keys(runs: list[Run]) -> list[str]:
    """``column_key`` of every run; where two runs of one contour would share a column,
    their source folders tell them apart."""
    keys = [column_key(r, runs) for r in runs]
    cells = [(k, r.contour) for k, r in zip(keys, runs)]
    return [f"{k} [{Path(r.source).name}]" if cells.count((k, r.contour)) > 1 else k
            for k, r in zip(keys, runs)]


def table_of(runs: list[Run]) -> dict:
    """{column: {contour: metrics}} plus the column and contour order."""
    keys = column_keys(runs)
    columns = list(dict.fromkeys(keys))
    contours = list(dict.fromkeys(r.contour for r in runs))
    cells: dict = {c: {} for c in columns}
    for key, run in zip(keys, runs):
        if run.contour in cells[key]:
            raise ValueError(f"two runs for {run.contour} / {key}: {cells[key][run.contour]['source']}"
                             f" and {run.source}; report them separately")
        cells[key][run.contour] = {"source": run.source, **run.metrics}
    return {"columns": columns, "contours": contours, "cells": cells}


def markdown_table(table: dict) -> str:
    columns, contours, cells = table["columns"], table["contours"], table["cells"]
    lines = ["| | " + " | ".join(columns) + " |", "|---|" + "---:|" * len(columns)]
    for key in REPORT_METRICS:
        lines.append(f"| **{METRIC[key].label}** |" + " |" * len(columns))
        for contour in contours:
            values = [cells[c].get(contour, {}).get(key) for c in columns]
            lines.append(f"| {contour} | " + " | ".join(
                "–" if v is None else f"{v:.3f}" for v in values) + " |")
        if len(contours) > 1:
            means = []
            for c in columns:
                values = [cells[c].get(k, {}).get(key) for k in contours]
                means.append(None if any(v is None for v in values) else float(np.mean(values)))
            lines.append("| *mean* | " + " | ".join(
                "–" if v is None else f"*{v:.3f}*" for v in means) + " |")
    return "\n".join(lines)


# Readable labels of the per-axis /stage parameters; a parameter without one is shown with
# its schema description, so a new parameter still appears.
PARAMETER_LABELS = {
    "mass": "mass M [kg]", "viscous": "viscous B [N s/m]",
    "load_force": "load F_L [N], opposing +axis", "coulomb_friction": "Coulomb F_C [N]",
    "static_friction": "static F_S [N]", "stribeck_velocity": "Stribeck v_S [m/s]",
    "friction_viscous": "friction viscous K_v of Eq. 2 [N s/m]",
    "force_constant": "force constant Kt [N/A]", "current_limit": "current limit [A]",
    "mass_uncertainty": "ΔM [kg]", "viscous_uncertainty": "ΔB [N s/m]",
    "disturbance_force": "constant disturbance F_d [N], along +axis",
    "disturbance_amplitude": "sinusoidal load amplitude [N]",
    "disturbance_frequency": "sinusoidal load frequency [Hz]",
    "cross_coupling": "cross-coupling [fraction of the other Kt·i_q*]",
    "encoder_resolution": "encoder step [m]", "position_noise": "position noise RMS [m]",
    "measurement_delay": "measurement delay [samples]", "current_loop": "current loop (Eq. 3-6)",
    "resistance": "resistance R [Ω]", "inductance": "inductance L_q [H]",
    "back_emf": "back-emf K_e [V s/m]", "current_bandwidth": "current-loop bandwidth [Hz]",
    "voltage_limit": "voltage limit ±V_q [V]", "initial_position": "initial position [m]",
    "travel_min": "travel min [m]", "travel_max": "travel max [m]",
    "following_error_limit": "following-error limit [m]",
}


def axis_parameter_names() -> list[str]:
    """The per-axis parameters of the stage node, in the order of its schema
    (``presets.NODE_SCHEMAS["/stage"]``, the ``x.`` entries without their prefix)."""
    return [name[2:] for name in NODE_SCHEMAS["/stage"] if name.startswith("x.")]


def plant_rows(stage: dict) -> list[str]:
    """Markdown tables of every per-axis /stage parameter, x and y: first the plant
    (the fields of ``AxisPlant``, Eq. 1-6), then the drive's limits and start."""
    schema = NODE_SCHEMAS["/stage"]
    names = axis_parameter_names()
    lines = []
    for title, group in (("plant (Eq. 1-6)", [n for n in names if n in AxisPlant._fields]),
                         ("drive limits and start", [n for n in names
                                                     if n not in AxisPlant._fields])):
        if not group:
            continue
        lines += [f"| {title} | parameter | x | y |", "|---|---|---:|---:|"]
        for name in group:
            label = PARAMETER_LABELS.get(name, schema[f"x.{name}"]["description"])
            lines.append(f"| {label} | `{name}` | {parameter_text(stage[f'x.{name}'])} | "
                         f"{parameter_text(stage[f'y.{name}'])} |")
        lines.append("")
    return lines


def parameter_text(value) -> str:
    """A parameter value as the table shows it: on/off for a switch, else as written."""
    if isinstance(value, bool):
        return "on" if value else "off"
    return str(value)


def conditions(runs: list[Run]) -> str:
    """The stage, feed, sampling and controller constants the numbers were measured under."""
    out = []
    for (name, path), preset in {(r.preset.name, r.preset.path): r.preset for r in runs}.items():
        mine = [r for r in runs if (r.preset.name, r.preset.path) == (name, path)]
        stage = preset.nodes["/stage"]
        out += [f"### Preset `{name}` ({path})", "",
                f"- Sampling: Ts = {preset.sample_time * 1e3:g} ms (zero-order hold), plant "
                f"RK4 with {preset.substeps} sub-steps per sample; position noise seed "
                f"`noise_seed` = {stage['noise_seed']}.",
                ""]
        out += plant_rows(stage)
        contour_rows = []
        for run in mine:
            t = run.column("t")
            ref = np.column_stack([run.column("ref_x"), run.column("ref_y")])
            speed = np.linalg.norm(np.diff(ref, axis=0), axis=1) / np.diff(t)   # gaps too
            contour_rows.append((run.contour, t[-1], float(speed.mean()), float(speed.max())))
        out += ["| feed | duration [s] | mean speed [mm/s] | peak speed [mm/s] |",
                "|---|---:|---:|---:|"]
        for contour, duration, mean, peak in dict.fromkeys(contour_rows):
            out.append(f"| {contour} | {duration:g} | {mean * 1e3:.2f} | {peak * 1e3:.2f} |")
        out += ["", "| controller (x axis, controller units) | k1 | η | D | Δ | r1 | r2 | r3 "
                "| M_f, M_g, M_p | ψ slope, breakpoint, ZO width | universe x, x' |",
                "|---|" + "---:|" * 10]
        for law, run in {r.controller: r for r in mine}.items():
            try:
                p = run.preset.controller("x", law)
            except Exception:      # a run of an unknown law (a bag from another tool)
                continue
            out.append(f"| {law} | {p.k1:g} | {p.eta:g} | {p.disturbance_bound:g} | "
                       f"{p.boundary_layer:g} | {p.r1:g} | {p.r2:g} | {p.r3:g} | "
                       f"{p.bound_f:g}, {p.bound_g:g}, {p.bound_p:g} | "
                       f"{p.psi_slope:.4g}, {p.psi_breakpoint:g}, {p.psi_zero_width:.4g} | "
                       f"{p.position_universe:.3g}, {p.velocity_universe:.3g} |")
        units = {preset.controller("x", r.controller).length_unit for r in mine
                 if r.controller in CONTROLLER_NAMES}
        if units:
            out.append(f"\nController units: length in {' / '.join(f'{u:g}' for u in sorted(units))}"
                       " m (k1 in 1/s, η and D per s², Δ and the ψ breakpoint per s).")
        for law, run in {r.controller: r for r in mine}.items():
            try:
                p = run.preset.controller("x", law)
            except Exception:
                continue
            own = law_constants(p, law)
            estimator = ("observer" if p.estimator else "difference (the drive's reading)")
            if p.estimator:
                estimator += (f", ω_o = {p.observer_bandwidth:g} rad/s, Kt/M = {p.model_gain:.4g}, "
                              f"B/M = {p.model_damping:.4g} 1/s, delay {p.observer_delay}")
            out.append(f"\n- {law} (x axis): estimator {estimator}"
                       + (f"; {own}" if own else "") + ".")
        out.append("")
    return "\n".join(out)


def law_constants(p, law: str) -> str:
    """The constants of a law's own (``Law.constants``) as the conditions list them, e.g.
    ``ω_p, ω_v, ω_i = 100, 400, 100 rad/s``; '' for a law without any."""
    entry = LAW.get(law)
    if entry is None or not entry.constants:
        return ""
    symbols = ", ".join(symbol for symbol, _, _ in entry.constants)
    values = ", ".join(format(getattr(p, field), spec) for _, field, spec in entry.constants)
    return f"{symbols} = {values}" + (f" {entry.constants_unit}" if entry.constants_unit else "")


def breakaway_forces(plant: AxisPlant) -> tuple[float, float]:
    """The drive force Kt·i_q [N] at which an axis at rest breaks away: (forward, backward).

    The plant (``xy_stage_sim.plant.stick_slip_substep`` with ``drive_force``) keeps a
    stuck axis at rest while |Kt i_q − F_L + F_ext| ≤ F_S (Eq. 1 at v = 0, F_S of Eq. 2).
    With F_ext the constant ``disturbance_force`` F_d it breaks away

        forward  (+) when  Kt i_q >  F_S + F_L − F_d,
        backward (−) when  Kt i_q < −(F_S − F_L + F_d).

    The load opposes +axis, so it adds to the friction forward and helps the command
    backward. A value ≤ 0 means the loads alone move the axis. The sinusoidal load and
    the cross-coupling vary with time and are not in these numbers (``explain_failures``
    adds their largest size as a margin).
    """
    forward = plant.static_friction + plant.load_force - plant.disturbance_force
    backward = plant.static_friction - plant.load_force + plant.disturbance_force
    return forward, backward


def commanded_forces(run: Run, axis: str) -> np.ndarray:
    """Kt·i_q* [N] of one axis per sample, clipped to the current limit as the plant clips it
    (``plant_step``); with the current loop on, the measured Kt·i_q samples as well."""
    plant = run.preset.plant(axis)
    current = np.clip(run.column(f"u_{axis}"), -plant.current_limit, plant.current_limit)
    if plant.current_loop:
        current = np.concatenate([current, run.column(f"iq_{axis}")])
    current = current[np.isfinite(current)]
    return plant.force_constant * (current if current.size else np.zeros(1))


def signed(value: float) -> str:
    """A force with its sign, 3 significant digits: +0.34, −0.14 (also −0 for a zero pull)."""
    return f"{value:+.3g}".replace("-", "−")


def explain_failures(runs: list[Run]) -> list[str]:
    """Plain-language reasons for runs that did not track (e.g. the paper preset).

    For a run that never moved, the commanded force of each axis is compared, per
    direction, with the force at which the plant breaks away (``breakaway_forces``); the
    run is said to have stayed stuck under friction only when the command (plus the largest
    sinusoidal load and cross-coupling force) stayed within both thresholds on both axes.
    """
    notes = []
    for run in runs:
        moved = max(np.ptp(run.column("x")), np.ptp(run.column("y")))
        if moved >= BREAKAWAY_DISPLACEMENT:
            continue
        thresholds, commanded, held = [], [], True
        for axis, other in (("x", "y"), ("y", "x")):
            plant = run.preset.plant(axis)
            forward, backward = breakaway_forces(plant)
            force = commanded_forces(run, axis)
            push, pull = max(0.0, float(force.max())), max(0.0, float(-force.min()))   # never -0
            margin = abs(plant.disturbance_amplitude) + abs(plant.cross_coupling) * float(
                np.max(np.abs(commanded_forces(run, other))))
            held = held and push + margin <= forward and pull + margin <= backward
            thresholds.append(f"{axis} {signed(forward)} N / {signed(-backward)} N")
            commanded.append(f"{axis} {signed(push)} N / {signed(-pull)} N"
                             + (f" (plus up to {margin:.3g} N of sinusoidal load and "
                                "cross-coupling)" if margin > 0.0 else ""))
        condition = ("The plant keeps an axis at rest while |Kt·i_q − F_L + F_ext| ≤ F_S; "
                     "with the constant disturbance F_d as F_ext it breaks away forward at "
                     "Kt·i_q > F_S + F_L − F_d and backward at "
                     f"Kt·i_q < −(F_S − F_L + F_d): {', '.join(thresholds)}. The commanded "
                     f"force Kt·i_q* reached {', '.join(commanded)}")
        if not held:
            notes.append(f"**{run.label}** moved only {moved * 1e6:.3f} µm in all. "
                         f"{condition}, beyond a breakaway force: friction alone does not "
                         "explain why it did not track.")
            continue
        try:
            p = run.preset.controller("x", run.controller)
            unit = {1.0: "m", 1e-3: "mm", 1e-6: "µm"}.get(p.length_unit, f"{p.length_unit:g} m")
            mass = run.preset.plant("x").mass
            gain = (f" Its switching gain η_D = D + η = {p.disturbance_bound + p.eta:g} "
                    f"{unit}/s² gives only M·η_D = "
                    f"{mass * (p.disturbance_bound + p.eta) * p.length_unit:.3g} N.")
        except Exception:
            gain = ""
        notes.append(f"**{run.label}** never broke away: the stage moved {moved * 1e6:.3f} µm "
                     f"in all. {condition}, below the breakaway force in both directions on "
                     f"both axes, so the axes stay stuck and the error is the whole "
                     f"contour.{gain}")
    return notes


def error_magnification(runs: list[Run]) -> float:
    """The factor by which the XY figure magnifies the error: the largest round factor
    (1, 2 or 5 x 10^k, at least 1) that draws the largest error of ``runs`` at no more than
    ``ERROR_SHARE`` (10 %) of the path's size (the larger side of its bounding box).

    Round factors are at most 2.5x apart, so the largest error shows at 4-10 % of the
    path's size; only an error already larger than 10 % of it (factor 1) shows larger.
    """
    ref = np.column_stack([runs[0].column("ref_x"), runs[0].column("ref_y")])
    size = float(np.max(np.ptp(ref, axis=0)))
    worst = max(float(np.nanmax(np.hypot(r.column("ref_x") - r.column("x"),
                                         r.column("ref_y") - r.column("y")))) for r in runs)
    return magnification_of(size, worst)


def line_colours(runs: list[Run]) -> list[str]:
    """A colour per run: the controller's own colour for its first run, a spare colour for
    every further run (two AFSMC columns must not look alike)."""
    colours, used = [], set()
    spare = itertools.cycle(SPARE_COLOURS)
    for run in runs:
        colour = COLOURS.get(run.controller)
        if colour is None or colour in used:
            colour = next(spare)
        used.add(colour)
        colours.append(colour)
    return colours


def plot_contour(runs: list[Run], labels: list[str], path: Path) -> None:
    """One figure per contour in the style of the paper's Fig. 4-11 (``labels``: the table
    column of each run)."""
    # matplotlib takes ~0.6 s to import (pyplot): kept off the start of every xystage command
    import matplotlib
    matplotlib.use("Agg")          # no display: before pyplot is imported
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(15, 8.5), constrained_layout=True)
    (ax_x, ax_y, ax_xy), (ax_err, ax_u, ax_zoom) = axes
    first = runs[0]
    t0 = first.column("t")
    ax_x.plot(t0, first.column("ref_x") * 1e3, "k--", lw=1, label="reference")
    ax_y.plot(t0, first.column("ref_y") * 1e3, "k--", lw=1, label="reference")
    ax_xy.plot(first.column("ref_x") * 1e3, first.column("ref_y") * 1e3, "k--", lw=1,
               label="reference")
    zoom_end = t0[-1] / 2 + ZOOM_WINDOW / 2
    magnify = error_magnification(runs)
    # In the current panels the most chattering line goes at the bottom, so smooth ones stay visible.
    variation = [np.nansum(np.abs(np.diff(run.column("u_x")))) for run in runs]
    layer = {i: rank for rank, i in enumerate(np.argsort(variation)[::-1])}
    for i, (run, label, colour) in enumerate(zip(runs, labels, line_colours(runs))):
        t = run.column("t")
        x, y = run.column("x"), run.column("y")
        rx, ry = run.column("ref_x"), run.column("ref_y")
        ax_x.plot(t, x * 1e3, color=colour, lw=1, label=label)
        ax_y.plot(t, y * 1e3, color=colour, lw=1, label=label)
        ax_xy.plot((rx + magnify * (x - rx)) * 1e3, (ry + magnify * (y - ry)) * 1e3,
                   color=colour, lw=1, label=label)
        ax_err.plot(t, np.hypot(rx - x, ry - y) * 1e6, color=colour, lw=0.8, label=label)
        ax_u.plot(t, run.column("u_x"), color=colour, lw=0.5, label=label, zorder=2 + layer[i])
        window = (t >= zoom_end - ZOOM_WINDOW) & (t <= zoom_end)
        ax_zoom.step(t[window], run.column("u_x")[window], where="post", color=colour, lw=0.8,
                     label=label, zorder=2 + layer[i])
    ax_x.set(title="X response", xlabel="t [s]", ylabel="x [mm]")
    ax_y.set(title="Y response", xlabel="t [s]", ylabel="y [mm]")
    ax_xy.set(title=f"XY path, error magnified ×{magnify:g}", xlabel="x [mm]", ylabel="y [mm]")
    ax_xy.set_aspect("equal", adjustable="datalim")
    ax_err.set(title="tracking error |y_m − x|", xlabel="t [s]", ylabel="[µm]")
    ax_u.set(title="current command i_q* (x axis)", xlabel="t [s]", ylabel="[A]")
    ax_zoom.set(title=f"i_q* (x axis), {ZOOM_WINDOW * 1e3:g} ms around t = {zoom_end - ZOOM_WINDOW / 2:g} s",
                xlabel="t [s]", ylabel="[A]")
    for ax in axes.flat:
        ax.grid(True, alpha=0.3)
    ax_x.legend(fontsize=8)
    fig.suptitle(f"{first.contour}: {', '.join(labels)}")
    fig.savefig(path, dpi=90)
    plt.close(fig)


def programmed_feed(path, reference: np.ndarray) -> np.ndarray:
    """The programmed feed [m/s] at each reference point (rows of x, y): that of the move
    the reference is on, found by its arc length along the reference against the moves'
    lengths (the feed planner rounds corners inside ``corner_tolerance``, so the two agree
    to within it). NaN on a rapid (it runs at the axis limits, not at a feed).

    ``path`` is a contour or a toolpath (``paths.programmed_path``)."""
    programmed = programmed_path(path)
    moves = programmed.moves
    ends = np.cumsum([m.primitive.length for m in moves])
    steps = np.linalg.norm(np.diff(reference, axis=0), axis=1)
    travelled = np.concatenate(([0.0], np.cumsum(np.nan_to_num(steps))))
    index = np.minimum(np.searchsorted(ends, travelled, side="right"), len(moves) - 1)
    feeds = np.array([np.nan if m.rapid else m.feed for m in moves])
    return feeds[index]


def path_speed(t: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """|(x, y)'| [m/s] by the backward difference of the samples (the first: 0)."""
    speed = np.hypot(np.diff(x), np.diff(y)) / np.diff(t)
    return np.concatenate(([0.0], speed))


def drawn_path(path, points_per_metre: float = 2e5) -> list[tuple[np.ndarray, bool]]:
    """The programmed path as polylines [m] to draw, one per move: (points (n, 2), rapid)."""
    lines = []
    for move in programmed_path(path).moves:
        primitive = move.primitive
        count = max(2, int(primitive.length * points_per_metre) + 1) \
            if hasattr(primitive, "radius") else 2
        lines.append((primitive.point(np.linspace(0.0, primitive.length, count)), move.rapid))
    return lines


def plot_path(runs: list[Run], labels: list[str], path: Path) -> None:
    """The figure of a toolpath's runs: the programmed path and the measured one, the feed
    along it and the contour error (the distance to the programmed path, as the metrics
    measure it)."""
    # matplotlib (~0.6 s) and rerun_sink (rerun, ~0.5 s): only where a figure is drawn
    import matplotlib
    matplotlib.use("Agg")          # no display: before pyplot is imported
    import matplotlib.pyplot as plt
    from xy_stage_analysis.rerun_sink import closest_points

    programmed = runs[0].path
    moves = programmed_path(programmed)
    fig, (ax_xy, ax_feed, ax_err) = plt.subplots(1, 3, figsize=(16, 5.2),
                                                 constrained_layout=True)
    for points, rapid in drawn_path(programmed):
        ax_xy.plot(points[:, 0] * 1e3, points[:, 1] * 1e3, color="0.6" if rapid else "k",
                   ls=":" if rapid else "-", lw=1)
    ax_xy.plot([], [], "k-", lw=1, label="programmed path")
    if any(m.rapid for m in moves.moves):
        ax_xy.plot([], [], color="0.6", ls=":", lw=1, label="rapid")
    errors = []
    for run in runs:
        actual = np.column_stack([run.column("x"), run.column("y")])
        errors.append(programmed.distance(actual))
    xmin, ymin, xmax, ymax = moves.bounds()
    size, worst = max(xmax - xmin, ymax - ymin), max(float(np.nanmax(e)) for e in errors)
    magnify = magnification_of(size, worst)
    first = runs[0]
    t0 = first.column("t")
    reference = np.column_stack([first.column("ref_x"), first.column("ref_y")])
    ax_feed.step(t0, programmed_feed(programmed, reference) * 1e3, where="post", color="k",
                 ls="--", lw=1, label="programmed feed")
    ax_feed.plot(t0, path_speed(t0, reference[:, 0], reference[:, 1]) * 1e3, color="0.5",
                 lw=1.5, label="reference")
    for run, label, colour, error in zip(runs, labels, line_colours(runs), errors):
        t = run.column("t")
        actual = np.column_stack([run.column("x"), run.column("y")])
        nearest = closest_points(programmed, actual,
                                 np.column_stack([run.column("ref_x"), run.column("ref_y")]))
        drawn = nearest + magnify * (actual - nearest)
        ax_xy.plot(drawn[:, 0] * 1e3, drawn[:, 1] * 1e3, color=colour, lw=0.8, label=label)
        ax_feed.plot(t, path_speed(t, actual[:, 0], actual[:, 1]) * 1e3, color=colour, lw=0.6,
                     alpha=0.8, label=label)
        ax_err.plot(t[1:], error[1:] * 1e6, color=colour, lw=0.8,
                    label=f"{label}: mean {np.mean(error[1:]) * 1e6:.2f} µm")
    ax_xy.set(title=f"programmed and measured path, contour error ×{magnify:g}",
              xlabel="x [mm]", ylabel="y [mm]")
    ax_xy.set_aspect("equal", adjustable="datalim")
    ax_feed.set(title="feed along the path", xlabel="t [s]", ylabel="path speed [mm/s]")
    ax_err.set(title="contour error: distance to the programmed path", xlabel="t [s]",
               ylabel="[µm]")
    for ax in (ax_xy, ax_feed, ax_err):
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"toolpath {first.contour}: {moves.length * 1e3:.1f} mm, "
                 f"{len(moves.moves)} moves, {programmed.duration:g} s")
    fig.savefig(path, dpi=90)
    plt.close(fig)


def magnification_of(size: float, worst: float) -> float:
    """``error_magnification``'s round factor for a path of ``size`` and a largest error
    ``worst`` [m]: the largest 1, 2 or 5 x 10^k (at least 1) drawing it at no more than
    ``ERROR_SHARE`` of the size."""
    if not (worst > 0.0 and size > 0.0):
        return 1.0
    wanted = ERROR_SHARE * size / worst
    decade = 10.0 ** np.floor(np.log10(wanted))
    return float(max(1.0, max(m * decade for m in (1, 2, 5) if m * decade <= wanted)))


def is_toolpath_run(run: Run) -> bool:
    """A run of a toolpath (not of a Table 1 contour) whose toolpath is known."""
    return run.path is not None and not isinstance(run.path, Contour)


def write_report(runs: list[Run], out: Path, title: str, progress: bool = False) -> Path:
    """The report folder for ``runs``; returns the path of report.md.

    Everything that can be checked (the runs, the folder) is checked before anything is
    written; the files are written in a temporary folder beside (or, for an existing empty
    ``out``, inside) the target and put in place at the end (``outputs.staged_folder``), so
    a failed or interrupted report, a full disk included, leaves nothing behind. An
    OSError of the file system is raised as it is.
    """
    if not runs:
        raise ValueError("nothing to report: no runs")
    check_new_folder(out, "--out", empty_ok=True)
    table = table_of(runs)          # rejects two runs of one cell
    with staged_folder(out) as work:
        write_text_atomic(work / "table.json", json.dumps(table, indent=2, default=float) + "\n")
        contours = table["contours"]
        figures = []
        for contour in tqdm(contours, desc="figures", unit="contour", disable=not progress,
                            file=sys.stderr):
            path = work / f"{contour}.png"
            mine = [(r, k) for r, k in zip(runs, column_keys(runs)) if r.contour == contour]
            plot_contour([r for r, _ in mine], [k for _, k in mine], path)
            figures.append(path.name)
            toolpath_runs = [(r, k) for r, k in mine if is_toolpath_run(r)]
            if toolpath_runs:
                extra = work / f"{contour}_path.png"
                plot_path([r for r, _ in toolpath_runs], [k for _, k in toolpath_runs], extra)
                figures.append(extra.name)
        lines = [f"# {title}", "",
                 f"{len(runs)} run(s); written {datetime.datetime.now():%Y-%m-%d %H:%M} by "
                 "`xystage report`. ATE and TESD are Eq. 41–42 over the samples k = 1..n; TV "
                 "is Σ|u_k − u_(k−1)|/T summed over both axes; HF is the RMS of i_q* above "
                 "50 Hz; the contour error is the mean distance to the path (README, Metrics).",
                 "", "## Results", "", markdown_table(table), ""]
        failures = explain_failures(runs)
        notes = [f"- {r.label}: {r.note}" for r in runs if r.note]
        if failures or notes:
            lines += ["## Notes", ""] + [f"- {f}" for f in failures] + notes + [""]
        lines += ["## Conditions", "", conditions(runs), "## Sources", ""]
        lines += [f"- {r.label}: `{r.source}`" for r in runs] + ["", "## Figures", ""]
        lines += [f"The XY path shows the error magnified by the factor in its title: the "
                  f"largest round factor (1, 2 or 5 × 10^k, at least 1) that draws the largest "
                  f"error at no more than {ERROR_SHARE * 100:g} % of the path's size, so it "
                  "shows at 4–10 % of it.", ""]
        for contour in contours:
            lines += [f"### {contour}", "", f"![{contour}]({contour}.png)", ""]
            if f"{contour}_path.png" in figures:
                lines += [f"The toolpath {contour}: its programmed path and the measured one "
                          "(the contour error magnified), the feed along it and the contour "
                          "error, the distance to the programmed path (lines and arcs).", "",
                          f"![{contour}: path, feed and contour error]({contour}_path.png)", ""]
        write_text_atomic(work / "report.md", "\n".join(lines))
    return out / "report.md"


def batch_runs(preset_name: str, contours, controllers, progress: bool = True,
               toolpaths=()) -> list[Run]:
    """Every contour x controller of a preset on the batch engine, with a progress bar;
    ``toolpaths`` (files) run after the contours, named by their stems."""
    preset = load_preset(preset_name).with_toolpaths(*toolpaths)
    contours = tuple(contours) + tuple(toolpath_name(f) for f in toolpaths)
    with tqdm(total=len(contours) * len(controllers), desc=f"batch {preset.name}", unit="case",
              disable=not progress, file=sys.stderr) as bar:
        results, _ = run_batch(preset, contours, controllers,
                               progress=lambda done, total: bar.update(done - bar.n))
    return [run_of_case(case, preset) for case in results]


def ignored_option_notes(args) -> list[str]:
    """One line for each option given where it cannot have an effect: ``--contours`` and
    ``--controllers`` select the cases of ``--batch`` only, and ``--batch PRESET`` names
    its own preset, so ``--preset`` does nothing there."""
    notes = []
    if not args.batch and (args.contours is not None or args.controllers is not None):
        notes.append("--contours/--controllers select the cases of --batch; they have no "
                     "effect on run folders and bags (each holds one contour and controller)")
    if not args.batch and getattr(args, "toolpath", None):
        notes.append("--toolpath adds cases to --batch; a run folder of a toolpath keeps a "
                     "copy of its file, which the report reads")
    if args.batch and args.preset is not None:
        notes.append(f"--preset {args.preset} has no effect with --batch, which runs the "
                     f"preset it names ({args.batch})")
    return notes


def unused_preset_note(given: str | None, fallback, runs: list[Run]) -> str | None:
    """A line if ``--preset given`` (loaded as ``fallback``) served none of ``runs``: it
    gives the parameters of bare bags and of run folders without a readable params.yaml
    (``runs.load_run``); every other run folder uses its own params.yaml."""
    if fallback is None or any(run.preset is fallback for run in runs):
        return None
    return (f"--preset {given} was not used: every run folder given has its own "
            "params.yaml (--preset serves bare bags and run folders without a readable "
            "params.yaml)")


def cmd_report(args) -> int:
    if not args.runs and not args.batch:
        print("xystage: error: nothing to report: give run folders or bags, or --batch PRESET",
              file=sys.stderr)
        return 2
    if args.runs and args.batch:
        print("xystage: error: give run folders or bags, or --batch PRESET, not both",
              file=sys.stderr)
        return 2
    for note in ignored_option_notes(args):
        print(f"xystage report: note: {note}", file=sys.stderr)
    progress = not args.quiet
    out = Path(args.out) if args.out else dated_folder(REPORTS_FOLDER)
    try:                    # PresetError and OutputError are ValueErrors
        with writing(out, keep=(BagError, ValueError)):   # a full disk: WriteFailed
            check_new_folder(out, "--out", empty_ok=True)   # before any run is read or simulated
            if args.batch:
                toolpaths = getattr(args, "toolpath", None) or ()
                contours = args.contours if args.contours is not None else (
                    () if toolpaths else CONTOUR_NAMES)
                runs = batch_runs(args.batch, contours, args.controllers or CONTROLLER_NAMES,
                                  progress, toolpaths)
                title = f"Batch report: preset {runs[0].preset.name}"
            else:
                fallback = None if args.preset is None else load_preset(args.preset)
                runs = []
                with tqdm(args.runs, desc="reading runs", unit="run", disable=not progress,
                          file=sys.stderr) as bar:     # closed before an error is printed
                    for path in bar:
                        runs.append(load_run(path, fallback))
                note = unused_preset_note(args.preset, fallback, runs)
                if note:
                    print(f"xystage report: note: {note}", file=sys.stderr)
                title = f"Report of {len(runs)} run(s)"
            report = write_report(runs, out, title, progress)
    except (BagError, ValueError) as exc:
        print(f"xystage: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:    # Ctrl-C or SIGTERM: write_report removed its folder
        print("xystage report: interrupted; nothing was written", file=sys.stderr)
        return 130
    table = json.loads((report.parent / "table.json").read_text())
    for column in table["columns"]:
        values = [table["cells"][column][c]["ATE_um"] for c in table["contours"]
                  if c in table["cells"][column]]
        print(f"  {column:<28} mean ATE {np.mean(values):10.3f} µm over {len(values)} contour(s)")
    print(f"wrote {report}")
    return 0

