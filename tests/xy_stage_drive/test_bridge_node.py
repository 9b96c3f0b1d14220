"""The drive bridge's network side against a fake drive: which states it publishes, when.

A plain UDP socket plays the drive and queues state packets in the bridge's socket before
the bridge looks (loopback delivers a datagram before ``sendto`` returns), so what one
``service()`` does with a backlog is checked without any timing. The bridge against the
drive emulator and the whole graph: tests/xy_stage_bringup/test_drive_bridge.py.
"""
import socket
import time

import pytest
from sensor_msgs.msg import JointState

from stage_contract import topics
from stage_contract.ros import STATE_QOS
from stage_interfaces.msg import AxisCommand
from xy_stage_drive import protocol as proto
from xy_stage_drive.bridge_node import DriveBridgeNode

from support.ros_harness import Harness


class FakeDrive:
    """The drive end: sends the states a test asks for, numbered like a drive does."""

    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.address = self.sock.getsockname()
        self.sequence = 0

    def send_states(self, bridge, ticks, drive_id="xy-emulator"):
        for tick in ticks:
            self.sequence += 1
            self.sock.sendto(proto.build_state(
                sequence=self.sequence, tick=tick, drive_id=drive_id, flags=proto.ENABLED,
                fault=0, command_sequence=0, round_trip_us=0, deadline_misses=0, rejected=0,
                position=[tick * 1e-6, 0.0], velocity=[0.0, 0.0], current=[0.0, 0.0]),
                bridge.sock.getsockname())


@pytest.fixture
def rig():
    harness = Harness()
    drive = FakeDrive()
    bridge = harness.add(DriveBridgeNode, {
        "drive_address": f"udp://127.0.0.1:{drive.address[1]}",
        "expected_drive_id": "xy-emulator", "following_error_limit": 0.0})
    seen = []
    listener = harness.node("listener")
    listener.create_subscription(JointState, topics.JOINT_STATES, seen.append, STATE_QOS)
    assert harness.spin_until(lambda: bridge.state_pub.get_subscription_count() > 0)
    yield harness, drive, bridge, seen
    harness.close()
    drive.sock.close()


def serve(bridge):
    """One service() as the spin loop calls it once the next state is due: the bridge reads
    nothing before then (a drive's states come on its tick grid), so wait until it is."""
    wait = (bridge.next_due_ns - time.monotonic_ns()) / 1e9
    if wait > 0:
        time.sleep(wait)
    bridge.service()


def ticks_of(bridge, messages):
    wire_origin = bridge.origin_ns // bridge.sample_ns
    return [topics.tick_of(topics.stamp_to_ns(m.header.stamp.sec, m.header.stamp.nanosec),
                           bridge.sample_ns) - wire_origin for m in messages]


def answer(bridge, tick):
    """Both controllers answer the state of drive tick ``tick``."""
    wire = bridge.origin_ns // bridge.sample_ns + tick
    for axis in topics.AXES:
        bridge.on_command(axis, AxisCommand(tick=wire, current=0.0, force=0.0))


def test_a_backlog_of_states_is_published_as_its_newest_only(rig):
    harness, drive, bridge, seen = rig
    drive.send_states(bridge, range(100, 108))          # eight states waiting: a stall
    serve(bridge)
    assert harness.spin_until(lambda: len(seen) >= 1)
    harness.spin_until(lambda: len(seen) > 1, timeout=0.3)
    assert ticks_of(bridge, seen) == [107]
    assert bridge.stats.superseded_states == 7 and bridge.stats.lost_states == 0
    assert seen[0].position[0] == pytest.approx(107e-6)
    drive.send_states(bridge, [108])                      # then one at a time again
    serve(bridge)
    assert harness.spin_until(lambda: len(seen) == 2)
    assert ticks_of(bridge, seen) == [107, 108]


def test_while_the_controllers_answer_one_state_is_in_flight(rig):
    harness, drive, bridge, seen = rig
    bridge.HOLD_S = 60.0                                  # no stall of this machine lets go
    drive.send_states(bridge, [10])
    serve(bridge)
    bridge.enabled = True
    answer(bridge, 10)                                    # commands flow from here on
    assert bridge.commands_flowing
    drive.send_states(bridge, [11])
    serve(bridge)                                      # 11 is published at once ...
    drive.send_states(bridge, [12, 13])
    serve(bridge)                                      # ... 12 and 13 wait for its answer
    assert bridge.published[0] == 11 and bridge.pending[0].tick == 13
    answer(bridge, 11)
    serve(bridge)                                      # answered: the newest goes out
    assert bridge.published[0] == 13 and bridge.pending is None
    assert harness.spin_until(lambda: len(seen) == 3)
    assert ticks_of(bridge, seen) == [10, 11, 13]
    assert bridge.stats.superseded_states == 1            # 12: never published
    drive.send_states(bridge, [14])
    serve(bridge)                                      # 13 unanswered: 14 waits ...
    assert bridge.published[0] == 13 and bridge.pending[0].tick == 14
    bridge.HOLD_S = DriveBridgeNode.HOLD_S
    time.sleep(bridge.HOLD_S * 1.5)
    serve(bridge)                                      # ... but not beyond HOLD_S
    assert harness.spin_until(lambda: len(seen) == 4)
    assert ticks_of(bridge, seen)[-1] == 14


def test_states_that_no_controller_answers_are_all_published(rig):
    harness, drive, bridge, seen = rig
    for tick in range(5):                                 # disabled, nobody answering
        drive.send_states(bridge, [tick])
        serve(bridge)
    assert harness.spin_until(lambda: len(seen) == 5)
    assert ticks_of(bridge, seen) == [0, 1, 2, 3, 4]


def test_the_executor_sleeps_until_the_next_state_is_due(rig):
    harness, drive, bridge, seen = rig
    assert bridge.next_wakeup() == bridge.IDLE_POLL_S     # no state yet: look often
    drive.send_states(bridge, [50])
    serve(bridge)
    assert bridge.arrival_ns is not None
    now = time.monotonic_ns()
    bridge.arrival_ns = now - 50 * bridge.sample_ns       # as if state 50 arrived just now
    wait = bridge.next_wakeup()
    elapsed = (time.monotonic_ns() - now) / 1e9
    assert bridge.sample_time - bridge.WAKE_EARLY_S - elapsed - 1e-6 <= wait <= bridge.sample_time
    bridge.arrival_ns -= bridge.sample_ns                 # its successor is due: look soon
    assert bridge.next_wakeup() == bridge.POLL_S
    bridge.arrival_ns -= 5 * bridge.sample_ns             # periods overdue: a silent drive
    assert bridge.next_wakeup() == bridge.IDLE_POLL_S
    drive.send_states(bridge, [51])                       # an arrival later than the estimate
    before = bridge.arrival_ns                            # moves it by DRIFT_NS only
    serve(bridge)
    assert bridge.arrival_ns == before + bridge.DRIFT_NS


def test_nothing_is_read_before_the_next_state_is_due(rig):
    harness, drive, bridge, seen = rig
    drive.send_states(bridge, [30])
    serve(bridge)
    drive.send_states(bridge, [31])          # sent early: as no drive on its tick grid does
    bridge.service()                         # not due yet: the socket is not even polled
    assert bridge.drive_tick == 30 and bridge.pending is None
    serve(bridge)
    assert bridge.drive_tick == 31


def test_stale_and_foreign_states_are_not_published(rig):
    harness, drive, bridge, seen = rig
    drive.send_states(bridge, [20, 21])
    serve(bridge)
    drive.sequence -= 2
    drive.send_states(bridge, [20, 21])                   # the same numbers again
    serve(bridge)
    assert bridge.stats.stale_states == 2
    drive.send_states(bridge, [22], drive_id="someone-else")
    serve(bridge)
    harness.spin_until(lambda: len(seen) > 1, timeout=0.3)
    assert ticks_of(bridge, seen) == [21]
    assert "wrong drive" in bridge.fault
