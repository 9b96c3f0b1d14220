"""``xystage report``: runs turned into the paper's comparison, as Markdown with PNG figures.

    xystage report RUN_OR_BAG... [--out DIR] [--preset NAME]      recorded runs
    xystage report --batch PRESET [--contours ...] [--controllers ...] [--out DIR]

Writes into DIR (default ``reports/<time>``):

    report.md        the conditions, the Table-2-style table (ATE and TESD per contour x
                     controller, plus contour error, TV and HF of the current command),
                     notes, and the figures
    table.json       every number of the table, per run
    <contour>.png    Fig. 4-11 style: X and Y response, the XY path with the error
                     magnified, the tracking error, and the current command in full and
                     zoomed in on 100 ms where the chattering shows

Every number comes from ``batch.trace_metrics`` on the run's trace (``runs``), the same
function the batch engine uses, so a report of a lockstep run equals the batch table.
"""
from __future__ import annotations

import datetime
import json
import sys
from pathlib import Path

import numpy as np

from xy_stage_bringup.runs import Run

TABLE_KEYS = (("ATE_um", "ATE E_M [µm]"), ("TESD_um", "TESD E_STD [µm]"),
              ("contour_error_um", "contour error [µm]"), ("max_error_um", "max error [µm]"),
              ("TV_A_per_s", "TV of i_q* [A/s]"), ("HF_mA", "HF of i_q* > 50 Hz [mA]"))
COLOURS = {"sgn": "tab:red", "sat": "tab:orange", "afsmc": "tab:blue"}
SPARE_COLOURS = ("tab:green", "tab:purple", "tab:brown", "tab:pink", "tab:olive", "tab:cyan",
                 "tab:gray")
ERROR_SHARE = 0.1          # the XY figure magnifies the largest error to ~10 % of the path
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
    for key, title in TABLE_KEYS:
        lines.append(f"| **{title}** |" + " |" * len(columns))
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


def conditions(runs: list[Run]) -> str:
    """The stage, feed, sampling and controller constants the numbers were measured under."""
    out = []
    for (name, path), preset in {(r.preset.name, r.preset.path): r.preset for r in runs}.items():
        mine = [r for r in runs if (r.preset.name, r.preset.path) == (name, path)]
        stage = preset.nodes["/stage"]
        out += [f"### Preset `{name}` ({path})", "",
                f"- Sampling: Ts = {preset.sample_time * 1e3:g} ms (zero-order hold), plant "
                f"RK4 with {preset.substeps} sub-steps per sample.",
                "", "| plant | x | y |", "|---|---:|---:|"]
        rows = (("mass M [kg]", "mass"), ("viscous B [N s/m]", "viscous"),
                ("load F_L [N]", "load_force"), ("Coulomb F_C [N]", "coulomb_friction"),
                ("static F_S [N]", "static_friction"), ("Stribeck v_S [m/s]", "stribeck_velocity"),
                ("force constant Kt [N/A]", "force_constant"),
                ("current limit [A]", "current_limit"), ("current loop", "current_loop"),
                ("current-loop bandwidth [Hz]", "current_bandwidth"),
                ("encoder step [m]", "encoder_resolution"), ("ΔM [kg]", "mass_uncertainty"),
                ("cross-coupling", "cross_coupling"))
        for title, key in rows:
            out.append(f"| {title} | {stage[f'x.{key}']} | {stage[f'y.{key}']} |")
        contour_rows = []
        for run in mine:
            t = run.column("t")
            ref = np.column_stack([run.column("ref_x"), run.column("ref_y")])
            speed = np.linalg.norm(np.diff(ref, axis=0), axis=1) / np.diff(t)   # gaps too
            contour_rows.append((run.contour, t[-1], float(speed.mean()), float(speed.max())))
        out += ["", "| feed | duration [s] | mean speed [mm/s] | peak speed [mm/s] |",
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
                 if r.controller in ("sgn", "sat", "afsmc")}
        if units:
            out.append(f"\nController units: length in {' / '.join(f'{u:g}' for u in sorted(units))}"
                       " m (k1 in 1/s, η and D per s², Δ and the ψ breakpoint per s).")
        out.append("")
    return "\n".join(out)


def explain_failures(runs: list[Run]) -> list[str]:
    """Plain-language reasons for runs that did not track (e.g. the paper preset)."""
    notes = []
    for run in runs:
        moved = max(np.ptp(run.column("x")), np.ptp(run.column("y")))
        if moved >= BREAKAWAY_DISPLACEMENT:
            continue
        stage = run.preset.nodes["/stage"]
        peak_force = max(abs(stage[f"{a}.force_constant"]) * float(np.nanmax(np.abs(run.column(f"u_{a}"))))
                         for a in ("x", "y"))
        needed = min(stage[f"{a}.static_friction"] + abs(stage[f"{a}.load_force"]) for a in ("x", "y"))
        try:
            p = run.preset.controller("x", run.controller)
            unit = {1.0: "m", 1e-3: "mm", 1e-6: "µm"}.get(p.length_unit, f"{p.length_unit:g} m")
            gain = (f" Its switching gain η_D = D + η = {p.disturbance_bound + p.eta:g} "
                    f"{unit}/s² gives only M·η_D = "
                    f"{stage['x.mass'] * (p.disturbance_bound + p.eta) * p.length_unit:.3g} N.")
        except Exception:
            gain = ""
        notes.append(f"**{run.label}** never broke away: the stage moved {moved * 1e6:.3f} µm in "
                     f"all. The largest force commanded, Kt·|i_q*| = {peak_force:.3g} N, stays "
                     f"below static friction plus load, F_S + |F_L| ≥ {needed:.3g} N, so the "
                     f"axes stay stuck and the error is the whole contour.{gain}")
    return notes


def error_magnification(runs: list[Run]) -> float:
    """A round factor (1, 2, 5 x 10^k) that shows the largest error at about
    ``ERROR_SHARE`` of the path's size."""
    ref = np.column_stack([runs[0].column("ref_x"), runs[0].column("ref_y")])
    size = float(np.max(np.ptp(ref, axis=0)))
    worst = max(float(np.nanmax(np.hypot(r.column("ref_x") - r.column("x"),
                                         r.column("ref_y") - r.column("y")))) for r in runs)
    if worst <= 0.0 or size <= 0.0:
        return 1.0
    wanted = ERROR_SHARE * size / worst
    decade = 10.0 ** np.floor(np.log10(wanted))
    return float(max(1.0, max(m * decade for m in (1, 2, 5) if m * decade <= wanted)))


def line_colours(runs: list[Run]) -> list[str]:
    """A colour per run: the controller's own colour for its first run, a spare colour for
    every further run (two AFSMC columns must not look alike)."""
    colours, used = [], set()
    spare = iter(SPARE_COLOURS * (len(runs) // len(SPARE_COLOURS) + 1))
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
    import matplotlib
    matplotlib.use("Agg")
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


def write_report(runs: list[Run], out: Path, title: str, progress: bool = False) -> Path:
    """The report folder for ``runs``; returns the path of report.md."""
    from tqdm import tqdm

    if not runs:
        raise ValueError("nothing to report: no runs")
    if out.exists() and any(out.iterdir()):
        raise ValueError(f"{out} exists and is not empty; choose a new --out "
                         "(reports are never overwritten)")
    out.mkdir(parents=True, exist_ok=True)
    table = table_of(runs)
    (out / "table.json").write_text(json.dumps(table, indent=2, default=float) + "\n")
    contours = table["contours"]
    figures = []
    for contour in tqdm(contours, desc="figures", unit="contour", disable=not progress,
                        file=sys.stderr):
        path = out / f"{contour}.png"
        mine = [(r, k) for r, k in zip(runs, column_keys(runs)) if r.contour == contour]
        plot_contour([r for r, _ in mine], [k for _, k in mine], path)
        figures.append(path.name)
    lines = [f"# {title}", "",
             f"{len(runs)} run(s); written {datetime.datetime.now():%Y-%m-%d %H:%M} by "
             "`xystage report`. ATE and TESD are Eq. 41–42 over the samples k = 1..n; TV is "
             "Σ|u_k − u_(k−1)|/T summed over both axes; HF is the RMS of i_q* above 50 Hz; "
             "the contour error is the mean distance to the path (README, Metrics).", "",
             "## Results", "", markdown_table(table), ""]
    failures = explain_failures(runs)
    notes = [f"- {r.label}: {r.note}" for r in runs if r.note]
    if failures or notes:
        lines += ["## Notes", ""] + [f"- {f}" for f in failures] + notes + [""]
    lines += ["## Conditions", "", conditions(runs), "## Sources", ""]
    lines += [f"- {r.label}: `{r.source}`" for r in runs] + ["", "## Figures", ""]
    for contour, figure in zip(contours, figures):
        lines += [f"### {contour}", "", f"![{contour}]({figure})", ""]
    report = out / "report.md"
    report.write_text("\n".join(lines))
    return report


def batch_runs(preset_name: str, contours, controllers, progress: bool = True) -> list[Run]:
    """Every contour x controller of a preset on the batch engine, with a progress bar."""
    from tqdm import tqdm

    from xy_stage_bringup.batch import run_batch
    from xy_stage_bringup.presets import load_preset
    from xy_stage_bringup.runs import run_of_case

    preset = load_preset(preset_name)
    with tqdm(total=len(contours) * len(controllers), desc=f"batch {preset.name}", unit="case",
              disable=not progress, file=sys.stderr) as bar:
        results, _ = run_batch(preset, contours, controllers,
                               progress=lambda done, total: bar.update(done - bar.n))
    return [run_of_case(case, preset) for case in results]


def cmd_report(args) -> int:
    from tqdm import tqdm

    from xy_stage_bringup.bag import BagError
    from xy_stage_bringup.runs import load_run

    if bool(args.runs) == bool(args.batch):
        print("xystage: error: give run folders or bags, or --batch PRESET (not both)",
              file=sys.stderr)
        return 2
    progress = not args.quiet
    try:
        if args.batch:
            runs = batch_runs(args.batch, args.contours, args.controllers, progress)
            title = f"Batch report: preset {runs[0].preset.name}"
        else:
            runs = [load_run(p, args.preset) for p in tqdm(args.runs, desc="reading runs",
                                                           unit="run", disable=not progress,
                                                           file=sys.stderr)]
            title = f"Report of {len(runs)} run(s)"
        out = Path(args.out) if args.out else Path("reports") / \
            datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
        report = write_report(runs, out, title, progress)
    except (BagError, ValueError) as exc:
        print(f"xystage: error: {exc}", file=sys.stderr)
        return 2
    table = json.loads((report.parent / "table.json").read_text())
    for column in table["columns"]:
        values = [table["cells"][column][c]["ATE_um"] for c in table["contours"]
                  if c in table["cells"][column]]
        print(f"  {column:<28} mean ATE {np.mean(values):10.3f} µm over {len(values)} contour(s)")
    print(f"wrote {report}")
    return 0


def add_report_parser(sub, contour_names, controller_names, names) -> None:
    rep = sub.add_parser("report", help="turn runs (or a whole preset) into the paper's "
                                        "comparison: a table and figures, as Markdown + PNG")
    rep.add_argument("runs", nargs="*", help="run folders (runs/<run>) or bags")
    rep.add_argument("--batch", metavar="PRESET",
                     help="instead of runs: every contour x controller of PRESET on the batch engine")
    rep.add_argument("--contours", default=contour_names,
                     type=lambda t: names(t, contour_names, "contour"),
                     help="with --batch: comma-separated subset")
    rep.add_argument("--controllers", default=controller_names,
                     type=lambda t: names(t, controller_names, "controller"),
                     help="with --batch: comma-separated subset")
    rep.add_argument("--preset", default=None,
                     help="parameters for bare bags (default: reference); run folders use "
                          "their own params.yaml")
    rep.add_argument("--out", help="report folder (default reports/<time>)")
    rep.add_argument("--quiet", action="store_true", help="no progress bars")
    rep.set_defaults(func=cmd_report)

