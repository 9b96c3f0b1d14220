"""The xystage command line: batch table, JSON schema, and clear errors."""
import errno
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from xy_stage_bringup.cli import main
from xy_stage_drive.auth import load_key

from support.disk_tools import fill, no_space_on_fsync, tiny_tmpfs


def test_batch_prints_the_table_and_writes_json(tmp_path, capsys):
    out = tmp_path / "table.json"
    assert main(["batch", "--preset", "reference", "--contours", "star,circle",
                 "--controllers", "afsmc,sgn", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "ATE E_M [µm]" in text and "TESD E_STD [µm]" in text and "circle" in text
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
    assert exit_code(["run", "--out", str(existing), "--rerun", "none"]) == 2
    assert "exists already" in capsys.readouterr().err
    assert list(existing.iterdir()) == []


def exit_code(argv) -> int:
    """main()'s exit code, whether it returns it or argparse exits."""
    try:
        return main(argv)
    except SystemExit as exc:
        return exc.code


@pytest.fixture
def no_ros(monkeypatch):
    """Fail the test if a run would start: bad input must be refused before that."""
    from xy_stage_bringup import graph

    def refuse(opts):
        raise AssertionError(f"the run started: {opts}")
    monkeypatch.setattr(graph, "run_graph", refuse)


@pytest.mark.parametrize("options, message", [
    (["--timeout", "-1"], "--timeout: -1 must be a finite number of seconds > 0"),
    (["--timeout", "0"], "--timeout: 0 must be a finite number of seconds > 0"),
    (["--timeout", "nan"], "--timeout: nan must be a finite"),
    (["--timeout", "inf"], "--timeout: inf must be a finite"),
    (["--timeout", "soon"], "--timeout: 'soon' is not a number of seconds"),
    (["--drive-timeout", "0"], "--drive-timeout: 0 must be a finite"),
    (["--drive-timeout", "nan"], "--drive-timeout: nan must be a finite"),
    (["--drive-timeout", "20"], "outside the bridge's 0.001..10 s"),
    (["--rt-priority", "100"], "--rt-priority: expected a real-time priority 1-99"),
    (["--rt-priority", "fifo"], "--rt-priority: expected a real-time priority 1-99"),
    (["--rerun", "/dev/null/x"], "'/dev/null/x': give file, none, spawn, or a viewer URL"),
    (["--rerun", "http://127.0.0.1:9876/proxy"], "give file, none, spawn"),
    (["--rerun", "rerun+http://127.0.0.1:9876"], "give file, none, spawn"),
    (["--rerun", "rerun+http://:9876/proxy"], "give file, none, spawn"),
    (["--rerun", "rerun+http://127.0.0.1:99999/proxy"], "give file, none, spawn"),
    (["--drive", "tcp://127.0.0.1:5"], "drive address must look like udp://HOST:PORT"),
    (["--drive", "udp://127.0.0.1:0"], "bad port in drive address"),
    (["--drive-id", ""], "expected 1-16 printable ASCII characters"),
    (["--domain-id", "-1"], "--domain-id: -1 is outside 0..232"),
    (["--domain-id", "233"], "--domain-id: 233 is outside 0..232"),
    (["--domain-id", "300"], "--domain-id: 300 is outside 0..232"),
    (["--domain-id", "seven"], "--domain-id: 'seven' is not a whole number"),
    (["--discovery-range", "MOON"], "--discovery-range: invalid choice"),
    (["--mode", "fast"], "--mode: invalid choice"),
])
def test_run_refuses_a_bad_option_before_anything_starts(tmp_path, capsys, no_ros, options,
                                                         message):
    out = tmp_path / "run"
    assert exit_code(["run", "--out", str(out), *options]) == 2
    err = capsys.readouterr().err
    assert f"xystage run: error: argument {message}" in err or message in err, err
    assert err.strip().splitlines()[-1].startswith("xystage run: error:")
    assert "Traceback" not in err
    assert list(tmp_path.iterdir()) == []                 # nothing written


@pytest.mark.parametrize("options, message", [
    (["--drive-id", "lab-x"], "--drive-id only apply to a networked drive"),
    (["--drive-timeout", "0.5"], "--drive-timeout only apply to a networked drive"),
    (["--drive", "udp://127.0.0.1:47800", "--drive-id", "x"], "use --mode realtime"),
    (["--drive", "udp://127.0.0.1:47800", "--mode", "realtime"], "needs --drive-id"),
])
def test_run_refuses_options_that_do_not_go_together(tmp_path, capsys, no_ros, options,
                                                     message):
    assert exit_code(["run", "--out", str(tmp_path / "run"), *options]) == 2
    err = capsys.readouterr().err
    assert err.strip().splitlines() == [err.strip().splitlines()[0]]       # one line
    assert err.startswith("xystage run: error:") and message in err, err
    assert list(tmp_path.iterdir()) == []


def test_run_out_must_be_a_new_folder_in_a_writable_place(tmp_path, capsys, no_ros,
                                                         monkeypatch):
    a_file = tmp_path / "file"
    a_file.write_text("")
    assert exit_code(["run", "--out", str(a_file / "run")]) == 2
    assert f"{a_file} is not a folder" in capsys.readouterr().err
    import tempfile
    real_mkdtemp = tempfile.mkdtemp

    def mkdtemp(*args, dir=None, **kwargs):       # root may write anywhere: pretend
        if dir is not None and Path(dir) == tmp_path:
            raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(dir))
        return real_mkdtemp(*args, dir=dir, **kwargs)
    monkeypatch.setattr(tempfile, "mkdtemp", mkdtemp)
    assert exit_code(["run", "--out", str(tmp_path / "deeper" / "run")]) == 2
    assert f"cannot write in {tmp_path} (Permission denied)" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]


@pytest.mark.parametrize("text", ["file", "none", "spawn", "rerun+http://127.0.0.1:9876/proxy",
                                  "rerun://localhost:9876/proxy", "rerun+https://viewer/proxy"])
def test_run_accepts_every_rerun_target_rerun_accepts(text):
    from xy_stage_bringup.cli.run import rerun_target
    assert rerun_target(text) == text


@pytest.mark.parametrize("value", ["-1", "233", "abc", " 300 "])
def test_run_refuses_a_bad_ros_domain_id_of_the_environment(tmp_path, capsys, no_ros,
                                                            monkeypatch, value):
    monkeypatch.setenv("ROS_DOMAIN_ID", value)
    assert exit_code(["run", "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("xystage run: error: ROS_DOMAIN_ID in the environment: ")
    assert len(err.strip().splitlines()) == 1
    assert list(tmp_path.iterdir()) == []


@pytest.fixture
def fake_run(monkeypatch):
    """run_graph replaced: records what the run would see, returns ``summary`` (a dict the
    test may change) as its summary."""
    import os

    from xy_stage_bringup import graph
    seen = {}
    summary = {"outcome": "finished", "reason": "", "bag": "b", "signal": None}

    def run(opts):
        seen.update(opts=opts, ROS_DOMAIN_ID=os.environ["ROS_DOMAIN_ID"],
                    range=os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"])
        return dict(summary)
    monkeypatch.setattr(graph, "run_graph", run)
    # isolate() sets these for the process: restore them after the test
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    return seen, summary


def test_run_uses_ros_domain_id_of_the_environment(tmp_path, capsys, fake_run, monkeypatch):
    seen, _ = fake_run
    monkeypatch.setenv("ROS_DOMAIN_ID", "17")
    assert main(["run", "--out", str(tmp_path / "a")]) == 0
    assert seen["ROS_DOMAIN_ID"] == "17"
    assert "ROS_DOMAIN_ID=17 (ROS_DOMAIN_ID of the environment)" in capsys.readouterr().err
    assert main(["run", "--out", str(tmp_path / "b"), "--domain-id", "18"]) == 0
    assert seen["ROS_DOMAIN_ID"] == "18"                 # --domain-id wins
    assert "ROS_DOMAIN_ID=18 (--domain-id)" in capsys.readouterr().err
    monkeypatch.setenv("ROS_DOMAIN_ID", "")              # empty is unset, as rcl reads it
    assert main(["run", "--out", str(tmp_path / "c")]) == 0
    assert "(a free one on this host)" in capsys.readouterr().err
    assert 100 <= int(seen["ROS_DOMAIN_ID"]) <= 230


def test_a_wider_discovery_range_warns(tmp_path, capsys, fake_run):
    seen, _ = fake_run
    assert main(["run", "--out", str(tmp_path / "a"), "--discovery-range", "SUBNET"]) == 0
    err = capsys.readouterr().err
    assert "xystage run: warning: --discovery-range SUBNET: discovery goes beyond this " \
           "machine" in err
    assert seen["range"] == "SUBNET"          # what the run (and its summary.json) records
    assert main(["run", "--out", str(tmp_path / "b")]) == 0
    assert "warning" not in capsys.readouterr().err


@pytest.mark.parametrize("outcome, signal_name, code", [
    ("finished", None, 0), ("faulted", None, 1), ("disabled", None, 1), ("failed", None, 1),
    ("timed_out", None, 1), ("node_died", None, 1), ("interrupted", "SIGINT", 130),
    ("finished", "SIGTERM", 130),           # a signal after the last tick: summary written
])
def test_run_exit_code_follows_the_outcome(tmp_path, capsys, fake_run, outcome, signal_name,
                                           code):
    _, summary = fake_run
    summary.update(outcome=outcome, signal=signal_name,
                   reason="" if outcome == "finished" else "why")
    assert main(["run", "--out", str(tmp_path / "a")]) == code
    out = capsys.readouterr().out
    assert out.startswith(f"outcome: {outcome}")


def test_a_faulted_run_never_reads_as_finished():
    from xy_stage_bringup.cli.run import format_summary
    text = format_summary({"outcome": "faulted", "reason": "stage fault at tick 3: following "
                           "error on axis x", "fault": "following error on axis x",
                           "fault_tick": 3, "bag": "b"})
    assert text.splitlines()[0] == ("outcome: faulted (stage fault at tick 3: following "
                                    "error on axis x)")
    assert "finished" not in text
    disabled = format_summary({"outcome": "disabled", "reason": "the stage was switched off "
                               "from outside at tick 120 (t = 0.120 s)", "fault": "",
                               "disabled_at_tick": 120, "bag": "b"})
    assert disabled.splitlines()[0].startswith("outcome: disabled (the stage was switched off")


def test_run_refused_on_a_domain_another_run_holds(tmp_path, capsys, monkeypatch):
    import os

    from xy_stage_bringup.ros_env import DomainInUse
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    held = DomainInUse(int(os.environ["ROS_DOMAIN_ID"]))
    assert held.held
    try:
        assert main(["run", "--out", str(tmp_path / "run"), "--rerun", "none"]) == 2
    finally:
        held.release()
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith(f"xystage: error: ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']} "
                              "is in use by another xystage run on this host")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("command", [["replay", "some.bag"], ["conformance"]])
@pytest.mark.parametrize("value", ["-1", "233"])
def test_every_domain_id_option_is_checked(capsys, command, value):
    assert exit_code([*command, "--domain-id", value]) == 2
    assert f"argument --domain-id: {value} is outside 0..232" in capsys.readouterr().err


def test_replay_refuses_a_bad_ros_domain_id_of_the_environment(capsys, monkeypatch):
    monkeypatch.setenv("ROS_DOMAIN_ID", "300")
    assert exit_code(["replay", "some.bag"]) == 2
    assert capsys.readouterr().err.strip() == (
        "xystage: error: ROS_DOMAIN_ID in the environment: 300 is outside 0..232: Fast DDS "
        "derives its ports from it (7400 + 250 x id must stay below 65536) and rcl reads a "
        "negative id as domain 0")


# --- full disk ----------------------------------------------------------------------------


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
    import xy_stage_analysis.presets as presets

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
    (["--port", "0", "--rt-priority", "100"], "real-time priority 1-99 (0: normal"),
    (["--port", "0", "--rt-priority", "-1"], "real-time priority 1-99 (0: normal"),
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
    import xy_stage_analysis.resim as resim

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


# --- one module per subcommand, registered one way ------------------------------------------

def test_every_subcommand_module_is_registered_with_the_same_parts():
    import xy_stage_bringup.cli as cli
    folder = Path(cli.__file__).parent
    modules = {p.stem for p in folder.glob("*.py")} - {"__init__", "__main__", "arguments"}
    assert {c.__name__.rsplit(".", 1)[1] for c in cli.SUBCOMMANDS} == modules
    names = [c.NAME for c in cli.SUBCOMMANDS]
    assert len(set(names)) == len(names)
    for command in cli.SUBCOMMANDS:
        assert isinstance(command.HELP, str) and command.HELP
        assert command.DESCRIPTION is None or isinstance(command.DESCRIPTION, str)
        assert callable(command.add_arguments) and callable(command.run)
    assert list(cli.build_parser()._subparsers._group_actions[0].choices) == names


def test_the_commands_without_ros_never_import_rclpy(short_preset, lockstep_run, tmp_path):
    """batch, presets, report, resim and sweep, one after the other in a fresh interpreter:
    none of them (nor ``xystage`` starting) imports rclpy."""
    preset = str(short_preset)
    commands = [
        ["batch", "--preset", preset, "--contours", "star", "--controllers", "sgn"],
        ["presets"],
        ["report", str(lockstep_run), "--quiet", "--out", str(tmp_path / "report")],
        ["resim", str(lockstep_run), "--controller", "sgn", "--out", str(tmp_path / "resim")],
        ["sweep", "--preset", preset, "--scenarios", "2", "--workers", "1", "--contours",
         "circle", "--controllers", "sgn", "--out", str(tmp_path / "sweep"), "--no-progress"],
    ]
    code = ("import sys; from xy_stage_bringup.cli import main\n"
            "assert 'rclpy' not in sys.modules, 'xystage imported rclpy at its start'\n"
            f"for argv in {commands!r}:\n"
            "    code = main(argv)\n"
            "    assert code == 0, (argv[0], code)\n"
            "    assert 'rclpy' not in sys.modules, f'xystage {argv[0]} imported rclpy'\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0, done.stderr
    assert "ATE E_M [µm]" in done.stdout
    assert (tmp_path / "report" / "report.md").is_file()
    assert (tmp_path / "resim" / "summary.json").is_file()
    assert (tmp_path / "sweep" / "sweep.json").is_file()


def test_drive_key_writes_a_private_key_once(tmp_path, capsys):
    path = tmp_path / "drive.key"
    assert main(["drive-key", str(path)]) == 0
    key = load_key(path)                                  # loads: 0600, 64 hex digits
    assert main(["drive-key", str(path)]) == 2
    assert "exists already" in capsys.readouterr().err
    assert load_key(path) == key                          # never overwritten
    assert main(["drive-key", str(tmp_path / "missing" / "k")]) == 2
    assert "folder does not exist" in capsys.readouterr().err


def test_run_refuses_a_start_outside_the_travel_before_anything_starts(tmp_path, capsys):
    assert main(["run", "--contour", "circle", "--start", "0.5,0",
                 "--out", str(tmp_path / "run")]) == 2
    assert "--start: the stage's position x = 500.000 mm is outside the travel" \
        in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("start, error", [("0.01", "give X,Y in metres"),
                                          ("0,inf", "X and Y must be finite")])
def test_run_refuses_a_start_that_is_not_a_position(tmp_path, capsys, start, error):
    with pytest.raises(SystemExit) as exit_:
        main(["run", "--start", start, "--out", str(tmp_path / "run")])
    assert exit_.value.code == 2 and error in capsys.readouterr().err


def test_run_start_places_only_the_simulated_stage(tmp_path, capsys):
    assert main(["run", "--mode", "realtime", "--drive", "udp://127.0.0.1:47999",
                 "--drive-id", "xy-emulator", "--start", "0,0",
                 "--out", str(tmp_path / "run")]) == 2
    assert "a networked drive is where it was left" in capsys.readouterr().err
