"""Replay: a replayed bag, recorded again, has the original's messages, order and stamps."""
import sys

import pytest

from xy_stage_analysis.bag import BagError
from xy_stage_bringup.graph import RunOptions, run_graph
from xy_stage_analysis.presets import load_preset
from xy_stage_bringup.recorder import RecorderNode
from xy_stage_bringup.replay import check_rate, replay

from support.bag_tools import copy_bag_without
from support.ros_harness import Harness

# Wall-clock timing on a shared 2-core VM (stalls of 35-150 ms now and then): a failure
# that repeats three times is real, a single one may be the machine.
pytestmark = pytest.mark.flaky(reruns=2, reruns_delay=1)


@pytest.fixture(scope="module")
def recorded(short_preset, tmp_path_factory):
    out = tmp_path_factory.mktemp("original") / "run"
    summary = run_graph(RunOptions(preset=load_preset(short_preset), contour="four_leaf",
                                   controller="sat", out=out, rerun=None, progress=False))
    assert summary["outcome"] == "finished"
    return out / "bag"


def raw_messages(bag):
    from rosbags.rosbag2 import Reader
    with Reader(bag) as reader:
        return [(c.topic, t, bytes(d)) for c, t, d in reader.messages()]


def test_replayed_bag_has_the_same_messages_order_and_stamps(recorded, tmp_path):
    h = Harness()
    try:
        recorder = h.add(RecorderNode, bag_path=tmp_path / "again")
        node = h.node("replay")
        sent = replay(recorded, rate=1.0, node=node, wait_for_subscribers=5.0,
                      spin=lambda s: h.spin_until(lambda: False, timeout=s))
        original = raw_messages(recorded)
        assert sent == len(original)
        h.spin_until(lambda: sum(recorder.counts.values()) >= sent, timeout=10.0)
        recorder.close()
    finally:
        h.close()
    again = raw_messages(tmp_path / "again")
    for topic in {t for t, _, _ in original}:
        assert [m for m in again if m[0] == topic] == [m for m in original if m[0] == topic], topic


def test_real_speed_takes_the_recorded_time(recorded):
    import time
    h = Harness()
    try:
        node = h.node("replay")
        start = time.monotonic()
        sent = replay(recorded, rate=2.0, topics=["/joint_states"], node=node)
        elapsed = time.monotonic() - start
    finally:
        h.close()
    assert sent == 301
    assert 0.13 < elapsed < 0.6            # 0.3 s of bag time at twice the speed


def test_bad_bags_and_topics_are_named(recorded, tmp_path):
    h = Harness()
    try:
        node = h.node("replay")
        with pytest.raises(BagError, match="no such bag"):
            replay(tmp_path / "nothing", node=node)
        with pytest.raises(BagError, match="no such topic in the bag: /odom"):
            replay(recorded, topics=["/odom"], node=node)
        (tmp_path / "empty").mkdir()
        with pytest.raises(BagError, match="not a readable rosbag2 bag"):
            replay(tmp_path / "empty", node=node)
    finally:
        h.close()


@pytest.mark.parametrize("name", ["", "Odometry", "nav_msgs/Odometry"])
def test_type_names_that_are_not_ros_2_are_named(name):
    from xy_stage_bringup.replay import publisher_class
    with pytest.raises(BagError, match="not a ROS 2 type name"):
        publisher_class(name)
    assert publisher_class("sensor_msgs/msg/JointState").__name__ == "JointState"


def test_stop_ends_a_long_wait_promptly(recorded):
    import time
    h = Harness()
    try:
        node = h.node("replay")
        start = time.monotonic()
        sent = replay(recorded, rate=0.001, topics=["/joint_states"], node=node,
                      stop=lambda: time.monotonic() - start > 0.3)
        elapsed = time.monotonic() - start
    finally:
        h.close()
    assert sent == 1                       # the second message is due 1 s later
    assert elapsed < 0.6


def test_a_run_folder_replays_its_bag(recorded):
    h = Harness()
    try:
        sent = replay(recorded.parent, rate=0.0, topics=["/setpoint"], node=h.node("replay"))
    finally:
        h.close()
    assert sent == 301


def test_a_topic_without_messages_is_an_error_even_looping(recorded, tmp_path):
    copy_bag_without(recorded, tmp_path / "quiet", "/diagnostics", drop=lambda m: True)
    h = Harness()
    try:
        node = h.node("replay")
        with pytest.raises(BagError, match="no messages to replay on /diagnostics"):
            replay(tmp_path / "quiet", rate=0.0, topics=["/diagnostics"], loop=True, node=node)
    finally:
        h.close()


@pytest.mark.parametrize("rate", [-1.0, float("nan"), float("inf")])
def test_rates_that_mean_nothing_are_refused(rate):
    with pytest.raises(ValueError, match="rate must be a finite number > 0"):
        check_rate(rate)


@pytest.mark.parametrize("arguments, message", [
    (["--rate", "nan"], "rate must be a finite number"),
    (["--topics", "/setpoint,"], "give topic names separated by commas"),
])
def test_cli_refuses_bad_arguments(recorded, capsys, arguments, message):
    from xy_stage_bringup.cli import main
    assert main(["replay", str(recorded), *arguments]) == 2
    assert message in capsys.readouterr().err


def test_ctrl_c_while_waiting_ends_the_replay_as_interrupted(recorded):
    import os
    import signal
    import subprocess
    import time
    process = subprocess.Popen(
        [sys.executable, "-m", "xy_stage_bringup.cli", "replay", str(recorded), "--rate", "0.001",
         "--domain-id", os.environ["ROS_DOMAIN_ID"]],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    first = process.stdout.readline()
    assert f"on ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']}" in first
    time.sleep(2.0)                        # past the subscriber wait, into the 1000x slow pacing
    process.send_signal(signal.SIGINT)
    out, err = process.communicate(timeout=5)
    assert process.returncode == 1, err
    assert "interrupted: replayed" in out


def test_rate_and_fast_together_are_a_usage_error(recorded, capsys):
    from xy_stage_bringup.cli import main
    with pytest.raises(SystemExit) as info:
        main(["replay", str(recorded), "--rate", "2", "--fast"])
    assert info.value.code == 2
    assert "not allowed with argument --rate" in capsys.readouterr().err
