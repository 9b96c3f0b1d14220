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

import time
from math import isfinite

from rclpy.node import Node
from sensor_msgs.msg import JointState

from afsmc_controller.controller import controller_step, initial_adaptive_state, theta_norms
from afsmc_controller.estimator import initial_estimator_state
from afsmc_controller.parameters import CONTROLLER_NODE_PARAMETERS, controller_params
from stage_contract import cdr, topics
from stage_contract.kernels import specialised
from stage_contract.ros import (COMMAND_QOS, LATEST_STATE_QOS, SETPOINT_QOS, declare_schema,
                                spin_node, watch_schema)
from stage_interfaces.msg import AxisCommand, ContourSetpoint, ControllerState

# where this axis's reference is in a decoded setpoint (stage_contract.cdr.decode_setpoint:
# stamp, tick, x, y, vx, vy, ax, ay, contour, last): position, velocity, acceleration
REFERENCE_FIELDS = {"x": (2, 4, 6), "y": (3, 5, 7)}


class ControllerNode(Node):
    """One control law (``controller``) with its estimator (``estimator``) on one axis.

    Works on CDR bytes (``stage_contract.cdr``): raw subscriptions, commands and
    controller states published as bytes; the messages are the same as typed ones."""

    def __init__(self, **kwargs):
        super().__init__(topics.CONTROLLER_NODE, **kwargs)
        self.values = declare_schema(self, CONTROLLER_NODE_PARAMETERS)
        self.axis = self.values["axis"]
        self.joint = self.values["joint_name"] or self.axis
        self.params = controller_params(self.values)
        self.specialise()
        self.adaptive = initial_adaptive_state(self.params)
        self.estimator = initial_estimator_state(self.params)
        self.sample_ns = topics.seconds_to_ns(self.params.sample_time)
        self.force_constant = self.values["force_constant"]
        self.reference_fields = REFERENCE_FIELDS[self.axis]
        self.setpoints: dict[int, tuple[float, float, float]] = {}  # tick -> this axis's reference
        self.first_tick: int | None = None
        self.last_setpoint: tuple[int, tuple[float, float, float]] | None = None
        self.waiting: bytes | None = None
        self.answered = -1
        self.last_command: bytes | None = None      # the answer to tick ``answered``
        self.joint_names: tuple[str, ...] | None = None    # the names joint_index is of
        self.joint_index = 0
        self.joint_states = cdr.JointStateDecoder()
        self.command_encoder = cdr.CommandEncoder()
        self.state_encoder = cdr.ControllerStateEncoder(self.axis, self.values["controller"])
        watch_schema(self, CONTROLLER_NODE_PARAMETERS, self.on_parameters)

        self.command_pub = self.create_publisher(AxisCommand, topics.command_topic(self.axis),
                                                 COMMAND_QOS)
        self.state_pub = self.create_publisher(ControllerState,
                                               topics.controller_state_topic(self.axis), COMMAND_QOS)
        self.create_subscription(ContourSetpoint, topics.SETPOINT, self.on_setpoint, SETPOINT_QOS,
                                 raw=True)
        self.create_subscription(JointState, topics.JOINT_STATES, self.on_state, LATEST_STATE_QOS,
                                 raw=True)
        self.get_logger().info(f"{self.values['controller']} controller on axis {self.axis} "
                               f"(joint {self.joint!r}, estimator {self.values['estimator']})")

    outputs_matched = False

    def match_outputs(self) -> bool:
        """Whether its publishers have matched the readers it waits for (``command_readers``,
        ``controller_state_readers``). With one process per node a publisher can match a
        reader (the recorder's) only after its first messages went out, and those never
        reach that reader: in lockstep it answers no state until then. Checked until true
        once, then never again."""
        self.outputs_matched = (
            self.command_pub.get_subscription_count() >= self.values["command_readers"]
            and self.state_pub.get_subscription_count()
            >= self.values["controller_state_readers"])
        return self.outputs_matched

    def specialise(self) -> None:
        """The compiled control sample and norms for the types of ``params``, called without
        numba's type dispatch (``stage_contract.kernels.specialised``). The first call of a
        compiled function loads it (~0.2 s): that happens here, not on tick 0."""
        scratch = initial_adaptive_state(self.params)       # the calls here change it
        self.controller_step = specialised(
            controller_step, self.params, scratch, initial_estimator_state(self.params),
            0.0, 0.0, 0.0, 0.0, 0.0)
        self.theta_norms = specialised(theta_norms, scratch)

    def find_joint(self, names: tuple[str, ...], positions, velocities) -> bool:
        """Look up this axis's joint in a JointState of a new layout; False (and an error)
        if it has none, or no position and velocity for it."""
        if self.joint not in names:
            self.get_logger().error(f"joint {self.joint!r} not in JointState {list(names)}",
                                    throttle_duration_sec=1.0)
            return False
        index = names.index(self.joint)
        if index >= len(positions) or index >= len(velocities):
            self.get_logger().error(f"JointState without position and velocity of joint "
                                    f"{self.joint!r}", throttle_duration_sec=1.0)
            return False
        self.joint_names, self.joint_index = names, index
        return True

    def on_parameters(self, changes: dict) -> None:
        self.values.update(changes)
        self.params = controller_params(self.values)
        self.specialise()
        self.force_constant = self.values["force_constant"]
        self.state_encoder = cdr.ControllerStateEncoder(self.axis, self.values["controller"])
        self.get_logger().info(f"gains changed: {changes}")

    def on_setpoint(self, data: bytes) -> None:
        try:
            setpoint = cdr.decode_setpoint(data)
        except cdr.CdrError as exc:
            self.get_logger().error(f"unreadable setpoint: {exc}", throttle_duration_sec=1.0)
            return
        tick = setpoint[1]
        p, v, a = self.reference_fields
        reference = (setpoint[p], setpoint[v], setpoint[a])
        self.setpoints[tick] = reference
        if self.first_tick is None or tick < self.first_tick:
            self.first_tick = tick
        if setpoint[9]:                               # last
            self.last_setpoint = (tick, reference)
        if self.waiting is not None:
            state, self.waiting = self.waiting, None
            self.on_state(state)

    def setpoint_for(self, tick: int) -> tuple[float, float, float] | None:
        """This axis's (position, velocity, acceleration) reference of ``tick``."""
        found = self.setpoints.pop(tick, None)
        if found is not None:
            self.setpoints.pop(tick - 1, None)     # ticks come in order: nothing older stays
            return found
        if self.last_setpoint is not None and tick > self.last_setpoint[0]:
            return self.last_setpoint[1]
        if self.first_tick is not None and tick < self.first_tick:
            return self.setpoints.get(self.first_tick)
        return None

    def on_state(self, data: bytes) -> None:
        try:
            stamp, names, positions, velocities, _ = self.joint_states.decode(data)
        except cdr.CdrError as exc:
            self.get_logger().error(f"unreadable JointState: {exc}", throttle_duration_sec=1.0)
            return
        tick = topics.tick_of(stamp, self.sample_ns)
        if tick <= self.answered:
            if tick == self.answered and self.last_command is not None:
                self.command_pub.publish(self.last_command)   # the stage asks again (lockstep)
            return
        if not self.outputs_matched and not self.match_outputs():
            return                  # what it sent now would not reach them all: not yet
        if names is not self.joint_names and not self.find_joint(names, positions, velocities):
            return
        ref = self.setpoint_for(tick)
        if ref is None:
            self.waiting = data                     # the planner has not reached this tick yet
            return
        i = self.joint_index
        position, velocity = positions[i], velocities[i]
        start = time.perf_counter()
        if isfinite(position) and isfinite(velocity) and isfinite(ref[0]) \
                and isfinite(ref[1]) and isfinite(ref[2]):
            u, e, e_dot, s, f_hat, g_hat, u_p, *_ = self.controller_step(
                self.params, self.adaptive, self.estimator, position, velocity, *ref)
        else:
            self.get_logger().error(f"non-finite input at tick {tick}: position {position}, "
                                    f"velocity {velocity}, setpoint {ref}; commanding 0 A",
                                    throttle_duration_sec=1.0)
            u = e = e_dot = s = f_hat = g_hat = u_p = 0.0
        compute = time.perf_counter() - start
        self.answered = tick
        self.last_command = self.command_encoder.encode(stamp, tick, u, self.force_constant * u)
        self.command_pub.publish(self.last_command)
        unit = self.params.length_unit
        norm_f, norm_g, norm_p = self.theta_norms(self.adaptive)
        self.state_pub.publish(self.state_encoder.encode(
            stamp, tick, ref[0], e * unit, e_dot * unit, s, f_hat, g_hat, u_p, u,
            norm_f, norm_g, norm_p, compute))


def main(args=None) -> None:
    spin_node(ControllerNode, args)


if __name__ == "__main__":
    main()
