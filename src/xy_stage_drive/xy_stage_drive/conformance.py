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
7. servo off through /stage/enable stops the motion and zeroes the effort.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

STOP_BOUND_S = 0.5        # commands stop or go bad -> fault and rest within 2x this [s]
MIN_RATE = 0.7            # of the nominal state rate: this VM itself misses ~5-10 % of 1 kHz
                          # deadlines (stalls of up to ~100 ms), a loaded one more
COMMAND_TIMEOUT_S = 0.2   # the simulated stage's watchdog in the suite (the bridge's default)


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
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from sensor_msgs.msg import JointState
        from std_srvs.srv import SetBool, Trigger

        from stage_contract import topics
        from stage_contract.ros import COMMAND_QOS, DIAGNOSTICS_QOS, STATE_QOS
        from stage_interfaces.msg import AxisCommand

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
        from stage_contract.ros import spin_and_service
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            spin_and_service(self.executor, [self.drive_node, self.node], 0.01)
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
                    preset: str = "reference") -> list[CheckResult]:
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.parameter import Parameter

    from xy_stage_analysis.presets import load_preset

    values = load_preset(preset).nodes["/stage"]
    sample_time = values["sample_time"]
    context = rclpy.Context()
    rclpy.init(context=context)
    executor = EventsExecutor(context=context)
    results: list[CheckResult] = []
    drive_node = None
    try:
        if drive == "sim":
            from xy_stage_sim.stage_node import StageNode
            overrides = dict(values, mode="realtime", expected_subscribers=0,
                             command_timeout=COMMAND_TIMEOUT_S, auto_enable=False)
            overrides["joint_names"] = list(overrides["joint_names"])
            drive_node = StageNode(context=context, parameter_overrides=[
                Parameter(k, value=v) for k, v in overrides.items()])
        else:
            from xy_stage_drive.bridge_node import DriveBridgeNode
            drive_node = DriveBridgeNode(context=context, parameter_overrides=[
                Parameter("drive_address", value=drive),
                Parameter("expected_drive_id", value=drive_id),
                Parameter("sample_time", value=sample_time)])
        executor.add_node(drive_node)
        t = Tester(context, executor, drive_node, sample_time)
        try:
            _run_checks(t, results, sample_time, simulated=drive == "sim")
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
                 timeout: float = 0.2):
        import rclpy
        from rclpy.experimental import EventsExecutor
        from rclpy.parameter import Parameter

        from xy_stage_drive.bridge_node import DriveBridgeNode

        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.executor = EventsExecutor(context=self.context)
        self.bridge = DriveBridgeNode(context=self.context, parameter_overrides=[
            Parameter("drive_address", value=address),
            Parameter("expected_drive_id", value=drive_id),
            Parameter("sample_time", value=sample_time),
            Parameter("command_timeout", value=timeout), Parameter("state_timeout", value=timeout)])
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
        import rclpy
        if self.bridge.running:
            self.tester.current = 0.0
            self.tester.call(self.tester.enable_client, self.tester.SetBool.Request(data=False),
                             timeout=1.0)
            self.bridge.stop()
        self.bridge.destroy_node()
        self.tester.node.destroy_node()
        self.executor.shutdown()
        rclpy.shutdown(context=self.context)
