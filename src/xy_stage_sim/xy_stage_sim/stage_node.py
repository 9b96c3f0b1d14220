"""The stage node: the drive stand-in of the xy-stage graph (design.md §3-4).

It speaks the drive contract (``stage_contract``): encoder ``/joint_states`` out, one
``/<axis>/command`` in per axis, ``/stage/enable`` and ``/stage/reset`` services and
``/diagnostics``. The physics is the plant core (``xy_stage_sim.plant``); this module only
converts messages, keeps time and watches for faults.

Lockstep: the stage owns time. It publishes ``/clock`` and the state of tick k, waits until
every axis has answered tick k, holds the commands for one sample and publishes tick k+1.
Realtime: ticks on absolute wall-clock deadlines (served by the spinning thread, see
``service``); at deadline k+1 it applies the command that answered tick k (or, if none
arrived in time, the newest one: counted late or missing) over [t_k, t_k+1] and publishes
tick k+1.

Faults (travel limit, following error, command timeout, NaN/inf or out-of-range command)
zero the current until ``/stage/reset``; the plant keeps integrating, so the axes stop
under friction. Disabled, the current is zero too.
"""
from __future__ import annotations

import math
import threading
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool, Trigger

from stage_contract import topics
from stage_contract.ros import (CLOCK_QOS, COMMAND_QOS, DIAGNOSTICS_QOS, SETPOINT_QOS,
                                STATE_QOS, declare_schema)
from stage_interfaces.msg import AxisCommand, ContourSetpoint
from xy_stage_sim.parameters import AXES, axis_plant, stage_parameter_schema
from xy_stage_sim.plant import I, V, X, initial_sensor, initial_state, measure, step_two_axes

OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR


class RealtimeStats:
    """Tick timing and command latency of a real-time run."""

    def __init__(self):
        self.ticks = 0
        self.deadline_misses = 0     # a tick computed more than one period late
        self.late_commands = 0       # an axis answered tick k after deadline k+1
        self.missing_commands = 0    # an axis had not answered at all
        self.latencies_ns: list[int] = []
        self.started_ns = 0
        self.finished_ns = 0

    def summary(self, sample_time: float, live: bool = False) -> dict:
        """``live``: latency percentiles of the last 1000 samples (cheap on the 1 kHz path)."""
        wall = max(self.finished_ns - self.started_ns, 1) / 1e9
        lat = np.array(self.latencies_ns[-1000:] if live else self.latencies_ns,
                       dtype=float) / 1e3
        answers = max(self.ticks * len(AXES), 1)
        return {
            "ticks": self.ticks,
            "tick_rate_hz": self.ticks / wall if self.ticks else 0.0,
            "nominal_rate_hz": 1.0 / sample_time,
            "deadline_misses": self.deadline_misses,
            "deadline_miss_rate": self.deadline_misses / max(self.ticks, 1),
            "late_commands": self.late_commands,
            "missing_commands": self.missing_commands,
            "late_or_missing_rate": (self.late_commands + self.missing_commands) / answers,
            "latency_p50_us": float(np.percentile(lat, 50)) if lat.size else None,
            "latency_p99_us": float(np.percentile(lat, 99)) if lat.size else None,
            "latency_max_us": float(lat.max()) if lat.size else None,
        }


class StageNode(Node):
    """Simulated two-axis drive: plant core behind the drive contract."""

    def __init__(self, **kwargs):
        super().__init__(topics.STAGE_NODE, **kwargs)
        self.params = declare_schema(self, stage_parameter_schema())
        p = self.params
        self.sample_time = p["sample_time"]
        self.sample_ns = topics.seconds_to_ns(self.sample_time)
        self.substeps = p["substeps"]
        self.mode = p["mode"]
        self.joint_names = list(p["joint_names"])
        self.plants = {a: axis_plant(p, a) for a in AXES}
        self.states = {a: initial_state(p[f"{a}.initial_position"]) for a in AXES}
        # the first call of a compiled function loads it (~0.2 s): now, not at tick 0
        step_two_axes(self.plants["x"], self.plants["y"], initial_state(0.0), initial_state(0.0),
                      0.0, 0.0, 0.0, self.sample_time, 1)
        measure(self.plants["x"], initial_state(0.0), initial_sensor(), 0, self.sample_time)
        self.sensors = {a: initial_sensor() for a in AXES}
        self.measured, self.velocity = {}, {}
        for a in AXES:                          # the reading of tick 0
            self.measured[a], self.velocity[a] = measure(self.plants[a], self.states[a],
                                                         self.sensors[a], 0, self.sample_time)
        self.applied = {a: 0.0 for a in AXES}
        self.tick = 0
        self.enabled = p["auto_enable"]
        self.fault: str | None = None
        self.fault_tick: int | None = None        # the tick of the first fault of the run
        self.disabled_at_tick: int | None = None  # the tick it was first switched off after on
        self.finished = False
        self.started = False
        self.pending: dict[str, AxisCommand] = {}
        self.newest: dict[str, AxisCommand] = {}
        self.command_wall_ns: dict[str, int] = {}
        self.published_wall_ns: dict[int, int] = {}
        self.setpoints: dict[int, tuple[float, float]] = {}
        self.last_progress_ns = time.monotonic_ns()
        self.stats = RealtimeStats()
        self.lock = threading.Lock()      # callbacks stay safe under a multi-threaded executor
        self.diag_every = max(1, int(round(p["diagnostics_period"] / self.sample_time)))

        self.clock_msg = Clock()
        self.state_msg = JointState(name=self.joint_names)
        self.clock_pub = self.create_publisher(Clock, topics.CLOCK, CLOCK_QOS)
        self.state_pub = self.create_publisher(JointState, topics.JOINT_STATES, STATE_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, DIAGNOSTICS_QOS)
        self.command_subs = {
            a: self.create_subscription(AxisCommand, topics.command_topic(a),
                                        lambda msg, a=a: self.on_command(a, msg), COMMAND_QOS)
            for a in AXES}
        self.create_subscription(ContourSetpoint, topics.SETPOINT, self.on_setpoint, SETPOINT_QOS)
        self.create_service(SetBool, topics.ENABLE_SERVICE, self.on_enable)
        self.create_service(Trigger, topics.RESET_SERVICE, self.on_reset)
        self.watchdog = self.create_timer(0.01, self.on_watchdog)
        self.get_logger().info(f"stage ready: mode {self.mode}, Ts {self.sample_time} s, "
                               f"{'enabled' if self.enabled else 'disabled (call enable)'}")

    # ----------------------------------------------------------------- inputs
    def on_setpoint(self, msg: ContourSetpoint) -> None:
        with self.lock:
            self.setpoints[msg.tick - self.origin_tick] = (msg.x, msg.y)
            if len(self.setpoints) > 20000:
                for old in sorted(self.setpoints)[:10000]:
                    del self.setpoints[old]

    def on_enable(self, request, response):
        with self.lock:
            if self.enabled and not request.data and self.disabled_at_tick is None:
                self.disabled_at_tick = self.tick     # kept: a run can tell it was stopped
            self.enabled = bool(request.data)
            response.success = True
            response.message = "enabled" if self.enabled else "disabled: zero current"
        self.get_logger().info(response.message)
        self.publish_diagnostics()
        return response

    def on_reset(self, request, response):
        with self.lock:
            cause = self.limit_violation()
            if cause:
                response.success = False
                response.message = f"cannot reset: {cause}"
            else:
                previous, self.fault = self.fault, None
                self.last_progress_ns = time.monotonic_ns()
                self.newest.clear()
                response.success = True
                response.message = f"reset (was: {previous or 'no fault'})"
        self.get_logger().info(response.message)
        self.publish_diagnostics()
        return response

    def command_problem(self, axis: str, msg: AxisCommand) -> str | None:
        if not math.isfinite(msg.current) or not math.isfinite(msg.force):
            return f"non-finite command on axis {axis}: current {msg.current}, force {msg.force}"
        limit = self.plants[axis].current_limit
        if abs(msg.current) > limit * (1 + 1e-9):
            return f"command out of range on axis {axis}: |{msg.current}| A > {limit} A"
        return None

    def on_command(self, axis: str, msg: AxisCommand) -> None:
        now = time.monotonic_ns()
        with self.lock:
            problem = self.command_problem(axis, msg)
            if problem:
                self.set_fault(problem)
            self.command_wall_ns[axis] = now
            if self.mode == "realtime":
                msg.tick -= self.origin_tick          # wire ticks are absolute: t_k / Ts
                sent = self.published_wall_ns.get(msg.tick)
                if sent is not None:
                    self.stats.latencies_ns.append(now - sent)
                if axis not in self.newest or msg.tick >= self.newest[axis].tick:
                    self.newest[axis] = msg
                return
            if msg.tick != self.tick or self.finished:
                return          # an answer to another tick: not the one we wait for
            self.pending[axis] = msg
            ready = len(self.pending) == len(AXES)
        if ready:
            self.advance_lockstep()

    # ----------------------------------------------------------------- stepping
    def currents(self, commands: dict[str, float]) -> dict[str, float]:
        """Commands as the drive applies them: zero while disabled or in fault, clipped."""
        if not self.enabled or self.fault:
            return {a: 0.0 for a in AXES}
        return {a: max(-self.plants[a].current_limit, min(self.plants[a].current_limit, c))
                for a, c in commands.items()}

    def step_plant(self, commands: dict[str, float]) -> None:
        """Hold the commands over one sample (same order as the batch engine: x, then y)."""
        currents = self.currents(commands)
        self.applied = currents
        t = self.tick * self.sample_time
        step_two_axes(self.plants["x"], self.plants["y"], self.states["x"], self.states["y"],
                      currents["x"], currents["y"], t, self.sample_time, self.substeps)
        self.tick += 1
        for a in AXES:
            self.measured[a], self.velocity[a] = measure(self.plants[a], self.states[a],
                                                         self.sensors[a], self.tick,
                                                         self.sample_time)
        cause = self.limit_violation()
        if cause:
            self.set_fault(cause)

    def limit_violation(self) -> str | None:
        for a in AXES:
            position = self.states[a][X]
            low, high = self.params[f"{a}.travel_min"], self.params[f"{a}.travel_max"]
            if not low <= position <= high:
                return f"travel limit on axis {a}: {position * 1e3:.3f} mm outside " \
                       f"[{low * 1e3:g}, {high * 1e3:g}] mm"
        setpoint = self.setpoints.get(self.tick)
        if setpoint is not None and self.enabled:
            for a, ref in zip(AXES, setpoint):
                limit = self.params[f"{a}.following_error_limit"]
                error = ref - self.states[a][X]
                if limit > 0 and abs(error) > limit:
                    return f"following error on axis {a}: {error * 1e3:.3f} mm > {limit * 1e3:g} mm"
        return None

    def set_fault(self, cause: str) -> None:
        if self.fault is None:
            self.fault = cause
            if self.fault_tick is None:
                self.fault_tick = self.tick
            self.get_logger().error(f"FAULT at tick {self.tick}: {cause}; zero current until reset")
            self.publish_diagnostics()

    def advance_lockstep(self) -> None:
        with self.lock:
            if self.finished:
                return
            commands = {a: self.pending[a].current for a in AXES}
            self.pending.clear()
            if self.params["max_ticks"] and self.tick >= self.params["max_ticks"]:
                self.finish()
                return
            self.step_plant(commands)
            self.last_progress_ns = time.monotonic_ns()
        self.publish_state()

    def finish(self) -> None:
        self.finished = True
        self.stats.finished_ns = time.monotonic_ns()
        self.get_logger().info(f"finished after {self.tick} ticks")
        self.publish_diagnostics()

    # ----------------------------------------------------------------- outputs
    time_origin_ns = 0     # realtime: wall-clock time of tick 0 (a whole multiple of Ts)
    origin_tick = 0        # time_origin_ns / Ts: the wire tick of local tick 0

    def set_stamp(self, time_msg, tick: int) -> None:
        """t_k = origin + k Ts into a builtin_interfaces/Time."""
        time_msg.sec, time_msg.nanosec = divmod(self.time_origin_ns + tick * self.sample_ns,
                                                1_000_000_000)

    def publish_state(self) -> None:
        tick = self.tick
        if self.mode == "lockstep":
            self.set_stamp(self.clock_msg.clock, tick)
            self.clock_pub.publish(self.clock_msg)
        msg = self.state_msg                   # reused: publish() serialises it at once
        self.set_stamp(msg.header.stamp, tick)
        msg.position = [float(self.measured[a]) for a in AXES]
        msg.velocity = [float(self.velocity[a]) for a in AXES]
        msg.effort = [self.measured_force(a) for a in AXES]
        if self.mode == "realtime":
            self.published_wall_ns[tick] = time.monotonic_ns()
            if len(self.published_wall_ns) > 2000:        # ticks may be skipped: sweep
                for old in [t for t in self.published_wall_ns if t < tick - 1000]:
                    del self.published_wall_ns[old]
        self.state_pub.publish(msg)
        if tick % self.diag_every == 0:
            self.publish_diagnostics()

    def measured_force(self, axis: str) -> float:
        """Effort of the JointState: Kt i_q of the current the axis actually carries [N]."""
        plant = self.plants[axis]
        current = self.states[axis][I] if plant.current_loop else self.applied[axis]
        return float(plant.force_constant * current)

    def diagnostics(self) -> DiagnosticStatus:
        if self.fault:
            level, message = ERROR, f"fault: {self.fault}"
        elif not self.enabled:
            level, message = WARN, "disabled"
        elif self.finished:
            level, message = OK, "finished"
        else:
            level, message = OK, "running" if self.started else "enabled, waiting to start"
        values = {"tick": self.tick, "mode": self.mode, "enabled": self.enabled,
                  "fault": self.fault or "", "finished": self.finished,
                  "fault_tick": "" if self.fault_tick is None else self.fault_tick,
                  "disabled_at_tick": "" if self.disabled_at_tick is None else self.disabled_at_tick}
        for a in AXES:
            values[f"{a}.position_m"] = float(self.states[a][X])
            values[f"{a}.velocity_m_per_s"] = float(self.states[a][V])
        if self.mode == "realtime":
            values.update({k: v for k, v in self.stats.summary(self.sample_time, live=True).items()
                           if v is not None})
        return DiagnosticStatus(level=level, name="xy_stage_sim: stage", message=message,
                                hardware_id="xy_stage_sim",
                                values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])

    last_diag_wall_ns = 0

    def publish_diagnostics(self) -> None:
        self.last_diag_wall_ns = time.monotonic_ns()
        msg = DiagnosticArray()
        if self.mode == "realtime" and not self.started:
            # no time origin yet: the wall clock, as the stamps after the start will be
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(time.time_ns(), 1_000_000_000)
        else:
            self.set_stamp(msg.header.stamp, self.tick)
        msg.status = [self.diagnostics()]
        self.diag_pub.publish(msg)

    # ----------------------------------------------------------------- start and watchdog
    def ready_to_start(self) -> bool:
        if self.state_pub.get_subscription_count() < self.params["expected_subscribers"]:
            return False
        return all(sub.get_publisher_count() > 0 for sub in self.command_subs.values())

    def on_watchdog(self) -> None:
        now = time.monotonic_ns()
        if now - self.last_diag_wall_ns > 100_000_000:   # >= 10 Hz even when not ticking
            self.publish_diagnostics()
        if not self.started:
            if self.enabled and (self.mode == "realtime" or self.ready_to_start()):
                self.start()
            return
        if self.mode == "lockstep" and not self.finished:
            with self.lock:
                waited = (now - self.last_progress_ns) / 1e9
                if waited > self.params["command_timeout"] and self.fault is None:
                    missing = [a for a in AXES if a not in self.pending]
                    self.set_fault(f"command timeout: no answer to tick {self.tick} from "
                                   f"axis {', '.join(missing)} within {waited:.2f} s")
            if self.fault:
                self.coast()

    def coast(self) -> None:
        """Lockstep with a fault: step with zero current until every axis has stopped."""
        with self.lock:
            if all(self.states[a][V] == 0.0 for a in AXES) or self.finished:
                return
            for _ in range(10):
                self.step_plant({a: 0.0 for a in AXES})
                if self.params["max_ticks"] and self.tick >= self.params["max_ticks"]:
                    self.finish()
                    break
        self.publish_state()

    def start(self) -> None:
        self.started = True
        self.stats.started_ns = time.monotonic_ns()
        self.last_progress_ns = self.stats.started_ns
        self.get_logger().info(f"starting at tick {self.tick}")
        if self.mode == "lockstep":
            self.publish_state()
            return
        period = self.sample_ns
        wall = time.time_ns()
        origin = ((wall + topics.seconds_to_ns(self.params["start_delay"])) // period + 1) * period
        self.time_origin_ns = origin
        self.origin_tick = origin // period
        self.mono_origin_ns = time.monotonic_ns() + (origin - wall)
        self.rt_next = 0              # index of the next deadline to serve

    # ----------------------------------------------------------------- real time
    # The real-time ticks run in the thread that spins the node (no second thread, so no
    # GIL hand-over between them): the spin loop sleeps in the executor until
    # ``next_wakeup()`` and then calls ``service()``, which serves every deadline that has
    # come. Deadlines are absolute (origin + k Ts): a late tick is counted, never caught up.
    rt_next = None
    mono_origin_ns = 0

    def next_wakeup(self) -> float:
        """Seconds until the next real-time deadline (0.05 when there is none)."""
        if self.rt_next is None or self.finished:
            return 0.05
        wait = (self.mono_origin_ns + self.rt_next * self.sample_ns - time.monotonic_ns()) / 1e9
        return min(0.05, max(0.0, wait))

    def service(self) -> None:
        """Serve the real-time deadline if it has come (call after every spin)."""
        if self.rt_next is None or self.finished:
            return
        period = self.sample_ns
        deadline = self.mono_origin_ns + self.rt_next * period
        now = time.monotonic_ns()
        if now < deadline:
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
        if self.params["max_ticks"]:
            k = min(k, self.params["max_ticks"])
        self.rt_next = k + 1
        timeout_ns = topics.seconds_to_ns(self.params["command_timeout"])
        with self.lock:
            commands = {}
            for a in AXES:
                cmd = self.newest.get(a)
                if cmd is None:
                    self.stats.missing_commands += 1
                    commands[a] = 0.0
                    continue
                if cmd.tick < self.tick:          # the answer to the last tick is not here
                    self.stats.late_commands += 1
                commands[a] = cmd.current
                age = now - self.command_wall_ns.get(a, now)
                if age > timeout_ns and self.fault is None:
                    self.set_fault(f"command timeout on axis {a}: newest command is "
                                   f"{age / 1e6:.1f} ms old")
            while self.tick < k:
                self.step_plant(commands)
            self.stats.ticks = self.tick
            self.stats.finished_ns = time.monotonic_ns()
            done = bool(self.params["max_ticks"]) and self.tick >= self.params["max_ticks"]
        self.publish_state()
        if done:
            with self.lock:
                self.finish()

    def stop(self) -> None:
        self.rt_next = None


def main(args=None) -> None:
    from stage_contract.ros import spin_node
    spin_node(StageNode, args)


if __name__ == "__main__":
    main()
