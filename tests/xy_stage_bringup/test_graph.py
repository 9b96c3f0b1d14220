"""The ROS 2 graph, started for real (DDS on loopback, a domain of this test session)."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from afsmc_controller.controller import CONTROLLER_NAMES
from stage_contract import topics
from xy_stage_bringup.bag import read_messages, recorded_topics
from xy_stage_bringup.batch import COLUMN, run_case
from xy_stage_bringup.metrics import tracking_metrics
from xy_stage_bringup.graph import RunError, RunOptions, run_graph
from xy_stage_bringup.presets import load_preset

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from bag_tools import assert_one_wall_clock_time_base  # noqa: E402


def graph_run(preset_path, out, controller="afsmc", contour="star", **kwargs):
    kwargs.setdefault("progress", False)
    opts = RunOptions(preset=load_preset(preset_path), contour=contour, controller=controller,
                      out=out, **kwargs)
    return run_graph(opts)


def joint_positions(bag):
    return np.array([list(msg.position) for topic, _, msg in read_messages(bag, {topics.JOINT_STATES})])


def commands(bag):
    """The current commands of the bag, (ticks, 2): x, y."""
    wanted = {topics.command_topic(a) for a in topics.AXES}
    rows = {}
    for topic, _, msg in read_messages(bag, wanted):
        rows.setdefault(int(msg.tick), {})[topic.split("/")[1]] = msg.current
    return np.array([[rows[k]["x"], rows[k]["y"]] for k in sorted(rows)])


@pytest.fixture(scope="module")
def lockstep_runs(short_preset, tmp_path_factory):
    base = tmp_path_factory.mktemp("runs")
    return {c: (graph_run(short_preset, base / c, controller=c), base / c)
            for c in CONTROLLER_NAMES}


@pytest.fixture(scope="module")
def sensing_runs(sensing_preset, tmp_path_factory):
    """Every law on a stage with 0.1 um encoders, seeded noise and a delay, on the observer."""
    base = tmp_path_factory.mktemp("sensing_runs")
    return {c: (graph_run(sensing_preset, base / c, controller=c, rerun=None), base / c)
            for c in CONTROLLER_NAMES}


@pytest.mark.parametrize("controller", CONTROLLER_NAMES)
def test_graph_with_noise_and_observer_reproduces_the_batch_engine(sensing_runs, sensing_preset,
                                                                   controller):
    summary, out = sensing_runs[controller]
    assert summary["outcome"] == "finished", summary
    preset = load_preset(sensing_preset)
    batch = run_case(preset, "star", controller)
    expected = batch.trace[:, [COLUMN["meas_x"], COLUMN["meas_y"]]]
    graph = joint_positions(out / "bag")
    assert graph.shape == expected.shape
    np.testing.assert_array_equal(graph, expected)           # the same noise, bit for bit
    np.testing.assert_array_equal(commands(out / "bag"),
                                  batch.trace[:, [COLUMN["u_x"], COLUMN["u_y"]]])
    assert not np.array_equal(expected, batch.trace[:, [COLUMN["x"], COLUMN["y"]]])
    # a recording sees the readings, not the true stage: its metrics are the batch trace's
    # measured on the readings
    measured = tracking_metrics(batch.trace[:, 1:3], expected, batch.trace[:, 9:11],
                                preset.sample_time, preset.contour("star"))
    for key in ("ATE_um", "TV_A_per_s", "contour_error_um"):
        assert summary[key] == pytest.approx(measured[key], rel=1e-12)


@pytest.mark.parametrize("controller", CONTROLLER_NAMES)
def test_lockstep_graph_reproduces_the_batch_engine(lockstep_runs, short_preset, controller):
    summary, out = lockstep_runs[controller]
    assert summary["outcome"] == "finished", summary
    batch = run_case(load_preset(short_preset), "star", controller)
    graph = joint_positions(out / "bag")
    expected = batch.trace[:, [COLUMN["meas_x"], COLUMN["meas_y"]]]
    assert graph.shape == expected.shape
    np.testing.assert_array_equal(graph, expected)           # bit for bit
    for key in ("ATE_um", "TESD_um", "TV_A_per_s", "HF_mA", "contour_error_um"):
        assert summary[key] == pytest.approx(batch.metrics[key], rel=1e-12)


def test_lockstep_bag_has_one_message_per_tick_per_topic(lockstep_runs):
    summary, out = lockstep_runs["afsmc"]
    ticks = summary["ticks"] + 1
    counts = {}
    stamps = {}
    for topic, timestamp, _msg in read_messages(out / "bag"):
        counts[topic] = counts.get(topic, 0) + 1
        stamps.setdefault(topic, []).append(timestamp)
    for topic, _ in recorded_topics():
        if topic == topics.DIAGNOSTICS:
            assert counts[topic] >= 1
            continue
        assert counts.get(topic) == ticks, topic
        assert stamps[topic] == [k * 1_000_000 for k in range(ticks)], topic


def test_bag_opens_with_mcap_ros2_support(lockstep_runs):
    from mcap_ros2.reader import read_ros2_messages
    _, out = lockstep_runs["sat"]
    (mcap_file,) = (out / "bag").glob("*.mcap")
    commands = [m.ros_msg for m in read_ros2_messages(str(mcap_file), topics=["/x/command"])]
    assert len(commands) == 301
    assert [c.tick for c in commands] == list(range(301))
    assert all(np.isfinite(c.current) for c in commands)


def test_run_folder_and_summary(lockstep_runs):
    summary, out = lockstep_runs["afsmc"]
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk == summary
    for key in ("ATE_um", "TESD_um", "TV_A_per_s", "HF_mA", "contour_error_um", "ticks", "mode",
                "rtf", "bag"):
        assert key in summary
    assert summary["mode"] == "lockstep" and summary["ticks"] == 300
    assert (out / "params.yaml").is_file() and (out / "recording.rrd").stat().st_size > 0


def test_rerun_recording_holds_every_tick(lockstep_runs):
    import rerun.chunk
    _, out = lockstep_runs["sgn"]
    rows = {}
    for chunk in rerun.chunk.RrdReader(out / "recording.rrd").stream():
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    for entity in ("/xy/stage/actual", "/position/x", "/current/x", "/tracking_error/y",
                   "/adaptation/s/x", "/contour_error"):
        assert rows[entity] - (entity != "/xy/stage/actual") == 301, entity   # + static style


def test_same_config_gives_the_same_bag(lockstep_runs, short_preset, tmp_path):
    _, first = lockstep_runs["afsmc"]
    graph_run(short_preset, tmp_path / "again", controller="afsmc")

    def content(bag):
        return [(t, ts, repr(m)) for t, ts, m in read_messages(bag)
                if t not in (topics.DIAGNOSTICS, "/x/controller_state", "/y/controller_state")]

    assert content(first / "bag") == content(tmp_path / "again" / "bag")


def test_existing_output_is_never_overwritten(lockstep_runs, short_preset):
    _, out = lockstep_runs["afsmc"]
    before = (out / "summary.json").read_text()
    with pytest.raises(RunError, match="exists already"):
        graph_run(short_preset, out)
    assert (out / "summary.json").read_text() == before


@pytest.mark.flaky(reruns=2, reruns_delay=1)   # wall-clock timing on a shared VM
def test_one_process_per_node_gives_the_same_trajectory(short_preset, tmp_path):
    summary = graph_run(short_preset, tmp_path / "multi", controller="sat", processes=True,
                        rerun=None)
    assert summary["outcome"] == "finished", summary
    batch = run_case(load_preset(short_preset), "star", "sat")
    np.testing.assert_array_equal(joint_positions(tmp_path / "multi" / "bag"),
                                  batch.trace[:, [COLUMN["meas_x"], COLUMN["meas_y"]]])


@pytest.mark.flaky(reruns=2, reruns_delay=1)   # wall-clock timing on a shared VM
def test_realtime_run_reports_timing(short_preset, tmp_path):
    summary = graph_run(short_preset, tmp_path / "rt", controller="afsmc", mode="realtime",
                        rerun=None)
    assert summary["outcome"] == "finished", summary
    rt = summary["realtime"]
    assert rt["ticks"] == 500                         # 200 lead ticks + 300 of the contour
    assert 500 < rt["tick_rate_hz"] < 1100
    assert rt["latency_p50_us"] is not None and rt["latency_p50_us"] > 0
    assert summary["max_error_um"] < 5000.0           # it tracks, if less well than lockstep
    assert_one_wall_clock_time_base(tmp_path / "rt" / "bag")



@pytest.mark.flaky(reruns=2, reruns_delay=1)   # wall-clock timing on a shared VM
def test_sigint_leaves_a_readable_bag(tmp_path):
    env = dict(os.environ)
    out = tmp_path / "interrupted"
    process = subprocess.Popen([sys.executable, "-m", "xy_stage_bringup.cli", "run",
                                "--contour", "circle", "--out", str(out), "--rerun", "none"],
                               env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not list(out.glob("bag/*.mcap")):
        time.sleep(0.2)
    time.sleep(1.5)
    process.send_signal(signal.SIGINT)
    stdout, stderr = process.communicate(timeout=60)
    assert process.returncode == 1, stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["outcome"] == "interrupted by SIGINT"
    states = joint_positions(out / "bag")
    assert 100 < len(states) < 10001
    assert summary["ticks"] > 0


@pytest.mark.flaky(reruns=2, reruns_delay=1)   # wall-clock timing on a shared VM
def test_missing_node_is_reported(short_preset, tmp_path, monkeypatch):
    from xy_stage_bringup import graph
    modules = dict(graph.NODE_MODULES)
    del modules["/y/controller"]
    monkeypatch.setattr(graph, "NODE_MODULES", modules)
    monkeypatch.setattr(graph, "CONNECT_TIMEOUT", 4.0)
    summary = graph_run(short_preset, tmp_path / "missing", processes=True, rerun=None)
    assert summary["outcome"].startswith("failed: the graph did not connect")
    assert "/y/command" in summary["outcome"]


@pytest.mark.flaky(reruns=2, reruns_delay=1)   # wall-clock timing on a shared VM
def test_killed_node_is_reported_and_the_bag_stays_readable(tmp_path):
    """Kill -9 one controller process mid-run: the run says so and the bag stays readable."""
    import psutil
    out = tmp_path / "killed"
    process = subprocess.Popen([sys.executable, "-m", "xy_stage_bringup.cli", "run",
                                "--contour", "window", "--processes", "--out", str(out),
                                "--rerun", "none"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    victim = None
    while time.monotonic() < deadline and victim is None:
        time.sleep(0.2)
        bags = list(out.glob("bag/*.mcap"))
        if bags and bags[0].stat().st_size > 300_000:       # the run is under way
            for child in psutil.Process(process.pid).children():
                if "afsmc_controller.controller_node" in " ".join(child.cmdline()) \
                        and "__ns:=/y" in child.cmdline():
                    victim = child
    assert victim is not None
    time.sleep(1.0)
    victim.kill()
    stdout, stderr = process.communicate(timeout=60)
    assert process.returncode == 1
    summary = json.loads((out / "summary.json").read_text())
    assert summary["outcome"].startswith("node died: /y/controller exited with code -9")
    assert len(joint_positions(out / "bag")) > 100


def test_lockstep_fault_ends_the_run_with_the_reason(short_preset, tmp_path):
    text = short_preset.read_text().replace(
        "      static_friction: 0.24\n",
        "      static_friction: 0.24\n      following_error_limit: 1.0e-9\n")
    preset = tmp_path / "tight.yaml"
    preset.write_text(text)
    start = time.monotonic()
    summary = graph_run(preset, tmp_path / "fault", rerun=None, progress=True, timeout=120)
    # the stage faults at once (zero current) and the run goes on to its end, reporting it
    assert summary["fault"].startswith("following error on axis x"), summary
    assert time.monotonic() - start < 60                # ended, not timed out
    positions = joint_positions(tmp_path / "fault" / "bag")
    assert len(positions) == 301 and np.all(positions == positions[0])   # it never moved
