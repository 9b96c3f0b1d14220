"""The managed (lifecycle) side of a drive node: ``/stage`` as a ROS 2 managed node.

Shared by the simulated stage (``stage_node``) and the drive bridge (``xy_stage_drive.
bridge_node``), both ``rclpy.lifecycle.LifecycleNode`` subclasses with this mixin first.
The states mean (docs/drive_contract.md, "Lifecycle"):

    unconfigured   servo off; activation needs a configure first
    inactive       connected, servo off (zero current): what ``/stage/enable false`` gives
    active         servo on: the drive applies the controllers' commands (unless in fault)

The node configures itself when it is constructed (it is inactive from the start, as a
drive that is connected but not enabled was before) and activates too with
``auto_enable``. ``/stage/enable`` (SetBool) maps onto the same transitions: true is
activate, false is deactivate; ``/stage/reset`` stays what it was (it clears a latched
fault in any state). A fault does not change the lifecycle state: the drive stays active
with zero current until it is reset. Recovery: deactivate, reset, activate.

Rules of a transition: activate is refused (FAILURE: the node stays inactive) while a fault
is latched or the drive cannot be enabled (the bridge: no drive identified yet);
a transition that does not start at the current state is refused with an error line and
changes nothing (rclpy's own change_state would raise instead). Only the transitions run
this code: the per-tick paths do not look at the lifecycle state, only at the servo.
"""
from __future__ import annotations

from rclpy.lifecycle import LifecycleState, TransitionCallbackReturn

SUCCESS, FAILURE = TransitionCallbackReturn.SUCCESS, TransitionCallbackReturn.FAILURE


class ManagedDrive:
    """Lifecycle callbacks and the enable service of a drive node.

    The node provides ``switch_servo(on) -> str | None`` (None if done, else why it is
    refused; it may be called when the servo is in that state already) and
    ``publish_diagnostics()``; it calls ``start_lifecycle(auto_enable)`` at the end of its
    constructor.
    """

    refusal: str | None = None      # why the last transition was refused (for the services)

    def start_lifecycle(self, auto_enable: bool) -> None:
        """Guard change_state, then configure (and, with ``auto_enable``, activate)."""
        service = self._service_change_state
        self.unguarded_change_state = service.callback
        service.callback = self.on_change_state
        self.trigger_configure()
        if auto_enable:
            self.trigger_activate()

    @property
    def lifecycle_state(self) -> str:
        """'unconfigured', 'inactive', 'active' or 'finalized' (or a transition's state)."""
        return self._state_machine.current_state[1]

    def destroy_node(self) -> None:
        """Node.destroy_node, and the state machine with it: it holds the rcl node (and its
        transition_event publisher), which would otherwise stay on the graph as ``/stage``
        until the garbage collector finds the state machine (rclpy 7.1.6 does not)."""
        super().destroy_node()
        self._state_machine.destroy_when_not_in_use()

    # ----------------------------------------------------------------- the transitions
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.get_logger().info("configured: inactive (servo off)")
        return SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.refusal = self.switch_servo(True)
        if self.refusal:
            self.get_logger().error(f"activate {self.refusal}; still inactive")
            self.publish_diagnostics()
            return FAILURE
        self.get_logger().info("active: servo on")
        self.publish_diagnostics()
        return SUCCESS

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.switch_servo(False)
        self.get_logger().info("inactive: servo off, zero current")
        self.publish_diagnostics()
        return SUCCESS

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.get_logger().info("unconfigured (configure, then activate, to move again)")
        return SUCCESS          # from inactive only: the servo is off already

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.switch_servo(False)
        self.get_logger().info("shut down: servo off")
        self.publish_diagnostics()
        return SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.switch_servo(False)
        self.get_logger().error("a transition failed with an error: servo off, unconfigured")
        return SUCCESS

    def on_change_state(self, request, response):
        """``change_state`` that refuses a transition not allowed from here, with a reason."""
        transition = request.transition
        allowed = {t[1]: t[0] for t in self._state_machine.available_transitions}
        if (transition.label and transition.label not in allowed) \
                or (not transition.label and transition.id not in allowed.values()):
            self.refusal = (f"refused: transition {transition.label or transition.id} is not "
                            f"allowed from {self.lifecycle_state} (allowed: "
                            f"{', '.join(sorted(allowed)) or 'none'})")
            self.get_logger().error(self.refusal)
            response.success = False
            return response
        return self.unguarded_change_state(request, response)

    # ----------------------------------------------------------------- /stage/enable
    def on_enable(self, request, response):
        """SetBool: true activates (from inactive), false deactivates (from active); asked
        for the state it is in, it switches the servo that way again (as before)."""
        state = self.lifecycle_state
        self.refusal = None
        if request.data and state == "inactive":
            done = self.trigger_activate() == SUCCESS
        elif not request.data and state == "active":
            done = self.trigger_deactivate() == SUCCESS
        elif state in ("inactive", "active"):
            self.refusal = self.switch_servo(bool(request.data))
            done = self.refusal is None
        elif request.data:
            self.refusal = f"refused: lifecycle state {state}; configure first"
            done = False
        else:
            done = True                 # unconfigured or finalized: the servo is off
        response.success = done
        if not done:
            response.message = f"{self.refusal or 'refused'} (lifecycle: {self.lifecycle_state})"
        else:
            response.message = (f"enabled (lifecycle: {self.lifecycle_state})" if request.data
                                else f"disabled: zero current (lifecycle: "
                                     f"{self.lifecycle_state})")
        self.get_logger().info(f"enable {request.data}: {response.message}")
        return response

