"""Runs as data: a recorded run folder or bag reads into the batch layout with the batch's numbers."""
import json
import shutil

import numpy as np
import pytest

from xy_stage_analysis.bag import BagError
from xy_stage_analysis.batch import COLUMN, column, run_case
from xy_stage_analysis.presets import load_preset
from xy_stage_analysis.runs import load_run

from support.bag_tools import copy_bag_without, rewrite_bag


def test_run_folder_equals_the_batch_case(lockstep_run, short_preset):
    run = load_run(lockstep_run)
    batch = run_case(load_preset(short_preset), "circle", "sat")
    assert (run.contour, run.controller, run.kind) == ("circle", "sat", "lockstep")
    assert run.trace.shape == batch.trace.shape
    for name in ("t", "ref_x", "ref_y", "x", "y", "u_x", "u_y", "s_x", "f_hat_y", "u_p_x"):
        assert np.array_equal(run.column(name), batch.column(name)), name
    assert {k: run.metrics[k] for k in batch.metrics} == batch.metrics
    summary = json.loads((lockstep_run / "summary.json").read_text())
    assert run.metrics["ATE_um"] == summary["ATE_um"]


def test_bare_bag_needs_the_right_preset_for_the_contour_error(lockstep_run, short_preset):
    with_preset = load_run(lockstep_run / "bag", short_preset)
    assert "contour_error_um" in with_preset.metrics and not with_preset.note
    assumed = load_run(lockstep_run / "bag")          # reference: another circle
    assert "contour_error_um" not in assumed.metrics
    assert "reference preset" in assumed.note and "not the path in the bag" in assumed.note
    assert assumed.metrics["ATE_um"] == with_preset.metrics["ATE_um"]


def test_sample_time_mismatch_and_missing_things_are_errors(lockstep_run, short_preset, tmp_path):
    slow = tmp_path / "slow.yaml"
    slow.write_text(load_preset("reference").path.read_text().replace(
        "sample_time: 0.001", "sample_time: 0.002"))
    with pytest.raises(BagError, match="recorded at Ts = 1 ms but the slow preset has Ts = 2 ms"):
        load_run(lockstep_run / "bag", slow)
    with pytest.raises(BagError, match="no such run folder or bag"):
        load_run(tmp_path / "nothing")
    broken = tmp_path / "run"
    shutil.copytree(lockstep_run, broken)
    (broken / "params.yaml").unlink()
    with pytest.raises(BagError, match="cannot tell the run's parameters: no params.yaml"):
        load_run(broken)                         # and no preset called 'short' to fall back on
    assert load_run(broken, short_preset).metrics == load_run(lockstep_run).metrics


def test_trace_columns_the_bag_lacks_are_nan(lockstep_run):
    run = load_run(lockstep_run)
    # effort / Kt: the current carried up to t_k, i.e. the command of tick k-1 for an
    # ideal current source (and 0 before the first command)
    assert not np.isnan(run.column("iq_x")).any()
    assert run.column("iq_x")[0] == 0.0
    assert np.allclose(run.column("iq_x")[1:], run.column("u_x")[:-1], rtol=1e-12, atol=0)
    assert not np.isnan(column(run.trace, "g_hat_x")).any()


def test_states_missed_at_the_start_keep_the_contour_time(lockstep_run, short_preset, tmp_path):
    """A real-time stage may miss its first ticks: t still counts from the first setpoint."""
    bag = copy_bag_without(lockstep_run / "bag", tmp_path / "late", "/joint_states",
                           drop=lambda m: m.header.stamp.nanosec < 3_000_000)   # ticks 0-2
    run = load_run(bag, short_preset)
    full = load_run(lockstep_run)
    assert run.column("t")[0] == pytest.approx(3e-3)
    assert np.array_equal(run.column("x"), full.column("x")[3:])
    assert "contour_error_um" in run.metrics
    assert run.metrics["missing_ticks"] == 3 and "3 tick(s) have no state" in run.note


def test_a_killed_run_folder_is_still_read(lockstep_run, tmp_path):
    """kill -9 on the run: params.yaml and bag/bag.mcap, no summary.json, no metadata.yaml."""
    killed = tmp_path / "killed"
    shutil.copytree(lockstep_run, killed)
    (killed / "summary.json").unlink()
    (killed / "bag" / "metadata.yaml").unlink()
    run = load_run(killed)
    assert "no summary.json" in run.note and "no metadata.yaml" in run.note
    assert (run.kind, run.contour, run.controller) == ("lockstep", "circle", "sat")
    assert run.metrics == load_run(lockstep_run).metrics


def test_joint_states_of_other_tools(lockstep_run, short_preset, tmp_path):
    """Joints in another order are found by name; no velocity is NaN; unknown joints fail."""
    from support.bag_tools import rewrite_bag

    def swapped(msg):
        msg.name = ["y", "x"]
        msg.position = msg.position[::-1].copy()
        msg.velocity = np.zeros(0)
        return msg
    bag = rewrite_bag(lockstep_run / "bag", tmp_path / "swapped", "/joint_states", swapped)
    run, full = load_run(bag, short_preset), load_run(lockstep_run)
    assert np.array_equal(run.column("x"), full.column("x"))
    assert np.isnan(run.column("vx")).all()
    assert run.metrics["ATE_um"] == full.metrics["ATE_um"]

    def renamed(msg):
        msg.name = ["joint_a", "joint_b"]
        return msg
    bag = rewrite_bag(lockstep_run / "bag", tmp_path / "renamed", "/joint_states", renamed)
    with pytest.raises(BagError, match=r"cannot find the joints \['x', 'y'\]"):
        load_run(bag, short_preset)


def test_a_cut_recording_ends_at_the_last_tick_every_axis_answered():
    from xy_stage_analysis.runs import ticks_before_the_cut
    ticks = [0, 1, 2, 3, 4]
    commands = {"x": {0: 0.1, 1: 0.2, 2: 0.3, 3: 0.4}, "y": {0: 0.1, 1: 0.2, 2: 0.3}}
    assert ticks_before_the_cut(ticks, commands) == [0, 1, 2]
    assert ticks_before_the_cut(ticks, {"x": {0: 1.0}, "y": {}}) == []


def test_non_finite_positions_are_named_and_left_out(lockstep_run, tmp_path, capsys):
    import math
    import re

    from xy_stage_bringup.cli import main

    bad_ticks = {40, 41, 42, 100}

    def poison(msg):
        tick = round((msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec) / 1e6)
        if tick in bad_ticks:
            msg.position = msg.position.copy()
            msg.position[0] = math.nan if tick != 100 else math.inf
        return msg

    folder = tmp_path / "poisoned"
    shutil.copytree(lockstep_run, folder, ignore=shutil.ignore_patterns("bag"))
    rewrite_bag(lockstep_run / "bag", folder / "bag", "/joint_states", poison)
    run = load_run(folder)
    whole = load_run(lockstep_run)
    assert run.metrics["non_finite_ticks"] == len(bad_ticks)
    assert run.metrics["ticks"] == whole.metrics["ticks"] - len(bad_ticks)
    assert all(math.isfinite(v) for v in run.metrics.values())
    assert "4 tick(s) with non-finite values (/joint_states position x; the first at " \
           "t = 0.040 s)" in run.note
    # the metrics are those of the finite ticks: the error of the others is left out
    keep = ~np.isin(np.arange(whole.trace.shape[0]), sorted(bad_ticks))
    error = np.hypot(*(whole.trace[keep][1:, COLUMN[r]] - whole.trace[keep][1:, COLUMN[a]]
                       for r, a in (("ref_x", "x"), ("ref_y", "y"))))
    assert run.metrics["ATE_um"] == pytest.approx(error.mean() * 1e6, rel=1e-12)
    assert main(["report", str(folder), "--out", str(tmp_path / "report")]) == 0
    printed = capsys.readouterr().out + (tmp_path / "report" / "report.md").read_text()
    assert not re.search(r"\bnan\b", printed, re.I) and "non-finite values" in printed
