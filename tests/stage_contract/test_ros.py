"""The ROS side of the contract: the heap freeze before real-time work, the message classes
and QoS profiles of the topic table."""
import gc

import pytest
from rclpy.qos import DurabilityPolicy

from stage_contract import topics
from stage_contract.ros import UnknownMessageType, freeze_heap, message_class, topic_qos


def test_freeze_heap_takes_the_objects_alive_now_out_of_the_collectors_reach():
    alive = [[i] for i in range(1000)]                  # tracked containers, alive now
    try:
        freeze_heap()
        assert gc.get_freeze_count() >= len(alive)
        tracked = {id(o) for o in gc.get_objects()}     # generations 0-2: what a collection scans
        assert id(alive) not in tracked and id(alive[0]) not in tracked
        later = [0]
        assert id(later) in {id(o) for o in gc.get_objects()}   # new objects: collected as usual
    finally:
        gc.unfreeze()                                   # the rest of the session as before


def test_every_topic_has_its_message_class_and_profile():
    for topic in topics.TOPICS:
        assert message_class(topic.type).__name__ == topic.type.split("/")[-1]
        spec = topics.QOS_PROFILES[topic.qos]
        profile = topic_qos(topic.name)
        assert profile.depth == spec.depth
        assert (profile.durability == DurabilityPolicy.TRANSIENT_LOCAL) == spec.transient_local
    for name in ("", "Odometry", "nav_msgs/Odometry"):
        with pytest.raises(UnknownMessageType, match="not a ROS 2 type name"):
            message_class(name)
    with pytest.raises(UnknownMessageType, match="no Python module"):
        message_class("no_such_package/msg/Thing")


def test_a_node_that_refuses_its_parameters_says_so_in_one_line_and_exits_2():
    """spin_node: no traceback for a bad parameter (the bridge without expected_drive_id)."""
    import subprocess
    import sys
    done = subprocess.run([sys.executable, "-m", "xy_stage_drive.bridge_node"],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert lines == ["bridge_node.py: refusing to start: expected_drive_id does not name the "
                     "drive this bridge may command"], done.stderr


SPINNING_THREAD = """
import json, os, signal
from rclpy.node import Node
from stage_contract.ros import spin_node
from stage_contract.runtime import thread_scheduling

class Probe(Node):
    def __init__(self):
        super().__init__("scheduling_probe")
        self.create_timer(0.01, self.once)

    def once(self):
        print(json.dumps(thread_scheduling()), flush=True)
        os.kill(os.getpid(), signal.SIGTERM)

spin_node(Probe)
"""


@pytest.mark.parametrize("priority", ["", "0", "30"])
def test_a_node_process_spins_at_the_priority_its_graph_asks_for(priority):
    """spin_node: XYSTAGE_RT_PRIORITY (set by a real-time graph for its node processes)
    puts the spinning thread under SCHED_FIFO; unset or 0, normal scheduling."""
    import json
    import os
    import subprocess
    import sys

    from stage_contract.runtime import RT_PRIORITY_ENV
    done = subprocess.run([sys.executable, "-c", SPINNING_THREAD], capture_output=True,
                          text=True, timeout=60, env={**os.environ, RT_PRIORITY_ENV: priority})
    assert done.returncode == 0, done.stderr
    seen = json.loads(done.stdout.splitlines()[0])
    if priority in ("", "0"):
        assert seen == {"policy": "SCHED_OTHER", "priority": 0}
    elif "real-time scheduling refused" in done.stderr:
        assert seen["policy"] == "SCHED_OTHER"       # not permitted here: said, and it runs on
    else:
        assert seen == {"policy": "SCHED_FIFO", "priority": 30}


def test_a_bad_priority_for_a_node_process_is_one_line_and_exit_2():
    import os
    import subprocess
    import sys

    from stage_contract.runtime import RT_PRIORITY_ENV
    done = subprocess.run([sys.executable, "-c", SPINNING_THREAD], capture_output=True,
                          text=True, timeout=60, env={**os.environ, RT_PRIORITY_ENV: "high"})
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        f"-c: {RT_PRIORITY_ENV}='high' is not an integer 0-99"], done.stderr
