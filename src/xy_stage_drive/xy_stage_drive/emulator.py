"""A networked servo drive, emulated: the plant core on its own 1 kHz clock behind UDP.

No ROS in here: this is the stand-in for a real drive on the network, the other end of
the drive bridge. It speaks ``drive_protocol`` on a UDP socket, ticks on absolute
deadlines, applies the newest valid command each tick and, like a real drive, disables
itself when the host goes silent. The rules (checks, fault latch, watchdog, statistics)
and the plant are the drive core's (``xy_stage_sim.drive``), as in the simulated stage;
this module is the network side only. Start it with ``xystage drive-emulator --port PORT``.

Every packet is authenticated (``auth.py``): it answers a valid HELLO with a WELCOME,
takes commands only from its current session (``auth.DriveSessions``: a new session begins
with the first command sealed with a new handshake's key, and starts disabled), drops and
counts in ``rejected`` anything else (a bad tag, a stranger, a replay), and sends its
states, sealed, to the current session's host only. ``key`` is the drive's secret (from
its key file); ``auth.LOOPBACK_KEY`` is the well-known one for an emulator on loopback.
"""
from __future__ import annotations

import collections
import select
import socket
import time

from stage_contract.runtime import freeze_heap
from xy_stage_drive import auth
from xy_stage_drive import protocol as proto
from xy_stage_sim import drive
from xy_stage_sim.parameters import AXES


class DriveEmulator:
    def __init__(self, stage_values: dict, port: int, host: str = "127.0.0.1",
                 drive_id: str = "xy-emulator", command_timeout: float = 0.2,
                 max_command_age: int = 100, key: bytes = auth.LOOPBACK_KEY):
        self.values = stage_values
        self.sample_time = stage_values["sample_time"]
        self.period_ns = int(round(self.sample_time * 1e9))
        self.axes = drive.SimulatedAxes(stage_values, self.sample_time, stage_values["substeps"])
        self.plants, self.states = self.axes.plants, self.axes.states
        self.measured, self.velocity = self.axes.measured, self.axes.velocity
        self.travel = [(stage_values[f"{a}.travel_min"], stage_values[f"{a}.travel_max"])
                       for a in AXES]
        self.current_limits = self.axes.current_limits()
        self.drive_id = drive_id
        self.command_watchdog = drive.Watchdog(command_timeout, 0)
        self.max_command_age = max_command_age     # ticks: an answer to an older state is late
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.sock.setblocking(False)
        self.poller = select.poll()
        self.poller.register(self.sock, select.POLLIN)
        self.address = self.sock.getsockname()
        self.sessions = auth.DriveSessions(key, drive_id)
        self.awaiting_hello = True
        # a real drive switches itself off on a fault and takes no enable until reset
        self.servo = drive.Servo(disable_on_fault=True, enable_in_fault=False)
        self.current = [0.0, 0.0]
        self.applied = [0.0, 0.0]
        self.command_sequence = 0
        self.sequence = 0
        self.sent_ns: dict[int, int] = {}
        self.round_trips_us: list[float] = []
        # each state: sent this long after its deadline (the newest, bounded for a drive
        # that runs for days)
        self.send_lateness_us: collections.deque[int] = collections.deque(maxlen=100_000)
        self.deadline_misses = 0
        self.rejected = 0
        self.late = 0
        self.handshakes = 0            # WELCOMEs sent (valid HELLOs answered)
        self.sessions_started = 0
        self.command_tick: int | None = None   # the state the newest applied command answers
        self.answers = drive.AnswerTracker()
        self.events: list[tuple[float, str]] = []     # (drive time [s], what happened)

    # ------------------------------------------------------------------ the core's state
    @property
    def host_address(self):
        """Where the states go: the current session's host (None before a session)."""
        return None if self.sessions.current is None else self.sessions.current.address

    @property
    def tick(self) -> int:
        return self.axes.tick

    @property
    def enabled(self) -> bool:
        return self.servo.enabled

    @enabled.setter
    def enabled(self, on: bool) -> None:
        self.servo.enabled = on

    @property
    def fault(self) -> proto.FaultCode:
        """The wire code of the fault (the drive core's kind of the same name)."""
        return proto.FaultCode.NONE if self.servo.fault is None \
            else proto.FaultCode[self.servo.fault.kind.name]

    @property
    def fault_detail(self) -> str:
        return self.servo.fault_text or ""

    @property
    def last_command_ns(self) -> int:
        return self.command_watchdog.last_ns

    @last_command_ns.setter
    def last_command_ns(self, now_ns: int) -> None:
        self.command_watchdog.feed(now_ns)

    @property
    def timeout_ns(self) -> int:
        return self.command_watchdog.timeout_ns

    @property
    def active_ticks(self) -> int:
        return self.answers.active_ticks

    @property
    def stale_ticks(self) -> int:
        return self.answers.stale_ticks

    # ------------------------------------------------------------------ commands
    def set_fault(self, fault: drive.Fault) -> None:
        if self.servo.latch(fault, self.tick):
            self.events.append((self.tick * self.sample_time,
                                f"fault {fault.kind.name}: {fault.text}"))

    def on_datagram(self, data: bytes, sender, now_ns: int) -> None:
        """One datagram: a HELLO is answered, a COMMAND of the session applied; anything
        else is counted in ``rejected`` and changes nothing (nor where the states go)."""
        if auth.is_handshake(data):
            self.on_hello(data, sender)
            return
        try:
            proto.check_format(data, proto.COMMAND)
            body, new_session = self.sessions.open_command(data, sender)
        except proto.BAD_PACKET:
            self.rejected += 1                # malformed, forged, corrupted, a stranger's
            return
        cmd = proto.command_of(body)
        if new_session:
            # a new session, numbered afresh, and the drive starts disabled; it can enable
            # only after a first command that does not ask for it
            self.sessions_started += 1
            if self.enabled:
                self.events.append((self.tick * self.sample_time,
                                    f"new session from {sender}: disabled"))
            self.enabled = False
            self.command_sequence = 0
            self.awaiting_hello = True
        try:
            self.sessions.current.accept_sequence(cmd.sequence)
        except auth.AuthError:
            self.rejected += 1                # repeated or older: a replay, never applied
            return
        self.command_sequence = cmd.sequence
        if cmd.flags & proto.ENABLE and cmd.tick + self.max_command_age < self.tick:
            self.rejected += 1                          # late: answers a state long gone
            self.late += 1
            return
        self.command_watchdog.feed(now_ns)
        sent = self.sent_ns.pop(cmd.tick, None)
        if sent is not None and cmd.flags & proto.ENABLE:    # answers, not keep-alives
            self.round_trips_us.append((now_ns - sent) / 1e3)
        if cmd.flags & proto.RESET and self.servo.fault is not None:
            cleared, _ = self.servo.reset(drive.travel_fault(self.axes.positions(), self.travel))
            if cleared:
                self.events.append((self.tick * self.sample_time, "reset"))
        current = list(cmd.current)
        for axis, value, limit in zip(AXES, current, self.current_limits):
            problem = drive.command_fault(axis, value, 0.0, limit)
            if problem:
                self.set_fault(problem)
                return
        wants = bool(cmd.flags & proto.ENABLE)
        if self.awaiting_hello:
            if wants:
                wants = False          # a new session's first word may not be "enable"
            else:
                self.awaiting_hello = False
        if wants != self.enabled and self.servo.fault is None:
            self.servo.switch(wants, self.tick)
            self.events.append((self.tick * self.sample_time, "enabled" if wants else "disabled"))
        self.current = current
        self.command_tick = cmd.tick

    def on_hello(self, data: bytes, sender) -> None:
        """Answer a valid HELLO with a WELCOME; the session stays as it is until the first
        command sealed with the new session key (``auth.DriveSessions``)."""
        try:
            welcome = self.sessions.on_hello(data, sender)
        except auth.AuthError:
            self.rejected += 1                # another key, or not a HELLO (a WELCOME)
            return
        self.handshakes += 1
        try:
            self.sock.sendto(welcome, sender)
        except OSError:
            pass

    def drain(self) -> None:
        """Handle every command that has arrived (the newest valid one is applied next)."""
        while self.poller.poll(0):     # ~2 us when empty; a recv that raises costs ~10 us
            try:
                data, sender = self.sock.recvfrom(2048)
            except OSError:            # the host's port is gone (ICMP): nothing to read
                return
            self.on_datagram(data, sender, time.monotonic_ns())

    # ------------------------------------------------------------------ ticks
    def step(self, now_ns: int) -> None:
        if self.enabled and self.command_watchdog.expired(now_ns):
            self.set_fault(drive.Fault(
                drive.FaultKind.COMMAND_TIMEOUT,
                f"no valid command for {self.command_watchdog.age_ns(now_ns) / 1e6:.1f} ms"))
        active = self.servo.active
        if active:
            self.answers.count(self.command_tick, self.tick)
        self.applied = [drive.clip(c, limit) if active else 0.0
                        for c, limit in zip(self.current, self.current_limits)]
        self.axes.step(self.applied[0], self.applied[1])
        violation = drive.travel_fault(self.axes.positions(), self.travel)
        if violation:
            self.set_fault(violation)

    def send_state(self) -> None:
        session = self.sessions.current
        if session is None:
            return
        self.sequence += 1
        flags = (proto.ENABLED if self.enabled else 0) | \
            (proto.FAULT if self.servo.fault is not None else 0)
        current = [self.axes.carried_current(a, self.applied[i]) for i, a in enumerate(AXES)]
        packet = proto.build_state(
            session.sealer, sequence=self.sequence, tick=self.tick, drive_id=self.drive_id, flags=flags,
            fault=int(self.fault), command_sequence=self.command_sequence,
            round_trip_us=int(self.round_trips_us[-1]) if self.round_trips_us else 0,
            deadline_misses=self.deadline_misses, rejected=self.rejected,
            position=[float(self.measured[a]) for a in AXES],
            velocity=[float(self.velocity[a]) for a in AXES], current=current)
        now = time.monotonic_ns()
        self.sent_ns[self.tick] = now
        self.sent_ns.pop(self.tick - 1000, None)
        try:
            self.sock.sendto(packet, session.address)
        except OSError:
            pass

    def run(self, duration: float | None = None, stop=lambda: False) -> dict:
        """Tick until ``duration`` seconds have passed or ``stop()`` is true."""
        freeze_heap()      # the start-up heap out of the collector's reach: no 10-20 ms pauses
        origin = time.monotonic_ns() + self.period_ns
        k = 0
        end = None if duration is None else origin + int(duration * 1e9)
        while not stop():
            deadline = origin + (k + 1) * self.period_ns
            while True:                               # wait, handling commands as they come
                now = time.monotonic_ns()
                if now >= deadline:
                    break
                readable, _, _ = select.select([self.sock], [], [], (deadline - now) / 1e9)
                if readable:
                    self.drain()
            self.drain()
            lateness = time.monotonic_ns() - deadline
            k += 1
            if lateness > self.period_ns:
                missed = lateness // self.period_ns
                self.deadline_misses += int(missed)
                k += int(missed)
            while self.tick < k:
                self.step(time.monotonic_ns())
            self.send_state()
            self.send_lateness_us.append((time.monotonic_ns() - deadline) // 1000)
            if end is not None and time.monotonic_ns() >= end:
                break
        return self.statistics()

    def statistics(self) -> dict:
        p50, p99, _ = drive.percentiles_us(self.round_trips_us)
        late_p50, late_p99, late_max = drive.percentiles_us(self.send_lateness_us)
        return {"ticks": self.tick, "deadline_misses": self.deadline_misses,
                "deadline_miss_rate": self.deadline_misses / max(self.tick, 1),
                "rejected_packets": self.rejected, "late_commands": self.late,
                "handshakes": self.handshakes, "sessions": self.sessions_started,
                "enabled_ticks": self.active_ticks, "stale_ticks": self.stale_ticks,
                "stale_tick_rate": self.answers.stale_rate,
                "round_trip_p50_us": p50, "round_trip_p99_us": p99,
                # a state sent late leaves its answer less than a period before the next
                # deadline: the drive's own share of stale ticks
                "state_lateness_p50_us": late_p50, "state_lateness_p99_us": late_p99,
                "state_lateness_max_us": late_max,
                "fault": self.fault.name, "events": self.events[-20:]}

    def close(self) -> None:
        self.sock.close()
