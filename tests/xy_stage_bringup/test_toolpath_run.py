"""Toolpaths through the command line and the ROS 2 graph: a lockstep graph run of a toolpath
equals the batch engine's run bit for bit; its run folder keeps a copy of the file, from
which the report rebuilds the toolpath; a toolpath outside the travel, a missing file or
an unknown format are refused before anything moves; every sample part of
config/toolpaths/ runs through the batch engine with every law."""
import hashlib
import json
import shutil

import numpy as np
import pytest
import yaml

from afsmc_controller.controller import CONTROLLER_NAMES
from stage_contract import topics
from xy_stage_analysis.bag import read_messages
from xy_stage_analysis.batch import columns, run_batch, run_case
from xy_stage_analysis.presets import config_directories, load_preset
from xy_stage_analysis.runs import load_run
from xy_stage_bringup.cli import main
from xy_stage_bringup.graph import RunError, RunOptions, run_graph
from contour_planner.toolpath import TOOLPATH_SUFFIXES
from support.toolpaths import SLOT_GCODE

SAMPLE_PARTS = sorted(p for d in config_directories() for p in (d / "toolpaths").glob("*")
                      if p.is_file() and p.suffix.lower() in TOOLPATH_SUFFIXES)


@pytest.fixture(scope="module")
def slot_file(tmp_path_factory):
    file = tmp_path_factory.mktemp("parts") / "slot.nc"
    file.write_text(SLOT_GCODE)
    return file


@pytest.fixture(scope="module")
def slot_run(short_preset, slot_file, tmp_path_factory):
    out = tmp_path_factory.mktemp("toolpath_run") / "run"
    summary = run_graph(RunOptions(preset=load_preset(short_preset), contour="star",
                                   controller="afsmc", out=out, rerun=None, progress=False,
                                   toolpath=slot_file))
    return summary, out


def joint_positions(bag):
    return np.array([list(m.position) for _, _, m in read_messages(bag, {topics.JOINT_STATES})])


def test_a_lockstep_toolpath_run_is_the_batch_run(slot_run, short_preset, slot_file):
    summary, out = slot_run
    assert summary["outcome"] == "finished", summary
    assert summary["contour"] == "slot"
    batch = run_case(load_preset(short_preset).with_toolpaths(slot_file), "slot", "afsmc")
    graph = joint_positions(out / "bag")
    expected = columns(batch.trace, "meas_x", "meas_y")
    assert graph.shape == expected.shape
    np.testing.assert_array_equal(graph, expected)                 # bit for bit
    for key in ("ATE_um", "TESD_um", "TV_A_per_s", "HF_mA", "contour_error_um",
                "max_contour_error_um"):
        assert summary[key] == pytest.approx(batch.metrics[key], rel=1e-12)
    setpoints = {m.contour for _, _, m in read_messages(out / "bag", {topics.SETPOINT})}
    assert setpoints == {"slot"}


def test_the_run_folder_keeps_the_file_and_the_report_rebuilds_the_toolpath(slot_run, slot_file,
                                                                             tmp_path):
    summary, out = slot_run
    copy = out / "toolpath" / "slot.nc"
    assert copy.read_bytes() == slot_file.read_bytes()
    digest = hashlib.sha256(slot_file.read_bytes()).hexdigest()
    assert summary["toolpath"] == {"file": "toolpath/slot.nc",
                                   "source": str(slot_file.absolute()), "sha256": digest}
    planner = yaml.safe_load((out / "params.yaml").read_text())["/planner"]["ros__parameters"]
    assert planner["toolpath"] == str(copy.absolute())
    # moved elsewhere (and the original gone): the folder's own copy still serves
    moved = tmp_path / "moved"
    shutil.copytree(out, moved)
    run = load_run(moved)
    assert run.contour == "slot" and run.path is not None and run.path.name == "slot"
    assert run.metrics["contour_error_um"] == pytest.approx(summary["contour_error_um"],
                                                            rel=1e-12)
    assert main(["report", str(moved), "--quiet", "--out", str(tmp_path / "r")]) == 0
    assert (tmp_path / "r" / "slot_path.png").is_file()
    # the Rerun view of the moved folder measures against the same toolpath
    from xy_stage_analysis.rerun_sink import run_parameters
    assert run_parameters(moved / "bag").planner["toolpath"] == str(moved / "toolpath" / "slot.nc")


def test_a_resimulated_toolpath_run_keeps_its_file_and_its_contour_error(slot_run, tmp_path):
    from xy_stage_analysis.resim import resimulate
    _, out = slot_run
    summary = resimulate(out, controller="sat", out=tmp_path / "re", rerun=False)
    assert "contour_error_um" in summary and not summary.get("note")
    assert (tmp_path / "re" / "toolpath" / "slot.nc").read_bytes() == \
        (out / "toolpath" / "slot.nc").read_bytes()
    run = load_run(tmp_path / "re")
    assert run.path is not None and run.metrics["contour_error_um"] == summary["contour_error_um"]


def test_a_toolpath_outside_the_travel_is_refused_before_anything_starts(short_preset,
                                                                         tmp_path, capsys):
    file = tmp_path / "far.nc"
    file.write_text("G21 G90\nG0 X0 Y0\nG1 X200 Y0 F600\nM2\n")
    out = tmp_path / "run"
    with pytest.raises(RunError, match="far spans x = 0.000 .. 200.000 mm, outside the "
                                       "travel of axis x"):
        run_graph(RunOptions(preset=load_preset(short_preset), contour="star",
                             controller="afsmc", out=out, rerun=None, progress=False,
                             toolpath=file))
    assert not out.exists()
    assert main(["run", "--preset", str(short_preset), "--toolpath", str(file),
                 "--out", str(out)]) == 2
    assert "outside the travel of axis x" in capsys.readouterr().err and not out.exists()
    assert main(["batch", "--preset", str(short_preset), "--toolpath", str(file)]) == 2
    assert "outside the travel of axis x" in capsys.readouterr().err


def test_toolpath_options_refuse_a_missing_file_and_an_unknown_format(tmp_path, capsys):
    text, gcode = tmp_path / "part.txt", tmp_path / "part.nc"
    text.write_text("G1 X1\n")
    gcode.write_text("G1 X1\n")
    cases = ((["run", "--toolpath", str(tmp_path / "gone.nc")], "no such toolpath file"),
             (["batch", "--toolpath", str(text)], "unknown toolpath format '.txt'"),
             (["sweep", "--toolpath", str(tmp_path / "gone.svg")], "no such toolpath file"),
             (["report", "--batch", "reference", "--toolpath", str(text)],
              "unknown toolpath format"),
             (["run", "--contour", "star", "--toolpath", str(gcode)], "not allowed with"))
    for argv, message in cases:
        with pytest.raises(SystemExit) as info:
            main(argv)
        assert info.value.code == 2
        err = capsys.readouterr().err
        assert message in err, (argv, err)


def test_batch_of_a_toolpath_prints_it_and_records_the_file(short_preset, slot_file, tmp_path,
                                                           capsys):
    out = tmp_path / "t.json"
    assert main(["batch", "--preset", str(short_preset), "--toolpath", str(slot_file),
                 "--controllers", "sat,afsmc", "--json", str(out)]) == 0
    document = json.loads(out.read_text())
    assert [(c["contour"], c["controller"]) for c in document["cases"]] == [
        ("slot", "sat"), ("slot", "afsmc")]
    assert document["toolpaths"] == [{"name": "slot", "file": str(slot_file.absolute()),
                                      "sha256": hashlib.sha256(slot_file.read_bytes()).hexdigest()}]
    assert "slot" in capsys.readouterr().out


def test_there_is_a_sample_part_of_every_format():
    from contour_planner.toolpath import DXF_SUFFIXES, GCODE_SUFFIXES, SVG_SUFFIXES
    suffixes = {p.suffix.lower() for p in SAMPLE_PARTS}
    for kind in (GCODE_SUFFIXES, DXF_SUFFIXES, SVG_SUFFIXES):
        assert suffixes & set(kind)


@pytest.mark.parametrize("part", SAMPLE_PARTS, ids=lambda p: p.name)
def test_every_sample_part_runs_on_the_batch_engine_with_every_law(part):
    preset = load_preset("reference").with_toolpaths(part)
    toolpath = preset.contour(part.stem)
    results, _ = run_batch(preset, (part.stem,), CONTROLLER_NAMES)
    assert [r.controller for r in results] == list(CONTROLLER_NAMES)
    for case in results:
        assert case.metrics["samples"] == toolpath.table.shape[0] - 1
        actual = columns(case.trace, "x", "y")[1:]
        # the contour error is the distance to the programmed path
        assert case.metrics["max_contour_error_um"] == pytest.approx(
            float(toolpath.path.distance(actual).max()) * 1e6, rel=1e-12)
        assert np.isfinite(case.trace).all()


# every law through the graph on a file toolpath: each sample part with one law in turn
# (the slot above runs afsmc); the batch engine runs every part with every law above
GRAPH_LAWS = [law for law in CONTROLLER_NAMES if law != "afsmc"]


@pytest.mark.parametrize("index", range(len(SAMPLE_PARTS)), ids=lambda i: SAMPLE_PARTS[i].name)
def test_every_sample_part_runs_through_the_graph_as_on_the_batch_engine(index, tmp_path):
    part, law = SAMPLE_PARTS[index], GRAPH_LAWS[index % len(GRAPH_LAWS)]
    preset = load_preset("reference")
    summary = run_graph(RunOptions(preset=preset, contour="star", controller=law,
                                   out=tmp_path / "run", rerun=None, progress=False,
                                   toolpath=part))
    assert summary["outcome"] == "finished", summary
    batch = run_case(preset.with_toolpaths(part), part.stem, law)
    np.testing.assert_array_equal(joint_positions(tmp_path / "run" / "bag"),
                                  columns(batch.trace, "meas_x", "meas_y"))
    for key in ("ATE_um", "contour_error_um", "max_contour_error_um", "TV_A_per_s"):
        assert summary[key] == pytest.approx(batch.metrics[key], rel=1e-12)
