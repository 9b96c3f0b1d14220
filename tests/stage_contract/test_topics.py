"""The topic table of the contract: every topic once, with a ROS type name and a known QoS."""
from stage_contract import topics


def test_every_topic_of_the_graph_is_in_the_table_once_with_a_known_qos():
    names = [t.name for t in topics.TOPICS]
    assert len(names) == len(set(names))
    expected = {topics.CLOCK, topics.JOINT_STATES, topics.SETPOINT, topics.DIAGNOSTICS,
                *(topics.command_topic(a) for a in topics.AXES),
                *(topics.controller_state_topic(a) for a in topics.AXES)}
    assert set(names) == expected
    for topic in topics.TOPICS:
        assert topic.qos in topics.QOS_PROFILES, topic
        package, kind, name = topic.type.split("/")
        assert package and kind == "msg" and name, topic
        assert topics.TOPIC[topic.name] is topic


def test_a_topic_outside_the_table_gets_the_command_profile():
    assert topics.qos_name("/somewhere/else") == "command"
    assert topics.qos_name(topics.SETPOINT) == "setpoint"
    assert topics.QOS_PROFILES["setpoint"].transient_local


def test_stamps_go_to_ns_and_back():
    class Time:
        sec = nanosec = 0

    stamp = Time()
    topics.set_stamp(stamp, 12_345_000_678)
    assert (stamp.sec, stamp.nanosec) == (12, 345_000_678)
    assert topics.stamp_ns(stamp) == 12_345_000_678
