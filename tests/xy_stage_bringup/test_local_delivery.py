"""Intra-process delivery between the nodes of one process: the order it delivers in
(the executor's), its hand-over to the executor after ``budget`` messages, and the wiring
on real rclpy publishers and subscriptions (DDS still carries every message, nothing
arrives twice)."""
import pytest
from rclpy.serialization import deserialize_message

from stage_contract import topics
from stage_contract.ros import topic_qos
from stage_interfaces.msg import AxisCommand
from xy_stage_bringup.local_delivery import (LocalDelivery, connect_publishers,
                                             connect_subscribers)

from support.ros_harness import command_bytes

STATE, COMMAND = topics.JOINT_STATES, topics.command_topic("x")


def wired(*topic_names, **kwargs) -> LocalDelivery:
    local = LocalDelivery(**kwargs)
    for topic in topic_names:
        local.add_publisher(topic)
    return local


def test_a_publish_when_idle_is_delivered_in_the_call():
    local = wired(STATE)
    heard = []
    local.subscribe(STATE, heard.append)
    local.deliver(STATE, b"s0")
    assert heard == [b"s0"] and local.idle


def test_callbacks_never_nest_and_run_first_in_first_out():
    """A subscriber that publishes: its message waits behind what was queued before it,
    and the subscriber returns before anyone gets it (as on the executor)."""
    local = wired(STATE, COMMAND)
    events = []

    def controller(data):
        events.append(("controller in", data))
        local.deliver(COMMAND, b"c" + data[1:])
        events.append(("controller out", data))

    local.subscribe(STATE, controller)
    local.subscribe(STATE, lambda data: events.append(("second", data)))
    local.subscribe(COMMAND, lambda data: events.append(("stage", data)))
    local.deliver(STATE, b"s1")
    assert events == [("controller in", b"s1"), ("controller out", b"s1"), ("second", b"s1"),
                      ("stage", b"c1")]


def test_later_subscribers_wait_until_no_urgent_message_is_queued():
    """The recorder and the planner's top-up come after the commands answering a state."""
    local = wired(STATE, COMMAND)
    events = []
    local.subscribe(STATE, lambda data: (events.append("controller"),
                                         local.deliver(COMMAND, b"c")))
    local.subscribe(STATE, lambda data: events.append("planner"), later=True)
    local.subscribe(STATE, lambda data: events.append("recorder: state"), later=True)
    local.subscribe(COMMAND, lambda data: events.append("stage"))
    local.subscribe(COMMAND, lambda data: events.append("recorder: command"), later=True)
    local.deliver(STATE, b"s")
    assert events == ["controller", "stage", "planner", "recorder: state", "recorder: command"]


def test_a_drives_inputs_are_called_in_the_publishers_call_and_never_nest():
    """The y command reaches the drive before the rest of the y controller's callback;
    what the drive publishes meanwhile (lockstep: the next state) is queued."""
    local = wired(STATE, COMMAND)
    events = []

    def controller(data):
        local.deliver(COMMAND, data)
        events.append(("controller state", data))

    def drive(data):
        events.append(("drive", data))
        if data == b"0":
            local.deliver(STATE, b"1")                # the next state: after the controller
            events.append(("drive out", data))

    local.subscribe(STATE, controller)
    local.subscribe(COMMAND, drive, at_once=True)
    local.subscribe(COMMAND, lambda data: events.append(("recorder", data)), later=True)
    local.deliver(STATE, b"0")
    assert events == [("drive", b"0"), ("drive out", b"0"), ("controller state", b"0"),
                      ("drive", b"1"), ("controller state", b"1"),
                      ("recorder", b"0"), ("recorder", b"1")]
    with pytest.raises(ValueError, match="not both"):
        local.subscribe(COMMAND, print, later=True, at_once=True)


def lockstep_pair(local, ticks):
    """A stage and a controller that answer each other for ever (lockstep)."""
    local.subscribe(STATE, lambda data: local.deliver(COMMAND, data))
    local.subscribe(COMMAND, lambda data: (ticks.append(int(data)),
                                           local.deliver(STATE, b"%d" % (int(data) + 1))))


def test_a_graph_that_answers_itself_hands_over_to_the_executor_after_budget_messages():
    deferred, ticks = [], []
    local = wired(STATE, COMMAND, defer=deferred.append, budget=10)
    lockstep_pair(local, ticks)
    local.deliver(STATE, b"0")
    assert ticks == [0, 1, 2, 3, 4] and len(deferred) == 1    # 10 messages, then handed over
    assert not local.idle
    local.deliver(STATE, b"100")                     # while the continuation waits: queued only
    assert ticks == [0, 1, 2, 3, 4] and len(deferred) == 1
    deferred.pop()()                                  # the executor runs it: 10 more
    assert ticks == [0, 1, 2, 3, 4, 5, 100, 6, 101] and len(deferred) == 1


def test_without_defer_everything_queued_is_delivered():
    ticks = []
    local = wired(STATE, COMMAND, budget=3)
    local.subscribe(STATE, lambda data: local.deliver(COMMAND, data) if int(data) < 9 else None)
    local.subscribe(COMMAND, lambda data: (ticks.append(int(data)),
                                           local.deliver(STATE, b"%d" % (int(data) + 1))))
    local.deliver(STATE, b"0")
    assert ticks == list(range(9)) and local.idle


def test_a_callback_that_raises_loses_nothing_queued():
    deferred, heard = [], []
    local = wired(STATE, COMMAND, defer=deferred.append)

    def bad(data):
        local.deliver(COMMAND, b"c")
        raise RuntimeError("controller bug")

    local.subscribe(STATE, bad)
    local.subscribe(STATE, heard.append)
    local.subscribe(COMMAND, heard.append)
    with pytest.raises(RuntimeError, match="controller bug"):
        local.deliver(STATE, b"s")
    assert heard == [] and len(deferred) == 1
    deferred.pop()()
    assert heard == [b"c"] and local.idle    # the failed message's other callback: skipped,
    # as the executor's callbacks after an exception are; what was queued still arrives


def test_a_topic_nobody_here_publishes_cannot_be_subscribed():
    with pytest.raises(ValueError, match="no publisher in this process"):
        LocalDelivery().subscribe(STATE, print)


# ------------------------------------------------------------------ on rclpy objects
def test_a_connected_publisher_delivers_here_and_still_publishes_on_dds(ros):
    talker, listener = ros.node("talker"), ros.node("listener")
    pub = talker.create_publisher(AxisCommand, COMMAND, topic_qos(COMMAND))
    heard, local_heard = [], []
    listener.create_subscription(AxisCommand, COMMAND, heard.append, topic_qos(COMMAND),
                                 raw=True)
    local = LocalDelivery()
    connect_publishers(local, [talker], {COMMAND})
    local.subscribe(COMMAND, local_heard.append)
    assert local.published == {COMMAND}
    assert ros.spin_until(lambda: pub.get_subscription_count() == 1)
    data = command_bytes(7)
    pub.publish(data)
    assert local_heard == [data]                      # in the call
    typed = AxisCommand(tick=8, current=1.5)
    pub.publish(typed)
    assert ros.spin_until(lambda: len(heard) == 2)
    assert heard[0] == local_heard[0] == data         # the same bytes both ways
    # typed: serialised for the subscribers here (padding may differ: compare messages)
    assert deserialize_message(heard[1], AxisCommand) == typed
    assert deserialize_message(local_heard[1], AxisCommand) == typed
    with pytest.raises(TypeError):
        from rosgraph_msgs.msg import Clock
        pub.publish(Clock())                          # rclpy's own check stays


def test_a_lifecycle_publisher_is_left_to_dds(ros):
    """A LifecyclePublisher drops what it is given while inactive: its subscribers must
    hear what went out, so they keep their DDS subscriptions."""
    from rclpy.lifecycle import LifecycleNode
    managed = ros.add(LifecycleNode, node_name="managed")
    managed.create_lifecycle_publisher(AxisCommand, COMMAND, topic_qos(COMMAND))
    local = LocalDelivery()
    connect_publishers(local, [managed], {COMMAND})
    assert local.published == set()


def test_a_connected_subscription_hears_each_message_once_and_leaves_dds(ros):
    import rclpy
    talker = ros.node("talker")
    pub = talker.create_publisher(AxisCommand, COMMAND, topic_qos(COMMAND))
    # created before any executor sees it, as the graph does
    stage = rclpy.create_node("stage", context=ros.context)
    raw_heard, typed_heard = [], []
    stage.create_subscription(AxisCommand, COMMAND, raw_heard.append, topic_qos(COMMAND),
                              raw=True)
    stage.create_subscription(AxisCommand, COMMAND, typed_heard.append, topic_qos(COMMAND))
    local = LocalDelivery()
    connect_publishers(local, [talker], {COMMAND})
    assert connect_subscribers(local, [stage]) == [f"/stage:{COMMAND}"]
    assert [s.raw for s in stage.subscriptions] == [False]        # the typed one stays
    ros.executor.add_node(stage)
    ros.nodes.append(stage)
    assert ros.spin_until(lambda: pub.get_subscription_count() == 1)   # the typed one only
    for tick in range(3):
        pub.publish(command_bytes(tick))
    assert ros.spin_until(lambda: len(typed_heard) == 3)
    ros.spin_until(lambda: False, timeout=0.2)        # anything more would have come by now
    assert raw_heard == [command_bytes(t) for t in range(3)]     # once each, in the call
    assert [m.tick for m in typed_heard] == [0, 1, 2]


def test_closed_it_hands_what_is_queued_to_the_recorder_alone_and_delivers_no_more():
    """At the end of a run (Graph.shutdown): the bag gets every message that went out,
    the nodes nothing more."""
    deferred, ticks, recorded = [], [], []
    local = wired(STATE, COMMAND, defer=deferred.append, budget=4)
    lockstep_pair(local, ticks)
    local.subscribe(STATE, recorded.append, later=True)
    local.deliver(STATE, b"0")
    assert ticks == [0, 1] and len(deferred) == 1      # a continuation is waiting
    local.close(keep=[recorded.append])
    assert ticks == [0, 1] and recorded == [b"0", b"1", b"2"]   # all three states sent
    local.deliver(STATE, b"9")
    assert ticks == [0, 1] and recorded == [b"0", b"1", b"2"] and local.idle
    deferred.pop()()                                   # the executor ran it after all
    assert ticks == [0, 1] and recorded == [b"0", b"1", b"2"]
