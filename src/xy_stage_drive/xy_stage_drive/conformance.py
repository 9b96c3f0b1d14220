"""Conformance suite of the drive contract: does a drive node behave as a drive must?

    xystage conformance --drive sim                  # the simulated stage (real-time mode)
    xystage conformance --drive udp://127.0.0.1:PORT --drive-id xy-emulator   # the bridge

or from Python/pytest: ``run_conformance("sim")`` returns one ``CheckResult`` per check.
The suite starts the drive node (the stage, or the bridge to the drive at the address),
plays the controllers itself (answering every state with a current it chooses) and checks:

1. state on /joint_states at the configured rate, joint names x and y, SI arrays of 2,
   stamps on the tick grid;
2. no motion and no effort while disabled, whatever is commanded;
3. motion once enabled through /stage/enable;
4. when commands stop: a fault on /diagnostics (ERROR, with a reason) and both axes at
   rest within a bounded time;
5. /stage/reset clears the fault;
6. a NaN command: a fault and rest, within the same bound;
7. servo off through /stage/enable stops the motion and zeroes the effort;

and for a networked drive, its authenticated link (``auth.py``), each with the drive
enabled at rest and then: still enabled, not moved, its states still reaching the bridge,
and every bad packet counted in its ``rejected``:

8. forged packets: from the bridge's own address, commands (servo off; enable + reset at
   5 A) and a HELLO sealed with a wrong key, and commands sealed with the long-term key K
   instead of the session key;
9. replayed packets: a command recorded in an earlier session (enable, 1 A; a sequence
   number above the current session's), and the last command of this session again;
10. a stranger: a second client without the key sends a HELLO, replays the bridge's
    HELLO, then reset, enable + reset at 5 A, enable, servo off, and the bridge's last
    command: no state packet may reach it (at most a WELCOME it cannot use).
"""
from __future__ import annotations

import math
import secrets
import socket
import time
from dataclasses import dataclass

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.experimental import EventsExecutor
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool, Trigger

from stage_contract import topics
from stage_contract.ros import COMMAND_QOS, DIAGNOSTICS_QOS, STATE_QOS, spin_for
from stage_interfaces.msg import AxisCommand
from xy_stage_analysis.presets import load_preset
from xy_stage_drive import auth
from xy_stage_drive import protocol as proto
from xy_stage_drive.bridge_node import DriveBridgeNode
from xy_stage_sim.stage_node import StageNode

STOP_BOUND_S = 0.5        # commands stop or go bad -> fault and rest within 2x this [s]
MIN_RATE = 0.7            # of the nominal state rate: this VM itself misses ~5-10 % of 1 kHz
                          # deadlines (stalls of up to ~100 ms), a loaded one more
COMMAND_TIMEOUT_S = 0.2   # the simulated stage's watchdog in the suite (the bridge's default)
AT_REST_MOVE_M = 5e-6     # an axis at rest with zero current moves less than this (encoder
                          # noise of a real drive); one forged 5 A command applied moves more
ATTACK_COPIES = 10        # of each bad packet


@dataclass
class CheckResult:
    name: str
    passed: bool
    detail: str
    seconds: float = 0.0


class Tester:
    __test__ = False     # not a pytest test class
    """Plays the controllers and watches the drive."""

    def __init__(self, context, executor, drive_node, sample_time: float):


        self.topics = topics
        self.executor = executor
        self.drive_node = drive_node
        self.sample_ns = topics.seconds_to_ns(sample_time)
        self.node = rclpy.create_node("conformance", context=context)
        executor.add_node(self.node)
        self.current = None                     # None: do not answer
        self.states: list = []
        self.status = None
        self.AxisCommand = AxisCommand
        self.pubs = {a: self.node.create_publisher(AxisCommand, topics.command_topic(a), COMMAND_QOS)
                     for a in topics.AXES}
        self.node.create_subscription(JointState, topics.JOINT_STATES, self.on_state, STATE_QOS)
        self.node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self.on_diagnostics,
                                      DIAGNOSTICS_QOS)
        self.enable_client = self.node.create_client(SetBool, topics.ENABLE_SERVICE)
        self.reset_client = self.node.create_client(Trigger, topics.RESET_SERVICE)
        self.SetBool, self.Trigger = SetBool, Trigger

    def on_state(self, msg) -> None:
        self.states.append((time.monotonic(), msg))
        if len(self.states) > 20000:
            del self.states[:10000]
        if self.current is None:
            return
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        tick = self.topics.tick_of(stamp, self.sample_ns)
        for axis, pub in self.pubs.items():
            value = self.current(axis) if callable(self.current) else self.current
            cmd = self.AxisCommand(tick=tick, current=float(value), force=0.96 * float(value))
            cmd.header.stamp = msg.header.stamp
            pub.publish(cmd)

    def on_diagnostics(self, msg) -> None:
        for status in msg.status:
            self.status = status

    def level(self) -> int:
        if self.status is None:
            return -1
        level = self.status.level
        return level[0] if isinstance(level, bytes) else int(level)

    def spin_for(self, seconds: float, until=None) -> bool:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            spin_for(self.executor, [self.drive_node, self.node], 0.01)
            if until is not None and until():
                return True
        return until is None

    def call(self, client, request, timeout: float = 5.0):
        if not self.spin_for(timeout, client.service_is_ready):
            return None
        future = client.call_async(request)
        self.spin_for(timeout, future.done)
        return future.result() if future.done() else None

    def latest(self):
        return self.states[-1][1] if self.states else None

    def at_rest(self) -> bool:
        msg = self.latest()
        return msg is not None and all(v == 0.0 for v in msg.velocity)


def _check(results, name, passed, detail, started):
    results.append(CheckResult(name, bool(passed), detail, time.monotonic() - started))


def run_conformance(drive: str = "sim", drive_id: str = "xy-emulator",
                    preset: str = "reference", key_file: str = "") -> list[CheckResult]:
    """The checks above against ``drive`` (``sim``, or ``udp://HOST:PORT`` through the
    bridge, authenticated with ``key_file``; empty: the loopback key)."""


    values = load_preset(preset).nodes["/stage"]
    sample_time = values["sample_time"]
    context = rclpy.Context()
    rclpy.init(context=context)
    executor = EventsExecutor(context=context)
    results: list[CheckResult] = []
    drive_node = None
    try:
        if drive == "sim":
            overrides = dict(values, mode="realtime", expected_subscribers=0,
                             command_timeout=COMMAND_TIMEOUT_S, auto_enable=False)
            overrides["joint_names"] = list(overrides["joint_names"])
            drive_node = StageNode(context=context, parameter_overrides=[
                Parameter(k, value=v) for k, v in overrides.items()])
        else:
            drive_node = DriveBridgeNode(context=context, parameter_overrides=[
                Parameter("drive_address", value=drive),
                Parameter("expected_drive_id", value=drive_id),
                Parameter("sample_time", value=sample_time),
                Parameter("key_file", value=key_file)])
        executor.add_node(drive_node)
        t = Tester(context, executor, drive_node, sample_time)
        try:
            _run_checks(t, results, sample_time, simulated=drive == "sim")
            if drive != "sim" and len(results) == 8:
                key = auth.load_key(key_file) if key_file else auth.LOOPBACK_KEY
                _link_checks(t, results, key)
        finally:
            t.node.destroy_node()
    except Exception as exc:   # a drive that cannot even start fails the suite, with why
        results.append(CheckResult("drive node starts", False, f"{type(exc).__name__}: {exc}"))
    finally:
        if drive_node is not None:
            if hasattr(drive_node, "stop"):
                drive_node.stop()
            drive_node.destroy_node()
        executor.shutdown()
        rclpy.shutdown(context=context)
    return results


def _run_checks(t: Tester, results: list, sample_time: float, simulated: bool) -> None:
    ERROR = 2
    # the simulated stage starts ticking once enabled; a networked drive ticks on its own
    t.current = 0.0
    if not simulated:
        t.spin_for(1.0)
    # 2. disabled: no motion (checked first, before anything was enabled)
    started = time.monotonic()
    if simulated:
        t.drive_node.start()          # tick without enabling: what a powered, disabled drive does
    t.current = 1.0
    t.spin_for(0.5)
    if not t.states:
        why = t.status.message if t.status is not None else "no diagnostics either"
        _check(results, "publishes its state", False, f"no /joint_states in 1.5 s: {why}", started)
        return
    window = [m for _, m in t.states[-300:]]
    moved = max((abs(m.position[0] - window[0].position[0]) for m in window), default=math.nan)
    efforts = max((abs(e) for m in window for e in m.effort), default=math.nan)
    _check(results, "no motion while disabled", window and moved < 1e-9 and efforts == 0.0,
           f"{len(window)} states, |dx| max {moved:.3g} m, |effort| max {efforts:.3g} N", started)

    # 1. state rate, names, units, stamps
    started = time.monotonic()
    before = len(t.states)
    t.spin_for(1.0)
    got = [m for _, m in t.states[before:]]
    names_ok = all(list(m.name) == ["x", "y"] and len(m.position) == len(m.velocity)
                   == len(m.effort) == 2 for m in got)
    ns = [m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec for m in got]
    step = t.sample_ns
    grid_ok = all(n % step == 0 for n in ns) and all(b > a for a, b in zip(ns, ns[1:]))
    # the drive's rate from its own stamps: states published per second of drive time, so a
    # slow receiver (this test, on a loaded machine) does not count against the drive
    rate = (len(ns) - 1) / ((ns[-1] - ns[0]) / 1e9) if len(ns) > 1 and ns[-1] > ns[0] else 0.0
    _check(results, "state at the configured rate", rate > MIN_RATE / sample_time and names_ok and grid_ok,
           f"{rate:.0f} Hz (nominal {1 / sample_time:.0f}), names/arrays {'ok' if names_ok else 'WRONG'},"
           f" stamps on the {sample_time * 1e3:g} ms grid {'ok' if grid_ok else 'WRONG'}", started)

    # 3. enable -> motion
    started = time.monotonic()
    answer = t.call(t.enable_client, t.SetBool.Request(data=True))
    start_x = t.latest().position[0]
    t.spin_for(0.3)
    moved = t.latest().position[0] - start_x
    _check(results, "moves once enabled", answer is not None and answer.success and moved > 1e-6,
           f"enable: {answer.message if answer else 'no answer'}; +1 A moved x by "
           f"{moved * 1e3:.3f} mm in 0.3 s", started)
    t.current = -1.0
    t.spin_for(0.3)

    # 4. commands stop -> fault and rest
    started = time.monotonic()
    t.current = None
    faulted = t.spin_for(STOP_BOUND_S * 4, lambda: t.level() == ERROR)
    fault_time = time.monotonic() - started
    rest = t.spin_for(STOP_BOUND_S * 4, t.at_rest)
    rest_time = time.monotonic() - started
    reason = t.status.message if t.status is not None else ""
    _check(results, "stops when commands stop",
           faulted and rest and rest_time <= STOP_BOUND_S * 2,
           f"fault after {fault_time * 1e3:.0f} ms, at rest after {rest_time * 1e3:.0f} ms "
           f"(bound {STOP_BOUND_S * 2e3:.0f} ms)", started)
    _check(results, "reports the fault on /diagnostics", faulted and len(reason) > len("fault: "),
           f"ERROR: {reason!r}", started)

    # 5. reset
    started = time.monotonic()
    t.current = 0.0
    answer = t.call(t.reset_client, t.Trigger.Request())
    cleared = t.spin_for(2.0, lambda: t.level() not in (ERROR, -1))
    _check(results, "reset clears the fault", answer is not None and answer.success and cleared,
           f"reset: {answer.message if answer else 'no answer'}; diagnostics level {t.level()}",
           started)

    # 6. NaN command -> fault and rest
    t.call(t.enable_client, t.SetBool.Request(data=True))
    t.current = 1.0
    t.spin_for(0.3)
    started = time.monotonic()
    t.current = math.nan
    faulted = t.spin_for(STOP_BOUND_S * 2, lambda: t.level() == ERROR)
    fault_time = time.monotonic() - started
    t.current = None
    rest = t.spin_for(STOP_BOUND_S * 4, t.at_rest)
    rest_time = time.monotonic() - started
    _check(results, "stops on a NaN command", faulted and rest and rest_time <= STOP_BOUND_S * 2,
           f"fault after {fault_time * 1e3:.0f} ms ({t.status.message if t.status else ''}), "
           f"at rest after {rest_time * 1e3:.0f} ms", started)

    # 7. servo off
    t.current = 0.0
    t.call(t.reset_client, t.Trigger.Request())
    t.spin_for(0.2)
    t.call(t.enable_client, t.SetBool.Request(data=True))
    t.current = 1.0
    t.spin_for(0.3)
    # a command that moves, recorded for the replay check (a networked drive's bridge)
    t.recorded = getattr(t.drive_node, "last_command", None)
    started = time.monotonic()
    answer = t.call(t.enable_client, t.SetBool.Request(data=False))
    rest = t.spin_for(STOP_BOUND_S * 2, t.at_rest)
    t.spin_for(0.05)
    effort = max(abs(e) for e in t.latest().effort)
    _check(results, "servo off stops the motion",
           answer is not None and answer.success and rest and effort == 0.0,
           f"at rest after {(time.monotonic() - started) * 1e3:.0f} ms, effort {effort:.3g} N",
           started)
    t.current = None


def _enabled_at_rest(t: Tester) -> str | None:
    """Reset, enable with zero current and wait until at rest; None, or what went wrong."""
    t.current = 0.0
    t.call(t.reset_client, t.Trigger.Request())
    t.spin_for(0.2)
    answer = t.call(t.enable_client, t.SetBool.Request(data=True))
    if answer is None or not answer.success:
        return f"enable: {answer.message if answer else 'no answer'}"
    if not t.spin_for(2.0, lambda: t.at_rest() and t.drive_node.drive.get("flags", 0)
                      & proto.ENABLED):
        return "not enabled and at rest within 2 s"
    t.spin_for(0.1)
    return None


def _attack(t: Tester, results: list, name: str, send, expected_rejections: int,
            stranger=None) -> None:
    """``send()`` the bad packets to a drive enabled at rest; then it must still be
    enabled, not moved, its states still reaching the bridge, and ``expected_rejections``
    more in its ``rejected`` (a stranger: no state packet reached it)."""
    started = time.monotonic()
    problem = _enabled_at_rest(t)
    if problem:
        _check(results, name, False, f"could not start: {problem}", started)
        return
    bridge = t.drive_node
    before = dict(bridge.drive)
    position = list(t.latest().position)
    states = len(t.states)
    send()
    t.spin_for(0.3)
    after = bridge.drive
    moved = max(abs(a - b) for a, b in zip(t.latest().position, position))
    rejected = after["rejected"] - before["rejected"]
    arrived = len(t.states) - states
    enabled = bool(after["flags"] & proto.ENABLED) and not after["flags"] & proto.FAULT
    detail = (f"{'enabled' if enabled else 'NOT ENABLED'}, moved {moved * 1e6:.2f} µm, "
              f"{arrived} states in 0.3 s, rejected +{rejected} (expected >= "
              f"{expected_rejections})")
    passed = enabled and moved < AT_REST_MOVE_M and arrived > 50 \
        and rejected >= expected_rejections
    if stranger is not None:
        stranger.setblocking(False)
        sizes = []
        while True:
            try:
                sizes.append(len(stranger.recv(2048)))
            except OSError:
                break
        leaked = sum(size == proto.STATE_SIZE for size in sizes)
        welcomes = sum(size == auth.WELCOME_SIZE for size in sizes)
        detail += f"; the stranger got {leaked} states, {welcomes} WELCOME(s)"
        passed = passed and leaked == 0 and welcomes <= 1 and len(sizes) == welcomes
    _check(results, name, passed, detail, started)


def _link_checks(t: Tester, results: list, key: bytes) -> None:
    """8-10: forged, replayed and stranger packets against the authenticated link."""
    bridge = t.drive_node
    wrong = auth.Sealer(secrets.token_bytes(auth.KEY_SIZE))      # a key that is not the drive's
    long_term = auth.Sealer(key)                                  # K itself, not the session's
    n = ATTACK_COPIES

    def commands(sealer, sequence):
        tick = bridge.drive_tick
        return [proto.build_command(sealer, sequence + i, tick, flags, current)
                for i, (flags, current) in enumerate(
                    [(0, (0.0, 0.0))] * n + [(proto.ENABLE | proto.RESET, (5.0, 5.0))] * n)]

    def forged():
        for packet in commands(wrong, bridge.sequence + 1) + commands(long_term, bridge.sequence + 1):
            bridge.sock.send(packet)                  # from the bridge's own address
        bridge.sock.send(auth.build_hello(wrong.key, secrets.token_bytes(auth.NONCE_SIZE)))
    _attack(t, results, "forged packets are rejected", forged, 4 * n + 1)

    # 9. replays: a command of an earlier session, and this session's last one again
    recorded = getattr(t, "recorded", None)
    started = time.monotonic()
    t.call(t.enable_client, t.SetBool.Request(data=False))
    sessions = bridge.stats.sessions
    bridge.renew_session()                            # a new session: the drive disabled
    if recorded is None or not t.spin_for(
            2.0, lambda: bridge.stats.sessions > sessions and bridge.drive_verified):
        _check(results, "replayed packets are rejected", False,
               "no command recorded, or no new session within 2 s", started)
    else:
        def replayed():
            again = bridge.last_command
            for _ in range(n):
                bridge.sock.send(recorded)
                bridge.sock.send(again)
        _attack(t, results, "replayed packets are rejected", replayed, 2 * n)

    # 10. a stranger: a second client without the key
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        stranger.connect(bridge.sock.getpeername())

        def strange():
            stranger.send(auth.build_hello(wrong.key, secrets.token_bytes(auth.NONCE_SIZE)))
            if bridge.last_hello is not None:
                stranger.send(bridge.last_hello)      # replayed: a WELCOME it cannot use
            tick = bridge.drive_tick
            for flags, current in ((proto.RESET, (0.0, 0.0)),
                                   (proto.ENABLE | proto.RESET, (5.0, 5.0)),
                                   (proto.ENABLE, (5.0, 5.0)), (0, (0.0, 0.0))):
                for i in range(n):
                    stranger.send(proto.build_command(wrong, i + 1, tick, flags, current))
            if bridge.last_command is not None:
                stranger.send(bridge.last_command)    # the bridge's own, from elsewhere
        _attack(t, results, "a stranger cannot take the drive", strange, 4 * n + 2,
                stranger=stranger)
    finally:
        stranger.close()
    t.current = 0.0
    t.call(t.enable_client, t.SetBool.Request(data=False))
    t.current = None


def format_report(results: list[CheckResult]) -> str:
    lines = []
    for r in results:
        lines.append(f"{'PASS' if r.passed else 'FAIL'}  {r.name:<36} {r.detail}")
    passed = sum(r.passed for r in results)
    lines.append(f"conformance: {passed} passed, {len(results) - passed} failed")
    return "\n".join(lines)


class BridgeLink:
    """A drive bridge to ``address`` in a ROS context of its own, with a ``Tester`` playing
    the controllers: for fault-injection tests and benchmarks."""

    def __init__(self, address: str, drive_id: str = "xy-emulator", sample_time: float = 0.001,
                 timeout: float = 0.2, key_file: str = ""):


        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.executor = EventsExecutor(context=self.context)
        self.bridge = DriveBridgeNode(context=self.context, parameter_overrides=[
            Parameter("drive_address", value=address),
            Parameter("expected_drive_id", value=drive_id),
            Parameter("sample_time", value=sample_time),
            Parameter("command_timeout", value=timeout), Parameter("state_timeout", value=timeout),
            Parameter("key_file", value=key_file)])
        self.executor.add_node(self.bridge)
        self.tester = Tester(self.context, self.executor, self.bridge, sample_time)
        self.tester.current = 0.0

    def enable_and_move(self, current: float = 1.0, timeout: float = 3.0) -> str | None:
        """Reset, enable and move x at ``current``; None when moving, else what went wrong."""
        t = self.tester
        if not t.spin_for(timeout, lambda: self.bridge.drive_verified):
            return "the drive did not identify itself"
        t.call(t.reset_client, t.Trigger.Request())        # a fault left by an earlier user
        t.spin_for(0.2)
        answer = t.call(t.enable_client, t.SetBool.Request(data=True))
        if answer is None or not answer.success:
            return f"enable refused: {answer.message if answer else 'no answer'}"
        t.current = lambda axis: current if axis == "x" else 0.0
        if not t.spin_for(1.0, lambda: t.latest() is not None and t.latest().velocity[0] > 0.001):
            return "x does not move"
        return None

    def close(self) -> None:
        if self.bridge.running:
            self.tester.current = 0.0
            self.tester.call(self.tester.enable_client, self.tester.SetBool.Request(data=False),
                             timeout=1.0)
            self.bridge.stop()
        self.bridge.destroy_node()
        self.tester.node.destroy_node()
        self.executor.shutdown()
        rclpy.shutdown(context=self.context)
