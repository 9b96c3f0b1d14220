"""The ROS 2 graph, started for real (DDS on loopback, a domain of this test session)."""
import errno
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
from stage_contract.runtime import DEFAULT_RT_PRIORITY, thread_scheduling
from xy_stage_analysis.bag import read_messages, recorded_topics
from xy_stage_analysis.batch import COLUMNS, columns, run_case
from xy_stage_analysis.metrics import tracking_metrics
from xy_stage_bringup.graph import RunError, RunOptions, run_graph
from xy_stage_analysis.presets import load_preset

from support.bag_tools import assert_one_wall_clock_time_base
from support.preset_files import write_short_preset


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
    expected = columns(batch.trace, "meas_x", "meas_y")
    graph = joint_positions(out / "bag")
    assert graph.shape == expected.shape
    np.testing.assert_array_equal(graph, expected)           # the same noise, bit for bit
    np.testing.assert_array_equal(commands(out / "bag"),
                                  columns(batch.trace, "u_x", "u_y"))
    assert not np.array_equal(expected, columns(batch.trace, "x", "y"))
    # a recording sees the readings, not the true stage: its metrics are the batch trace's
    # measured on the readings
    measured = tracking_metrics(columns(batch.trace, "ref_x", "ref_y"), expected,
                                columns(batch.trace, "u_x", "u_y"),
                                preset.sample_time, preset.contour("star"))
    for key in ("ATE_um", "TV_A_per_s", "contour_error_um"):
        assert summary[key] == pytest.approx(measured[key], rel=1e-12)


@pytest.mark.parametrize("controller", CONTROLLER_NAMES)
def test_lockstep_graph_reproduces_the_batch_engine(lockstep_runs, short_preset, controller):
    summary, out = lockstep_runs[controller]
    assert summary["outcome"] == "finished", summary
    batch = run_case(load_preset(short_preset), "star", controller)
    graph = joint_positions(out / "bag")
    expected = columns(batch.trace, "meas_x", "meas_y")
    assert graph.shape == expected.shape
    np.testing.assert_array_equal(graph, expected)           # bit for bit
    for key in ("ATE_um", "TESD_um", "TV_A_per_s", "HF_mA", "contour_error_um"):
        assert summary[key] == pytest.approx(batch.metrics[key], rel=1e-12)


def test_the_launcher_reads_the_drives_report_and_skips_bytes_it_cannot(short_preset,
                                                                        tmp_path):
    """Graph.on_diagnostics gets CDR bytes (a raw subscription): the drive's status
    (hardware_id xy_stage_sim) becomes the graph's report; another status, or bytes that
    are no DiagnosticArray, leave it as it was."""
    from stage_contract import cdr
    from xy_stage_analysis.presets import write_parameter_file
    from xy_stage_bringup.graph import Graph
    params = tmp_path / "params.yaml"
    write_parameter_file(params, {"/stage": {"mode": "lockstep"}})
    graph = Graph(RunOptions(preset=load_preset(short_preset), contour="star",
                             controller="afsmc", out=tmp_path / "run"), params)
    try:
        values = {"tick": 42, "mode": "lockstep", "enabled": False, "fault": "travel limit",
                  "finished": False, "fault_tick": 40, "disabled_at_tick": "", "ticks": 43}
        report = cdr.encode_diagnostics(5, [(0, "camera", "", "cam0", {"tick": 7}),
                                            (2, "xy_stage_sim: stage", "fault: travel limit",
                                             "xy_stage_sim", values)])
        graph.on_diagnostics(report)
        assert (graph.tick, graph.fault, graph.fault_tick, graph.finished) == \
            (42, "travel limit", 40, False)
        assert (graph.report.level, graph.report.message, graph.report.statistics) == \
            (2, "fault: travel limit", {"ticks": 43})
        for unreadable in (b"", report[:-1], b"\x00\x00" + report[2:], bytes(64)):
            graph.on_diagnostics(unreadable)
        graph.on_diagnostics(cdr.encode_diagnostics(6, [(0, "camera", "", "cam0", {"tick": 9})]))
        assert (graph.tick, graph.fault_tick) == (42, 40)
    finally:
        graph.shutdown()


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


def test_every_recorded_message_is_what_the_batch_engine_computes(lockstep_runs, short_preset):
    """The nodes write their messages as CDR bytes (stage_contract.cdr): read back with
    rosbags' own deserialiser, every field of every per-tick message is the batch
    engine's value of that tick (or the fixed name, frame and flag it must be)."""
    summary, out = lockstep_runs["afsmc"]
    preset = load_preset(short_preset)
    trace = run_case(preset, "star", "afsmc").trace
    n = summary["ticks"]
    kt = {a: preset.nodes["/stage"][f"{a}.force_constant"] for a in topics.AXES}
    kt_law = {a: preset.nodes[f"/{a}/controller"]["force_constant"] for a in topics.AXES}
    seen = {}
    for topic, timestamp, msg in read_messages(out / "bag"):
        if topic == topics.DIAGNOSTICS:
            continue
        k = timestamp // 1_000_000
        seen.setdefault(topic, []).append(k)
        row = dict(zip(COLUMNS, trace[k]))
        if topic == topics.CLOCK:
            assert (msg.clock.sec, msg.clock.nanosec) == divmod(timestamp, 1_000_000_000)
            continue
        assert (msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec,
                msg.header.frame_id) == (timestamp, ""), topic
        if topic == topics.JOINT_STATES:
            assert list(msg.name) == ["x", "y"]
            assert list(msg.position) == [row["meas_x"], row["meas_y"]]
            assert list(msg.effort) == pytest.approx([kt["x"] * row["iq_x"],
                                                      kt["y"] * row["iq_y"]], rel=1e-15)
            assert all(np.isfinite(msg.velocity))
        elif topic == topics.SETPOINT:
            assert (msg.tick, msg.contour, msg.last) == (k, "star", k == n)
            assert (msg.x, msg.y) == (row["ref_x"], row["ref_y"])
        else:
            axis = topic.split("/")[1]
            assert msg.tick == k and msg.current == row[f"u_{axis}"], topic
            if topic == topics.command_topic(axis):
                assert msg.force == kt_law[axis] * msg.current
            else:
                assert (msg.axis, msg.controller, msg.reference) == (axis, "afsmc",
                                                                     row[f"ref_{axis}"])
                assert (msg.s, msg.f_hat, msg.g_hat, msg.u_switch) == tuple(
                    row[f"{name}_{axis}"] for name in ("s", "f_hat", "g_hat", "u_p"))
                assert msg.theta_f_norm >= 0 and msg.theta_g_norm > 0 and msg.compute_time > 0
    assert seen == {t: list(range(n + 1)) for t, _ in recorded_topics()
                    if t != topics.DIAGNOSTICS}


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
    assert summary["outcome"] == "finished" and summary["reason"] == ""
    assert summary["fault"] == "" and summary["disabled_at_tick"] is None
    # the tick cost, from the first state's answers until the bag was complete: within the
    # run's wall time (which counts from the enable; the first answers may come a little
    # before the launcher starts its clock)
    assert 0 < summary["lockstep_tick_us"] * summary["ticks"] / 1e6 < summary["wall_time_s"] + 0.5
    assert "bag_incomplete" not in summary
    assert summary["ROS_DOMAIN_ID"] == os.environ["ROS_DOMAIN_ID"]
    assert summary["discovery_range"] == "LOCALHOST"
    assert summary["rrd"] == str(out / "recording.rrd") and "rrd_skipped" not in summary
    assert (out / "params.yaml").is_file() and (out / "recording.rrd").stat().st_size > 0
    assert sorted(p.name for p in out.iterdir()) == ["bag", "params.yaml", "recording.rrd",
                                                     "summary.json"]   # no temporary left


def test_rerun_recording_holds_every_tick(lockstep_runs):
    import rerun.chunk
    _, out = lockstep_runs["sgn"]
    rows = {}
    for chunk in rerun.chunk.RrdReader(out / "recording.rrd").stream():
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    for entity in ("/xy/stage/actual", "/position/x", "/current/x", "/tracking_error/y",
                   "/adaptation/s/x", "/contour_error"):
        assert rows[entity] - (entity != "/xy/stage/actual") == 301, entity   # + static style


def bag_content(bag):
    """Every message of a lockstep bag but those with wall-clock fields (diagnostics, a
    controller state's compute time), topic by topic in order."""
    by_topic = {}
    for t, ts, m in read_messages(bag):
        if t not in (topics.DIAGNOSTICS, "/x/controller_state", "/y/controller_state"):
            by_topic.setdefault(t, []).append((ts, repr(m)))
    return by_topic


def test_same_config_gives_the_same_bag(lockstep_runs, short_preset, tmp_path):
    _, first = lockstep_runs["afsmc"]
    graph_run(short_preset, tmp_path / "again", controller="afsmc")
    assert bag_content(first / "bag") == bag_content(tmp_path / "again" / "bag")


def test_an_outside_subscriber_hears_what_the_nodes_hand_each_other(short_preset, tmp_path):
    """In one process the nodes deliver their messages to each other without DDS
    (local_delivery); each still goes out on DDS: a typed subscriber of another context,
    as `ros2 topic echo` is, hears the messages the bag holds."""
    import threading

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import JointState
    from stage_contract.ros import topic_qos
    from stage_interfaces.msg import AxisCommand, ContourSetpoint

    context = rclpy.Context()
    rclpy.init(context=context)
    observer = rclpy.create_node("observer", context=context)
    heard = {topics.JOINT_STATES: [], topics.command_topic("x"): [], topics.SETPOINT: []}
    for topic, kind in zip(heard, (JointState, AxisCommand, ContourSetpoint)):
        observer.create_subscription(kind, topic, heard[topic].append, topic_qos(topic))
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(observer)
    done = threading.Event()

    def spin():
        while not done.is_set():
            executor.spin_once(timeout_sec=0.02)

    spinner = threading.Thread(target=spin)
    spinner.start()
    try:
        summary = graph_run(short_preset, tmp_path / "run", controller="sat", rerun=None)
    finally:
        done.set()
        spinner.join()
        executor.shutdown()
        observer.destroy_node()
        rclpy.shutdown(context=context)
    assert summary["outcome"] == "finished", summary
    in_bag = {topic: {} for topic in heard}
    for topic, stamp, msg in read_messages(tmp_path / "run" / "bag", set(heard)):
        in_bag[topic][stamp] = msg
    for topic, messages in heard.items():
        assert messages, f"nothing heard on {topic}"
        for msg in messages:
            stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            recorded = in_bag[topic][stamp]
            if topic == topics.JOINT_STATES:
                assert list(msg.position) == list(recorded.position)
            elif topic == topics.SETPOINT:
                assert (msg.tick, msg.x, msg.y) == (recorded.tick, recorded.x, recorded.y)
            else:
                assert (msg.tick, msg.current) == (recorded.tick, recorded.current)


def test_existing_output_is_never_overwritten(lockstep_runs, short_preset):
    _, out = lockstep_runs["afsmc"]
    before = (out / "summary.json").read_text()
    with pytest.raises(RunError, match="exists already"):
        graph_run(short_preset, out)
    assert (out / "summary.json").read_text() == before


@pytest.mark.flaky(reruns=2, reruns_delay=1)   # wall-clock timing on a shared VM
def test_one_process_per_node_gives_the_same_trajectory(lockstep_runs, short_preset, tmp_path):
    summary = graph_run(short_preset, tmp_path / "multi", controller="sat", processes=True,
                        rerun=None)
    assert summary["outcome"] == "finished", summary
    batch = run_case(load_preset(short_preset), "star", "sat")
    np.testing.assert_array_equal(joint_positions(tmp_path / "multi" / "bag"),
                                  columns(batch.trace, "meas_x", "meas_y"))
    # its nodes and recorder subscribe on DDS; in one process the publishers deliver to
    # them instead (local_delivery): the same bag
    _, here = lockstep_runs["sat"]
    assert bag_content(tmp_path / "multi" / "bag") == bag_content(here / "bag")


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
    # the loop ran under SCHED_FIFO 50 (or says why not), and this thread is normal again
    scheduling = summary["scheduling"]
    assert scheduling["requested_priority"] == DEFAULT_RT_PRIORITY
    if scheduling["refused"]:
        assert scheduling["policy"] == "SCHED_OTHER" and not scheduling["set"]
    else:
        assert scheduling == {"policy": "SCHED_FIFO", "priority": DEFAULT_RT_PRIORITY,
                              "requested_priority": DEFAULT_RT_PRIORITY, "refused": "",
                              "set": True}
    assert thread_scheduling()["policy"] == "SCHED_OTHER"



def test_sigint_leaves_a_readable_bag(tmp_path):
    """SIGINT in the middle of a run: a 300 s contour, interrupted once the run reports
    progress past tick 100 (whatever the speed of the machine, it is mid-run then)."""
    preset = write_short_preset(tmp_path, duration=300.0, ramp=0.5, name="long", speed=0.05)
    out = tmp_path / "interrupted"
    process = subprocess.Popen([sys.executable, "-m", "xy_stage_bringup.cli", "run",
                                "--preset", str(preset), "--contour", "circle", "--out", str(out),
                                "--rerun", "none"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines = []
    for line in process.stderr:                 # "  tick 1234/300000 (0 %), RTF ..." each second
        lines.append(line)
        if line.strip().startswith("tick ") and int(line.split()[1].split("/")[0]) > 100:
            break
    process.send_signal(signal.SIGINT)
    stdout, stderr = process.communicate(timeout=60)
    assert process.returncode == 130, "".join(lines) + stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["outcome"] == "interrupted" and summary["signal"] == "SIGINT"
    assert summary["reason"].startswith("SIGINT at tick ")
    states = joint_positions(out / "bag")
    assert 100 < len(states) < 300_001
    assert summary["ticks"] > 0


@pytest.mark.flaky(reruns=2, reruns_delay=1)   # wall-clock timing on a shared VM
def test_missing_node_is_reported(short_preset, tmp_path, monkeypatch):
    from xy_stage_bringup import graph
    modules = dict(graph.NODE_MODULES)
    del modules["/y/controller"]
    monkeypatch.setattr(graph, "NODE_MODULES", modules)
    monkeypatch.setattr(graph, "CONNECT_TIMEOUT", 4.0)
    summary = graph_run(short_preset, tmp_path / "missing", processes=True, rerun=None)
    assert summary["outcome"] == "failed"
    assert summary["reason"].startswith("the graph did not connect")
    assert "/y/command" in summary["reason"]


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
    assert summary["outcome"] == "node_died"
    assert summary["reason"].startswith("/y/controller exited with code -9")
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
    assert summary["outcome"] == "faulted", summary
    assert summary["fault"].startswith("following error on axis x"), summary
    assert 0 <= summary["fault_tick"] <= 2                   # as soon as it could move
    assert summary["reason"] == f"stage fault at tick {summary['fault_tick']}: {summary['fault']}"
    assert time.monotonic() - start < 60                # ended, not timed out
    positions = joint_positions(tmp_path / "fault" / "bag")
    assert len(positions) == 301 and np.all(positions == positions[0])   # it never moved


# ---------------------------------------------------------------- a domain of its own

INTRUDER = """
import sys, time, rclpy
from sensor_msgs.msg import JointState
name, wait_for_graph = sys.argv[1], sys.argv[2] == "later"
rclpy.init()
node = rclpy.create_node(name)
if wait_for_graph:          # publish only once the run's graph is there
    while not node.get_publishers_info_by_topic("/clock"):
        time.sleep(0.01)
publisher = node.create_publisher(JointState, "/joint_states", 10)
print("publishing", flush=True)
while True:
    publisher.publish(JointState(name=["x", "y"], position=[0.0, 0.0]))
    time.sleep(0.01)
"""


def start_intruder(name: str, when: str = "now"):
    process = subprocess.Popen([sys.executable, "-c", INTRUDER, name, when],
                               stdout=subprocess.PIPE, text=True)
    return process


def stop(process):
    process.kill()
    process.wait(timeout=10)


def test_busy_domain_is_refused_before_anything_starts(short_preset, tmp_path):
    from xy_stage_bringup.graph import DomainBusy
    intruder = start_intruder("stage")             # one of our names, on one of our topics
    try:
        assert intruder.stdout.readline().strip() == "publishing"
        # the window is the product's 1 s; here 10 s, so that the test does not depend on
        # when Fast DDS happens to announce the other side (see BUSY_CHECK_WINDOW)
        with pytest.raises(DomainBusy) as info:
            graph_run(short_preset, tmp_path / "busy", busy_check_window=10.0)
    finally:
        stop(intruder)
    text = str(info.value)
    assert text.startswith(f"ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']} is in use: ")
    assert "/joint_states (published by " in text and "\n" not in text
    assert not (tmp_path / "busy").exists()          # refused: nothing of the run is left


@pytest.mark.flaky(reruns=2, reruns_delay=1)   # wall-clock timing on a shared VM
def test_a_publisher_that_joins_during_the_run_fails_it(make_preset, tmp_path):
    intruder = start_intruder("intruder", "later")
    try:
        summary = graph_run(make_preset(duration=4.0, name="four_seconds"), tmp_path / "run",
                            rerun=None)
    finally:
        stop(intruder)
    assert summary["outcome"] == "failed", summary
    assert "publishers this run did not start: /joint_states from /intruder" in summary["reason"]
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["outcome"] == "failed"


def process_state(pid: int) -> str | None:
    """The /proc state letter of ``pid`` (R, S, Z, ...), None if there is no such process."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return None


def children_of(pid: int) -> list[int]:
    found = []
    for status in Path("/proc").glob("[0-9]*/status"):
        try:
            fields = dict(line.split(":\t", 1) for line in status.read_text().splitlines()
                          if ":\t" in line)
        except OSError:
            continue
        if fields.get("PPid", "").strip() == str(pid):
            found.append(int(status.parent.name))
    return found


@pytest.mark.flaky(reruns=2, reruns_delay=1)   # wall-clock timing on a shared VM
def test_kill_9_of_a_processes_run_ends_its_nodes(tmp_path):
    out = tmp_path / "killed"
    process = subprocess.Popen([sys.executable, "-m", "xy_stage_bringup.cli", "run",
                                "--contour", "window", "--processes", "--out", str(out),
                                "--rerun", "none"],
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    nodes, alive = [], []
    try:
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:
            time.sleep(0.2)
            nodes = children_of(process.pid)
            bags = list(out.glob("bag/*.mcap"))
            if len(nodes) == 4 and bags and bags[0].stat().st_size > 100_000:
                break                                     # the four nodes run the contour
        assert len(nodes) == 4, nodes
        process.kill()
        process.wait(timeout=10)
        gone_by = time.monotonic() + 5.0
        while time.monotonic() < gone_by and any(process_state(p) not in (None, "Z")
                                                 for p in nodes):
            time.sleep(0.05)
        alive = [p for p in nodes if process_state(p) not in (None, "Z")]
    finally:
        if process.poll() is None:
            process.kill()
        for p in nodes:                              # never leave one running
            try:
                os.kill(p, signal.SIGKILL)
            except ProcessLookupError:
                pass
    assert alive == [], f"node processes outlived the run: {alive}"


# An operator switching the stage off once it has passed tick N. It watches /diagnostics,
# not /joint_states: a subscriber to the state would count as one of the subscribers the
# stage waits for before it starts, and could start it before a controller listens.
DISABLER = """
import sys, rclpy
from diagnostic_msgs.msg import DiagnosticArray
from std_srvs.srv import SetBool
after = int(sys.argv[1])
rclpy.init()
node = rclpy.create_node("operator")
client = node.create_client(SetBool, "/stage/enable")
ticks = [0]
def on_diagnostics(msg):
    for status in msg.status:
        values = {kv.key: kv.value for kv in status.values}
        if status.hardware_id == "xy_stage_sim" and values.get("enabled") == "True":
            ticks[0] = max(ticks[0], int(values["tick"]))
node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, 100)
while not client.wait_for_service(timeout_sec=0.1):
    pass
while ticks[0] < after:
    rclpy.spin_once(node, timeout_sec=0.05)
future = client.call_async(SetBool.Request(data=False))
rclpy.spin_until_future_complete(node, future, timeout_sec=10)
print("switched off:", future.result().message, flush=True)
"""


@pytest.mark.flaky(reruns=2, reruns_delay=1)   # wall-clock timing on a shared VM
@pytest.mark.parametrize("processes", [False, True])
def test_a_stage_switched_off_from_outside_is_the_outcome(make_preset, tmp_path, processes):
    from xy_stage_bringup.cli.run import format_summary
    operator = subprocess.Popen([sys.executable, "-c", DISABLER, "200"],
                                stdout=subprocess.PIPE, text=True)
    try:
        summary = graph_run(make_preset(duration=3.0, name="three_seconds"), tmp_path / "run",
                            rerun=None, processes=processes)
        said = operator.communicate(timeout=30)[0]
    finally:
        if operator.poll() is None:
            operator.kill()
    assert "switched off: disabled: zero current" in said
    assert summary["outcome"] == "disabled", summary
    tick = summary["disabled_at_tick"]
    assert 200 <= tick < 3000                   # after the operator saw tick 200, before the end
    assert summary["disabled_at_s"] == pytest.approx(tick * 0.001)
    assert f"switched off from outside at tick {tick} (t = {tick * 0.001:.3f} s)" \
        in summary["reason"]
    assert format_summary(summary).startswith("outcome: disabled (")


# ---------------------------------------------------------------- whatever happens at the end

def test_sigint_while_the_rrd_is_written_keeps_the_summary(short_preset, tmp_path, monkeypatch):
    from xy_stage_analysis import rerun_sink
    original = rerun_sink.rrd_from_bag

    def interrupted_while_writing(*args, **kwargs):
        os.kill(os.getpid(), signal.SIGINT)          # Ctrl-C just as the .rrd is begun
        return original(*args, **kwargs)
    monkeypatch.setattr(rerun_sink, "rrd_from_bag", interrupted_while_writing)
    out = tmp_path / "run"
    summary = graph_run(short_preset, out)
    assert summary["outcome"] == "finished" and summary["ticks"] == 300
    assert summary["signal"] == "SIGINT"
    assert summary["rrd"] is None and summary["rrd_skipped"] == "interrupted by SIGINT"
    assert json.loads((out / "summary.json").read_text()) == summary
    assert sorted(p.name for p in out.iterdir()) == ["bag", "params.yaml", "summary.json"]


@pytest.mark.flaky(reruns=2, reruns_delay=1)   # wall-clock timing on a shared VM
@pytest.mark.parametrize("delay", [0.05, 0.3])
def test_sigint_after_the_last_tick_still_writes_the_summary(short_preset, tmp_path, delay):
    out = tmp_path / "run"
    process = subprocess.Popen([sys.executable, "-m", "xy_stage_bringup.cli", "run",
                                "--preset", str(short_preset), "--out", str(out)],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    for line in process.stderr:
        if "finished after 300 ticks" in line:
            time.sleep(delay)
            process.send_signal(signal.SIGINT)
            break
    stdout, stderr = process.communicate(timeout=60)
    assert process.returncode in (0, 130), stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["outcome"] == "finished" and summary["ticks"] == 300
    if process.returncode == 130:
        assert summary["signal"] == "SIGINT"
        assert "xystage: interrupted by SIGINT: summary.json and the bag are written" in stderr
    if summary["rrd"] is None:
        assert summary["rrd_skipped"] == "interrupted by SIGINT"
        assert not (out / "recording.rrd").exists()
    else:
        assert (out / "recording.rrd").stat().st_size > 0
    assert not list(out.glob(".*"))                  # no temporary file left


# ---------------------------------------------------------------- a full disk

def no_space(path=None):
    return OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), None if path is None else str(path))


def test_no_space_for_params_leaves_nothing(short_preset, tmp_path, monkeypatch, capsys):
    from xy_stage_bringup import graph
    from xy_stage_bringup.cli import main

    def full(path, nodes):
        Path(path).write_text("# resolved par")      # a part was written, then the disk was full
        raise no_space(path)
    monkeypatch.setattr(graph, "write_parameter_file", full)
    out = tmp_path / "deep" / "run"
    assert main(["run", "--preset", str(short_preset), "--out", str(out)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == f"xystage: error: {out / 'params.yaml'}: no space left on device"
    assert list(tmp_path.iterdir()) == []            # not even the folder it made


def test_no_space_for_the_bag_fails_the_run_in_one_line(short_preset, tmp_path, monkeypatch,
                                                       capfd):
    # capfd, not capsys: the EventsExecutor enables faulthandler on the real stderr
    from xy_stage_analysis.bag_writer import BagWriter      # the recorder's writer
    from xy_stage_bringup.cli import main
    original, written = BagWriter.write, []

    def fills_up(self, *args):
        written.append(1)
        if len(written) > 500:                       # part way through the contour
            raise no_space()
        return original(self, *args)
    monkeypatch.setattr(BagWriter, "write", fills_up)
    out = tmp_path / "run"
    assert main(["run", "--preset", str(short_preset), "--out", str(out), "--rerun", "file"]) == 1
    captured = capfd.readouterr()
    errors = [line for line in captured.err.splitlines() if line.startswith("xystage: error")]
    assert errors == [f"xystage: error: {out / 'bag'}: no space left on device"]
    assert "Traceback" not in captured.err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["outcome"] == "failed"
    assert summary["reason"] == f"{out / 'bag'}: no space left on device"
    assert summary["rrd"] is None and summary["rrd_skipped"] == "the run failed"
    assert summary["messages"]["/joint_states"] < 300
    assert not (out / "recording.rrd").exists()


@pytest.mark.parametrize("where", ["summary", "rrd"])
def test_no_space_at_the_end_never_leaves_a_finished_summary(short_preset, tmp_path,
                                                             monkeypatch, capfd, where):
    from xy_stage_analysis import files, rerun_sink
    from xy_stage_bringup.cli import main
    out = tmp_path / "run"
    if where == "summary":
        def full(path, document, **kwargs):
            raise no_space(path)
        monkeypatch.setattr(files, "write_json_atomic", full)
        target = out / "summary.json"
    else:
        def full(bag, rrd, **kwargs):
            raise no_space(rrd)
        monkeypatch.setattr(rerun_sink, "rrd_from_bag", full)
        target = out / "recording.rrd"
    assert main(["run", "--preset", str(short_preset), "--out", str(out)]) == 1
    err = capfd.readouterr().err
    assert [line for line in err.splitlines() if line.startswith("xystage: error")] == [
        f"xystage: error: {target}: no space left on device"]
    assert "Traceback" not in err
    assert not (out / "recording.rrd").exists()
    if where == "summary":
        assert not (out / "summary.json").exists()
    else:
        summary = json.loads((out / "summary.json").read_text())
        assert summary["outcome"] == "failed" and summary["rrd"] is None
    assert (out / "bag" / "metadata.yaml").is_file()     # the bag itself is complete


@pytest.fixture
def tiny_disk(tmp_path):
    """A 256 KiB tmpfs (root only: skipped where mount is not permitted)."""
    mountpoint = tmp_path / "tiny"
    mountpoint.mkdir()
    result = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(mountpoint)],
                            capture_output=True, text=True)
    if result.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {result.stderr.strip()}")
    yield mountpoint
    subprocess.run(["umount", "-l", str(mountpoint)], check=False)


@pytest.mark.flaky(reruns=2, reruns_delay=1)   # wall-clock timing on a shared VM
def test_a_real_full_disk(make_preset, tiny_disk):
    out = tiny_disk / "run"
    preset = make_preset(duration=5.0, name="five_seconds")      # a ~5 MB bag: it cannot fit
    result = subprocess.run([sys.executable, "-m", "xy_stage_bringup.cli", "run", "--preset",
                             str(preset), "--out", str(out)],
                            capture_output=True, text=True, timeout=180)
    assert result.returncode == 1, result.stderr
    ours = [line for line in result.stderr.splitlines() if line.startswith("xystage: error:")]
    assert len(ours) == 1 and "no space left on device" in ours[0] and str(out) in ours[0]
    assert "Traceback" not in result.stderr
    summary_file = out / "summary.json"
    if summary_file.exists():
        assert json.loads(summary_file.read_text())["outcome"] == "failed"
    assert not (out / "recording.rrd").exists()
