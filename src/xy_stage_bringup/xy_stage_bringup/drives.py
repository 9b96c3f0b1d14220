"""The drives a run can use, each described once: which node stands at ``/stage``, how
its parameters come from the run, and how the graph must treat it (no ROS import).

The graph (``graph.py``) knows drives only through a ``DriveKind``: ``drive_kind(text)``
picks the one of ``--drive`` (``sim``: the simulated stage; ``udp://HOST:PORT``: the bridge
to a networked drive). Adding a drive is one entry here and its node (docs/architecture.md).
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from xy_stage_drive.protocol import parse_address


@dataclass(frozen=True)
class DriveKind:
    """One kind of drive behind the drive contract (docs/drive_contract.md).

    ``parameters(stage, opts)`` turns the preset's resolved ``/stage`` parameters and the
    run options into the node's own; it raises ``ValueError`` (one line) for options the
    drive cannot run with."""
    name: str
    module: str                  # the node's module (``python -m MODULE`` runs it)
    node_class: str              # ... and its class, for a run in one process
    owns_clock: bool             # publishes /clock and ticks when told: lockstep works
    planner_waits_for_enable: bool   # ticks before the enable: start the contour after it
    parameters: Callable[[dict, object], dict]
    description: str = ""        # what it is, as an error message names it
    placed_by_run: bool = True   # starts where the run says (initial_position, --start); a
    #   real drive is where it was left: the planner's approach then has an unknown length,
    #   and the drive ends the run at the setpoint marked last

    def check_mode(self, mode: str) -> None:
        """ValueError unless the drive can run in ``mode``."""
        if mode != "realtime" and not self.owns_clock:
            raise ValueError(f"{self.description} runs on its own clock: use --mode realtime")


def _simulated_parameters(stage: dict, opts) -> dict:
    return stage


def _bridge_parameters(stage: dict, opts) -> dict:
    """The bridge takes the stage's place (node /stage): the drive contract, not the plant."""
    if not opts.drive_id:
        raise ValueError("a networked drive needs --drive-id: the bridge refuses to command "
                         "a drive it cannot identify")
    try:
        parse_address(opts.drive)
    except ValueError as exc:
        raise ValueError(f"--drive: {exc}") from exc
    return {"sample_time": stage["sample_time"],
            "joint_names": stage["joint_names"], "max_ticks": stage["max_ticks"],
            "auto_enable": False, "diagnostics_period": stage["diagnostics_period"],
            "drive_address": opts.drive, "expected_drive_id": opts.drive_id,
            "current_limit": min(stage["x.current_limit"], stage["y.current_limit"]),
            "following_error_limit": min(stage["x.following_error_limit"],
                                         stage["y.following_error_limit"]),
            "command_timeout": opts.drive_timeout,
            "state_timeout": opts.drive_timeout,
            "key_file": opts.key_file, "finish_on_last_setpoint": True,
            "force_constant": stage["x.force_constant"]}


SIMULATED = DriveKind(
    name="sim", module="xy_stage_sim.stage_node", node_class="StageNode",
    owns_clock=True, planner_waits_for_enable=False, parameters=_simulated_parameters,
    description="the simulated stage")
# A networked drive ticks (and reports its state) before it is enabled: the planner starts
# only once the drive is enabled, so the contour never begins on a drive that is not yet
# following it. The simulated stage only ticks once enabled.
UDP_BRIDGE = DriveKind(
    name="udp", module="xy_stage_drive.bridge_node", node_class="DriveBridgeNode",
    owns_clock=False, planner_waits_for_enable=True, parameters=_bridge_parameters,
    description="a networked drive", placed_by_run=False)


def drive_kind(drive: str) -> DriveKind:
    """The DriveKind of a ``--drive`` value: ``sim``, or anything else for the bridge
    (whose parameters check that it is ``udp://HOST:PORT``)."""
    return SIMULATED if drive == SIMULATED.name else UDP_BRIDGE
