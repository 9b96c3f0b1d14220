"""A networked servo drive, emulated: the plant core on its own 1 kHz clock behind UDP.

No ROS in here: this is the stand-in for a real drive on the network, the other end of
the drive bridge. It speaks ``drive_protocol`` on a UDP socket, ticks on absolute
deadlines, applies the newest valid command each tick and, like a real drive, disables
itself when the host goes silent. Start it with ``xystage drive-emulator --port PORT``.
"""
from __future__ import annotations

import gc
import select
import socket
import time

import numpy as np

from xy_stage_drive import protocol as proto
from xy_stage_sim.parameters import AXES, axis_plant
from xy_stage_sim.plant import I, X, initial_sensor, initial_state, measure, step_two_axes


class DriveEmulator:
    def __init__(self, stage_values: dict, port: int, host: str = "127.0.0.1",
                 drive_id: str = "xy-emulator", command_timeout: float = 0.2,
                 max_command_age: int = 100):
        self.values = stage_values
        self.sample_time = stage_values["sample_time"]
        self.period_ns = int(round(self.sample_time * 1e9))
        self.substeps = stage_values["substeps"]
        self.plants = {a: axis_plant(stage_values, a) for a in AXES}
        self.states = {a: initial_state(stage_values[f"{a}.initial_position"]) for a in AXES}
        self.sensors = {a: initial_sensor() for a in AXES}
        self.measured, self.velocity = {}, {}
        for a in AXES:                          # the reading of tick 0
            self.measured[a], self.velocity[a] = measure(self.plants[a], self.states[a],
                                                         self.sensors[a], 0, self.sample_time)
        self.drive_id = drive_id
        self.timeout_ns = int(command_timeout * 1e9)
        self.max_command_age = max_command_age     # ticks: an answer to an older state is late
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.sock.setblocking(False)
        self.poller = select.poll()
        self.poller.register(self.sock, select.POLLIN)
        self.address = self.sock.getsockname()
        self.host_address = None
        self.awaiting_hello = True
        self.enabled = False
        self.fault = proto.FaultCode.NONE
        self.fault_detail = ""
        self.current = [0.0, 0.0]
        self.applied = [0.0, 0.0]
        self.command_sequence = 0
        self.last_command_ns = 0
        self.tick = 0
        self.sequence = 0
        self.sent_ns: dict[int, int] = {}
        self.round_trips_us: list[float] = []
        self.deadline_misses = 0
        self.rejected = 0
        self.late = 0
        self.command_tick: int | None = None   # the state the newest applied command answers
        self.active_ticks = 0                  # ticks stepped enabled, once answers flow
        self.stale_ticks = 0                   # ... of them without the answer to the last state
        self.answering = self.last_timely = False
        self.events: list[tuple[float, str]] = []     # (drive time [s], what happened)

    # ------------------------------------------------------------------ commands
    def set_fault(self, code: proto.FaultCode, detail: str) -> None:
        if self.fault == proto.FaultCode.NONE:
            self.fault, self.fault_detail = code, detail
            self.enabled = False
            self.events.append((self.tick * self.sample_time, f"fault {code.name}: {detail}"))

    def travel_violation(self) -> str | None:
        for a in AXES:
            x = self.states[a][X]
            if not self.values[f"{a}.travel_min"] <= x <= self.values[f"{a}.travel_max"]:
                return f"travel limit on axis {a}: {x * 1e3:.3f} mm"
        return None

    def on_datagram(self, data: bytes, sender, now_ns: int) -> None:
        try:
            cmd = proto.parse_command(data)
        except proto.ProtocolError:
            self.rejected += 1
            return
        if sender != self.host_address:
            # a new host: a new session, numbered afresh, and the drive starts disabled; it
            # can enable only after a first packet that does not ask for it (a hello)
            if self.enabled:
                self.events.append((self.tick * self.sample_time, f"new host {sender}: disabled"))
            self.enabled = False
            self.command_sequence = 0
            self.awaiting_hello = True
        elif cmd.sequence <= self.command_sequence:
            self.rejected += 1                          # repeated or older: never applied
            return
        self.command_sequence = cmd.sequence
        self.host_address = sender
        if cmd.flags & proto.ENABLE and cmd.tick + self.max_command_age < self.tick:
            self.rejected += 1                          # late: answers a state long gone
            self.late += 1
            return
        self.last_command_ns = now_ns
        sent = self.sent_ns.pop(cmd.tick, None)
        if sent is not None and cmd.flags & proto.ENABLE:    # answers, not keep-alives
            self.round_trips_us.append((now_ns - sent) / 1e3)
        if cmd.flags & proto.RESET and self.fault != proto.FaultCode.NONE:
            if self.travel_violation() is None:
                self.events.append((self.tick * self.sample_time, "reset"))
                self.fault, self.fault_detail = proto.FaultCode.NONE, ""
        current = list(cmd.current)
        limit = [self.plants[a].current_limit for a in AXES]
        if not proto.finite(current) or any(abs(c) > m * (1 + 1e-9) for c, m in zip(current, limit)):
            self.set_fault(proto.FaultCode.BAD_COMMAND, f"command {current}")
            return
        wants = bool(cmd.flags & proto.ENABLE)
        if self.awaiting_hello:
            if wants:
                wants = False          # a new session's first word may not be "enable"
            else:
                self.awaiting_hello = False
        if wants != self.enabled and self.fault == proto.FaultCode.NONE:
            self.enabled = wants
            self.events.append((self.tick * self.sample_time, "enabled" if wants else "disabled"))
        self.current = current
        self.command_tick = cmd.tick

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
        if self.enabled and now_ns - self.last_command_ns > self.timeout_ns:
            self.set_fault(proto.FaultCode.COMMAND_TIMEOUT,
                           f"no valid command for {(now_ns - self.last_command_ns) / 1e6:.1f} ms")
        active = self.enabled and self.fault == proto.FaultCode.NONE
        if active:
            # at deadline k+1 the command should answer state k, else the drive applies an
            # older one (the answer came late, or never): the drive's own late-or-missing.
            # Counted once answers flow (two deadlines in a row served in time), not while
            # the host only keeps the link alive
            timely = self.command_tick is not None and self.command_tick >= self.tick
            self.answering = self.answering or (timely and self.last_timely)
            self.last_timely = timely
            if self.answering:
                self.active_ticks += 1
                self.stale_ticks += not timely
        self.applied = [c if active else 0.0 for c in self.current]
        t = self.tick * self.sample_time
        step_two_axes(self.plants["x"], self.plants["y"], self.states["x"], self.states["y"],
                      self.applied[0], self.applied[1], t, self.sample_time, self.substeps)
        self.tick += 1
        for a in AXES:
            self.measured[a], self.velocity[a] = measure(self.plants[a], self.states[a],
                                                         self.sensors[a], self.tick,
                                                         self.sample_time)
        violation = self.travel_violation()
        if violation:
            self.set_fault(proto.FaultCode.TRAVEL_LIMIT, violation)

    def send_state(self) -> None:
        if self.host_address is None:
            return
        self.sequence += 1
        flags = (proto.ENABLED if self.enabled else 0) | \
            (proto.FAULT if self.fault != proto.FaultCode.NONE else 0)
        current = [float(self.states[a][I] if self.plants[a].current_loop else self.applied[i])
                   for i, a in enumerate(AXES)]
        packet = proto.build_state(
            sequence=self.sequence, tick=self.tick, drive_id=self.drive_id, flags=flags,
            fault=int(self.fault), command_sequence=self.command_sequence,
            round_trip_us=int(self.round_trips_us[-1]) if self.round_trips_us else 0,
            deadline_misses=self.deadline_misses, rejected=self.rejected,
            position=[float(self.measured[a]) for a in AXES],
            velocity=[float(self.velocity[a]) for a in AXES], current=current)
        now = time.monotonic_ns()
        self.sent_ns[self.tick] = now
        self.sent_ns.pop(self.tick - 1000, None)
        try:
            self.sock.sendto(packet, self.host_address)
        except OSError:
            pass

    def run(self, duration: float | None = None, stop=lambda: False) -> dict:
        """Tick until ``duration`` seconds have passed or ``stop()`` is true."""
        gc.collect()
        gc.freeze()      # the start-up heap out of the collector's reach: no 10-20 ms pauses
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
            if end is not None and time.monotonic_ns() >= end:
                break
        return self.statistics()

    def statistics(self) -> dict:
        rtt = np.array(self.round_trips_us)
        return {"ticks": self.tick, "deadline_misses": self.deadline_misses,
                "deadline_miss_rate": self.deadline_misses / max(self.tick, 1),
                "rejected_packets": self.rejected, "late_commands": self.late,
                "enabled_ticks": self.active_ticks, "stale_ticks": self.stale_ticks,
                "stale_tick_rate": self.stale_ticks / max(self.active_ticks, 1),
                "round_trip_p50_us": float(np.percentile(rtt, 50)) if rtt.size else None,
                "round_trip_p99_us": float(np.percentile(rtt, 99)) if rtt.size else None,
                "fault": self.fault.name, "events": self.events[-20:]}

    def close(self) -> None:
        self.sock.close()
