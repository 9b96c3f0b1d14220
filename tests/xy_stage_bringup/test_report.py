"""Reports: the table equals the batch engine's numbers; figures, conditions and errors."""
import json

import pytest

from xy_stage_bringup.batch import run_batch, run_case
from xy_stage_bringup.cli import main
from xy_stage_bringup.presets import load_preset
from xy_stage_bringup.report import COLOURS, batch_runs, line_colours, write_report
from xy_stage_bringup.resim import resimulate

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
    assert "Ts = 1 ms" in text and "| static F_S [N] | 0.24 | 0.2 |" in text


def test_report_of_recorded_runs_equals_the_batch_cases(lockstep_run, short_preset, tmp_path):
    resimulate(lockstep_run, controller="afsmc", out=tmp_path / "afsmc", rerun=False)
    assert main(["report", str(lockstep_run), str(tmp_path / "afsmc"), "--out",
                 str(tmp_path / "r"), "--quiet"]) == 0
    table = json.loads((tmp_path / "r" / "table.json").read_text())
    assert table["columns"] == ["sat (lockstep)", "afsmc (resim)"]
    preset = load_preset(short_preset)
    for column, law in (("sat (lockstep)", "sat"), ("afsmc (resim)", "afsmc")):
        expected = run_case(preset, "circle", law).metrics
        cell = table["cells"][column]["circle"]
        assert {k: cell[k] for k in expected} == expected
    assert (tmp_path / "r" / "circle.png").read_bytes().startswith(PNG)


def test_paper_preset_failure_is_explained(tmp_path):
    report = write_report(batch_runs("paper", ("circle",), ("sgn",), progress=False),
                          tmp_path / "r", "paper")
    text = report.read_text()
    assert "never broke away" in text and "static friction" in text


def test_errors_are_clear(lockstep_run, tmp_path, capsys):
    assert main(["report", "--quiet", "--out", str(tmp_path / "a")]) == 2
    assert "give run folders or bags" in capsys.readouterr().err
    assert main(["report", str(tmp_path / "nothing"), "--quiet", "--out", str(tmp_path / "b")]) == 2
    assert "no such run folder or bag" in capsys.readouterr().err
    assert main(["report", str(lockstep_run), str(lockstep_run), "--quiet",
                 "--out", str(tmp_path / "c")]) == 2
    assert "two runs for circle" in capsys.readouterr().err
    (tmp_path / "used").mkdir()
    (tmp_path / "used" / "report.md").write_text("an earlier report")
    assert main(["report", str(lockstep_run), "--quiet", "--out", str(tmp_path / "used")]) == 2
    assert "not empty" in capsys.readouterr().err
    assert (tmp_path / "used" / "report.md").read_text() == "an earlier report"
    with pytest.raises(ValueError, match="nothing to report"):
        write_report([], tmp_path / "d", "empty")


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
