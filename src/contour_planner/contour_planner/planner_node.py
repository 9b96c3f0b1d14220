"""Planner node: streams the contour's setpoints ahead of the stage clock (design.md §4).

On every ``/joint_states`` of tick k it publishes the setpoints up to tick k + ``window``
(position, velocity and acceleration of both axes, from ``contour_planner.contours``), so a
controller never waits on it. The contour starts at the first tick it sees plus
``lead_ticks``; its final sample (tick start + T/Ts) has ``last = true``. The
``/planner/start_contour`` service queues another contour, which starts where the current
one ends (translated so that its start point is the current end point).
"""
from __future__ import annotations

import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import JointState

from contour_planner.contours import ContourError
from contour_planner.parameters import PLANNER_PARAMETERS, planner_contour
from stage_contract import topics
from stage_contract.ros import LATEST_STATE_QOS, SETPOINT_QOS, declare_schema
from stage_contract.schema import check_value
from stage_interfaces.msg import ContourSetpoint
from stage_interfaces.srv import StartContour


class Segment:
    """One contour scheduled from ``start_tick`` on."""

    def __init__(self, contour, start_tick: int, sample_time: float, shift=(0.0, 0.0)):
        self.contour = contour
        self.start_tick = start_tick
        self.sample_time = sample_time
        self.shift = np.asarray(shift, dtype=float)
        self.samples = int(round(contour.duration / sample_time))
        self.end_tick = start_tick + self.samples
        # the whole reference at once (vectorised), the same samples the batch engine uses
        self.table = contour.sample(np.arange(self.samples + 1) * sample_time)
        self.table[:, 0:2] += self.shift

    def reference(self, tick: int) -> np.ndarray:
        return self.table[tick - self.start_tick]

    @property
    def end_point(self) -> np.ndarray:
        return self.contour.end + self.shift


class PlannerNode(Node):
    def __init__(self, **kwargs):
        super().__init__(topics.PLANNER_NODE, **kwargs)
        self.values = declare_schema(self, PLANNER_PARAMETERS)
        self.sample_time = self.values["sample_time"]
        self.sample_ns = topics.seconds_to_ns(self.sample_time)
        self.contour = planner_contour(self.values)
        self.segments: list[Segment] = []
        self.queued: list = []
        self.next_tick: int | None = None   # the next tick to publish
        self.time_origin_ns = 0
        self.pub = self.create_publisher(ContourSetpoint, topics.SETPOINT, SETPOINT_QOS)
        self.msg = ContourSetpoint()     # reused: publish() serialises it at once
        self.create_subscription(JointState, topics.JOINT_STATES, self.on_state, LATEST_STATE_QOS)
        self.create_service(StartContour, topics.START_CONTOUR_SERVICE, self.on_start_contour)
        self.get_logger().info(f"planner: {self.contour.name}, {self.contour.duration} s, "
                               f"window {self.values['window']} ticks")

    def on_start_contour(self, request, response):
        name = request.contour
        problem = check_value(name, PLANNER_PARAMETERS["contour"])
        values = dict(self.values)
        if request.duration > 0:
            values["duration"] = request.duration
        if request.size > 0:
            values.update(star_side=request.size, circle_radius=request.size,
                          four_leaf_radius=request.size, window_side=request.size)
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

    def on_state(self, msg: JointState) -> None:
        stamp_ns = topics.stamp_to_ns(msg.header.stamp.sec, msg.header.stamp.nanosec)
        tick = topics.tick_of(stamp_ns, self.sample_ns)
        if not self.segments:
            start = tick + self.values["lead_ticks"]
            self.segments.append(Segment(self.contour, start, self.sample_time))
            self.time_origin_ns = stamp_ns - tick * self.sample_ns
            self.next_tick = start
        self.publish_until(tick + self.values["window"])

    def publish_until(self, horizon: int) -> None:
        while self.next_tick <= horizon:
            segment = self.segments[-1]
            if self.next_tick > segment.end_tick:
                if not self.queued:
                    return
                contour = self.queued.pop(0)
                shift = segment.end_point - contour.start
                self.segments.append(Segment(contour, segment.end_tick + 1, self.sample_time,
                                             shift))
                continue
            last_tick = min(horizon, segment.end_tick)
            msg = self.msg
            msg.contour = segment.contour.name
            for tick in range(self.next_tick, last_tick + 1):
                x, y, vx, vy, ax, ay = segment.reference(tick).tolist()
                msg.tick, msg.x, msg.y, msg.vx, msg.vy, msg.ax, msg.ay = tick, x, y, vx, vy, ax, ay
                msg.last = tick == segment.end_tick and not self.queued
                msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(
                    self.time_origin_ns + tick * self.sample_ns, 1_000_000_000)
                self.pub.publish(msg)
            self.next_tick = last_tick + 1


def main(args=None) -> None:
    from stage_contract.ros import spin_node
    spin_node(PlannerNode, args)


if __name__ == "__main__":
    main()
