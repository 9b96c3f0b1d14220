"""Axis controller node: one per axis (namespace ``/x`` or ``/y``), the ROS shell of
``afsmc_controller.controller``.

Subscribes to ``/joint_states`` and ``/setpoint``; for every state of tick k it runs one
control sample (``controller_step``: the estimator chosen by ``estimator``, then the law)
with the setpoint of tick k and publishes
``/<axis>/command`` (i_q* for tick k) and ``/<axis>/controller_state``. Setpoints arrive
ahead of time and are buffered by tick; before the first one the controller holds the
earliest it has, after the last one it holds the end point. In lockstep a state whose
setpoint has not arrived yet waits for it. A state with NaN/inf is answered with zero
current and an error, never with a computed command.
"""
from __future__ import annotations

import math
import time

from rclpy.node import Node
from sensor_msgs.msg import JointState

from afsmc_controller.controller import controller_step, initial_adaptive_state
from afsmc_controller.estimator import initial_estimator_state
from afsmc_controller.parameters import CONTROLLER_NODE_PARAMETERS, controller_params
from stage_contract import topics
from stage_contract.ros import (COMMAND_QOS, LATEST_STATE_QOS, SETPOINT_QOS, declare_schema,
                                spin_node, watch_schema)
from stage_interfaces.msg import AxisCommand, ContourSetpoint, ControllerState


class ControllerNode(Node):
    """One control law (``controller``) with its estimator (``estimator``) on one axis."""

    def __init__(self, **kwargs):
        super().__init__(topics.CONTROLLER_NODE, **kwargs)
        self.values = declare_schema(self, CONTROLLER_NODE_PARAMETERS)
        self.axis = self.values["axis"]
        self.joint = self.values["joint_name"] or self.axis
        self.params = controller_params(self.values)
        # the first call of a compiled function loads it (~0.2 s): do that now, not on tick 0
        controller_step(self.params, initial_adaptive_state(self.params),
                        initial_estimator_state(self.params), 0.0, 0.0, 0.0, 0.0, 0.0)
        self.adaptive = initial_adaptive_state(self.params)
        self.estimator = initial_estimator_state(self.params)
        self.sample_ns = topics.seconds_to_ns(self.params.sample_time)
        self.setpoints: dict[int, ContourSetpoint] = {}
        self.first_tick: int | None = None
        self.last_setpoint: ContourSetpoint | None = None
        self.waiting: JointState | None = None
        self.answered = -1
        self.joint_index: int | None = None
        watch_schema(self, CONTROLLER_NODE_PARAMETERS, self.on_parameters)

        self.command_pub = self.create_publisher(AxisCommand, topics.command_topic(self.axis),
                                                 COMMAND_QOS)
        self.state_pub = self.create_publisher(ControllerState,
                                               topics.controller_state_topic(self.axis), COMMAND_QOS)
        self.command_msg = AxisCommand()
        self.state_msg = ControllerState(axis=self.axis, controller=self.values["controller"])
        self.create_subscription(ContourSetpoint, topics.SETPOINT, self.on_setpoint, SETPOINT_QOS)
        self.create_subscription(JointState, topics.JOINT_STATES, self.on_state, LATEST_STATE_QOS)
        self.get_logger().info(f"{self.values['controller']} controller on axis {self.axis} "
                               f"(joint {self.joint!r}, estimator {self.values['estimator']})")

    def on_parameters(self, changes: dict) -> None:
        self.values.update(changes)
        self.params = controller_params(self.values)
        self.state_msg.controller = self.values["controller"]
        self.get_logger().info(f"gains changed: {changes}")

    def on_setpoint(self, msg: ContourSetpoint) -> None:
        self.setpoints[msg.tick] = msg
        if self.first_tick is None or msg.tick < self.first_tick:
            self.first_tick = msg.tick
        if msg.last:
            self.last_setpoint = msg
        if self.waiting is not None:
            state, self.waiting = self.waiting, None
            self.on_state(state)

    def setpoint_for(self, tick: int) -> ContourSetpoint | None:
        found = self.setpoints.pop(tick, None)
        if found is not None:
            self.setpoints.pop(tick - 1, None)     # ticks come in order: nothing older stays
            return found
        if self.last_setpoint is not None and tick > self.last_setpoint.tick:
            return self.last_setpoint
        if self.first_tick is not None and tick < self.first_tick:
            return self.setpoints.get(self.first_tick)
        return None

    def on_state(self, msg: JointState) -> None:
        tick = topics.tick_of(topics.stamp_ns(msg.header.stamp), self.sample_ns)
        if tick <= self.answered:
            return
        if self.joint_index is None or self.joint_index >= len(msg.name) \
                or msg.name[self.joint_index] != self.joint:
            if self.joint not in msg.name:
                self.get_logger().error(f"joint {self.joint!r} not in JointState {list(msg.name)}",
                                        throttle_duration_sec=1.0)
                return
            self.joint_index = list(msg.name).index(self.joint)
        setpoint = self.setpoint_for(tick)
        if setpoint is None:
            self.waiting = msg                      # the planner has not reached this tick yet
            return
        i = self.joint_index
        position, velocity = msg.position[i], msg.velocity[i]
        if self.axis == "x":
            ref = (setpoint.x, setpoint.vx, setpoint.ax)
        else:
            ref = (setpoint.y, setpoint.vy, setpoint.ay)
        start = time.perf_counter()
        if all(math.isfinite(v) for v in (position, velocity, *ref)):
            u, e, e_dot, s, f_hat, g_hat, u_p, *_ = controller_step(
                self.params, self.adaptive, self.estimator, position, velocity, *ref)
        else:
            self.get_logger().error(f"non-finite input at tick {tick}: position {position}, "
                                    f"velocity {velocity}, setpoint {ref}; commanding 0 A",
                                    throttle_duration_sec=1.0)
            u = e = e_dot = s = f_hat = g_hat = u_p = 0.0
        compute = time.perf_counter() - start
        self.answered = tick
        command = self.command_msg              # reused: publish() serialises it at once
        command.header.stamp = msg.header.stamp
        command.tick, command.current, command.force = tick, u, self.values["force_constant"] * u
        self.command_pub.publish(command)
        unit = self.params.length_unit
        state = self.state_msg
        state.header.stamp = msg.header.stamp
        state.tick, state.reference, state.e, state.e_dot, state.s = tick, ref[0], e * unit, \
            e_dot * unit, s
        state.f_hat, state.g_hat, state.u_switch, state.current = f_hat, g_hat, u_p, u
        a = self.adaptive
        state.theta_f_norm = math.sqrt(a.theta_f @ a.theta_f)
        state.theta_g_norm = math.sqrt(a.theta_g @ a.theta_g)
        state.theta_p_norm = math.sqrt(a.theta_p @ a.theta_p)
        state.compute_time = compute
        self.state_pub.publish(state)


def main(args=None) -> None:
    spin_node(ControllerNode, args)


if __name__ == "__main__":
    main()
