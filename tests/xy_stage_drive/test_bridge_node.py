"""The drive bridge's network side against a fake drive: which states it publishes, when.

A plain UDP socket plays the drive and queues state packets in the bridge's socket before
the bridge looks (loopback delivers a datagram before ``sendto`` returns), so what one
``service()`` does with a backlog is checked without any timing. The bridge against the
drive emulator and the whole graph: tests/xy_stage_bringup/test_drive_bridge.py.
"""
import gc
import socket
import time

import math

import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool, Trigger

from stage_contract import topics
from stage_contract.ros import DIAGNOSTICS_QOS, STATE_QOS
from xy_stage_drive import auth
from xy_stage_drive import protocol as proto
from xy_stage_drive.bridge_node import DriveBridgeNode

from support.ros_harness import Harness


class FakeDrive:
    """The drive end: answers the bridge's HELLO, then sends the states a test asks for,
    numbered and sealed like a drive does."""

    def __init__(self, key=auth.LOOPBACK_KEY):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(2.0)
        self.address = self.sock.getsockname()
        self.sessions = auth.DriveSessions(key, "xy-emulator")
        self.sequence = 0

    def receive(self):
        """The next datagram from the bridge: a HELLO is answered, a command opened."""
        data, sender = self.sock.recvfrom(2048)
        if auth.is_handshake(data):
            self.sock.sendto(self.sessions.on_hello(data, sender), sender)
            return "hello"
        body, new_session = self.sessions.open_command(data, sender)
        return "new session" if new_session else proto.command_of(body)

    def accept(self, harness, bridge):
        """The handshake: the bridge's HELLO answered, its WELCOME read, its first command
        opens the session."""
        assert self.receive() == "hello"
        assert harness.spin_until(lambda: bridge.session.established)
        while self.receive() == "hello":           # a HELLO said again meanwhile
            pass
        assert self.sessions.current.key == bridge.session.session_key

    def send_states(self, bridge, ticks, drive_id="xy-emulator"):
        for tick in ticks:
            self.sequence += 1
            self.sock.sendto(*self.sessions.seal_state(proto.state_body(
                sequence=self.sequence, tick=tick, drive_id=drive_id, flags=proto.ENABLED,
                fault=0, command_sequence=0, round_trip_us=0, deadline_misses=0, rejected=0,
                position=[tick * 1e-6, 0.0], velocity=[0.0, 0.0], current=[0.0, 0.0])))


@pytest.fixture
def rig():
    harness = Harness()
    drive = FakeDrive()
    bridge = harness.add(DriveBridgeNode, {
        "drive_address": f"udp://127.0.0.1:{drive.address[1]}",
        "expected_drive_id": "xy-emulator", "following_error_limit": 0.0})
    drive.accept(harness, bridge)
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
    return [topics.tick_of(topics.stamp_ns(m.header.stamp),
                           bridge.sample_ns) - wire_origin for m in messages]


def answer(bridge, tick):
    """Both controllers answer the state of drive tick ``tick``."""
    wire = bridge.origin_ns // bridge.sample_ns + tick
    for axis in topics.AXES:
        bridge.on_command(axis, wire, 0.0, 0.0)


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


def test_the_grid_timer_follows_the_drives_tick_grid(rig):
    """The grid timer's period puts its calls GRID_EARLY_S before the drive's states are
    due, whatever phase it started with; a state is overdue only until it is periods late
    (a silent drive is not polled for)."""
    harness, drive, bridge, seen = rig
    ts = bridge.sample_ns
    assert bridge.grid_period_ns(12_345) == ts            # no state yet: Ts, any phase
    assert not bridge.overdue(time.monotonic_ns())
    drive.send_states(bridge, [50])
    serve(bridge)
    assert bridge.arrival_ns is not None
    early = int(bridge.GRID_EARLY_S * 1e9)
    bridge.arrival_ns = 7 * ts + early                   # the drive's grid: 0 (mod Ts)
    assert bridge.grid_period_ns(1000 * ts) == ts          # on the grid already
    assert bridge.grid_period_ns(1000 * ts + 100_000) == ts - 100_000   # late: shorter
    assert bridge.grid_period_ns(1000 * ts - 100_000) == ts + 100_000   # early: longer
    for offset in range(0, ts, ts // 7):                  # by half a period at most
        assert ts // 2 <= bridge.grid_period_ns(offset) <= ts + ts // 2
    now = time.monotonic_ns()
    bridge.arrival_ns = now - 50 * ts                     # as if state 50 arrived just now
    bridge.next_due_ns = bridge.arrival_ns + 51 * ts
    assert not bridge.overdue(now)
    assert bridge.overdue(now + ts)                       # its successor is due
    assert not bridge.overdue(now + 5 * ts)               # periods overdue: a silent drive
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


# --- the authenticated link ------------------------------------------------------------------

def test_states_not_sealed_for_the_session_are_dropped(rig):
    harness, drive, bridge, seen = rig
    drive.send_states(bridge, [40])
    serve(bridge)
    body = proto.state_body(sequence=drive.sequence + 1, tick=41, drive_id="xy-emulator",
                            flags=proto.ENABLED, fault=0, command_sequence=0, round_trip_us=0,
                            deadline_misses=0, rejected=0, position=[0.5, 0.5],
                            velocity=[0.0, 0.0], current=[0.0, 0.0])
    target = bridge.sock.getsockname()
    for key in (auth.LOOPBACK_KEY, bytes(range(32))):      # the long-term key, another key
        drive.sock.sendto(auth.seal(key, body), target)
    drive.sock.sendto(proto.state_body(**{**dict(sequence=99, tick=42, drive_id="xy-emulator",
                                                  flags=0, fault=0, command_sequence=0,
                                                  round_trip_us=0, deadline_misses=0, rejected=0,
                                                  position=[0.5, 0.5], velocity=[0.0, 0.0],
                                                  current=[0.0, 0.0])}) + bytes(32), target)
    time.sleep(0.002)
    bridge.service()
    assert bridge.stats.bad_packets == 3 and bridge.drive_tick == 40
    drive.send_states(bridge, [43])
    serve(bridge)
    harness.spin_until(lambda: len(seen) >= 2, timeout=1.0)
    assert ticks_of(bridge, seen) == [40, 43] and seen[-1].position[0] == pytest.approx(43e-6)


def test_a_new_session_after_silence_and_the_old_sessions_states_fail(rig):
    harness, drive, bridge, seen = rig
    drive.send_states(bridge, [100, 101])
    serve(bridge)
    old_key = bridge.session.session_key
    hellos = bridge.stats.hellos_sent
    time.sleep(bridge.params["state_timeout"] + 0.05)      # the drive silent: HELLO again
    assert harness.spin_until(lambda: bridge.stats.hellos_sent > hellos, timeout=1.0)
    assert "drive silent" in bridge.fault
    assert drive.receive() == "hello"
    recorded = drive.sessions.seal_state(proto.state_body(
        sequence=drive.sequence + 1, tick=102, drive_id="xy-emulator", flags=0, fault=0,
        command_sequence=0, round_trip_us=0, deadline_misses=0, rejected=0,
        position=[0.0, 0.0], velocity=[0.0, 0.0], current=[0.0, 0.0]))   # the old session's
    assert harness.spin_until(lambda: bridge.session.session_key != old_key, timeout=1.0)
    while drive.receive() != "new session":      # old keep-alives, then the new session's
        pass                                      # first command
    assert drive.sessions.current.key == bridge.session.session_key
    drive.sock.sendto(*recorded)
    time.sleep(0.002)
    bridge.service()
    assert bridge.stats.bad_packets == 1 and bridge.stats.sessions == 2
    drive.sequence = 0                            # a restarted drive: numbering, clock anew
    drive.send_states(bridge, [3])
    serve(bridge)
    assert bridge.stats.drive_restarts == 1 and bridge.state_sequence == 1
    assert bridge.drive_tick == 3


def fresh_bridge(harness, drive, **params):
    return harness.add(DriveBridgeNode, {
        "drive_address": f"udp://127.0.0.1:{drive.address[1]}",
        "expected_drive_id": "xy-emulator", "following_error_limit": 0.0, **params})


def test_the_report_is_a_diagnostic_array_to_rclpy(rig):
    """The report goes out as CDR bytes (stage_contract.cdr): a typed subscriber reads the
    bridge's status, every value as ``str(v)`` in the bridge's order, stamped on the
    drive's time."""
    harness, drive, bridge, seen = rig
    arrays = []
    harness.node("diagnostics_reader").create_subscription(
        DiagnosticArray, topics.DIAGNOSTICS, arrays.append, DIAGNOSTICS_QOS)
    drive.send_states(bridge, [40])
    serve(bridge)
    report = bridge.report()
    bridge.publish_diagnostics(report)
    assert harness.spin_until(lambda: any(
        topics.stamp_ns(m.header.stamp) == bridge.origin_ns + 40 * bridge.sample_ns
        for m in arrays))
    (status,) = [m for m in arrays if topics.stamp_ns(m.header.stamp)
                 == bridge.origin_ns + 40 * bridge.sample_ns][-1].status
    level, message, values = report
    assert (level, message) == ("WARN", "disabled")
    assert (status.level, status.name, status.message, status.hardware_id) == \
        (DiagnosticStatus.WARN, "xy_stage_sim: drive bridge", "disabled", "xy_stage_sim")
    pairs = [(kv.key, kv.value) for kv in status.values]
    assert pairs == [(k, str(v)) for k, v in values.items()]
    assert ("drive_id", "xy-emulator") in pairs and ("drive_verified", "True") in pairs


def test_hello_is_said_again_until_it_is_answered_and_a_wrong_drive_faults():
    harness = Harness()
    drive = FakeDrive()
    drive.sessions.drive_id = "the-lab-x-axis"
    try:
        bridge = fresh_bridge(harness, drive)
        first, sender = drive.sock.recvfrom(2048)  # not answered yet ...
        assert auth.is_handshake(first)
        harness.spin_until(lambda: False, timeout=0.35)
        drive.sock.settimeout(0.05)
        hellos = 0
        try:
            while True:
                data, sender = drive.sock.recvfrom(2048)
                hellos += auth.is_handshake(data)
        except socket.timeout:
            pass
        assert 2 <= hellos <= 5                    # ... said again every 0.1 s
        drive.sock.settimeout(2.0)
        drive.sock.sendto(drive.sessions.on_hello(first, sender), sender)   # answered late:
        assert harness.spin_until(lambda: bridge.stats.stale_states == 1, timeout=2.0)
        assert not bridge.session.established and not bridge.fault        # stale, unused
        # answer the bridge's newest HELLO until one WELCOME meets it current: the bridge
        # says HELLO again every 0.1 s, and on a loaded machine a single answer may arrive
        # after the next HELLO (then it is stale, as above)
        deadline = time.monotonic() + 2.0
        while "wrong drive" not in bridge.fault and time.monotonic() < deadline:
            drive.sock.sendto(drive.sessions.on_hello(bridge.last_hello, sender), sender)
            harness.spin_until(lambda: "wrong drive" in bridge.fault, timeout=0.05)
        assert "wrong drive" in bridge.fault
        assert "it reports 'the-lab-x-axis', expected 'xy-emulator'" in bridge.fault
        assert not bridge.session.established
    finally:
        harness.close()
        drive.sock.close()


def test_a_key_mismatch_refuses_the_enable_with_the_reason(tmp_path):
    harness = Harness()
    drive = FakeDrive(key=bytes(range(1, 33)))     # the drive's secret; the bridge has none
    try:
        bridge = fresh_bridge(harness, drive)
        with pytest.raises(auth.AuthError):         # the drive cannot authenticate its HELLO
            drive.receive()
        client = harness.node("client").create_client(SetBool, topics.ENABLE_SERVICE)
        answer = harness.call(client, SetBool.Request(data=True))
        assert not answer.success and not bridge.enabled
        assert "no answer to" in answer.message and "another key than the loopback key" \
            in answer.message
    finally:
        harness.close()
        drive.sock.close()


@pytest.mark.parametrize("mode, text, message", [
    (0o644, "11" * 32, "accessible by group or others"),
    (0o600, "not a key", "64 hex digits"),
    (None, None, "no such key file")])
def test_a_bad_key_file_refuses_to_start(tmp_path, mode, text, message):
    path = tmp_path / "drive.key"
    if text is not None:
        path.write_text(text)
        path.chmod(mode)
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        with pytest.raises(ValueError, match=message):
            DriveBridgeNode(context=context, parameter_overrides=[
                Parameter("expected_drive_id", value="xy-emulator"),
                Parameter("key_file", value=str(path))])
    finally:
        # the half-made node (/stage) lives in a reference cycle of the traceback until a
        # collection: until then a graph run of this session finds the domain busy
        gc.collect()
        rclpy.shutdown(context=context)


# ----------------------------------------------------------------- the lifecycle
class LifecycleClient:
    """A test node with the lifecycle and the compatibility services of /stage."""

    IDS = {"activate": Transition.TRANSITION_ACTIVATE,
           "deactivate": Transition.TRANSITION_DEACTIVATE}

    def __init__(self, harness):
        self.harness = harness
        node = harness.node("lifecycle_client")
        self.change = node.create_client(ChangeState, "/stage/change_state")
        self.get = node.create_client(GetState, "/stage/get_state")
        self.enable = node.create_client(SetBool, topics.ENABLE_SERVICE)
        self.reset = node.create_client(Trigger, topics.RESET_SERVICE)

    def state(self) -> str:
        return self.harness.call(self.get, GetState.Request()).current_state.label

    def set(self, label: str) -> bool:
        request = ChangeState.Request(transition=Transition(id=self.IDS[label], label=label))
        return self.harness.call(self.change, request).success


def enable_flags(drive) -> int:
    """The ENABLE flag of the newest COMMAND the bridge has sent the drive (a transition
    sends one at once; the ones queued before it are read and dropped)."""
    flags = None
    drive.sock.setblocking(False)
    try:
        while True:
            try:
                packet = drive.receive()
            except BlockingIOError:
                break
            if not isinstance(packet, str):
                flags = packet.flags & proto.ENABLE
    finally:
        drive.sock.settimeout(2.0)
    assert flags is not None, "no command from the bridge"
    return flags


def test_the_bridge_is_managed_activate_waits_for_the_drive_and_a_fault(rig):
    harness, drive, bridge, seen = rig
    client = LifecycleClient(harness)
    assert client.state() == "inactive" and not bridge.enabled           # connected, servo off
    assert not client.set("activate")                       # no state from the drive yet
    assert "has not identified itself" in bridge.refusal
    assert client.state() == "inactive" and not bridge.enabled
    assert not client.set("deactivate") and client.state() == "inactive"    # not allowed

    drive.send_states(bridge, [1])
    serve(bridge)
    assert bridge.drive_verified
    assert client.set("activate") and client.state() == "active" and bridge.enabled
    assert enable_flags(drive)                              # the drive is told: ENABLE
    bridge.on_command("x", bridge.origin_ns // bridge.sample_ns + 1, math.nan, 0.0)
    assert "invalid command on axis x" in bridge.fault      # a fault: motion stopped
    assert not enable_flags(drive) and client.state() == "active"

    assert client.set("deactivate") and client.state() == "inactive" and not bridge.enabled
    assert not client.set("activate") and "reset first" in bridge.refusal   # fault holds
    answer = harness.call(client.enable, SetBool.Request(data=True))
    assert not answer.success and "reset first" in answer.message
    assert client.state() == "inactive"
    answer = harness.call(client.reset, Trigger.Request())
    assert answer.success and "invalid command" in answer.message and not bridge.fault
    answer = harness.call(client.enable, SetBool.Request(data=True))   # = activate
    assert answer.success and answer.message == "enabled (lifecycle: active)"
    assert client.state() == "active" and bridge.enabled and enable_flags(drive)
    answer = harness.call(client.enable, SetBool.Request(data=False))  # = deactivate
    assert answer.success and client.state() == "inactive" and not enable_flags(drive)


def test_auto_enable_activates_the_bridge_once_the_drive_identified_itself():
    harness = Harness()
    drive = FakeDrive()
    try:
        bridge = fresh_bridge(harness, drive, auto_enable=True)
        drive.accept(harness, bridge)
        assert bridge.lifecycle_state == "inactive"
        drive.send_states(bridge, [1])
        serve(bridge)
        assert harness.spin_until(lambda: bridge.lifecycle_state == "active")
        assert bridge.enabled
    finally:
        harness.close()
        drive.sock.close()
