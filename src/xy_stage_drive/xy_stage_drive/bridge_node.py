"""Drive bridge node: the drive contract on the ROS side, the UDP drive protocol on the other.

It replaces the stage node one for one (same topics, services and diagnostics), so the
planner, the controllers and the recorder run unchanged against a networked drive. It
refuses to start unless ``expected_drive_id`` names the drive it expects, never sends an
enable until ``/stage/enable`` is called, checks every state packet (its HMAC under the
session key, sequence, drive id) and every command (finite, within the current limit), and
stops forwarding motion when the drive goes silent or the controllers stop: the drive then
disables itself.

It is a managed (lifecycle) node, as the stage is (``xy_stage_sim.managed_drive``):
inactive (the link is up, servo off) from the start, active (the ENABLE flag sent) after
``/stage/enable true`` or ``ros2 lifecycle set /stage activate``; activate is refused while
a bridge fault holds or before the drive has identified itself.

The link is authenticated (``auth.py``): the bridge reads the drive's secret from
``key_file`` (``auth.LOOPBACK_KEY`` without one), says HELLO every ``HELLO_EVERY_S`` until
the drive's WELCOME for that HELLO arrives, and again once the drive has been silent for
``state_timeout`` (a restarted drive has no session and sends nothing until a new
handshake). A WELCOME from another drive than ``expected_drive_id`` faults it.

The rules it shares with the simulated stage (command validity, following error, the fault
latch and the enable and reset rules, command timeout, tick statistics, the diagnostics
report) are the drive core's (``xy_stage_sim.drive``); what is here is what only a bridge
has: the network side and the state timeout.
"""
from __future__ import annotations

import select
import socket
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.lifecycle import LifecycleNode
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool, Trigger

from stage_contract import cdr, topics
from stage_contract.ros import (COMMAND_QOS, DIAGNOSTICS_QOS, SETPOINT_QOS, STATE_QOS,
                                declare_schema, spin_node)
from stage_interfaces.msg import AxisCommand, ContourSetpoint
from xy_stage_drive import auth
from xy_stage_drive import protocol as proto
from xy_stage_sim import drive
from xy_stage_sim.drive import Fault, FaultKind
from xy_stage_sim.managed_drive import ManagedDrive
from xy_stage_sim.parameters import STAGE_PARAMETERS

BRIDGE_PARAMETERS = {
    **{k: STAGE_PARAMETERS[k] for k in ("sample_time", "joint_names", "max_ticks", "auto_enable",
                                        "diagnostics_period")},
    "drive_address": dict(default="udp://127.0.0.1:47800",
                          description="the drive, udp://HOST:PORT"),
    "expected_drive_id": dict(default="", description="the drive_id the drive must report; "
                                                      "the bridge refuses to start without it"),
    "key_file": dict(default="", description="the drive's secret key file (mode 0600, "
                                             "`xystage drive-key`); empty: the well-known "
                                             "loopback key, no secret"),
    "state_timeout": dict(default=0.2, range=(1e-3, 10.0),
                          description="no state packet for this long faults the bridge [s]"),
    "command_timeout": dict(default=0.2, range=(1e-3, 10.0),
                            description="no controller command for this long stops motion [s]"),
    "current_limit": dict(default=10.0, range=(1e-6, 1e4),
                          description="|i_q*| above this is refused as a fault [A]"),
    "force_constant": dict(default=0.96, range=(1e-6, 1e4),
                           description="Kt [N/A] of the drive, for the effort field [N]"),
    "finish_on_last_setpoint": dict(
        default=False, description="end the run at the planner's setpoint marked last (a "
                                   "drive left anywhere: its approach has an unknown length); "
                                   "max_ticks stays a bound"),
    "following_error_limit": dict(default=0.005, range=(0.0, 10.0),
                                  description="|setpoint - position| beyond this faults the "
                                              "bridge [m]; 0 disables the check"),
}


class BridgeStats(drive.TickStatistics):
    """The drive core's tick statistics, counted from the enable on, as the bridge sees
    them: a tick is a state received, an answer a command forwarded (one for both axes),
    deadline misses are the drive's own; and the network side's counts."""

    # live percentiles (the diagnostics at 10 Hz, from the spinning thread): the newest 250
    # samples of each, not the drive core's 1000 (two windows of 1000 took ~230 us a report)
    LIVE_WINDOW = 250

    def __init__(self):
        super().__init__(answers_per_tick=1)
        self.bad_packets = 0          # format errors, a tag that fails (forged, corrupted,
                                      # another session or key)
        self.stale_states = 0         # repeated or older sequence numbers (replays), and
                                      # WELCOMEs for an earlier HELLO or repeated
        self.superseded_states = 0    # read behind a newer one: not published
        self.drive_restarts = 0       # a new session whose drive's tick started again
        self.hellos_sent = 0
        self.sessions = 0             # handshakes completed
        self.lost_states = 0          # gaps in the state sequence
        self.commands_sent = 0
        self.drive_misses = 0
        self.misses_at_start = None
        self.round_trips_us: list[int] = []    # the drive's: state sent -> its answer received

    def deadline_count(self) -> int:
        return self.drive_misses - (self.misses_at_start or 0)

    def missing_count(self) -> int:
        return max(self.ticks - self.commands_sent, 0)

    def late_or_missing_count(self) -> int:
        return self.missing_count()     # a late command is not forwarded: missing too

    def summary(self, sample_time: float, live: bool = False) -> dict:
        """``latency``: state packet in -> its command out (ROS side). ``live``:
        percentiles of the last LIVE_WINDOW samples only (cheap enough for the 1 kHz path)."""
        rtt_p50, rtt_p99, _ = drive.percentiles_us(
            self.round_trips_us[-self.LIVE_WINDOW:] if live else self.round_trips_us)
        return {**super().summary(sample_time, live),
                "lost_state_packets": self.lost_states, "bad_packets": self.bad_packets,
                "stale_packets": self.stale_states,
                "superseded_states": self.superseded_states,
                "drive_restarts": self.drive_restarts,
                "drive_round_trip_p50_us": rtt_p50, "drive_round_trip_p99_us": rtt_p99}


class DriveBridgeNode(ManagedDrive, LifecycleNode):
    def __init__(self, **kwargs):
        super().__init__(topics.STAGE_NODE, **kwargs)
        self.params = p = declare_schema(self, BRIDGE_PARAMETERS)
        if not p["expected_drive_id"]:
            raise ValueError("refusing to start: expected_drive_id does not name the drive "
                             "this bridge may command")
        self.sample_time = p["sample_time"]
        self.sample_ns = topics.seconds_to_ns(self.sample_time)
        self.host, self.port = proto.parse_address(p["drive_address"])
        # a bad key file is one line (spin_node): auth.KeyFileError is a ValueError
        key = auth.load_key(p["key_file"]) if p["key_file"] else auth.LOOPBACK_KEY
        self.key_source = f"key file {p['key_file']}" if p["key_file"] \
            else "the loopback key (no key_file)"
        self.session = auth.HostSession(key)
        self.last_hello_ns = 0
        self.last_hello: bytes | None = None      # the packets last sent: for the
        self.last_command: bytes | None = None    # conformance suite's replay checks
        self.new_session = False           # the next state is a new session's first
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.connect((self.host, self.port))
        self.sock.setblocking(False)
        self.poller = select.poll()
        self.poller.register(self.sock, select.POLLIN)
        self.lock = threading.Lock()
        # the bridge's own faults; the drive's come in its state packets (``fault``)
        # switched on by the activate transition (start_lifecycle, with auto_enable)
        self.servo = drive.Servo(enabled=False, enable_in_fault=False)
        self.drive: dict = {}
        self.drive_verified = False
        self.sequence = 0
        self.state_sequence = 0
        self.origin_ns: int | None = None
        self.first_tick: int | None = None
        self.last_setpoint_tick: int | None = None   # the setpoint marked last (wire tick)
        self.drive_tick = 0
        self.newest: dict[str, tuple[int, float]] = {}   # axis: (wire tick, current) of
                                                          # its newest command
        self.pending = None                # (state, received_ns): the newest, not yet published
        self.arrival_ns: int | None = None  # monotonic time of the drive's tick 0 arriving
        self.next_due_ns = 0               # no state can be there before (from arrival_ns)
        self.published: tuple[int, int] | None = None    # (tick, monotonic ns) of the last
        self.received_ns: dict[int, int] = {}
        self.commands_flowing = False      # commands arrived while enabled (watchdog armed)
        self.last_sent_ns = 0
        self.last_currents = (0.0, 0.0)
        self.last_command_tick = 0
        self.command_watchdog = drive.Watchdog(p["command_timeout"], time.monotonic_ns())
        self.state_watchdog = drive.Watchdog(p["state_timeout"], time.monotonic_ns())
        self.reset_pending = 0
        self.finished = False
        self.stats = BridgeStats()
        self.diag_every = max(1, int(round(p["diagnostics_period"] / self.sample_time)))
        self.diag_period = -1           # tick // diag_every of the last report
        # while the controllers answer, a report goes out once the state of its tick is
        # answered and the next state is not due soon, never between a state and its
        # answers (a report cost ~0.2-0.4 ms of the spinning thread with message objects and
        # numpy percentiles, and delayed 1 % of the answers by as much; as CDR bytes with
        # plain percentiles ~0.1 ms)
        self.diagnostics_due = False
        self.diagnostics_due_ns = 0
        self.prepared_report: tuple[str, str, dict] | None = None
        # the per-tick topics as CDR bytes (``stage_contract.cdr``), as the stage's: no
        # message object is built or read per state or command (nor per report)
        self.state_encoder = cdr.JointStateEncoder(p["joint_names"])
        self.state_pub = self.create_publisher(JointState, topics.JOINT_STATES, STATE_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, DIAGNOSTICS_QOS)
        for a in topics.AXES:
            self.create_subscription(AxisCommand, topics.command_topic(a),
                                     lambda data, a=a: self.on_command_cdr(a, data),
                                     COMMAND_QOS, raw=True)
        self.setpoints = drive.SetpointBuffer()      # by wire tick
        self.create_subscription(ContourSetpoint, topics.SETPOINT, self.on_setpoint_cdr,
                                 SETPOINT_QOS, raw=True)
        self.create_service(SetBool, topics.ENABLE_SERVICE, self.on_enable)
        self.create_service(Trigger, topics.RESET_SERVICE, self.on_reset)
        self.create_timer(0.01, self.on_watchdog)
        self.running = True
        # the socket is served by two steady-clock timers in the executor's own loop (see
        # on_grid): one on the drive's tick grid, one polling while a state is overdue
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.grid_timer = self.create_timer(self.sample_time, self.on_grid, clock=steady)
        self.poll_timer = self.create_timer(self.POLL_S, self.on_poll, clock=steady)
        self.poll_timer.cancel()
        self.hello(time.monotonic_ns())
        # auto_enable: activated once the drive has identified itself (on_watchdog)
        self.activate_when_verified = p["auto_enable"]
        self.start_lifecycle(auto_enable=False)
        self.get_logger().info(f"bridge to {p['drive_address']} (expecting drive "
                               f"{p['expected_drive_id']!r}, {self.key_source}), disabled "
                               f"until enable")

    # ------------------------------------------------------------------ status
    @property
    def fault(self) -> str:
        """Both sides' faults: the drive's (from its state packets) and the bridge's own."""
        faults = []
        if self.drive.get("flags", 0) & proto.FAULT:
            code = self.drive["fault"]
            name = proto.FaultCode(code).name if code in set(proto.FaultCode) else f"code {code}"
            faults.append(f"drive fault {name}")
        if self.bridge_fault:
            faults.append(self.bridge_fault)
        return "; ".join(faults)

    @property
    def tick(self) -> int:
        return self.stats.ticks

    @property
    def enabled(self) -> bool:
        return self.servo.enabled

    @enabled.setter
    def enabled(self, on: bool) -> None:
        self.servo.enabled = on

    @property
    def bridge_fault(self) -> str | None:
        return self.servo.fault_text

    def set_fault(self, fault: Fault) -> None:
        if self.servo.latch(fault, self.tick):
            self.get_logger().error(f"FAULT: {fault}; motion stopped until reset")
            self.publish_diagnostics()

    # ------------------------------------------------------------------ network side
    def send(self, current=(0.0, 0.0), tick: int | None = None) -> None:
        """One COMMAND, sealed with the session key (nothing before the first handshake)."""
        sealer = self.session.sealer
        if sealer is None:
            return
        active = self.enabled and not self.bridge_fault and self.drive_verified and not self.finished
        flags = (proto.ENABLE if active else 0) | (proto.RESET if self.reset_pending else 0)
        if self.reset_pending:
            self.reset_pending -= 1
        self.sequence += 1
        packet = proto.build_command(sealer, self.sequence,
                                     self.drive_tick if tick is None else tick, flags,
                                     current if active else (0.0, 0.0))
        self.last_sent_ns = time.monotonic_ns()
        self.last_command = packet
        try:
            self.sock.send(packet)
        except OSError:
            pass

    HELLO_EVERY_S = 0.1      # a HELLO unanswered this long is said again (a fresh nonce)

    def hello(self, now_ns: int) -> None:
        """Start a handshake: a HELLO with a fresh nonce. The session there is (if any)
        stays in use until the WELCOME for this HELLO arrives."""
        packet = self.session.hello()
        self.last_hello, self.last_hello_ns = packet, now_ns
        self.stats.hellos_sent += 1
        try:
            self.sock.send(packet)
        except OSError:
            pass

    def renew_session(self) -> None:
        """A new handshake now (the drive starts the new session disabled); the current
        session stays in use until its WELCOME arrives."""
        with self.lock:
            self.hello(time.monotonic_ns())

    def needs_hello(self, now_ns: int) -> bool:
        """No session yet, or the drive silent for ``state_timeout`` (restarted, or its
        session lost): say HELLO, every HELLO_EVERY_S."""
        return (self.running and now_ns - self.last_hello_ns >= self.HELLO_EVERY_S * 1e9
                and (not self.session.established or self.state_watchdog.expired(now_ns)))

    def on_welcome(self, data: bytes) -> None:
        """The drive's answer to our HELLO: a new session. Until its first command reaches
        the drive, the drive keeps the old one; so send one at once. A session after an
        earlier one is a drive that lost ours (restarted, or silent for state_timeout): it
        comes back disabled, with new numbering and perhaps a new clock."""
        try:
            self.session.on_welcome(data, self.params["expected_drive_id"])
        except auth.WrongDrive as exc:
            self.set_fault(Fault(FaultKind.WRONG_DRIVE, str(exc)))
            return
        except auth.StaleWelcome:
            self.stats.stale_states += 1    # for a HELLO said again since, or a copy
            return
        except auth.AuthError:
            self.stats.bad_packets += 1     # not sealed with our key
            return
        self.stats.sessions += 1
        self.sequence = 0                    # commands are numbered afresh in each session
        if self.stats.sessions > 1:
            if self.enabled and self.bridge_fault is None:
                self.set_fault(Fault(FaultKind.DRIVE_RESTARTED,
                                     "a new session with the drive (it restarted or lost "
                                     "ours): the drive is disabled"))
            self.new_session = True
            self.state_sequence = 0          # its numbering restarts with the session
            self.origin_ns = None            # perhaps a new clock: stamps stay on the wall clock
            self.arrival_ns, self.next_due_ns = None, 0
            self.pending = self.published = None     # the old session's: never published
            self.received_ns.clear()
        self.send()                          # the first command: the drive switches to us

    # The socket is served from the spinning thread by two steady-clock timers, so that the
    # executor's own C++ loop runs the whole graph with no Python turn per event (a loop of
    # ``spin_once`` + ``service()`` per event, as before, cost ~65 us per entry, 10-20
    # entries a tick). ``grid_timer`` has the period of the drive's ticks and its phase:
    # it calls just as the drive's next state is due (its states come on its own 1 kHz
    # grid, at ``arrival_ns + tick * Ts``), GRID_EARLY_S ahead (its calls come ~60-90 us
    # after their time), and then waits in select() for the datagram, at most until
    # ARRIVAL_WAIT_S after it was due: the kernel wakes the thread as it arrives (a timer
    # alone read the states 80 us after they came, p50). A phase error is corrected by the
    # period of one call (``grid_period_ns``). Should the state not be there by then,
    # ``poll_timer`` looks every POLL_S until it is. Neither is ever re-armed per call: this rclpy's
    # EventsExecutor queues a timer update per ``reset()``, and a timer reset from its own
    # callback at a short period was dispatched many times per period under load (4 M
    # calls in a 10 s run). No receive thread: one blocked in poll() that woke the
    # executor when a datagram came was measured worse (p50 2.3 ms instead of 1.75 ms on
    # a loaded machine): its GIL hand-overs stall the spinning thread when it is busy.
    POLL_S = 0.00005         # the polling period while a state is overdue
    GRID_EARLY_S = 0.00025   # the grid's calls are timed this long before a state is due
    ARRIVAL_WAIT_S = 0.00015  # ... and wait for it until this long after
    WAKE_EARLY_S = 0.00002   # a state is read from this long before it is due
    DIAGNOSTICS_SLACK_S = 0.0003   # a report after an answer needs this long until the
                                   # next state is due ...
    DIAGNOSTICS_LATE_S = 0.05      # ... unless it is this late already
    DRIFT_NS = 100           # per state: the arrival estimate follows a drive clock that lags
    LATE_TICKS = 50          # a command answering an older state is late: dropped, counted
    BUDGET = 256             # datagrams read per service() at most: the executor gets its turn

    def grid_period_ns(self, next_call_ns: int) -> int:
        """The grid timer's period for the call after the one at ``next_call_ns`` (a
        period set now applies from then on, rcl's rule): Ts, lengthened or shortened by
        the phase error of that call against ``arrival_ns - GRID_EARLY_S`` (modulo Ts),
        by half a period at most."""
        if self.arrival_ns is None:
            return self.sample_ns
        target = self.arrival_ns - int(self.GRID_EARLY_S * 1e9)
        error = (target - next_call_ns) % self.sample_ns
        if error >= self.sample_ns // 2:
            error -= self.sample_ns
        return self.sample_ns + error

    def overdue(self, now_ns: int) -> bool:
        """The drive's next state is due (not periods overdue: a silent drive)."""
        return self.arrival_ns is not None and \
            self.next_due_ns <= now_ns < self.next_due_ns + 2 * self.sample_ns

    def on_grid(self) -> None:
        """``grid_timer``'s call: keep the grid's phase on the drive's, wait for the state
        due (if it is due soon), serve the socket, and start polling if the state is not
        there yet. The bookkeeping comes before the wait: once the state is published the
        callback returns at once, as the controllers' callbacks wait behind it (one thread
        spins the graph)."""
        if not self.running:
            return
        now = time.monotonic_ns()
        if self.diagnostics_due and now - self.diagnostics_due_ns > self.DIAGNOSTICS_LATE_S * 1e9:
            self.publish_diagnostics()          # no answer with time to spare since
            now = time.monotonic_ns()
        until = self.grid_timer.time_until_next_call()
        if until is not None:
            period = self.grid_period_ns(now + until)
            if period != self.grid_timer.timer_period_ns:
                self.grid_timer.timer_period_ns = period
        if self.arrival_ns is not None:
            due = self.arrival_ns + (self.drive_tick + 1) * self.sample_ns
            until = due + int(self.ARRIVAL_WAIT_S * 1e9) - now
            if 0 < until <= int((self.GRID_EARLY_S + self.ARRIVAL_WAIT_S) * 2e9):
                readable, _, _ = select.select([self.sock], [], [], until / 1e9)
                if readable:
                    self.read_states()
        self.service()
        if self.running and not self.polling and self.overdue(time.monotonic_ns()):
            self.polling = True
            self.poll_timer.reset()

    polling = False

    def on_poll(self) -> None:
        """``poll_timer``'s call: serve the socket until the overdue state is there."""
        self.service()
        if not self.running or not self.overdue(time.monotonic_ns()):
            self.polling = False
            self.poll_timer.cancel()

    def service(self) -> None:
        """Read the datagrams that have arrived, check and count each, keep the newest
        state, and publish it unless the graph is still answering the previous one.

        Only the newest state is ever published: after a stall several wait in the socket,
        and the older ones are worth nothing to the controllers. And while the controllers
        flow, one state is in flight at a time: the next is published when the command
        answering the last one has arrived (or ``HOLD_S`` after it, should an answer get
        lost). Publishing each state as it came, a graph that fell behind once (a stall, the
        planner's first window) would keep a queue of deliveries ahead of every new state
        and stay tens of ms behind at full load; held back, it skips a state and is current
        again at the next one. The simulated stage follows the same rule: a deadline served
        late is skipped, never caught up. Held-back states are counted as superseded, and
        the ticks they stood for as missing commands."""
        # Nothing to read before the drive's next state is due, and then poll(0) first
        # (~2 us when the socket is empty; a recv that raises costs ~10 us)
        if not self.running:
            return
        if time.monotonic_ns() >= self.next_due_ns:
            self.read_states()
        self.publish_pending()

    def publish_pending(self) -> None:
        """Publish the state kept in ``pending``, unless the one in flight holds it."""
        if self.pending is not None and not self.in_flight():
            state, received = self.pending
            self.pending = None
            self.publish_state(state, received)

    def read_states(self) -> None:
        """Every datagram that has arrived (at most BUDGET): checked, counted, the newest
        state kept in ``pending``."""
        for _ in range(self.BUDGET):
            if not self.running or not self.poller.poll(0):
                return
            try:
                data = self.sock.recv(2048)
            except OSError:   # nobody listening yet (ICMP refused): keep trying
                return
            now = time.monotonic_ns()
            state = self.accept_state(data, now)
            if state is not None:
                if self.pending is not None:
                    self.stats.superseded_states += 1
                self.pending = (state, now)

    HOLD_S = 0.005           # a state in flight longer than this no longer holds the next

    def in_flight(self) -> bool:
        """True while the last state published is still unanswered (and not for long)."""
        return (self.commands_flowing and self.enabled and self.published is not None
                and self.last_command_tick < self.published[0]
                and time.monotonic_ns() - self.published[1] < self.HOLD_S * 1e9)

    def on_first_state_of_session(self, state) -> None:
        """The first state of a session after an earlier one: a drive whose tick went back
        restarted (counted, and faulted if not faulted already)."""
        self.new_session = False
        if state.tick >= self.drive_tick:
            return
        self.stats.drive_restarts += 1
        reason = (f"drive restarted: a new session, its tick went from {self.drive_tick} to "
                  f"{state.tick}")
        if self.bridge_fault is not None:
            self.get_logger().warning(f"{reason} (fault already set: {self.bridge_fault})")
        self.set_fault(Fault(FaultKind.DRIVE_RESTARTED, reason))

    def accept_state(self, data: bytes, now: int):
        """Check one datagram and take the drive's status from it; the state if it is a new
        one of this session from the expected drive, else None (a WELCOME, handled; bad,
        stale, or another drive: counted)."""
        if auth.is_handshake(data):
            with self.lock:
                self.on_welcome(data)
            return None
        sealer = self.session.sealer
        try:
            if sealer is None:
                raise auth.AuthError("a state before any session")
            state = proto.parse_state(sealer, data)
        except proto.BAD_PACKET:
            self.stats.bad_packets += 1
            return None
        with self.lock:
            if state.sequence <= self.state_sequence:
                self.stats.stale_states += 1      # a replay: sealed by this session, seen
                return None
            if self.new_session:
                self.on_first_state_of_session(state)
            if self.state_sequence and state.sequence > self.state_sequence + 1:
                self.stats.lost_states += state.sequence - self.state_sequence - 1
            self.state_sequence = state.sequence
            self.state_watchdog.feed(now)
            if state.drive_id != self.params["expected_drive_id"]:
                self.set_fault(Fault(FaultKind.WRONG_DRIVE,
                                     f"wrong drive: it reports {state.drive_id!r}, expected "
                                     f"{self.params['expected_drive_id']!r}"))
                return None
            self.drive_verified = True
            counting = self.enabled and not self.finished
            if counting and state.command_sequence != self.drive.get("command_sequence") \
                    and state.round_trip_us:
                self.stats.round_trips_us.append(state.round_trip_us)
            self.drive = dict(flags=state.flags, fault=state.fault,
                              command_sequence=state.command_sequence,
                              round_trip_us=state.round_trip_us,
                              deadline_misses=state.deadline_misses, rejected=state.rejected)
            self.stats.drive_misses = state.deadline_misses
            if self.origin_ns is None:
                wall = time.time_ns()
                self.origin_ns = (wall // self.sample_ns - state.tick) * self.sample_ns
            self.drive_tick = state.tick
            # the earliest arrival seen, on the drive's tick grid (creeping later by DRIFT_NS
            # a state, so that it follows the drive's clock either way)
            offset = now - state.tick * self.sample_ns
            if self.arrival_ns is None or offset < self.arrival_ns:
                self.arrival_ns = offset
            else:
                self.arrival_ns += self.DRIFT_NS
            self.next_due_ns = (self.arrival_ns + (state.tick + 1) * self.sample_ns
                                - int(self.WAKE_EARLY_S * 1e9))
            if counting and self.first_tick is not None:     # since the first command
                self.stats.ticks += 1
                self.stats.finished_ns = now
        return state

    def publish_state(self, state, received_ns: int) -> None:
        """Publish a state on /joint_states (stamped on the drive's tick grid), check the
        following error and the end of the run, and report at the diagnostics rate."""
        with self.lock:
            self.published = (state.tick, time.monotonic_ns())
            self.received_ns[state.tick] = received_ns
            if len(self.received_ns) > 2000:       # states never answered: forget the old
                for old in [t for t in self.received_ns if t < state.tick - 1000]:
                    del self.received_ns[old]
            max_ticks = self.params["max_ticks"]
            just_finished = False
            if self.first_tick is not None and not self.finished and (
                    (max_ticks and state.tick - self.first_tick >= max_ticks)
                    or (self.last_setpoint_tick is not None and self.origin_ns is not None
                        and self.origin_ns // self.sample_ns + state.tick
                        >= self.last_setpoint_tick)):
                self.finished = just_finished = True
            force_constant = self.params["force_constant"]
            data = self.state_encoder.encode(self.origin_ns + state.tick * self.sample_ns,
                                             state.position, state.velocity,
                                             [force_constant * c for c in state.current])
            self.check_following_error(self.origin_ns // self.sample_ns + state.tick,
                                       state.position)
        period = state.tick // self.diag_every
        report_now = False
        if period != self.diag_period or just_finished:
            self.diag_period = period
            if self.commands_flowing and self.enabled and not just_finished:
                if not self.diagnostics_due:     # once a state is answered (on_command)
                    self.diagnostics_due, self.diagnostics_due_ns = True, time.monotonic_ns()
            else:
                report_now = True
        # Everything about this state is settled before it goes out: in one process the
        # controllers may answer it, and on_command forward the answer, inside this call
        # (xy_stage_bringup.local_delivery). Outside the lock, which on_command takes.
        self.state_pub.publish(data)
        if report_now:
            self.publish_diagnostics()

    # ------------------------------------------------------------------ ROS side
    def on_setpoint_cdr(self, data: bytes) -> None:
        """A /setpoint as CDR bytes (a raw subscription)."""
        _, tick, x, y, _, _, _, _, _, last = cdr.decode_setpoint(data)
        self.on_setpoint(tick, x, y, last)

    def on_setpoint(self, tick: int, x: float, y: float, last: bool) -> None:
        self.setpoints.put(tick, x, y)
        if last and self.params["finish_on_last_setpoint"]:
            self.last_setpoint_tick = tick              # a wire tick, as the setpoints'

    def check_following_error(self, wire_tick: int, position) -> None:
        if not self.enabled or self.bridge_fault:
            return                       # (in fault already: nothing is forwarded anyway)
        limit = self.params["following_error_limit"]
        fault = drive.following_fault(self.setpoints.get(wire_tick), position, (limit, limit))
        if fault:
            self.set_fault(fault)
            self.send()

    def on_command_cdr(self, axis: str, data: bytes) -> None:
        """An axis's command as CDR bytes (a raw subscription); bytes that are no
        AxisCommand are a bad command, as a NaN is."""
        try:
            _, tick, current, force = cdr.decode_command(data)
        except cdr.CdrError as exc:
            with self.lock:
                self.set_fault(Fault(FaultKind.BAD_COMMAND,
                                     f"invalid command on axis {axis}: {exc}"))
                self.send()
            return
        self.on_command(axis, tick, current, force)

    def on_command(self, axis: str, tick: int, current: float, force: float) -> None:
        """A controller's command for drive tick ``tick`` (a wire tick); forwarded once both
        axes answered the same state; the state held back meanwhile (``service``) goes out
        as soon as the one in flight is answered."""
        if drive.command_fault(axis, current, force, self.params["current_limit"]):
            with self.lock:
                self.set_fault(Fault(FaultKind.BAD_COMMAND,
                                     f"invalid command on axis {axis}: {current} A"))
                self.send()
            return
        with self.lock:
            self.newest[axis] = (tick, current)
            if self.origin_ns is None or len(self.newest) < len(topics.AXES):
                return
            wire_origin = self.origin_ns // self.sample_ns
            ticks = {a: self.newest[a][0] - wire_origin for a in topics.AXES}
            if ticks["x"] != ticks["y"]:
                return                       # wait until both axes answered the same tick
            if ticks["x"] + self.LATE_TICKS < self.drive_tick:
                self.stats.late_commands += 1    # answers a state long gone: never forwarded
                return
            self.command_watchdog.feed(time.monotonic_ns())
            self.commands_flowing = self.commands_flowing or self.enabled
            self.last_currents = (self.newest["x"][1], self.newest["y"][1])
            self.last_command_tick = ticks["x"]
            self.send(self.last_currents, ticks["x"])
            if self.first_tick is None and self.enabled:
                # the run starts with the first command after the enable: count from here
                self.first_tick = ticks["x"]
                self.stats.started_ns = time.monotonic_ns()
                self.stats.misses_at_start = self.drive.get("deadline_misses", 0)
            received = self.received_ns.pop(ticks["x"], None)
            if self.enabled and not self.finished and received is not None:
                self.stats.commands_sent += 1
                self.stats.latencies_ns.append(time.monotonic_ns() - received)
        self.publish_pending()         # a state held back for this answer: out now
        if self.diagnostics_due and \
                self.next_due_ns - time.monotonic_ns() > self.DIAGNOSTICS_SLACK_S * 1e9:
            # before the next state is due, in two halves: the report after one answer,
            # the message after the next
            if self.prepared_report is None:
                self.prepared_report = self.report()
            else:
                self.publish_diagnostics(self.prepared_report)

    def switch_servo(self, on: bool) -> str | None:
        """Servo on or off (the lifecycle's activate and deactivate): None if done, else
        why it is refused (a bridge fault, no drive identified yet)."""
        with self.lock:
            refused = self.not_verified_reason() if on and not self.drive_verified \
                else self.servo.switch(on, self.tick)
            if not refused:
                self.commands_flowing = False
            self.send()
        return refused

    def not_verified_reason(self) -> str:
        """Why an enable is refused before the drive identified itself: with no WELCOME to
        any HELLO, no drive answers there with our key (a key mismatch looks the same as
        no drive: a drive never answers a packet it cannot authenticate)."""
        reason = "refused: the drive has not identified itself yet"
        if self.bridge_fault:
            return f"{reason} ({self.bridge_fault})"
        if not self.session.established:
            return (f"{reason}: no answer to {self.stats.hellos_sent} HELLO(s) sent to "
                    f"{self.params['drive_address']}: no drive there, or it has another key "
                    f"than {self.key_source}")
        return f"{reason}: a session, but no state packet from the drive yet"

    def on_reset(self, request, response):
        with self.lock:
            previous = self.fault
            self.servo.reset()           # the drive's own: cleared by the RESET flag sent
            self.commands_flowing = False
            self.reset_pending = 3
            self.command_watchdog.feed(time.monotonic_ns())
            self.send()
            response.success = True
            response.message = (f"reset sent (was: {previous or 'no fault'}; lifecycle: "
                                f"{self.lifecycle_state})")
        return response

    def on_watchdog(self) -> None:
        if self.activate_when_verified and self.drive_verified:
            self.activate_when_verified = False
            if self.lifecycle_state == "inactive":
                self.trigger_activate()
        now = time.monotonic_ns()
        if self.state_watchdog.age_ns(now) > 100_000_000:
            self.publish_diagnostics()          # no states to carry them: still report
        with self.lock:
            if self.drive_verified and self.state_watchdog.expired(now):
                self.set_fault(Fault(FaultKind.STATE_TIMEOUT, f"drive silent for "
                                     f"{self.state_watchdog.age_ns(now) / 1e6:.0f} ms"))
            if self.needs_hello(now):
                self.hello(now)
            if self.enabled and self.commands_flowing and not self.finished \
                    and self.command_watchdog.expired(now):
                # commands that flowed and stopped: the controllers are gone
                self.set_fault(Fault(FaultKind.COMMAND_TIMEOUT, f"no controller command for "
                                     f"{self.command_watchdog.age_ns(now) / 1e6:.0f} ms"))
                self.send()
            elif now - self.last_sent_ns > 10_000_000:
                # nothing sent for 10 ms: keep the link alive at 100 Hz. Before the
                # controllers answer (or while disabled) with zero current; after, with the
                # last command held (the drive drops it as late after 100 ticks, and this
                # bridge faults after command_timeout)
                if self.commands_flowing:
                    self.send(self.last_currents, self.last_command_tick)
                else:
                    self.send()

    def report(self) -> tuple[str, str, dict]:
        """(level, message, values) of a diagnostics report now."""
        fault = self.fault
        level, message = drive.status_line(fault, self.enabled, self.finished)
        values = {f"drive.{k}": v for k, v in self.drive.items()}
        values.update(drive.report_values(self.tick, "realtime", self.servo, self.finished,
                                          fault=fault))
        values.update({"drive_id": self.params["expected_drive_id"],
                       "drive_verified": self.drive_verified})
        # the whole run once it has finished: the run's summary reads these
        values.update({k: v for k, v in self.stats.summary(self.sample_time,
                                                           live=not self.finished).items()
                       if v is not None})
        return level, message, values

    def publish_diagnostics(self, report: tuple[str, str, dict] | None = None) -> None:
        """Publish ``report`` (one prepared a tick before), or one made now."""
        self.diagnostics_due = False
        self.prepared_report = None
        level, message, values = self.report() if report is None else report
        if self.origin_ns is not None:
            stamp_ns = self.origin_ns + self.drive_tick * self.sample_ns
        else:      # no drive time yet: the wall clock, so a bag's time base stays one
            stamp_ns = time.time_ns()
        status = (cdr.DIAGNOSTIC_LEVELS[level], "xy_stage_sim: drive bridge", message,
                  "xy_stage_sim", values)            # (values: published as ``str(v)``)
        self.diag_pub.publish(cdr.encode_diagnostics(stamp_ns, [status]))

    def stop(self) -> None:
        with self.lock:
            self.enabled = False
            self.send()
        self.running = False
        self.grid_timer.cancel()
        self.poll_timer.cancel()
        self.sock.close()


def main(args=None) -> None:
    spin_node(DriveBridgeNode, args)


if __name__ == "__main__":
    main()
