"""The drive emulator on its own (no ROS): a raw UDP host drives it and breaks the rules."""
import math
import socket
import threading
import time

import pytest

from xy_stage_analysis.presets import load_preset
from xy_stage_drive import protocol as proto
from xy_stage_drive.emulator import DriveEmulator

# Wall-clock timing on a shared 2-core VM (stalls of 35-150 ms now and then): a failure
# that repeats three times is real, a single one may be the machine.
pytestmark = pytest.mark.flaky(reruns=2, reruns_delay=1)


class Host:
    def __init__(self, address):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.connect(address)
        self.sock.settimeout(0.5)
        self.sequence = 0
        self.last = None

    def send(self, flags=0, current=(0.0, 0.0), sequence=None, raw=None):
        if raw is not None:
            self.sock.send(raw)
            return
        self.sequence = self.sequence + 1 if sequence is None else sequence
        tick = self.last.tick if self.last is not None else 0
        self.sock.send(proto.build_command(self.sequence, tick, flags, current))

    def run(self, seconds, flags=0, current=(0.0, 0.0), answer=True):
        """Answer every state for ``seconds``; return the states seen."""
        seen, end = [], time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                self.last = proto.parse_state(self.sock.recv(2048))
            except socket.timeout:
                if answer:
                    self.send(flags, current)
                continue
            seen.append(self.last)
            if answer:
                self.send(flags, current)
        return seen


TIMEOUT = 0.3     # the drive's watchdog here: well above this VM's usual stalls


@pytest.fixture
def emulator():
    values = dict(load_preset("reference").nodes["/stage"])
    emu = DriveEmulator(values, port=0, command_timeout=TIMEOUT)
    stop = threading.Event()
    thread = threading.Thread(target=emu.run, kwargs=dict(stop=stop.is_set), daemon=True)
    thread.start()
    host = Host(emu.address)
    host.send()                       # say hello: the drive learns where to send its state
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
    bad = bytearray(proto.build_command(host.sequence + 1, 0, proto.ENABLE, [9.0, 9.0]))
    bad[12] ^= 0xFF
    host.send(raw=bytes(bad))
    host.send(proto.ENABLE, (5.0, 5.0), sequence=host.sequence)     # repeats the last number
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


def test_a_new_host_cannot_enable_with_its_first_packet(emulator):
    emu, host = emulator
    host.run(0.2, flags=proto.ENABLE, current=(1.0, 0.0))
    intruder = Host(emu.address)
    intruder.send(proto.ENABLE, (3.0, 0.0))          # first word of a new session: "enable"
    states = intruder.run(0.2, flags=proto.ENABLE, current=(3.0, 0.0), answer=False)
    assert states and all(not s.flags & proto.ENABLED for s in states[-50:])


def test_one_drain_takes_every_queued_command_and_applies_the_newest():
    values = dict(load_preset("reference").nodes["/stage"])
    emu = DriveEmulator(values, port=0)               # not ticking: the test drains by hand
    try:
        host = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        host.connect(emu.address)
        host.send(proto.build_command(1, 0, 0, [0.0, 0.0]))                  # hello
        for sequence, current in ((2, 0.5), (3, 1.0), (4, 1.5)):            # queued at once
            host.send(proto.build_command(sequence, 0, proto.ENABLE, [current, -current]))
        emu.drain()
        assert emu.command_sequence == 4 and emu.current == [1.5, -1.5] and emu.enabled
        assert emu.rejected == 0
        emu.drain()                                   # nothing left: returns at once
        assert emu.command_sequence == 4
        host.close()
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
