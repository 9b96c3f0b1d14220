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


# --- full disk ----------------------------------------------------------------------------

import errno  # noqa: E402
import os  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from disk_tools import fill, no_space_on_fsync, tiny_tmpfs  # noqa: E402


def test_batch_json_on_a_full_disk_is_one_line_and_leaves_the_old_file(short_preset, tmp_path,
                                                                        capsys, monkeypatch):
    out = tmp_path / "table.json"
    out.write_text("an earlier table\n")
    no_space_on_fsync(monkeypatch)
    assert main(["batch", "--preset", str(short_preset), "--contours", "star",
                 "--controllers", "afsmc", "--json", str(out)]) == 1
    err = capsys.readouterr().err
    assert err == f"xystage: error: {out}: no space left on device; nothing was written\n"
    assert out.read_text() == "an earlier table\n"          # never a cut or empty file
    assert sorted(p.name for p in tmp_path.iterdir()) == ["table.json"]


def test_batch_json_on_a_real_full_tmpfs(short_preset, tmp_path):
    with tiny_tmpfs(tmp_path / "disk") as disk:
        fill(disk)
        done = subprocess.run([sys.executable, "-m", "xy_stage_bringup.cli", "batch",
                               "--preset", str(short_preset), "--contours", "star",
                               "--controllers", "afsmc", "--json", str(disk / "t.json")],
                              capture_output=True, text=True, timeout=300)
        assert done.returncode == 1, done.stderr
        assert done.stderr.strip().splitlines() == [
            f"xystage: error: {disk / 't.json'}: no space left on device; nothing was written"]
        assert sorted(os.listdir(disk)) == ["filler"]           # no 0-byte t.json


def test_standard_output_on_a_full_disk_is_one_line(tmp_path):
    with tiny_tmpfs(tmp_path / "disk") as disk:
        fill(disk)
        with open(disk / "listing.txt", "w") as stdout:
            done = subprocess.run([sys.executable, "-m", "xy_stage_bringup.cli", "presets"],
                                  stdout=stdout, stderr=subprocess.PIPE, text=True, timeout=120)
        assert done.returncode == 1, done.stderr
        assert done.stderr.strip().splitlines() == [
            f"xystage: error: standard output ({disk / 'listing.txt'}): no space left on device"]


def test_no_space_anywhere_is_one_line_and_exit_1(monkeypatch, capsys):
    import xy_stage_bringup.presets as presets

    def full():
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), "/somewhere/file")
    monkeypatch.setattr(presets, "available_presets", full)
    assert main(["presets"]) == 1
    assert capsys.readouterr().err == "xystage: error: /somewhere/file: no space left on device\n"


# --- every value checked before the work starts -------------------------------------------

def test_batch_refuses_a_name_given_twice(capsys):
    for option, value in (("--contours", "star,circle,star"), ("--controllers", "sgn,sgn")):
        with pytest.raises(SystemExit) as info:
            main(["batch", option, value])
        assert info.value.code == 2
        assert "given twice; name each" in capsys.readouterr().err


def test_batch_refuses_a_contour_outside_the_travel_before_any_case(make_preset, capsys):
    path = make_preset()
    path.write_text(path.read_text().replace("    offset_x: 0.0 ", "    offset_x: 0.2 "))
    assert main(["batch", "--preset", str(path), "--contours", "star,circle"]) == 2
    captured = capsys.readouterr()
    assert "contour star spans x = 200.000 .. " in captured.err
    assert "outside the travel of axis x (x.travel_min -130 mm .. x.travel_max 130 mm)" \
        in captured.err
    assert captured.out == ""                           # no case ran


@pytest.mark.parametrize("target, message", [
    ("/dev/null", "exists and is not a regular file"),
    ("/proc/xystage.json", "cannot write in /proc"),
])
def test_batch_json_that_cannot_be_written_is_refused_first(target, message, capsys):
    assert main(["batch", "--contours", "star", "--json", target]) == 2
    captured = capsys.readouterr()
    assert message in captured.err and captured.out == ""
    assert Path("/dev/null").is_char_device()           # never replaced by a file


@pytest.mark.parametrize("argv, message", [
    (["--port", "70000"], "expected a port 0-65535"),
    (["--port", "-1"], "expected a port 0-65535"),
    (["--port", "80.5"], "expected a port 0-65535"),
    (["--port", "0", "--duration", "nan"], "finite number of seconds above 0"),
    (["--port", "0", "--duration", "inf"], "finite number of seconds above 0"),
    (["--port", "0", "--duration", "0"], "finite number of seconds above 0"),
    (["--port", "0", "--duration=-5"], "finite number of seconds above 0"),
    (["--port", "0", "--command-timeout=-1"], "above 0 and at most 3600"),
    (["--port", "0", "--command-timeout", "0"], "above 0 and at most 3600"),
    (["--port", "0", "--command-timeout", "nan"], "above 0 and at most 3600"),
    (["--port", "0", "--command-timeout", "1e6"], "above 0 and at most 3600"),
    (["--port", "0", "--drive-id", "a-drive-id-of-17-c"], "1-16 printable ASCII"),
    (["--port", "0", "--drive-id", ""], "1-16 printable ASCII"),
    (["--port", "0", "--drive-id", "achse-ü"], "1-16 printable ASCII"),
    (["--port", "0", "--contour", "hexagon"], "invalid choice: 'hexagon'"),
])
def test_drive_emulator_options_are_checked(argv, message, capsys):
    with pytest.raises(SystemExit) as info:
        main(["drive-emulator", *argv])
    assert info.value.code == 2
    assert message in capsys.readouterr().err


def test_drive_emulator_port_in_use_is_one_line(capsys):
    import socket
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1]
        assert main(["drive-emulator", "--port", str(port), "--duration", "0.1"]) == 2
    assert capsys.readouterr().err == (f"xystage: error: cannot bind udp://127.0.0.1:{port} "
                                       "(Address already in use)\n")


@pytest.mark.parametrize("argv, message", [
    (["--drive", "udp://127.0.0.1:70000"], "bad port in drive address"),
    (["--drive", "tcp://127.0.0.1:5000"], "must look like udp://HOST:PORT"),
    (["--drive", "udp://:5000"], "no host in drive address"),
    (["--drive-id", "x" * 17], "1-16 printable ASCII"),
])
def test_conformance_options_are_checked(argv, message, capsys):
    with pytest.raises(SystemExit) as info:
        main(["conformance", *argv])
    assert info.value.code == 2
    assert message in capsys.readouterr().err


def test_replay_refuses_a_topic_given_twice(tmp_path, capsys):
    with pytest.raises(SystemExit) as info:
        main(["replay", str(tmp_path), "--topics", "/setpoint,/clock,/setpoint"])
    assert info.value.code == 2
    assert "topic /setpoint given twice" in capsys.readouterr().err


def test_resim_out_is_checked_before_the_bag_is_read(tmp_path, capsys, monkeypatch):
    import xy_stage_bringup.resim as resim

    def started(*args, **kwargs):
        raise AssertionError("the re-simulation started")
    monkeypatch.setattr(resim, "resimulate", started)
    (tmp_path / "taken").mkdir()
    (tmp_path / "a-file").write_text("")
    for out, message in ((tmp_path / "taken", "exists already"),
                         (tmp_path / "a-file" / "run", "a-file is not a folder")):
        with pytest.raises(SystemExit) as info:
            main(["resim", str(tmp_path / "run"), "--out", str(out)])
        assert info.value.code == 2
        assert message in capsys.readouterr().err
