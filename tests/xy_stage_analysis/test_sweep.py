"""Robustness sweeps: sampling, equality with the batch engine, executors, summary, CLI."""
import dataclasses
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from afsmc_controller.controller import CONTROLLER_NAMES
from xy_stage_analysis.batch import run_case
from xy_stage_analysis.presets import load_preset
from xy_stage_analysis.sweep import (SweepError, SweepSpec, dask_executor, local_executor,
                                    paired_wins, perturbed_plants, run_sweep, sample_scenarios,
                                    summarize)
from xy_stage_bringup.cli import build_parser
from xy_stage_bringup.cli.sweep import spec_from_args

ZERO = dict(mass_change=(0.0, 0.0), friction_change=(0.0, 0.0), load=(0.0, 0.0),
            disturbance_amplitude=(0.0, 0.0), disturbance_frequency=(0.0, 0.0),
            cross_coupling=(0.0, 0.0), encoder_resolutions=(0.0,))


@pytest.fixture(scope="module")
def preset(short_preset):
    return load_preset(short_preset)


@pytest.fixture(scope="module")
def serial_rows(preset):
    return run_sweep(preset, SweepSpec(scenarios=6, seed=3), progress=False, chunk_scenarios=2)


def test_sampling_is_deterministic_within_ranges_and_extendable():
    spec = SweepSpec(scenarios=200, seed=7)
    a, b = sample_scenarios(spec), sample_scenarios(spec)
    assert a == b
    assert sample_scenarios(dataclasses.replace(spec, seed=8)) != a
    assert sample_scenarios(dataclasses.replace(spec, scenarios=20)) == a[:20]   # a prefix
    for s in a:
        assert spec.mass_change[0] <= s.mass_change <= spec.mass_change[1]
        assert spec.friction_change[0] <= s.friction_change <= spec.friction_change[1]
        for axis in "xy":
            assert spec.load[0] <= getattr(s, f"load_{axis}") <= spec.load[1]
            assert 0.0 <= getattr(s, f"amplitude_{axis}") <= spec.disturbance_amplitude[1]
            f_low, f_high = spec.disturbance_frequency
            assert f_low <= getattr(s, f"frequency_{axis}") <= f_high
            c_low, c_high = spec.cross_coupling
            assert c_low <= getattr(s, f"cross_coupling_{axis}") <= c_high
        assert s.encoder_resolution in spec.encoder_resolutions
    assert [s.contour for s in a[:8]] == list(spec.contours) * 2
    # the draws fill the ranges (not stuck at one end) and use every encoder
    masses = np.array([s.mass_change for s in a])
    assert masses.min() < -0.4 and masses.max() > 0.4
    assert {s.encoder_resolution for s in a} == set(spec.encoder_resolutions)


def test_perturbed_plant_keeps_friction_ordered(preset):
    spec = SweepSpec(scenarios=50, seed=1)
    for scenario in sample_scenarios(spec):
        for plant, nominal in zip(perturbed_plants(preset, scenario),
                                  (preset.plant("x"), preset.plant("y"))):
            assert plant.coulomb_friction <= plant.static_friction
            ratio = (plant.mass + plant.mass_uncertainty) / (nominal.mass + nominal.mass_uncertainty)
            assert ratio == pytest.approx(1.0 + scenario.mass_change)
            assert plant.static_friction == pytest.approx(
                nominal.static_friction * (1.0 + scenario.friction_change))


def test_sweep_case_equals_run_case_with_the_same_plants(preset, serial_rows):
    spec = SweepSpec(scenarios=6, seed=3)
    scenarios = sample_scenarios(spec)
    assert len(serial_rows) == spec.runs == 6 * len(CONTROLLER_NAMES)
    assert [(r["scenario"], r["controller"]) for r in serial_rows] == [
        (i, c) for i in range(6) for c in spec.controllers]
    for row in serial_rows[::4]:
        scenario = scenarios[row["scenario"]]
        assert row["contour"] == scenario.contour
        expected = run_case(preset, scenario.contour, row["controller"],
                            *perturbed_plants(preset, scenario)).metrics
        assert {k: row[k] for k in expected} == expected          # bit-identical


@pytest.mark.parametrize("kind", ["processes", "threads"])
def test_parallel_equals_serial(preset, serial_rows, kind):
    with local_executor(2, kind, preset) as executor:
        rows = run_sweep(preset, SweepSpec(scenarios=6, seed=3), executor, progress=False,
                         chunk_scenarios=1)
    assert rows == serial_rows


def test_zero_perturbation_is_the_nominal_batch_case(preset):
    spec = SweepSpec(scenarios=4, seed=0, **ZERO)
    for scenario in sample_scenarios(spec):
        assert perturbed_plants(preset, scenario) == (preset.plant("x"), preset.plant("y"))
    for row in run_sweep(preset, spec, progress=False):
        expected = run_case(preset, row["contour"], row["controller"]).metrics
        assert {k: row[k] for k in expected} == expected


def test_summary_percentiles_on_a_known_array():
    rows = [{"scenario": i, "controller": c, "ATE_um": float(v), "TV_A_per_s": 2.0 * v}
            for c in ("sgn", "afsmc") for i, v in enumerate(np.random.default_rng(0).permutation(
                np.arange(1, 101)))]
    summary = summarize(rows, metrics=("ATE_um", "TV_A_per_s"))
    assert [s["controller"] for s in summary] == ["sgn", "afsmc"]
    sgn = summary[0]
    assert sgn["runs"] == 100
    assert sgn["ATE_um"]["median"] == pytest.approx(50.5)
    assert sgn["ATE_um"]["p95"] == pytest.approx(95.05)      # linear: 1 + 0.95 * 99
    assert sgn["ATE_um"]["worst"] == 100.0
    assert rows[sgn["ATE_um"]["worst_scenario"]]["ATE_um"] == 100.0
    assert sgn["TV_A_per_s"]["p95"] == pytest.approx(190.1)


def test_paired_wins_compare_controllers_on_the_same_scenario():
    ate = {0: (1.0, 2.0), 1: (3.0, 2.0), 2: (1.0, 5.0), 3: (2.0, 2.0)}   # scenario: (a, b)
    rows = [{"scenario": i, "controller": c, "ATE_um": v[k]}
            for i, v in ate.items() for k, c in enumerate("ab")]
    wins = paired_wins(rows, "ATE_um")
    assert wins["a"]["b"] == pytest.approx(2.5 / 4)       # two wins, one tie
    assert wins["b"]["a"] == pytest.approx(1.5 / 4)


def test_dask_cluster_on_loopback_gives_the_same_rows(preset, serial_rows, tmp_path):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                                  protocol="tcp://", host="127.0.0.1",
                                  dashboard_address=None,
                                  local_directory=str(tmp_path)) as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        assert all(w.startswith("tcp://127.0.0.1:") for w in cluster.scheduler.workers)
        with dask_executor(cluster.scheduler_address, timeout=20, preset=preset) as executor:
            rows = run_sweep(preset, SweepSpec(scenarios=6, seed=3), executor, progress=False,
                             chunk_scenarios=2)
    assert rows == serial_rows


@pytest.mark.parametrize("changes, message", [
    (dict(scenarios=0), "positive integer"),
    (dict(scenarios=-3), "positive integer"),
    (dict(controllers=("sgn", "pid")), "unknown controller pid"),
    (dict(contours=("square",)), "unknown contour square"),
    (dict(mass_change=(-1.0, 0.5)), "mass_change"),
    (dict(load=(0.5, -0.5)), "low <= high"),
    (dict(encoder_resolutions=()), "encoder_resolutions"),
    (dict(seed=-1), "seed: a non-negative integer"),
])
def test_bad_spec_is_a_clear_error(changes, message):
    with pytest.raises(SweepError, match=message):
        SweepSpec(**changes)


def test_unreachable_scheduler_is_a_clear_error():
    with pytest.raises(SweepError, match=r"cannot reach the Dask scheduler at tcp://127.0.0.1:1"):
        with dask_executor("tcp://127.0.0.1:1", timeout=0.5):
            pass


def test_bad_scheduler_timeout_is_a_clear_error():
    for timeout in (-1.0, 0.0, float("inf"), float("nan")):
        with pytest.raises(SweepError, match="positive number of seconds"):
            with dask_executor("tcp://127.0.0.1:1", timeout=timeout):
                pass


def test_a_malformed_scheduler_address_prints_only_the_error(short_preset):
    """A half-built Dask client is closed at once: nothing is printed after the error
    (it used to say 'Exception ignored in Client.__del__ ... TimeoutError' at exit)."""
    done = subprocess.run(
        [sys.executable, "-m", "xy_stage_bringup.cli", "sweep", "--preset", str(short_preset),
         "--scenarios", "2", "--scheduler", "bogus", "--scheduler-timeout", "2",
         "--no-progress"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert lines[-1].startswith("xystage: error: cannot reach the Dask scheduler at bogus")
    assert "Exception ignored" not in done.stderr and "Traceback" not in done.stderr


def sweep_args(argv):
    return build_parser().parse_args(["sweep", *argv])


def sweep_cli(argv):
    """``xystage sweep ARGV`` as the command line runs it (errors handled by cli.main)."""
    from xy_stage_bringup.cli import main
    return main(["sweep", *argv])


def test_cli_writes_json_plot_and_summary(short_preset, tmp_path, capsys):
    out = tmp_path / "sweep"
    assert sweep_cli(["--preset", str(short_preset), "--scenarios", "3", "--workers", "1",
                      "--controllers", "afsmc,sgn", "--out", str(out), "--no-progress"]) == 0
    document = json.loads((out / "sweep.json").read_text())
    assert document["runs"] == 6 and len(document["cases"]) == 6
    assert [s["controller"] for s in document["summary"]] == ["afsmc", "sgn"]
    assert document["spec"]["mass_change"] == [-0.5, 0.5]
    assert (out / "sweep.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    summary_md = (out / "summary.md").read_text()
    assert "ATE_um median / p95 / worst" in summary_md and "Paired, same scenarios" in summary_md
    assert set(document["paired_wins"]["ATE_um"]) == {"afsmc", "sgn"}
    assert "6 runs in" in capsys.readouterr().out
    # an existing folder is never overwritten
    assert sweep_cli(["--preset", str(short_preset), "--scenarios", "1", "--workers", "1",
                      "--out", str(out), "--no-progress"]) == 2
    assert "never overwritten" in capsys.readouterr().err


def test_cli_bad_input(short_preset, capsys):
    for argv in (["--scenarios", "0"], ["--controllers", "pid"], ["--workers", "-1"]):
        with pytest.raises(SystemExit) as exc:
            sweep_cli(argv)
        assert exc.value.code == 2
    assert "unknown controller pid" in capsys.readouterr().err
    assert sweep_cli(["--preset", str(short_preset), "--scenarios", "1", "--no-progress",
                      "--scheduler", "tcp://127.0.0.1:1", "--scheduler-timeout", "0.5"]) == 2
    assert "cannot reach the Dask scheduler" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:            # a true mass of zero: refused at once
        sweep_cli(["--preset", str(short_preset), "--mass-change", "1.0", "--no-progress"])
    assert exc.value.code == 2
    assert "expected a number in [0, 1) for --mass-change" in capsys.readouterr().err


@pytest.mark.parametrize("argv, message", [
    (["--workers", str(os.cpu_count() or 1), "--scheduler", "tcp://127.0.0.1:1"],
     "not allowed with argument --workers"),           # even at the default worker count
    (["--scheduler-timeout", "-1"], "positive number of seconds"),
    (["--scheduler-timeout=-1"], "positive number of seconds"),
    (["--scheduler-timeout", "inf"], "positive number of seconds"),
    (["--encoder-resolutions=-1e-6"], "encoder steps in [0, 1] m"),
    (["--disturbance-frequency", "5,0.5"], "LO,HI in Hz with 0 <= LO <= HI"),
    (["--disturbance-frequency", "2"], "LO,HI in Hz with 0 <= LO <= HI"),
])
def test_cli_rejects_bad_options_with_a_clear_message(argv, message, capsys):
    with pytest.raises(SystemExit) as exc:
        sweep_args(argv)
    assert exc.value.code == 2
    assert message in capsys.readouterr().err


def test_cli_rejects_a_local_executor_with_a_scheduler(short_preset, capsys):
    assert sweep_cli(["--preset", str(short_preset), "--executor", "threads",
                      "--scheduler", "tcp://127.0.0.1:1", "--no-progress"]) == 2
    assert "--executor chooses the local workers" in capsys.readouterr().err


def test_disturbance_frequency_flag_sets_the_drawn_range():
    spec = spec_from_args(sweep_args(["--scenarios", "50", "--disturbance-frequency", "1,2"]))
    assert spec.disturbance_frequency == (1.0, 2.0)
    frequencies = [getattr(s, f"frequency_{a}") for s in sample_scenarios(spec) for a in "xy"]
    assert 1.0 <= min(frequencies) and max(frequencies) <= 2.0
    assert spec_from_args(sweep_args([])).disturbance_frequency == SweepSpec.disturbance_frequency


def test_cli_workers_default_to_the_cpu_count(short_preset, capsys):
    assert sweep_cli(["--preset", str(short_preset), "--scenarios", "1", "--controllers", "sat",
                      "--executor", "threads", "--no-progress"]) == 0
    count = os.cpu_count() or 1
    where = f"{count} local threads" if count > 1 else "this process (serial)"
    assert f"runs on {where}" in capsys.readouterr().err


# --- bounded before anything is drawn; every flag checked; a full disk -------------------


from support.disk_tools import fill, no_space_on_fsync, tiny_tmpfs  # noqa: E402


def test_a_sweep_beyond_the_memory_budget_is_refused_with_the_estimate():
    from afsmc_controller.controller import CONTROLLER_NAMES
    from xy_stage_analysis.sweep import MEMORY_BUDGET, estimated_memory, max_scenarios
    laws = len(CONTROLLER_NAMES)                       # the default: every law
    with pytest.raises(SweepError) as info:
        SweepSpec(scenarios=10 ** 9)
    need = estimated_memory(10 ** 9, laws)
    assert f"would need ~{need / 1e9:.3g} GB of memory" in str(info.value)
    assert f"at most {max_scenarios(laws)} scenarios" in str(info.value)
    largest = max_scenarios(laws)
    assert estimated_memory(largest, laws) <= MEMORY_BUDGET < estimated_memory(largest + 1, laws)
    SweepSpec(scenarios=largest)                        # the largest one that fits is fine
    with pytest.raises(SweepError, match="at most"):
        SweepSpec(scenarios=largest + 1)
    assert max_scenarios(1) > max_scenarios(3)          # fewer rows per scenario


def test_cli_refuses_a_huge_sweep_at_once(short_preset, capsys, monkeypatch):
    import xy_stage_analysis.sweep as sweep

    def started(*args, **kwargs):
        raise AssertionError("the sweep started")
    monkeypatch.setattr(sweep, "warm_up", started)
    assert sweep_cli(["--preset", str(short_preset), "--scenarios", "30000000"]) == 2
    assert "would need ~" in capsys.readouterr().err


@pytest.mark.parametrize("argv, message", [
    (["--load", "inf"], "number in [0, 10000] N for --load"),
    (["--load", "nan"], "number in [0, 10000] N for --load"),
    (["--load=-0.5"], "number in [0, 10000] N for --load"),
    (["--disturbance-amplitude", "2e4"], "for --disturbance-amplitude"),
    (["--cross-coupling", "11"], "number in [0, 10] for --cross-coupling"),
    (["--mass-change", "nan"], "number in [0, 1) for --mass-change"),
    (["--friction-change", "1.5"], "number in [0, 1] for --friction-change"),
    (["--disturbance-frequency", "0,2e4"], "LO <= HI <= 10000"),
    (["--encoder-resolutions", "0,1e-6,0"], "each encoder step once"),
    (["--seed=-1"], "expected a non-negative integer"),
    (["--seed", "1.5"], "expected a non-negative integer"),
    (["--scheduler-timeout", "1e9"], "at most 3600"),
    (["--contours", "star,star"], "contour star given twice"),
    (["--controllers", "afsmc,sgn,afsmc"], "controller afsmc given twice"),
])
def test_cli_checks_every_flag(argv, message, capsys):
    with pytest.raises(SystemExit) as exc:
        sweep_args(argv)
    assert exc.value.code == 2
    assert message in capsys.readouterr().err


def test_cli_refuses_more_workers_than_the_machine_can_use(short_preset, capsys):
    assert sweep_cli(["--preset", str(short_preset), "--workers", "100000"]) == 2
    assert f"at most {4 * (os.cpu_count() or 1)} on this machine" in capsys.readouterr().err


def test_cli_checks_the_contours_and_out_before_the_warm_up(make_preset, tmp_path, capsys,
                                                           monkeypatch):
    import xy_stage_analysis.sweep as sweep

    def started(*args, **kwargs):
        raise AssertionError("the sweep started")
    monkeypatch.setattr(sweep, "warm_up", started)
    shifted = make_preset(name="shifted")
    shifted.write_text(shifted.read_text().replace("    offset_x: 0.0 ", "    offset_x: 0.2 "))
    assert sweep_cli(["--preset", str(shifted), "--scenarios", "2", "--no-progress"]) == 2
    assert "contour star spans x = 200.000" in capsys.readouterr().err
    (tmp_path / "a-file").write_text("")
    assert sweep_cli(["--scenarios", "2", "--out", str(tmp_path / "a-file" / "sweep"),
                      "--no-progress"]) == 2
    assert "a-file is not a folder" in capsys.readouterr().err


def run_tiny_sweep(preset, out):
    return sweep_cli(["--preset", str(preset), "--scenarios", "2", "--workers", "1",
                      "--controllers", "afsmc,sgn", "--out", str(out), "--no-progress"])


def test_a_full_disk_leaves_no_sweep_folder(short_preset, tmp_path, capsys, monkeypatch):
    no_space_on_fsync(monkeypatch)
    out = tmp_path / "deep" / "sweep"
    assert run_tiny_sweep(short_preset, out) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == f"xystage: error: {out}: no space left on device; nothing was written"
    assert list(tmp_path.iterdir()) == []               # nor the parent made for it
    (tmp_path / "empty").mkdir()
    assert run_tiny_sweep(short_preset, tmp_path / "empty") == 1
    assert list((tmp_path / "empty").iterdir()) == []   # an empty folder stays empty


def test_a_full_tmpfs_leaves_nothing_and_a_roomy_one_gets_everything(short_preset, tmp_path,
                                                                     capsys):
    with tiny_tmpfs(tmp_path / "disk", size="64k") as disk:
        assert run_tiny_sweep(short_preset, disk) == 1          # the mount point itself
        assert "no space left on device" in capsys.readouterr().err
        assert os.listdir(disk) == []
    with tiny_tmpfs(tmp_path / "disk", size="2m") as disk:
        fill(disk)
        assert run_tiny_sweep(short_preset, disk / "sweep") == 1
        assert os.listdir(disk) == ["filler"]
        os.unlink(disk / "filler")
        assert run_tiny_sweep(short_preset, disk / "sweep") == 0
        assert sorted(os.listdir(disk / "sweep")) == ["summary.md", "sweep.json", "sweep.png"]
        assert json.loads((disk / "sweep" / "sweep.json").read_text())["summary"]


def test_a_toolpath_in_the_sweep_runs_in_turn_with_the_contours(preset):
    from support.toolpaths import slot_path, toolpath_of
    toolpath = toolpath_of(slot_path(size=0.001, feed=0.004), 0.4, preset.sample_time)
    carrying = preset.carrying(toolpath)
    spec = SweepSpec(scenarios=4, seed=2, contours=("circle",), toolpaths=("slot",),
                     controllers=("sat", "afsmc"))
    assert [s.contour for s in sample_scenarios(spec)] == ["circle", "slot"] * 2
    # in worker processes too: the toolpath travels inside the preset, no file needed
    with local_executor(2, "processes", carrying) as executor:
        rows = run_sweep(carrying, spec, executor, progress=False, chunk_scenarios=1)
    scenarios = sample_scenarios(spec)
    for row in rows:
        scenario = scenarios[row["scenario"]]
        expected = run_case(carrying, scenario.contour, row["controller"],
                            *perturbed_plants(carrying, scenario)).metrics
        assert {k: row[k] for k in expected} == expected
    only = SweepSpec(scenarios=2, contours=(), toolpaths=("slot",))
    assert only.paths == ("slot",)
    with pytest.raises(SweepError, match="the name of a contour"):
        SweepSpec(scenarios=2, contours=(), toolpaths=("star",))
