"""Planner node: streams the contour's setpoints ahead of the stage clock (design.md §4).

On every ``/joint_states`` of tick k it publishes the setpoints up to tick k + ``window``
(position, velocity and acceleration of both axes, from ``contour_planner.contours``), so a
controller never waits on it. The first tick it sees (plus ``lead_ticks``) starts the
run. If the measured position of that tick is more than ``approach_tolerance`` from the
contour's start (and ``approach`` is on), an approach move comes first
(``contour_planner.approach``: jerk-limited, at rest on the start), its setpoints marked
``contour = "approach"``; the contour follows on the tick the approach reaches its start.
The contour's final sample (its start + T/Ts) has ``last = true``. The
``/planner/start_contour`` service queues another contour, which starts where the current
one ends (translated so that its start point is the current end point).

``/planner/restart`` (std_srvs/Trigger; after a fault and the stage's deactivate, reset,
activate: docs/drive_contract.md, "Lifecycle") restarts the run's contour at the next state
it gets: from tick k+1 on it streams an approach from that state's measured position to
the contour's start (if one is needed) and then the contour, over the setpoints it had
streamed for those ticks (the stage and the controllers use the newest setpoint of a tick).
Queued contours follow it as before.

The node works on CDR bytes (``stage_contract.cdr``): a raw state subscription (only the
first state is decoded whole) and setpoints published as bytes.

With ``toolpath`` set it streams that file's toolpath (``parameters.planner_path``:
read and feed-planned when the node starts) exactly as it streams a contour: the approach
first, then its setpoints, named by the toolpath (the file's stem). A toolpath that cannot
be read or planned, or whose path or planned reference leaves the travel anywhere, is
refused when the node starts (``ApproachError``, as an approach's refusals), before
anything moves.

A contour start outside the travel (``travel_min``, ``travel_max``) is refused when the
node starts; a measured position from which no approach can be made (outside the travel,
no such joints) is logged and nothing is streamed: nothing moves.
"""
from __future__ import annotations

import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from contour_planner.approach import (ApproachError, approach_needed, measured_xy,
                                      plan_approach)
from contour_planner.contours import APPROACH_CONTOUR, ContourError, one_size
from contour_planner.parameters import (PLANNER_PARAMETERS, planner_approach_limits,
                                        planner_contour, planner_path, planner_travel)
from contour_planner.paths import sampled, travel_problem
from contour_planner.toolpath import ToolpathError
from stage_contract import cdr, topics
from stage_contract.ros import LATEST_STATE_QOS, SETPOINT_QOS, declare_schema, spin_node
from stage_contract.schema import check_value
from stage_interfaces.msg import ContourSetpoint
from stage_interfaces.srv import StartContour


RESTART_SERVICE = "/planner/restart"      # std_srvs/Trigger


class Segment:
    """Setpoints ``table`` (rows of x, y, vx, vy, ax, ay) streamed from ``start_tick`` on,
    under the name ``name``; ``end_point`` is where it leaves the stage."""

    def __init__(self, name: str, table: np.ndarray, start_tick: int, end_point):
        self.name = name
        # rows as Python floats: what a setpoint carries
        self.rows = table.tolist() if isinstance(table, np.ndarray) else table
        self.encoder = cdr.SetpointEncoder(name)
        self.start_tick = start_tick
        self.end_tick = start_tick + len(self.rows) - 1
        self.end_point = np.asarray(end_point, dtype=float)

    def starting_at(self, start_tick: int) -> Segment:
        """The same setpoints streamed from ``start_tick`` on (a new object: the tables
        are shared, never changed)."""
        return Segment(self.name, self.rows, start_tick, self.end_point)

    @classmethod
    def of_contour(cls, contour, start_tick: int, sample_time: float, shift=(0.0, 0.0)):
        """One contour scheduled from ``start_tick`` on, shifted by ``shift``."""
        shift = np.asarray(shift, dtype=float)
        # the whole reference at once (vectorised), the same samples the batch engine uses
        # (a toolpath's own table)
        table = sampled(contour, sample_time)
        table[:, 0:2] += shift
        return cls(contour.name, table, start_tick, contour.end + shift)


class PlannerNode(Node):
    def __init__(self, **kwargs):
        super().__init__(topics.PLANNER_NODE, **kwargs)
        self.values = declare_schema(self, PLANNER_PARAMETERS)
        self.sample_time = self.values["sample_time"]
        self.sample_ns = topics.seconds_to_ns(self.sample_time)
        self.travel = planner_travel(self.values)
        self.limits = planner_approach_limits(self.values)
        try:                               # a contour, or the toolpath of a file
            self.contour = planner_path(self.values)
            problem = self.travel.problem(self.contour.start, f"the {self.contour.name}'s start")
            if not problem and self.values["toolpath"]:
                problem = travel_problem(self.contour, self.travel)
        except ToolpathError as exc:
            problem = f"toolpath {self.values['toolpath']}: {exc}"
        if problem:                        # refused before anything moves
            name = self.get_fully_qualified_name()
            self.destroy_node()
            raise ApproachError(f"{name}: {problem}")
        # the contour's setpoint table, made now: for a 10 s contour it takes ~5 ms, which
        # on the first state's callback stalled the first real-time deadline
        self.contour_segment = Segment.of_contour(self.contour, 0, self.sample_time)
        self.segments: list[Segment] = []
        self.active = 0                     # the segment being streamed
        self.queued: list = []
        self.next_tick: int | None = None   # the next tick to publish
        self.time_origin_ns = 0
        self.refused = ""                   # why no setpoints are streamed ('' if they are)
        self.lead_ticks = self.values["lead_ticks"]   # the run starts this many ticks after
                                                      # the state that schedules it (restart: 1)
        self.pub = self.create_publisher(ContourSetpoint, topics.SETPOINT, SETPOINT_QOS)
        self.create_subscription(JointState, topics.JOINT_STATES, self.on_state, LATEST_STATE_QOS,
                                 raw=True)
        self.create_service(StartContour, topics.START_CONTOUR_SERVICE, self.on_start_contour)
        self.create_service(Trigger, RESTART_SERVICE, self.on_restart)
        kind = f"toolpath {self.values['toolpath']}" if self.values["toolpath"] else "contour"
        self.get_logger().info(f"planner: {kind} {self.contour.name}, "
                               f"{self.contour.duration} s, window {self.values['window']} ticks")

    def on_start_contour(self, request, response):
        name = request.contour
        problem = check_value(name, PLANNER_PARAMETERS["contour"])
        values = dict(self.values)
        if request.duration > 0:
            values["duration"] = request.duration
        if request.size > 0:
            values.update(one_size(request.size))
        if problem:
            response.success, response.message = False, f"contour {problem}"
            return response
        try:
            contour = planner_contour(values, name)
        except ContourError as exc:
            response.success, response.message = False, str(exc)
            return response
        self.queued.append(contour)
        response.success = True
        response.message = f"queued {name} ({contour.duration} s)"
        return response

    def on_restart(self, request, response):
        """Forget the segments: the next state schedules the run again (``on_state``), from
        its measured position, starting at the tick after it."""
        if not self.segments and not self.refused:
            response.success = False
            response.message = "nothing to restart: no state has started the run yet"
            return response
        previous = self.refused or f"{self.segments[self.active].name} at tick {self.next_tick}"
        self.segments, self.active, self.refused, self.lead_ticks = [], 0, "", 1
        response.success = True
        response.message = (f"restart of the {self.contour.name} at the next state (was: "
                            f"{previous})")
        self.get_logger().info(response.message)
        return response

    def schedule(self, state: bytes, start: int) -> None:
        """The segments of the run from tick ``start``: the approach from the measured
        position of the JointState ``state`` (if one is needed), then the contour."""
        approach = np.zeros((0, 6))
        if self.values["approach"]:
            _, names, positions, velocities, _ = cdr.JointStateDecoder().decode(state)
            position, velocity = measured_xy(names, positions, velocities)
            if approach_needed(position, self.contour.start, self.values["approach_tolerance"]):
                velocity = np.nan_to_num(velocity)     # a drive that reports none: at rest
                approach = plan_approach(position, velocity, self.contour.start, self.limits,
                                         self.sample_time, self.travel)
                self.get_logger().info(
                    f"approach from ({position[0] * 1e3:.3f}, {position[1] * 1e3:.3f}) mm to "
                    f"the {self.contour.name}'s start in {len(approach) - 1} ticks")
        if len(approach):
            # its last row is the contour's first (the start, at rest): stream it once
            self.segments.append(Segment(APPROACH_CONTOUR, approach[:-1], start,
                                         self.contour.start))
            start += len(approach) - 1
        self.segments.append(self.contour_segment.starting_at(start))

    def on_state(self, data: bytes) -> None:
        if self.refused:
            return
        try:
            stamp_ns = cdr.stamp_of(data)
        except cdr.CdrError as exc:
            self.get_logger().error(f"unreadable JointState: {exc}", throttle_duration_sec=1.0)
            return
        tick = topics.tick_of(stamp_ns, self.sample_ns)
        if not self.segments:
            start = tick + self.lead_ticks
            try:
                self.schedule(data, start)
            except (ApproachError, cdr.CdrError) as exc:
                self.refused = str(exc)
                self.get_logger().error(f"no setpoints: {exc}")
                return
            self.time_origin_ns = stamp_ns - tick * self.sample_ns
            self.next_tick = start
        self.publish_until(tick + self.values["window"])

    def publish_until(self, horizon: int) -> None:
        while self.next_tick <= horizon:
            segment = self.segments[self.active]
            if self.next_tick > segment.end_tick:
                if self.active + 1 < len(self.segments):
                    self.active += 1
                    continue
                if not self.queued:
                    return
                contour = self.queued.pop(0)
                shift = segment.end_point - contour.start
                self.segments.append(Segment.of_contour(contour, segment.end_tick + 1,
                                                        self.sample_time, shift))
                continue
            last_tick = min(horizon, segment.end_tick)
            final_tick = segment.end_tick if (self.active + 1 == len(self.segments)
                                              and not self.queued) else None
            encode, rows, first = segment.encoder.encode, segment.rows, segment.start_tick
            origin, period = self.time_origin_ns, self.sample_ns
            for tick in range(self.next_tick, last_tick + 1):
                self.pub.publish(encode(origin + tick * period, tick, *rows[tick - first],
                                        tick == final_tick))
            self.next_tick = last_tick + 1


def main(args=None) -> None:
    spin_node(PlannerNode, args)


if __name__ == "__main__":
    main()
