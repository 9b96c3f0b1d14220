"""Re-simulation: a recorded run's setpoints through another controller or preset."""
import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import Reader

from xy_stage_bringup.bag import BagError, read_messages
from xy_stage_bringup.batch import run_case
from xy_stage_bringup.cli import main
from xy_stage_bringup.presets import load_preset
from xy_stage_bringup.resim import resimulate
from xy_stage_bringup.runs import load_run

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from bag_tools import copy_bag_without  # noqa: E402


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


@pytest.mark.parametrize("controller", ["afsmc", "sgn"])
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
    import xy_stage_bringup.resim as resim

    def broken(*args, **kwargs):
        raise OSError("disk full")
    monkeypatch.setattr(resim, "write_trace_bag", broken)
    with pytest.raises(OSError, match="disk full"):
        resimulate(lockstep_run, out=tmp_path / "runs" / "what-if", rerun=False)
    assert list((tmp_path / "runs").iterdir()) == []
