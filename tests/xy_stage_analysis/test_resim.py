"""Re-simulation: a recorded run's setpoints through another controller or preset."""
import json
import shutil
import sys

import numpy as np
import pytest
from rosbags.rosbag2 import Reader

from xy_stage_analysis.bag import BagError, read_messages
from xy_stage_analysis.batch import run_case
from xy_stage_bringup.cli import main
from xy_stage_analysis.presets import load_preset
from xy_stage_analysis.resim import resimulate
from xy_stage_analysis.runs import load_run

from support.bag_tools import copy_bag_without, rechunk_mcap


def fields(bag, topic, names):
    return [tuple(np.atleast_1d(getattr(m, n)).tolist() for n in names)
            for t, _, m in read_messages(bag, {topic}) if t == topic]


def test_same_controller_and_preset_reproduces_the_recorded_run(lockstep_run, tmp_path):
    summary = resimulate(lockstep_run, out=tmp_path / "again", rerun=False)
    source = json.loads((lockstep_run / "summary.json").read_text())
    for key in ("ATE_um", "TESD_um", "contour_error_um", "TV_A_per_s", "HF_mA", "samples"):
        assert summary[key] == source[key] == summary["source_metrics"][key], key
    new, old = tmp_path / "again" / "bag", lockstep_run / "bag"
    for topic, names in (("/joint_states", ("position", "velocity", "effort")),
                         ("/x/command", ("tick", "current", "force")),
                         ("/y/controller_state", ("tick", "e", "e_dot", "s", "f_hat", "g_hat",
                                                  "u_switch", "current")),
                         ("/setpoint", ("tick", "x", "vy", "ay", "contour", "last"))):
        assert fields(new, topic, names) == fields(old, topic, names), topic
    stamps = lambda bag: [(t, s) for t, s, _ in read_messages(bag, {"/joint_states", "/clock"})]
    assert stamps(new) == stamps(old)


@pytest.mark.parametrize("controller", ["afsmc", "sgn", "sat_phi", "pid_ff"])
def test_another_controller_gives_the_batch_case(lockstep_run, short_preset, tmp_path, controller):
    summary = resimulate(lockstep_run, controller=controller, out=tmp_path / controller,
                         rerun=False)
    batch = run_case(load_preset(short_preset), "circle", controller)
    assert summary["controller"] == controller and summary["mode"] == "resim"
    assert {k: summary[k] for k in batch.metrics} == batch.metrics
    run = load_run(tmp_path / controller)           # a run folder like any other
    assert run.kind == "resim" and run.metrics["ATE_um"] == batch.metrics["ATE_um"]
    with Reader(tmp_path / controller / "bag") as reader:   # rosbags reads it on its own
        assert reader.message_count > 0


def test_resim_on_a_sensing_preset_publishes_the_readings(lockstep_run, tmp_path):
    from stage_contract import topics
    summary = resimulate(lockstep_run, preset="realistic", controller="pid_ff",
                         out=tmp_path / "realistic", rerun=False)
    assert summary["controller"] == "pid_ff" and np.isfinite(summary["ATE_um"])
    states = [m for _, _, m in read_messages(tmp_path / "realistic" / "bag", {topics.JOINT_STATES})]
    position = np.array([list(m.position) for m in states])
    velocity = np.array([list(m.velocity) for m in states])
    np.testing.assert_allclose(position / 1e-7, np.round(position / 1e-7), atol=1e-6)   # encoder
    # as the stage publishes it: the backward difference of the reading
    np.testing.assert_allclose(velocity[1:], np.diff(position, axis=0) / 1e-3, rtol=1e-9,
                               atol=1e-12)


def test_another_preset_keeps_the_recorded_path(lockstep_run, tmp_path):
    summary = resimulate(lockstep_run, preset="tuned", out=tmp_path / "tuned", rerun=False)
    assert summary["preset"] == "tuned" and "contour_error_um" in summary
    assert summary["ATE_um"] != summary["source_metrics"]["ATE_um"]
    params = load_preset(tmp_path / "tuned" / "params.yaml")
    assert params.nodes["/stage"]["x.current_loop"] is True
    assert params.nodes["/planner"] == load_run(lockstep_run).preset.nodes["/planner"]


def test_bad_sources_are_clear_errors(lockstep_run, tmp_path, capsys):
    with pytest.raises(BagError, match="no such run folder or bag"):
        resimulate(tmp_path / "nothing")
    with pytest.raises(BagError, match="exists already"):
        resimulate(lockstep_run, out=lockstep_run)
    # a bag with gaps in its setpoints
    gappy = copy_bag_without(lockstep_run / "bag", tmp_path / "gappy", "/setpoint",
                             drop=lambda m: m.tick in (5, 6))
    with pytest.raises(BagError, match=r"the setpoints skip ticks \(4..7\)"):
        resimulate(gappy, preset=lockstep_run / "params.yaml", out=tmp_path / "g")
    no_setpoints = copy_bag_without(lockstep_run / "bag", tmp_path / "nosp", "/setpoint")
    with pytest.raises(BagError, match=r"missing topic\(s\) /setpoint"):
        resimulate(no_setpoints, out=tmp_path / "n")
    assert not (tmp_path / "g").exists() and not (tmp_path / "n").exists()
    assert main(["resim", str(tmp_path / "nothing")]) == 2
    assert "no such run folder or bag" in capsys.readouterr().err
    shutil.rmtree(tmp_path / "gappy")


def test_a_failure_half_way_leaves_nothing(lockstep_run, tmp_path, monkeypatch):
    import xy_stage_analysis.resim as resim
    from xy_stage_analysis.outputs import WriteFailed

    def broken(*args, **kwargs):
        raise OSError("disk full")
    monkeypatch.setattr(resim, "write_trace_bag", broken)
    with pytest.raises(WriteFailed, match="disk full"):
        resimulate(lockstep_run, out=tmp_path / "runs" / "what-if", rerun=False)
    assert list(tmp_path.iterdir()) == []         # runs/, made for it, is removed too


CUT_FRACTIONS = [0.2 + 0.8 * i / 20 for i in range(20)]     # 20 cuts from 20 % to 96 %


def test_a_cut_source_is_resimulated_over_the_ticks_it_recorded(lockstep_run, tmp_path, capsys):
    # where a cut falls among the messages depends on the bag's bytes, which differ between
    # machines: cut the same recording at many points and require equality at every one
    source = tmp_path / "cut"
    shutil.copytree(lockstep_run, source)
    (source / "summary.json").unlink()                 # as a killed run leaves it
    mcap = next((source / "bag").glob("*.mcap"))
    rechunk_mcap(next((lockstep_run / "bag").glob("*.mcap")), tmp_path / "whole.mcap",
                 chunk_size=8_192)
    data = (tmp_path / "whole.mcap").read_bytes()
    full = load_run(lockstep_run).metrics
    seen_ticks = set()
    for fraction in CUT_FRACTIONS:
        mcap.write_bytes(data[:int(len(data) * fraction)])
        out = tmp_path / f"again-{fraction:.2f}"
        summary = resimulate(source, out=out, rerun=False)
        assert "the source bag is cut" in summary["note"], fraction
        assert "the source bag is cut" in capsys.readouterr().err
        # same parameters and controller over the same ticks: the recorded numbers come back
        for key in ("ATE_um", "TESD_um", "TV_A_per_s", "HF_mA", "ticks"):
            assert summary[key] == summary["source_metrics"][key], (fraction, key)
        # a shorter window, or (a cut among the last messages, after the last tick: how many
        # diagnostics follow it depends on wall time) the whole one
        assert summary["ticks"] <= full["ticks"], fraction
        if summary["ticks"] < full["ticks"]:
            assert summary["ATE_um"] != full["ATE_um"], fraction
        seen_ticks.add(summary["ticks"])
        shutil.rmtree(out)
    assert len(seen_ticks) >= 10           # the cuts really fell in different places


def test_resim_folder_is_readable_like_a_run_folder(lockstep_run, tmp_path):
    import os
    import stat
    resimulate(lockstep_run, out=tmp_path / "again", rerun=False)
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE((tmp_path / "again").stat().st_mode) == 0o777 & ~umask


def test_sigterm_during_resim_leaves_nothing(lockstep_run, tmp_path):
    import signal
    import subprocess
    import sys
    import time
    process = subprocess.Popen([sys.executable, "-m", "xy_stage_bringup.cli", "resim",
                                str(lockstep_run), "--out", str(tmp_path / "runs" / "x")],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not (tmp_path / "runs").is_dir():
        time.sleep(0.005)            # the work folder appears once the simulation has run
    process.send_signal(signal.SIGTERM)
    out, err = process.communicate(timeout=30)
    listing = list((tmp_path / "runs").iterdir()) if (tmp_path / "runs").is_dir() else []
    if process.returncode == 0:      # it finished before the signal came: a whole folder
        assert [p.name for p in listing] == ["x"]
    else:
        assert process.returncode == 130 and "interrupted; nothing was written" in err, err
        assert listing == []


# --- a full disk --------------------------------------------------------------------------

from support.disk_tools import fill, no_space_on_fsync, tiny_tmpfs  # noqa: E402


def test_a_full_disk_is_one_line_and_leaves_nothing(lockstep_run, tmp_path, capsys,
                                                    monkeypatch):
    no_space_on_fsync(monkeypatch)                  # summary.json, the last file written
    out = tmp_path / "runs" / "what-if"
    assert main(["resim", str(lockstep_run), "--out", str(out), "--rerun", "none"]) == 1
    assert capsys.readouterr().err.strip().splitlines()[-1] == (
        f"xystage: error: {out}: no space left on device; nothing was written")
    assert list(tmp_path.iterdir()) == []


def test_a_full_disk_while_the_recording_is_written_leaves_nothing(lockstep_run, tmp_path,
                                                                  monkeypatch):
    """The recording is made in memory and written whole (Rerun's own file writer could
    hang once the disk was full): a full disk there is one error, and nothing is left."""
    import errno
    import os

    import xy_stage_analysis.rerun_sink as rerun_sink
    from xy_stage_analysis.outputs import WriteFailed

    def full(path, data):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
    monkeypatch.setattr(rerun_sink, "write_bytes_atomic", full)
    with pytest.raises(WriteFailed, match="no space left on device"):
        resimulate(lockstep_run, out=tmp_path / "x", rerun=True)
    assert list(tmp_path.iterdir()) == []


def test_a_real_full_tmpfs_leaves_nothing(lockstep_run, tmp_path):
    import os
    import subprocess
    with tiny_tmpfs(tmp_path / "disk", size="2m") as disk:
        for leave in (0, 100_000, 400_000):     # at the bag, inside it, before the recording
            filler = fill(disk, leave=leave)
            done = subprocess.run([sys.executable, "-m", "xy_stage_bringup.cli", "resim",
                                   str(lockstep_run), "--out", str(disk / "runs" / "x")],
                                  capture_output=True, text=True, timeout=300)
            assert done.returncode == 1, (leave, done.stderr)
            assert done.stderr.strip().splitlines()[-1] == (
                f"xystage: error: {disk / 'runs' / 'x'}: no space left on device; nothing "
                "was written")
            assert os.listdir(disk) == ["filler"]
            os.unlink(filler)
