"""The stage node: the drive stand-in of the xy-stage graph (design.md §3-4).

It speaks the drive contract (``stage_contract``): encoder ``/joint_states`` out, one
``/<axis>/command`` in per axis, ``/stage/enable`` and ``/stage/reset`` services and
``/diagnostics``; it is a managed (lifecycle) node (``managed_drive``): inactive (servo off)
from the start, active (servo on) after ``/stage/enable true`` or ``ros2 lifecycle set
/stage activate``. The physics is the plant core (``xy_stage_sim.plant``); this module only
converts messages, keeps time and watches for faults.

Lockstep: the stage owns time. It publishes ``/clock`` and the state of tick k, waits until
every axis has answered tick k, holds the commands for one sample and publishes tick k+1.
Realtime: ticks on absolute deadlines, the calls of a steady-clock timer of period Ts (see
``on_deadline``); at deadline k+1 it applies the command that answered tick k (or, if none
arrived in time, the newest one: counted late or missing) over [t_k, t_k+1] and publishes
tick k+1.

Faults (travel limit, following error, command timeout, NaN/inf or out-of-range command)
zero the current until ``/stage/reset``; the plant keeps integrating, so the axes stop
under friction. Disabled (inactive), the current is zero too. An enable (activate) is
refused while a fault holds: deactivate, reset, activate.

The per-tick topics are CDR bytes (``stage_contract.cdr``): raw subscriptions to the
commands and setpoints, ``/clock`` and ``/joint_states`` published as bytes; so is the
report on ``/diagnostics`` (``cdr.encode_diagnostics``). Every callback
runs in the one thread that spins the node (the graph's single-threaded executor), so the
node keeps no locks.
"""
from __future__ import annotations

import time

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType
from rclpy.lifecycle import LifecycleNode
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool, Trigger

from stage_contract import cdr, topics
from stage_contract.ros import (CLOCK_QOS, COMMAND_QOS, DIAGNOSTICS_QOS, SETPOINT_QOS,
                                STATE_QOS, declare_schema, spin_node)
from stage_interfaces.msg import AxisCommand, ContourSetpoint
from xy_stage_sim import drive
from xy_stage_sim.managed_drive import ManagedDrive
from xy_stage_sim.parameters import AXES, stage_parameter_schema


class StageNode(ManagedDrive, LifecycleNode):
    """Simulated two-axis drive: plant core behind the drive contract, a managed node."""

    def __init__(self, **kwargs):
        super().__init__(topics.STAGE_NODE, **kwargs)
        self.params = declare_schema(self, stage_parameter_schema())
        p = self.params
        self.sample_time = p["sample_time"]
        self.sample_ns = topics.seconds_to_ns(self.sample_time)
        self.mode = p["mode"]
        self.joint_names = list(p["joint_names"])
        self.axes = drive.SimulatedAxes(p, self.sample_time, p["substeps"])
        self.axes.warm_up()
        self.plants, self.states = self.axes.plants, self.axes.states
        self.measured, self.velocity = self.axes.measured, self.axes.velocity
        self.travel = [(p[f"{a}.travel_min"], p[f"{a}.travel_max"]) for a in AXES]
        self.following_limits = [p[f"{a}.following_error_limit"] for a in AXES]
        self.current_limits = self.axes.current_limits()
        # switched on by the activate transition (start_lifecycle, with auto_enable)
        self.servo = drive.Servo(enabled=False, enable_in_fault=False)
        self.applied = {a: 0.0 for a in AXES}
        self.finished = False
        self.started = False
        self.pending: dict[str, float] = {}       # lockstep: the answers (i_q*) to this tick
        self.newest: dict[str, tuple[int, float]] = {}   # realtime: newest (tick, i_q*) per axis
        self.command_watchdogs = {a: drive.Watchdog(p["command_timeout"]) for a in AXES}
        self.progress = drive.Watchdog(p["command_timeout"], time.monotonic_ns())  # lockstep
        self.published_wall_ns: dict[int, int] = {}
        self.setpoints = drive.SetpointBuffer()
        self.stats = drive.TickStatistics()
        self.diag_every = max(1, int(round(p["diagnostics_period"] / self.sample_time)))
        self.max_ticks = p["max_ticks"]        # 0: no end
        # Real time: the diagnostics of a tick go out once both axes have answered it, in
        # the idle time before the next deadline, not between its state and the answers
        # (building, recording and reading them costs ~0.1 ms); on_watchdog
        # sends them anyway when none went out for 100 ms
        self.diagnostics_due = False

        self.clock_encoder = cdr.ClockEncoder()
        self.state_encoder = cdr.JointStateEncoder(self.joint_names)
        self.clock_pub = self.create_publisher(Clock, topics.CLOCK, CLOCK_QOS)
        self.state_pub = self.create_publisher(JointState, topics.JOINT_STATES, STATE_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, DIAGNOSTICS_QOS)
        self.command_subs = {
            a: self.create_subscription(AxisCommand, topics.command_topic(a),
                                        lambda data, a=a: self.on_command(a, data), COMMAND_QOS,
                                        raw=True)
            for a in AXES}
        self.create_subscription(ContourSetpoint, topics.SETPOINT, self.on_setpoint, SETPOINT_QOS,
                                 raw=True)
        self.create_service(SetBool, topics.ENABLE_SERVICE, self.on_enable)
        self.create_service(Trigger, topics.RESET_SERVICE, self.on_reset)
        self.watchdog = self.create_timer(0.01, self.on_watchdog)
        self.start_lifecycle(p["auto_enable"])
        self.get_logger().info(f"stage ready: mode {self.mode}, Ts {self.sample_time} s, "
                               f"{'enabled' if self.enabled else 'disabled (call enable)'}")

    # ----------------------------------------------------------------- the drive core's state
    @property
    def tick(self) -> int:
        return self.axes.tick

    @property
    def enabled(self) -> bool:
        return self.servo.enabled

    @property
    def fault(self) -> str | None:
        return self.servo.fault_text

    @property
    def fault_tick(self) -> int | None:
        return self.servo.fault_tick

    @property
    def disabled_at_tick(self) -> int | None:
        return self.servo.disabled_at_tick

    # ----------------------------------------------------------------- inputs
    def on_setpoint(self, data: bytes) -> None:
        try:
            _, tick, x, y, *_ = cdr.decode_setpoint(data)
        except cdr.CdrError as exc:
            self.get_logger().error(f"unreadable setpoint: {exc}", throttle_duration_sec=1.0)
            return
        self.setpoints.put(tick - self.origin_tick, x, y)

    def switch_servo(self, on: bool) -> str | None:
        """Servo on or off (the lifecycle's activate and deactivate); refused in fault."""
        refused = self.servo.switch(on, self.tick)
        self.publish_diagnostics()
        return refused

    def on_reset(self, request, response):
        cause = self.limit_violation()         # a reset is refused while it holds
        cleared, previous = self.servo.reset(cause)
        if not cleared:
            response.success = False
            response.message = f"cannot reset: {cause}"
        else:
            self.progress.feed(time.monotonic_ns())
            self.newest.clear()
            response.success = True
            response.message = (f"reset (was: {previous or 'no fault'}; lifecycle: "
                                f"{self.lifecycle_state})")
        self.get_logger().info(response.message)
        self.publish_diagnostics()
        return response

    def on_command(self, axis: str, data: bytes) -> None:
        now = time.monotonic_ns()
        try:
            _, tick, current, force = cdr.decode_command(data)
        except cdr.CdrError as exc:        # a drive acts on no command it cannot read
            self.set_fault(drive.Fault(drive.FaultKind.BAD_COMMAND,
                                       f"unreadable command on axis {axis}: {exc}"))
            return
        problem = drive.command_fault(axis, current, force, self.plants[axis].current_limit)
        if problem:
            self.set_fault(problem)
        self.command_watchdogs[axis].feed(now)
        if self.mode == "realtime":
            tick -= self.origin_tick          # wire ticks are absolute: t_k / Ts
            sent = self.published_wall_ns.get(tick)
            if sent is not None:
                self.stats.latencies_ns.append(now - sent)
            if axis not in self.newest or tick >= self.newest[axis][0]:
                self.newest[axis] = (tick, current)
            if self.diagnostics_due and len(self.newest) == len(AXES) \
                    and all(answer[0] >= self.tick for answer in self.newest.values()):
                self.publish_diagnostics()
            return
        if tick != self.tick or self.finished:
            return          # an answer to another tick: not the one we wait for
        self.pending[axis] = current
        if len(self.pending) == len(AXES):
            self.advance_lockstep()

    # ----------------------------------------------------------------- stepping
    def step_plant(self, commands: dict[str, float]) -> None:
        """Hold the commands over one sample (same order as the batch engine: x, then y):
        zero while disabled or in fault, else clipped to the current limit."""
        active = self.servo.active
        self.applied = {a: drive.clip(commands[a], limit) if active else 0.0
                        for a, limit in zip(AXES, self.current_limits)}
        self.axes.step(self.applied["x"], self.applied["y"])
        cause = self.limit_violation()
        if cause:
            self.set_fault(cause)

    def limit_violation(self) -> drive.Fault | None:
        """Travel limit, then (enabled, with a setpoint for this tick) following error."""
        positions = self.axes.positions()
        fault = drive.travel_fault(positions, self.travel)
        if fault is None and self.enabled:
            fault = drive.following_fault(self.setpoints.get(self.tick), positions,
                                          self.following_limits)
        return fault

    def set_fault(self, cause: drive.Fault) -> None:
        if self.servo.latch(cause, self.tick):
            self.get_logger().error(f"FAULT at tick {self.tick}: {cause}; zero current until reset")
            self.publish_diagnostics()

    def advance_lockstep(self) -> None:
        if self.finished:
            return
        commands, self.pending = self.pending, {}
        if not self.first_answer_ns:
            self.first_answer_ns = time.monotonic_ns()
        if self.max_ticks and self.tick >= self.max_ticks:
            self.finish()
            return
        self.step_plant(commands)
        self.progress.feed(time.monotonic_ns())
        self.publish_state()

    # lockstep: when the answers to the first state came (CLOCK_MONOTONIC, the same in
    # every process of the machine): the run's tick cost is measured from there, without
    # its start (discovery, the first setpoints), as a floor benchmark measures it
    first_answer_ns = 0

    def finish(self) -> None:
        self.finished = True
        self.stats.finished_ns = time.monotonic_ns()
        self.get_logger().info(f"finished after {self.tick} ticks")
        self.publish_diagnostics()

    # ----------------------------------------------------------------- outputs
    time_origin_ns = 0     # realtime: wall-clock time of tick 0 (a whole multiple of Ts)
    origin_tick = 0        # time_origin_ns / Ts: the wire tick of local tick 0

    def stamp_ns(self, tick: int) -> int:
        """t_k = origin + k Ts [ns]."""
        return self.time_origin_ns + tick * self.sample_ns

    def publish_state(self) -> None:
        tick = self.tick
        stamp = self.stamp_ns(tick)
        measured, velocity = self.measured, self.velocity
        state = self.state_encoder.encode(
            stamp, (float(measured["x"]), float(measured["y"])),
            (float(velocity["x"]), float(velocity["y"])),
            (self.measured_force("x"), self.measured_force("y")))
        if self.mode == "realtime":
            self.published_wall_ns[tick] = time.monotonic_ns()
            if len(self.published_wall_ns) > 2000:        # ticks may be skipped: sweep
                for old in [t for t in self.published_wall_ns if t < tick - 1000]:
                    del self.published_wall_ns[old]
        # The tick's other outputs go out after the state, off the path from the state to
        # the commands; but when the state is delivered in this process (local_delivery:
        # the controllers answer it, and the stage steps, inside the publish) before it,
        # as anything of tick k published after it would follow tick k + 1's.
        if getattr(self.state_pub, "delivers_here", False):
            self.publish_tick_outputs(tick, stamp)
            self.state_pub.publish(state)
        else:
            self.state_pub.publish(state)
            self.publish_tick_outputs(tick, stamp)

    def publish_tick_outputs(self, tick: int, stamp: int) -> None:
        """/clock (lockstep) and, every ``diag_every`` ticks, the tick's report (real time:
        once the tick is answered, on_command)."""
        if self.mode == "lockstep":
            self.clock_pub.publish(self.clock_encoder.encode(stamp))
        if tick % self.diag_every == 0:
            if self.mode == "realtime":
                self.diagnostics_due = True
            else:
                self.publish_diagnostics()

    def measured_force(self, axis: str) -> float:
        """Effort of the JointState: Kt i_q of the current the axis actually carries [N]."""
        return float(self.plants[axis].force_constant
                     * self.axes.carried_current(axis, self.applied[axis]))

    def diagnostics(self) -> cdr.DiagnosticStatusValues:
        """The stage's DiagnosticStatus now (values: published as ``str(v)``)."""
        fault = self.fault or ""
        level, message = drive.status_line(
            fault, self.enabled, self.finished,
            running="running" if self.started else "enabled, waiting to start")
        values = drive.report_values(self.tick, self.mode, self.servo, self.finished)
        values["fault_tick"] = "" if self.fault_tick is None else self.fault_tick
        values["disabled_at_tick"] = "" if self.disabled_at_tick is None else self.disabled_at_tick
        for a, x, v in zip(AXES, self.axes.positions(), self.axes.velocities()):
            values[f"{a}.position_m"] = x
            values[f"{a}.velocity_m_per_s"] = v
        if self.mode == "realtime":
            # the whole run once it has finished: the run's summary reads these
            summary = self.stats.summary(self.sample_time, live=not self.finished)
            values.update({k: v for k, v in summary.items() if v is not None})
        elif self.first_answer_ns:
            values["first_answer_monotonic_ns"] = self.first_answer_ns
        return cdr.DiagnosticStatusValues(cdr.DIAGNOSTIC_LEVELS[level], "xy_stage_sim: stage",
                                          message, "xy_stage_sim", values)

    last_diag_wall_ns = 0

    def publish_diagnostics(self) -> None:
        self.diagnostics_due = False
        self.last_diag_wall_ns = time.monotonic_ns()
        if self.mode == "realtime" and not self.started:
            # no time origin yet: the wall clock, as the stamps after the start will be
            stamp_ns = time.time_ns()
        else:
            stamp_ns = self.stamp_ns(self.tick)
        self.diag_pub.publish(cdr.encode_diagnostics(stamp_ns, [self.diagnostics()]))

    # ----------------------------------------------------------------- start and watchdog
    def ready_to_start(self) -> bool:
        """Lockstep: every expected reader of the state and a writer of each command are
        matched on DDS (a subscription the graph replaced by a delivery in this process,
        xy_stage_bringup.local_delivery, is no longer this node's and needs no match)."""
        if self.state_pub.get_subscription_count() < self.params["expected_subscribers"]:
            return False
        on_dds = list(self.subscriptions)
        return all(sub.get_publisher_count() > 0 for sub in self.command_subs.values()
                   if sub in on_dds)

    def on_watchdog(self) -> None:
        now = time.monotonic_ns()
        if now - self.last_diag_wall_ns > 100_000_000:   # >= 10 Hz even when not ticking
            self.publish_diagnostics()
        if not self.started:
            if self.enabled and (self.mode == "realtime" or self.ready_to_start()):
                self.start()
            return
        if self.mode == "lockstep" and not self.finished:
            self.resend_unanswered(now)
            first = self.tick == 0 and self.progress.age_ns(now) < self.FIRST_ANSWER_TIMEOUT_NS
            if self.progress.expired(now) and self.fault is None and not first:
                missing = [a for a in AXES if a not in self.pending]
                self.set_fault(drive.Fault(
                    drive.FaultKind.COMMAND_TIMEOUT,
                    f"command timeout: no answer to tick {self.tick} from axis "
                    f"{', '.join(missing)} within {self.progress.age_ns(now) / 1e9:.2f} s"))
            if self.fault:
                self.coast()

    # Lockstep: a state that has waited this long for its answers is sent again. A
    # controller in another process can match the stage's state subscription before its
    # command publisher has matched the stage's command subscription (discovery runs each
    # way on its own); its answer to the first state then reaches the recorder but not
    # the stage, and volatile QoS never delivers it later. A controller answers a state it
    # has answered already with the same command again. (It comes before the command
    # timeout, 1 s by default.)
    # The answers to the first state get longer: a node that has just started can take
    # a second or more to discover the stage's publisher (measured here with one process
    # per node); the state goes out again every RESEND_AFTER_NS meanwhile.
    RESEND_AFTER_NS = 200_000_000
    FIRST_ANSWER_TIMEOUT_NS = 10_000_000_000
    resent_at_ns = 0

    def resend_unanswered(self, now: int) -> None:
        if self.fault is not None or self.progress.age_ns(now) < self.RESEND_AFTER_NS \
                or now - self.resent_at_ns < self.RESEND_AFTER_NS:
            return
        self.resent_at_ns = now
        missing = [a for a in AXES if a not in self.pending]
        self.get_logger().warning(f"no answer to tick {self.tick} from axis "
                                  f"{', '.join(missing)} after "
                                  f"{self.progress.age_ns(now) / 1e9:.2f} s: state sent again")
        self.publish_state()

    def coast(self) -> None:
        """Lockstep with a fault: step with zero current until every axis has stopped."""
        if self.axes.at_rest() or self.finished:
            return
        for _ in range(10):
            self.step_plant({a: 0.0 for a in AXES})
            if self.max_ticks and self.tick >= self.max_ticks:
                self.finish()
                break
        self.publish_state()

    def start(self) -> None:
        self.started = True
        self.stats.started_ns = time.monotonic_ns()
        self.progress.feed(self.stats.started_ns)
        self.get_logger().info(f"starting at tick {self.tick}")
        if self.mode == "lockstep":
            self.publish_state()
            return
        # The deadlines are the calls of a steady-clock timer of period Ts: the executor's
        # own loop runs it, with no Python turn in between. Tick 0 is the timer's call
        # ``start_delay`` from now; its stamp, the wall-clock time origin, is the whole
        # multiple of Ts nearest to that call (wire ticks are absolute: t_k / Ts).
        period = self.sample_ns
        self.deadline_timer = self.create_timer(self.sample_time, self.on_deadline,
                                                clock=RosClock(clock_type=ClockType.STEADY_TIME))
        mono, wall = time.monotonic_ns(), time.time_ns()
        first_call = mono + self.deadline_timer.time_until_next_call()
        delay = -(-topics.seconds_to_ns(self.params["start_delay"]) // period)   # ceil
        self.mono_origin_ns = first_call + delay * period
        origin = (self.mono_origin_ns + (wall - mono) + period // 2) // period * period
        self.time_origin_ns = origin
        self.origin_tick = origin // period
        self.rt_next = 0              # index of the next deadline to serve

    # ----------------------------------------------------------------- real time
    # Deadlines are absolute (origin + k Ts, on the timer's grid): a late tick is counted,
    # never caught up (the timer itself skips the calls it missed).
    rt_next = None
    mono_origin_ns = 0
    deadline_timer = None

    def on_deadline(self) -> None:
        """Serve the real-time deadline that has come (the deadline timer's callback)."""
        if self.rt_next is None or self.finished:
            return
        period = self.sample_ns
        deadline = self.mono_origin_ns + self.rt_next * period
        now = time.monotonic_ns()
        if now < deadline - period // 2:          # the calls before tick 0 (start_delay)
            return
        if self.rt_next == 0:                     # tick 0: the initial state
            self.rt_next = 1
            self.publish_state()
            return
        lateness = now - deadline
        k = self.rt_next
        if lateness > period:
            missed = lateness // period
            self.stats.deadline_misses += int(missed)
            k += int(missed)                      # skip, never catch up
        if self.max_ticks:
            k = min(k, self.max_ticks)
        self.rt_next = k + 1
        commands = {}
        for a in AXES:
            cmd = self.newest.get(a)
            self.stats.count_answer(None if cmd is None else cmd[0], self.tick)
            commands[a] = 0.0 if cmd is None else cmd[1]
            watchdog = self.command_watchdogs[a]
            if cmd is not None and watchdog.expired(now) and self.fault is None:
                self.set_fault(drive.Fault(
                    drive.FaultKind.COMMAND_TIMEOUT,
                    f"command timeout on axis {a}: newest command is "
                    f"{watchdog.age_ns(now) / 1e6:.1f} ms old"))
        while self.tick < k:
            self.step_plant(commands)
        self.stats.ticks = self.tick
        self.stats.finished_ns = time.monotonic_ns()
        self.publish_state()
        if self.max_ticks and self.tick >= self.max_ticks:
            self.finish()
            self.stop()

    def stop(self) -> None:
        self.rt_next = None
        if self.deadline_timer is not None:
            self.deadline_timer.cancel()


def main(args=None) -> None:
    spin_node(StageNode, args)


if __name__ == "__main__":
    main()
