"""The drive emulator on its own (no ROS): a raw UDP host drives it and breaks the rules,
and a stranger without the key tries to take it over."""
import math
import socket
import threading
import time

import pytest

from xy_stage_analysis.presets import load_preset
from xy_stage_drive import auth
from xy_stage_drive import protocol as proto
from xy_stage_drive.emulator import DriveEmulator
from xy_stage_sim import drive

KEY = bytes(range(7, 39))          # the drive's secret in these tests

# Wall-clock timing on a shared 2-core VM (stalls of 35-150 ms now and then): a failure
# that repeats three times is real, a single one may be the machine.
pytestmark = pytest.mark.flaky(reruns=2, reruns_delay=1)


class Host:
    """A host of the drive: ``handshake()`` opens a session (HELLO, WELCOME), then it
    answers states with commands sealed with the session key. With another key than the
    drive's it is a stranger: its HELLO gets no answer, and it seals with its own key."""

    def __init__(self, address, key=KEY):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.connect(address)
        self.sock.settimeout(0.5)
        self.session = auth.HostSession(key)
        self.sealer = auth.Sealer(key)       # until a handshake: a stranger's own seal
        self.sequence = 0
        self.last = None
        self.received = 0                    # datagrams of any kind

    def handshake(self) -> bool:
        """HELLO until a WELCOME for it arrives (True), or 1 s without one (False)."""
        end, again = time.monotonic() + 1.0, 0.0
        while time.monotonic() < end:
            if time.monotonic() >= again:          # every 0.1 s, as the bridge does
                self.sock.send(self.session.hello())
                again = time.monotonic() + 0.1
            try:
                data = self.sock.recv(2048)
            except (socket.timeout, ConnectionRefusedError):
                continue
            self.received += 1
            try:
                self.session.on_welcome(data)
            except auth.AuthError:
                continue                           # a state of the old session, ...
            self.sealer = self.session.sealer
            return True
        return False

    def command(self, flags=0, current=(0.0, 0.0), sequence=None) -> bytes:
        self.sequence = self.sequence + 1 if sequence is None else sequence
        tick = self.last.tick if self.last is not None else 0
        return proto.build_command(self.sealer, self.sequence, tick, flags, current)

    def send(self, flags=0, current=(0.0, 0.0), sequence=None, raw=None):
        self.sock.send(raw if raw is not None else self.command(flags, current, sequence))

    def run(self, seconds, flags=0, current=(0.0, 0.0), answer=True):
        """Answer every state for ``seconds``; return the states seen."""
        seen, end = [], time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                data = self.sock.recv(2048)
            except socket.timeout:
                if answer:
                    self.send(flags, current)
                continue
            self.received += 1
            try:
                self.last = proto.parse_state(self.sealer, data)
            except proto.BAD_PACKET:
                continue
            seen.append(self.last)
            if answer:
                self.send(flags, current)
        return seen


TIMEOUT = 0.3     # the drive's watchdog here: well above this VM's usual stalls


@pytest.fixture
def emulator():
    values = dict(load_preset("reference").nodes["/stage"])
    emu = DriveEmulator(values, port=0, command_timeout=TIMEOUT, key=KEY)
    stop = threading.Event()
    thread = threading.Thread(target=emu.run, kwargs=dict(stop=stop.is_set), daemon=True)
    thread.start()
    host = Host(emu.address)
    assert host.handshake()
    host.send()                       # the session's first command: the states come to us
    yield emu, host
    stop.set()
    thread.join(timeout=2)
    emu.close()


def test_no_motion_until_enabled(emulator):
    emu, host = emulator
    states = host.run(0.3, flags=0, current=(2.0, 2.0))
    assert states and all(not s.flags & proto.ENABLED for s in states)
    assert states[-1].position[0] == 0.0 and list(states[-1].current) == [0.0, 0.0]
    states = host.run(0.3, flags=proto.ENABLE, current=(2.0, 0.0))
    assert states[-1].flags & proto.ENABLED and states[-1].position[0] > 1e-4
    assert states[-1].drive_id == "xy-emulator"
    assert all(b.sequence == a.sequence + 1 for a, b in zip(states, states[1:]))


def test_disables_itself_when_the_host_goes_silent(emulator):
    emu, host = emulator
    before = host.run(0.3, flags=proto.ENABLE, current=(2.0, 0.0))
    assert before[-1].flags & proto.ENABLED and not before[-1].flags & proto.FAULT
    last_answered = host.last.tick
    states = host.run(1.0, answer=False)
    faulted = [s for s in states if s.flags & proto.FAULT]
    assert faulted and faulted[0].fault == proto.FaultCode.COMMAND_TIMEOUT
    assert list(faulted[0].current) == [0.0, 0.0] and not faulted[0].flags & proto.ENABLED
    elapsed = (faulted[0].tick - last_answered) * 1e-3
    assert TIMEOUT - 0.01 < elapsed < TIMEOUT + 0.2     # its timeout, give or take a stall
    assert states[-1].velocity[0] == 0.0                 # stopped under friction


def test_corrupt_and_repeated_packets_are_dropped(emulator):
    emu, host = emulator
    host.run(0.1, flags=proto.ENABLE)
    last = host.sequence
    bad = bytearray(host.command(proto.ENABLE, [9.0, 9.0]))
    bad[12] ^= 0xFF
    host.send(raw=bytes(bad))
    host.send(proto.ENABLE, (5.0, 5.0), sequence=last)     # repeats the last number applied
    states = host.run(0.1, flags=proto.ENABLE)
    assert states[-1].rejected == 2 and not states[-1].flags & proto.FAULT
    assert all(abs(c) < 1e-12 for s in states for c in s.current)  # neither was applied


@pytest.mark.parametrize("current", [(math.nan, 0.0), (0.0, math.inf), (50.0, 0.0)])
def test_bad_commands_fault_and_reset_clears(emulator, current):
    emu, host = emulator
    host.run(0.1, flags=proto.ENABLE)
    host.send(proto.ENABLE, current)
    states = host.run(0.1, flags=proto.ENABLE)
    assert states[-1].fault == proto.FaultCode.BAD_COMMAND and not states[-1].flags & proto.ENABLED
    states = host.run(0.1, flags=proto.ENABLE | proto.RESET)
    assert states[-1].fault == proto.FaultCode.NONE and states[-1].flags & proto.ENABLED


def test_a_new_session_cannot_enable_with_its_first_packet(emulator):
    emu, host = emulator
    host.run(0.2, flags=proto.ENABLE, current=(1.0, 0.0))
    other = Host(emu.address)                        # another host with the key
    assert other.handshake()
    other.send(proto.ENABLE, (3.0, 0.0))             # first word of a new session: "enable"
    states = other.run(0.2, flags=proto.ENABLE, current=(3.0, 0.0), answer=False)
    assert states and all(not s.flags & proto.ENABLED for s in states[-50:])
    assert emu.host_address == other.sock.getsockname()       # the session is the other's


def test_the_session_numbers_commands_afresh_and_they_must_rise(emulator):
    emu, host = emulator
    host.run(0.1, flags=proto.ENABLE, current=(0.5, 0.0))
    assert host.handshake()                          # a new session with a low number
    host.send(0, sequence=3)
    states = host.run(0.2, flags=proto.ENABLE, current=(0.5, 0.0))
    assert states[-1].flags & proto.ENABLED and states[-1].rejected == 0
    assert emu.sessions_started == 2
    newest = host.sequence
    host.send(proto.ENABLE, (4.0, 4.0), sequence=states[-1].command_sequence - 5)  # older
    host.sequence = newest                                 # (its own numbering goes on)
    states = host.run(0.1, flags=proto.ENABLE, current=(0.5, 0.0))
    assert states[-1].rejected == 1
    assert all(abs(s.current[1]) < 1e-12 for s in states)


def test_a_stranger_without_the_key_cannot_take_the_drive(emulator):
    """The attack of issue 11: a second local client without the key sends a hello with
    RESET, enables, commands current and disables: nothing moves, the drive keeps its
    session with the host, its states never reach the stranger."""
    emu, host = emulator
    host.run(0.2, flags=0)                           # the host's session, drive disabled
    emu.set_fault(drive.Fault(drive.FaultKind.BAD_COMMAND,
                              "a latched fault the stranger wants cleared"))
    start = host.run(0.1, flags=0)[-1]
    assert start.flags & proto.FAULT
    stranger = Host(emu.address, key=auth.LOOPBACK_KEY)       # the well-known key, not KEY
    assert not stranger.handshake()                  # no WELCOME: its HELLO fails the HMAC
    recorded_hello = host.session.hello()            # and a replayed HELLO of the host ...
    stranger.sock.send(recorded_hello)
    stranger.sock.settimeout(0.3)
    for flags, current in ((proto.RESET, (0.0, 0.0)), (proto.ENABLE | proto.RESET, (0.5, 0.5)),
                           (proto.ENABLE, (0.5, 0.5)), (0, (0.0, 0.0))):
        for _ in range(20):
            stranger.send(flags, current)
    replayed = host.command(proto.ENABLE, (0.5, 0.0))  # ... nor the host's own command,
    stranger.sock.send(replayed)                     # sent from elsewhere
    seen = stranger.run(0.3, answer=False)
    states = host.run(0.3, flags=0)
    assert not seen                                  # no state went to the stranger
    assert stranger.received <= 1                    # at most the WELCOME it cannot use
    assert states, "the host lost its state packets"
    last = states[-1]
    assert last.flags & proto.FAULT and not last.flags & proto.ENABLED   # still latched, off
    assert last.position == start.position and list(last.current) == [0.0, 0.0]
    assert emu.host_address == host.sock.getsockname()
    # every stranger packet counted: its own HELLOs, 80 commands, the replayed command
    assert last.rejected >= start.rejected + 81
    # the host itself still commands the drive: reset and enable work for it
    host.run(0.2, flags=proto.RESET)
    states = host.run(0.3, flags=proto.ENABLE, current=(1.0, 0.0))
    assert states[-1].flags & proto.ENABLED and states[-1].position[0] > start.position[0]


def test_one_drain_takes_every_queued_command_and_applies_the_newest():
    values = dict(load_preset("reference").nodes["/stage"])
    emu = DriveEmulator(values, port=0)               # not ticking: the test drains by hand
    try:
        host = Host(emu.address, key=auth.LOOPBACK_KEY)
        host.sock.send(host.session.hello())
        emu.drain()                                   # the WELCOME is on its way
        host.session.on_welcome(host.sock.recv(2048))
        host.sealer = host.session.sealer
        host.send(0, sequence=1)                      # the session's first command
        for sequence, current in ((2, 0.5), (3, 1.0), (4, 1.5)):            # queued at once
            host.send(proto.ENABLE, [current, -current], sequence=sequence)
        emu.drain()
        assert emu.command_sequence == 4 and emu.current == [1.5, -1.5] and emu.enabled
        assert emu.rejected == 0
        emu.drain()                                   # nothing left: returns at once
        assert emu.command_sequence == 4
        host.sock.close()
    finally:
        emu.close()


def test_the_drive_counts_the_ticks_it_served_without_the_answer_to_the_last_state():
    values = dict(load_preset("reference").nodes["/stage"])
    emu = DriveEmulator(values, port=0)               # stepped by hand, commands put in by hand
    try:
        emu.enabled, emu.last_command_ns = True, 0
        emu.step(0)
        for tick, answered in ((1, 1), (2, 2), (3, 3), (4, 3), (5, 3), (6, 6)):
            assert emu.tick == tick
            emu.command_tick = answered               # the newest command answers this state
            emu.step(0)
        # counting starts at the second deadline in a row served in time (tick 2); ticks 4
        # and 5 ran on the answer to state 3
        assert (emu.active_ticks, emu.stale_ticks) == (5, 2)
        assert emu.statistics()["stale_tick_rate"] == 0.4
    finally:
        emu.close()
