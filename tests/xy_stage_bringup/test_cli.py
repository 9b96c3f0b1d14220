"""The xystage command line: batch table, JSON schema, and clear errors."""
import json

import pytest

from xy_stage_bringup.cli import main


def test_batch_prints_the_table_and_writes_json(tmp_path, capsys):
    out = tmp_path / "table.json"
    assert main(["batch", "--preset", "reference", "--contours", "star,circle",
                 "--controllers", "afsmc,sgn", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "ATE E_M [um]" in text and "TESD E_STD [um]" in text and "circle" in text
    document = json.loads(out.read_text())
    assert document["preset"] == "reference"
    cases = document["cases"]
    assert [(c["contour"], c["controller"]) for c in cases] == [
        ("star", "afsmc"), ("star", "sgn"), ("circle", "afsmc"), ("circle", "sgn")]
    for case in cases:
        for key in ("ATE_um", "TESD_um", "TV_A_per_s", "HF_mA", "contour_error_um"):
            assert isinstance(case[key], float)


def test_batch_json_path_is_checked_before_the_cases_run(tmp_path, capsys):
    assert main(["batch", "--contours", "star", "--json", str(tmp_path / "no" / "t.json")]) == 2
    captured = capsys.readouterr()
    assert f"no folder {tmp_path / 'no'}" in captured.err
    assert "ATE" not in captured.out                 # refused before anything ran
    assert main(["batch", "--contours", "star", "--json", str(tmp_path)]) == 2
    assert "is a folder" in capsys.readouterr().err


def test_unknown_contour_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as info:
        main(["batch", "--contours", "star,hexagon"])
    assert info.value.code == 2
    assert "unknown contour hexagon; valid: star, circle, four_leaf, window" in capsys.readouterr().err


def test_bad_preset_is_reported_without_a_traceback(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("/x/controller:\n  ros__parameters:\n    k1: -1.0\n")
    assert main(["batch", "--preset", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("xystage: error:") and "'k1' must be in" in err and str(bad) in err
    assert main(["batch", "--preset", "nonsense"]) == 2
    assert "available presets" in capsys.readouterr().err


def test_run_rejects_bad_input_before_starting_ros(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("/stage:\n  ros__parameters:\n    x:\n      mass: 0.0\n")
    assert main(["run", "--preset", str(bad), "--out", str(tmp_path / "r1")]) == 2
    assert "'x.mass' must be in" in capsys.readouterr().err
    assert not (tmp_path / "r1").exists()                  # nothing half-written
    with pytest.raises(SystemExit):
        main(["run", "--contour", "hexagon"])
    existing = tmp_path / "taken"
    existing.mkdir()
    assert main(["run", "--out", str(existing), "--rerun", "none"]) == 2
    assert "exists already" in capsys.readouterr().err
    assert list(existing.iterdir()) == []
