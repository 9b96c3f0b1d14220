"""``--key-file`` on drive-emulator, run and conformance, and where the emulator may bind:
bad input is one line and exit 2 before anything starts."""
import json
import os

import pytest

import xy_stage_drive.conformance as drive_conformance
import xy_stage_bringup.cli.drive_emulator as emulator_cli
from xy_stage_analysis.presets import load_preset
from xy_stage_bringup import graph
from xy_stage_bringup.cli import main
from xy_stage_drive import auth
from xy_stage_drive.emulator import DriveEmulator


@pytest.fixture
def key_file(tmp_path):
    path = tmp_path / "drive.key"
    auth.write_key_file(path)
    return path


@pytest.fixture
def bad_keys(tmp_path):
    """(path, what the error says) of key files that must be refused."""
    open_to_all = tmp_path / "open.key"
    auth.write_key_file(open_to_all)
    os.chmod(open_to_all, 0o644)
    short = tmp_path / "short.key"
    short.write_text("abcd\n")
    os.chmod(short, 0o600)
    return [(open_to_all, "accessible by group or others (mode 0644); chmod 600"),
            (short, "holds 64 hex digits"), (tmp_path / "nope.key", "no such key file")]


@pytest.fixture
def no_emulator(monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("the emulator started")
    monkeypatch.setattr(emulator_cli, "DriveEmulator", refuse)


def one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def test_a_bad_key_file_is_one_line_everywhere(bad_keys, capsys, no_emulator, monkeypatch,
                                               tmp_path):
    monkeypatch.setattr(graph, "run_graph", lambda opts: pytest.fail("the run started"))
    monkeypatch.setattr(drive_conformance, "run_conformance",
                        lambda *a, **k: pytest.fail("started"))
    for path, message in bad_keys:
        for argv, prefix in (
                (["drive-emulator", "--port", "0"], "xystage: error: --key-file: "),
                (["run", "--mode", "realtime", "--drive", "udp://127.0.0.1:47800",
                  "--drive-id", "x", "--out", str(tmp_path / "run")],
                 "xystage run: error: --key-file: "),
                (["conformance", "--drive", "udp://127.0.0.1:47800"],
                 "xystage conformance: error: --key-file: ")):
            assert main([*argv, "--key-file", str(path)]) == 2
            line = one_line(capsys.readouterr().err)
            assert line.startswith(prefix) and message in line, line
    assert not (tmp_path / "run").exists()


def test_a_key_file_only_goes_with_a_networked_drive(key_file, capsys, monkeypatch, tmp_path):
    monkeypatch.setattr(graph, "run_graph", lambda opts: pytest.fail("the run started"))
    assert main(["run", "--key-file", str(key_file), "--out", str(tmp_path / "run")]) == 2
    assert "--key-file only apply to a networked drive" in one_line(capsys.readouterr().err)
    assert main(["conformance", "--key-file", str(key_file)]) == 2
    assert "--key-file only applies to a networked drive" in one_line(capsys.readouterr().err)


def test_run_gives_the_key_file_to_the_bridge(key_file, capsys, monkeypatch, tmp_path):
    seen = {}

    def run(opts):
        seen["opts"] = opts
        return {"outcome": "finished", "reason": "", "bag": "b", "signal": None}
    monkeypatch.setattr(graph, "run_graph", run)
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.chdir(key_file.parent)
    assert main(["run", "--mode", "realtime", "--drive", "udp://127.0.0.1:47800",
                 "--drive-id", "xy-emulator", "--key-file", key_file.name,
                 "--out", str(tmp_path / "run")]) == 0
    opts = seen["opts"]
    assert opts.key_file == str(key_file)                  # absolute: child processes too
    stage = graph.resolved_parameters(opts)["/stage"]
    assert stage["key_file"] == str(key_file)


@pytest.mark.parametrize("host", ["0.0.0.0", "192.0.2.1"])
def test_the_emulator_refuses_a_non_loopback_host_without_a_key(host, capsys, no_emulator):
    assert main(["drive-emulator", "--port", "0", "--host", host]) == 2
    line = one_line(capsys.readouterr().err)
    assert line == (f"xystage: error: --host {host} is not a loopback address: a drive "
                    "reachable from the network needs --key-file (make one with `xystage "
                    "drive-key PATH`)")


def test_the_emulator_warns_on_any_non_loopback_bind_even_with_a_key(key_file, capsys):
    assert main(["drive-emulator", "--port", "0", "--host", "0.0.0.0", "--key-file",
                 str(key_file), "--duration", "0.05"]) == 0
    err = capsys.readouterr().err
    assert "xystage: warning: --host 0.0.0.0 binds beyond loopback" in err
    assert "key file " + str(key_file) in err


@pytest.mark.parametrize("host", ["127.0.0.1", "127.0.0.2", "localhost"])
def test_loopback_binds_need_no_key_and_no_warning(host, capsys):
    assert main(["drive-emulator", "--port", "0", "--host", host, "--duration", "0.05"]) == 0
    err = capsys.readouterr().err
    assert "binds beyond loopback" not in err and "the loopback key" in err


def test_the_emulator_uses_its_key(key_file):
    emu = DriveEmulator(dict(load_preset("reference").nodes["/stage"]), port=0,
                        key=auth.load_key(key_file))
    try:
        assert emu.sessions.key == auth.load_key(key_file) != auth.LOOPBACK_KEY
    finally:
        emu.close()


def test_the_emulator_ticks_under_sched_fifo_and_says_so(capsys):
    """Its loop runs as a drive's firmware would (SCHED_FIFO, --rt-priority, default 50);
    the statistics it prints at the end say what it ran under."""
    assert main(["drive-emulator", "--port", "0", "--duration", "0.05", "--rt-priority", "42"]) == 0
    captured = capsys.readouterr()
    scheduling = json.loads(captured.out)["scheduling"]
    if scheduling["refused"]:
        assert "real-time scheduling refused" in captured.err
        assert scheduling["policy"] == "SCHED_OTHER"
    else:
        assert (scheduling["policy"], scheduling["priority"]) == ("SCHED_FIFO", 42)
    assert os.sched_getscheduler(0) == os.SCHED_OTHER          # undone after the loop
