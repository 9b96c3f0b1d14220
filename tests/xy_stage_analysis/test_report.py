"""Reports: the table equals the batch engine's numbers; figures, conditions and errors."""
import dataclasses
import json

import numpy as np
import pytest
import yaml

from xy_stage_analysis.batch import column, run_batch, run_case
from xy_stage_bringup.cli import main
from xy_stage_analysis.presets import load_preset
from xy_stage_analysis.report import (COLOURS, batch_runs, breakaway_forces, error_magnification,
                                     explain_failures, line_colours, write_report)
from xy_stage_analysis.resim import resimulate
from xy_stage_sim.parameters import DERIVED_FIELDS
from xy_stage_sim.plant import STUCK, initial_state, stick_slip_substep

PNG = b"\x89PNG\r\n\x1a\n"


def test_batch_report_equals_the_batch_table(short_preset, tmp_path):
    contours, controllers = ("star", "window"), ("sgn", "afsmc")
    report = write_report(batch_runs(short_preset, contours, controllers, progress=False),
                          tmp_path / "r", "batch")
    table = json.loads((tmp_path / "r" / "table.json").read_text())
    results, _ = run_batch(load_preset(short_preset), contours, controllers)
    assert table["columns"] == list(controllers) and table["contours"] == list(contours)
    for case in results:
        cell = table["cells"][case.controller][case.contour]
        assert {k: cell[k] for k in case.metrics} == case.metrics
    text = report.read_text()
    ate = results[0].metrics["ATE_um"]
    assert f"| star | {ate:.3f} |" in text          # the Markdown shows the same number
    for contour in contours:
        assert f"![{contour}]({contour}.png)" in text
        assert (tmp_path / "r" / f"{contour}.png").read_bytes().startswith(PNG)
    assert "Ts = 1 ms" in text and "| static F_S [N] | `static_friction` | 0.24 | 0.2 |" in text


def test_report_of_recorded_runs_equals_the_batch_cases(lockstep_run, short_preset, tmp_path):
    resimulate(lockstep_run, controller="afsmc", out=tmp_path / "afsmc", rerun=False)
    assert main(["report", str(lockstep_run), str(tmp_path / "afsmc"), "--out",
                 str(tmp_path / "r"), "--quiet"]) == 0
    table = json.loads((tmp_path / "r" / "table.json").read_text())
    assert table["columns"] == ["sat (lockstep)", "afsmc (resim)"]
    preset = load_preset(short_preset)
    for key, law in (("sat (lockstep)", "sat"), ("afsmc (resim)", "afsmc")):
        expected = run_case(preset, "circle", law).metrics
        cell = table["cells"][key]["circle"]
        assert {k: cell[k] for k in expected} == expected
    assert (tmp_path / "r" / "circle.png").read_bytes().startswith(PNG)


def breakaway_by_the_plant(plant, direction: float) -> float:
    """The drive force Kt·i_q at which the plant's own ``stick_slip_substep`` lets an axis
    at rest slide, in ``direction`` (+1 or -1): bisection on the current (ideal source)."""
    assert not plant.current_loop
    stuck, moves = 0.0, plant.current_limit
    for _ in range(60):
        current = 0.5 * (stuck + moves)
        state = initial_state(0.0)
        stick_slip_substep(plant, state, direction * current, plant.disturbance_force, 1e-4)
        if state[STUCK] == 0.0:
            moves = current
        else:
            stuck = current
    return plant.force_constant * moves


def test_paper_preset_failure_is_explained(tmp_path):
    runs = batch_runs("paper", ("circle",), ("sgn",), progress=False)
    text = write_report(runs, tmp_path / "r", "paper").read_text()
    assert "never broke away" in text and "below the breakaway force" in text
    preset = load_preset("paper")
    for axis in "xy":
        plant = preset.plant(axis)
        forward, backward = breakaway_forces(plant)
        assert forward == pytest.approx(breakaway_by_the_plant(plant, +1.0), abs=1e-9)
        assert backward == pytest.approx(breakaway_by_the_plant(plant, -1.0), abs=1e-9)
        assert backward < forward          # the load helps a command that pushes with it
        assert f"{axis} +{forward:.3g} N / −{backward:.3g} N" in text
        force = plant.force_constant * runs[0].column(f"u_{axis}")
        assert f"{axis} +{force.max():.3g} N / −{-force.min():.3g} N" in text
    assert "−-" not in text and "+-" not in text


@pytest.mark.parametrize("changes", [dict(load_force=-0.05, disturbance_force=0.08),
                                     dict(load_force=0.15, disturbance_force=-0.05),
                                     dict(static_friction=0.5, disturbance_force=0.2)])
def test_breakaway_forces_are_the_plants_in_both_directions(changes):
    plant = load_preset("paper").plant("x")._replace(**changes)
    forward, backward = breakaway_forces(plant)
    assert forward == pytest.approx(breakaway_by_the_plant(plant, +1.0), abs=1e-9)
    assert backward == pytest.approx(breakaway_by_the_plant(plant, -1.0), abs=1e-9)


def test_a_command_beyond_the_breakaway_force_is_not_called_stuck():
    run = batch_runs("paper", ("circle",), ("sgn",), progress=False)[0]
    forward, backward = breakaway_forces(run.preset.plant("x"))
    trace = run.trace.copy()
    # between the backward and the forward threshold: F_S + |F_L| alone would call it stuck
    column(trace, "u_x")[:] = -0.5 * (forward + backward) / run.preset.plant("x").force_constant
    [note] = explain_failures([dataclasses.replace(run, trace=trace)])
    assert "never broke away" not in note
    assert "friction alone does not explain" in note


def test_every_plant_parameter_is_in_the_conditions(short_preset, tmp_path):
    document = yaml.safe_load(short_preset.read_text())
    axes = document["/stage"]["ros__parameters"]
    axes["x"].update(disturbance_force=0.07, friction_viscous=1.5)
    axes["y"].update(disturbance_force=-0.03, friction_viscous=2.5)
    path = tmp_path / "changed.yaml"
    path.write_text(yaml.safe_dump(document))
    runs = batch_runs(path, ("circle",), ("sat",), progress=False)
    text = write_report(runs, tmp_path / "r", "changed").read_text()
    assert ("| constant disturbance F_d [N], along +axis | `disturbance_force` | 0.07 | -0.03 |"
            in text)
    assert "| friction viscous K_v of Eq. 2 [N s/m] | `friction_viscous` | 1.5 | 2.5 |" in text
    for name in runs[0].preset.plant("x")._fields:        # every plant parameter has a row
        if name not in DERIVED_FIELDS:                     # the stage's seed, the axis' index
            assert f"| `{name}` |" in text
    assert "`noise_seed` = 0" in text


def test_the_largest_error_is_drawn_at_4_to_10_percent_of_the_path():
    runs = batch_runs("reference", ("circle",), ("sgn", "afsmc"), progress=False)
    magnify = error_magnification(runs)
    mantissa = magnify / 10.0 ** np.floor(np.log10(magnify))
    assert min(abs(mantissa - m) for m in (1.0, 2.0, 5.0)) < 1e-9
    ref = np.column_stack([runs[0].column("ref_x"), runs[0].column("ref_y")])
    size = np.max(np.ptp(ref, axis=0))
    worst = max(np.max(np.hypot(r.column("ref_x") - r.column("x"),
                                r.column("ref_y") - r.column("y"))) for r in runs)
    assert 0.04 <= magnify * worst / size <= 0.10
    paper = batch_runs("paper", ("circle",), ("sgn",), progress=False)   # the whole contour
    assert error_magnification(paper) == 1.0


def test_errors_are_clear(lockstep_run, short_preset, tmp_path, capsys):
    assert main(["report", "--quiet", "--out", str(tmp_path / "a")]) == 2
    err = capsys.readouterr().err
    assert "give run folders or bags" in err and "not both" not in err
    assert main(["report", str(lockstep_run), "--batch", "reference", "--quiet",
                 "--out", str(tmp_path / "a")]) == 2
    assert "not both" in capsys.readouterr().err
    assert main(["report", str(tmp_path / "nothing"), "--quiet", "--out", str(tmp_path / "b")]) == 2
    assert "no such run folder or bag" in capsys.readouterr().err
    assert main(["report", str(lockstep_run), str(lockstep_run), "--quiet",
                 "--out", str(tmp_path / "c")]) == 2
    assert "two runs for circle" in capsys.readouterr().err
    assert not (tmp_path / "c").exists()          # a failed report leaves no folder
    (tmp_path / "used").mkdir()
    (tmp_path / "used" / "report.md").write_text("an earlier report")
    assert main(["report", str(lockstep_run), "--quiet", "--out", str(tmp_path / "used")]) == 2
    assert "not empty" in capsys.readouterr().err
    assert (tmp_path / "used" / "report.md").read_text() == "an earlier report"
    (tmp_path / "a-file").write_text("not a folder")
    assert main(["report", "--batch", str(short_preset), "--contours", "circle", "--quiet",
                 "--out", str(tmp_path / "a-file")]) == 2
    assert "a-file exists and is not a folder (never overwritten)" in capsys.readouterr().err
    assert (tmp_path / "a-file").read_text() == "not a folder"
    with pytest.raises(ValueError, match="nothing to report"):
        write_report([], tmp_path / "d", "empty")


def test_options_without_effect_are_named(lockstep_run, short_preset, tmp_path, capsys):
    assert main(["report", str(lockstep_run), "--preset", str(short_preset), "--contours",
                 "star", "--quiet", "--out", str(tmp_path / "r")]) == 0
    err = capsys.readouterr().err
    assert "--contours/--controllers select the cases of --batch" in err
    assert "was not used: every run folder given has its own params.yaml" in err
    # a bare bag takes its parameters from --preset: no note then
    assert main(["report", str(lockstep_run / "bag"), "--preset", str(short_preset), "--quiet",
                 "--out", str(tmp_path / "bag")]) == 0
    assert "note:" not in capsys.readouterr().err
    assert main(["report", "--batch", str(short_preset), "--preset", "reference", "--contours",
                 "circle", "--controllers", "sgn", "--quiet", "--out", str(tmp_path / "b")]) == 0
    assert "--preset reference has no effect with --batch" in capsys.readouterr().err


def test_runs_of_one_cell_from_two_folders_get_two_columns(lockstep_run, tmp_path):
    import shutil
    shutil.copytree(lockstep_run, tmp_path / "again")
    assert main(["report", str(lockstep_run), str(tmp_path / "again"), "--quiet",
                 "--out", str(tmp_path / "r")]) == 0
    table = json.loads((tmp_path / "r" / "table.json").read_text())
    assert table["columns"] == [f"sat [{lockstep_run.name}]", "sat [again]"]
    cells = [table["cells"][c]["circle"] for c in table["columns"]]
    assert cells[0]["ATE_um"] == cells[1]["ATE_um"]
    text = (tmp_path / "r" / "report.md").read_text()
    assert text.count("### Preset `short`") == 2      # each folder's own parameter file


def test_every_line_of_a_figure_has_its_own_colour(short_preset):
    runs = batch_runs(short_preset, ("circle",), ("afsmc", "sgn"), progress=False)
    colours = line_colours(runs + runs + runs)
    assert colours[:2] == [COLOURS["afsmc"], COLOURS["sgn"]]   # the controller's own colour first
    assert len(set(colours)) == len(colours)


def test_sigterm_during_a_report_leaves_nothing(lockstep_run, tmp_path):
    import signal
    import subprocess
    import sys
    import time
    out = tmp_path / "r"
    process = subprocess.Popen([sys.executable, "-m", "xy_stage_bringup.cli", "report",
                                str(lockstep_run), "--out", str(out), "--quiet"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not list(tmp_path.glob(".r.*.part")) \
            and process.poll() is None:
        time.sleep(0.005)            # the work folder appears once the runs are read
    process.send_signal(signal.SIGTERM)
    _, err = process.communicate(timeout=30)
    if process.returncode == 0:      # it finished before the signal came: a whole report
        assert (out / "report.md").is_file()
    else:
        assert process.returncode == 130 and "interrupted; nothing was written" in err, err
        assert list(tmp_path.iterdir()) == []        # neither the report nor its work folder
        assert "Traceback" not in err


# --- a full disk, and an --out that cannot be written -------------------------------------

import os  # noqa: E402

from support.disk_tools import fill, tiny_tmpfs  # noqa: E402


def report_cli(preset, out):
    return main(["report", "--batch", str(preset), "--contours", "circle", "--controllers",
                 "sgn", "--quiet", "--out", str(out)])


def test_a_full_disk_at_a_figure_leaves_nothing(short_preset, tmp_path, capsys, monkeypatch):
    import errno

    import matplotlib.figure

    def full(self, *args, **kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", full)
    out = tmp_path / "reports" / "r"
    assert report_cli(short_preset, out) == 1
    assert capsys.readouterr().err.strip().splitlines()[-1] == (
        f"xystage: error: {out}: no space left on device; nothing was written")
    assert list(tmp_path.iterdir()) == []           # no table.json, no work folder, no reports/
    (tmp_path / "empty").mkdir()
    assert report_cli(short_preset, tmp_path / "empty") == 1
    assert list((tmp_path / "empty").iterdir()) == []


def test_a_full_tmpfs_leaves_nothing(short_preset, tmp_path, capsys):
    with tiny_tmpfs(tmp_path / "disk", size="64k") as disk:
        assert report_cli(short_preset, disk) == 1          # the mount point itself as --out
        assert capsys.readouterr().err.strip().splitlines()[-1] == (
            f"xystage: error: {disk}: no space left on device; nothing was written")
        assert os.listdir(disk) == []
    with tiny_tmpfs(tmp_path / "disk", size="2m") as disk:
        fill(disk)
        assert report_cli(short_preset, disk / "r") == 1
        assert os.listdir(disk) == ["filler"]
        os.unlink(disk / "filler")
        assert report_cli(short_preset, disk) == 0          # it fits now: every file
        assert sorted(os.listdir(disk)) == ["circle.png", "report.md", "table.json"]


def test_an_out_that_cannot_be_written_is_refused_before_the_cases(short_preset, tmp_path,
                                                                    capsys, monkeypatch):
    import xy_stage_analysis.report as report

    def started(*args, **kwargs):
        raise AssertionError("the report started")
    monkeypatch.setattr(report, "batch_runs", started)
    (tmp_path / "a-file").write_text("")
    assert report_cli(short_preset, tmp_path / "a-file" / "r") == 2
    assert "a-file is not a folder, so" in capsys.readouterr().err
    assert report_cli(short_preset, "/proc/report") == 2
    assert "cannot write in /proc" in capsys.readouterr().err


def test_a_toolpath_report_shows_the_path_the_feed_and_the_contour_error(short_preset, tmp_path):
    from support.toolpaths import slot_path, toolpath_of
    from xy_stage_analysis.report import programmed_feed
    from xy_stage_analysis.runs import run_of_case
    preset = load_preset(short_preset)
    toolpath = toolpath_of(slot_path(size=0.001, feed=0.004), 0.6, preset.sample_time)
    carrying = preset.carrying(toolpath)
    results, _ = run_batch(carrying, ("slot", "circle"), ("sat", "afsmc"))
    report = write_report([run_of_case(r, carrying) for r in results], tmp_path / "r", "tp")
    text = report.read_text()
    for figure in ("slot.png", "slot_path.png", "circle.png"):
        assert (tmp_path / "r" / figure).read_bytes().startswith(PNG)
    assert "(slot_path.png)" in text and "circle_path.png" not in text   # a toolpath's only
    table = json.loads((tmp_path / "r" / "table.json").read_text())
    for case in results:
        assert table["cells"][case.controller][case.contour]["contour_error_um"] \
            == case.metrics["contour_error_um"]
    # the programmed feed along the reference: each move's, none on the rapid
    reference = toolpath.table[:, :2]
    feed = programmed_feed(toolpath, reference)
    assert np.nanmax(feed) == np.nanmin(feed) == 0.004
    travelled = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(reference, axis=0),
                                                                 axis=1))))
    on_rapid = travelled > toolpath.length - 0.001 + 1e-9
    assert np.isnan(feed[on_rapid]).all() and not np.isnan(feed[~on_rapid]).any()
