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
