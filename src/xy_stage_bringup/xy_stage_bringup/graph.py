"""Run the ROS 2 graph: stage, planner, two axis controllers and the recorder.

``run_graph`` resolves a preset into one parameter file, starts the nodes (all in this
process on the EventsExecutor, or one OS process per node talking over DDS), waits until
the graph is connected, enables the stage, runs the contour and writes a run folder:

    <out>/params.yaml     the resolved parameters of every node (ROS 2 parameter file)
    <out>/bag/            rosbag2, MCAP: every topic of the run
    <out>/recording.rrd   the Rerun recording (unless Rerun goes to a viewer or is off)
    <out>/summary.json    metrics and timing
"""
from __future__ import annotations

import copy
import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path


from stage_contract import topics
from xy_stage_bringup.bag import BagError, BagReader
from xy_stage_bringup.presets import Preset, write_parameter_file

NODE_MODULES = {   # node name -> (python module, extra ROS args)
    "/stage": ("xy_stage_sim.stage_node", []),     # or the drive bridge (BRIDGE_MODULE)
    "/planner": ("contour_planner.planner_node", []),
    "/x/controller": ("afsmc_controller.controller_node", ["-r", "__ns:=/x"]),
    "/y/controller": ("afsmc_controller.controller_node", ["-r", "__ns:=/y"]),
}
REALTIME_LEAD_TICKS = 200
BRIDGE_MODULE = "xy_stage_sim.drive_bridge_node"
CONNECT_TIMEOUT = 60.0     # wall seconds for every node to appear


class RunError(RuntimeError):
    """A run that could not start or did not finish; the message says why."""


@dataclass
class RunOptions:
    preset: Preset
    contour: str
    controller: str
    out: Path
    mode: str = "lockstep"
    processes: bool = False          # one OS process per node
    rerun: str | None = "file"       # "file" (out/recording.rrd), "spawn", a gRPC url, None
    timeout: float = 600.0           # wall-clock limit of the whole run [s]
    progress: bool = True
    drive: str = "sim"               # "sim" (the stage node) or udp://HOST:PORT (the bridge)
    drive_id: str = ""               # with a udp drive: the drive_id the bridge must see
    drive_timeout: float = 0.2       # with a udp drive: the bridge's watchdogs, both ways [s]


def resolved_parameters(opts: RunOptions) -> dict:
    """The parameters of every node for this run, from the preset and the options."""
    nodes = copy.deepcopy(opts.preset.nodes)
    contour = opts.preset.contour(opts.contour)
    ticks = int(round(contour.duration / opts.preset.sample_time))
    lead = REALTIME_LEAD_TICKS if opts.mode == "realtime" else 0
    stage = nodes["/stage"]
    stage.update(mode=opts.mode, max_ticks=lead + ticks, auto_enable=False,
                 expected_subscribers=4)
    stage["x.initial_position"], stage["y.initial_position"] = map(float, contour.start)
    nodes["/planner"].update(contour=opts.contour, lead_ticks=lead)
    for axis in topics.AXES:
        nodes[f"/{axis}/controller"].update(controller=opts.controller, axis=axis)
    if opts.drive != "sim":
        # the bridge takes the stage's place (node /stage): the drive contract, not the plant
        if opts.mode != "realtime":
            raise RunError("a networked drive runs on its own clock: use --mode realtime")
        if not opts.drive_id:
            raise RunError("a networked drive needs --drive-id: the bridge refuses to command "
                           "a drive it cannot identify")
        from xy_stage_sim.drive_protocol import parse_address
        try:
            parse_address(opts.drive)
        except ValueError as exc:
            raise RunError(f"--drive: {exc}") from exc
        nodes["/stage"] = {"sample_time": stage["sample_time"],
                           "joint_names": stage["joint_names"], "max_ticks": stage["max_ticks"],
                           "auto_enable": False, "diagnostics_period": stage["diagnostics_period"],
                           "drive_address": opts.drive, "expected_drive_id": opts.drive_id,
                           "current_limit": min(stage["x.current_limit"], stage["y.current_limit"]),
                           "following_error_limit": min(stage["x.following_error_limit"],
                                                        stage["y.following_error_limit"]),
                           "command_timeout": opts.drive_timeout,
                           "state_timeout": opts.drive_timeout,
                           "force_constant": stage["x.force_constant"]}
    return nodes


class Graph:
    """The running nodes and how to watch them."""

    def __init__(self, opts: RunOptions, params_file: Path, bag_path: Path, sink,
                 interrupted: list | None = None):
        import rclpy
        from rclpy.experimental import EventsExecutor
        from diagnostic_msgs.msg import DiagnosticArray
        from std_srvs.srv import SetBool

        from stage_contract.ros import DIAGNOSTICS_QOS
        from xy_stage_bringup.recorder import RecorderNode

        self.opts = opts
        self.interrupted = interrupted if interrupted is not None else []
        self.children: dict[str, subprocess.Popen] = {}
        self.stage = None
        self.stage_status: dict[str, str] = {}
        self.context_args = ["--ros-args", "--params-file", str(params_file)]
        from rclpy.signals import SignalHandlerOptions
        # signals are ours: SIGINT/SIGTERM end the run cleanly (the bag is closed)
        rclpy.init(args=["xystage", *self.context_args],
                   signal_handler_options=SignalHandlerOptions.NO)
        self.executor = EventsExecutor()
        self.nodes = []
        self.spinning = False
        # A networked drive ticks (and reports its state) before it is enabled: the planner
        # starts only once the drive is enabled, so the contour never begins on a drive
        # that is not yet following it. The simulated stage only ticks once enabled.
        self.deferred = {"/planner"} if opts.drive != "sim" else set()
        self.params_file = params_file
        if opts.processes:
            self.start_processes(params_file)
        else:
            from afsmc_controller.controller_node import ControllerNode
            if opts.drive == "sim":
                from xy_stage_sim.stage_node import StageNode
                self.stage = StageNode()
            else:
                from xy_stage_sim.drive_bridge_node import DriveBridgeNode
                self.stage = DriveBridgeNode()
            from contour_planner.planner_node import PlannerNode
            self.nodes += [self.stage, ControllerNode(namespace="/x"),
                           ControllerNode(namespace="/y")]
            # created now (creating a node blocks the spinning thread for a while), spun
            # from start_planner() on; its state subscription keeps only the newest state
            self.planner = PlannerNode()
            if not self.deferred:
                self.start_planner()
        self.recorder = RecorderNode(bag_path, sink)
        self.launcher = rclpy.create_node("xystage")
        self.nodes += [self.recorder, self.launcher]
        self.enable_client = self.launcher.create_client(SetBool, topics.ENABLE_SERVICE)
        self.launcher.create_subscription(DiagnosticArray, topics.DIAGNOSTICS,
                                          self.on_diagnostics, DIAGNOSTICS_QOS)
        for node in self.nodes:
            self.executor.add_node(node)
        self.spinning = True

    def start_planner(self) -> None:
        self.deferred.discard("/planner")
        if self.opts.processes:
            self.start_processes(self.params_file, only="/planner")
            return
        self.nodes.append(self.planner)
        if self.spinning:
            self.executor.add_node(self.planner)

    def start_processes(self, params_file: Path, only: str | None = None) -> None:
        for name, (module, extra) in NODE_MODULES.items():
            if (only is not None and name != only) or (only is None and name in self.deferred):
                continue
            if name == "/stage" and self.opts.drive != "sim":
                module = BRIDGE_MODULE
            command = [sys.executable, "-m", module, *self.context_args, *extra]
            self.children[name] = subprocess.Popen(command, env=os.environ.copy())

    def on_diagnostics(self, msg) -> None:
        for status in msg.status:
            if status.hardware_id == "xy_stage_sim":
                self.stage_status = {kv.key: kv.value for kv in status.values}
                self.stage_status["level"] = str(int.from_bytes(status.level, "little")
                                                 if isinstance(status.level, bytes)
                                                 else status.level)
                self.stage_status["message"] = status.message

    def spin(self, seconds: float = 0.05) -> None:
        from stage_contract.ros import spin_and_service
        spin_and_service(self.executor, self.nodes, seconds)

    def dead_children(self) -> list[str]:
        return [f"{name} exited with code {p.returncode}" for name, p in self.children.items()
                if p.poll() is not None]

    @property
    def finished(self) -> bool:
        if self.stage is not None:
            return self.stage.finished
        return self.stage_status.get("finished") == "True"

    @property
    def tick(self) -> int:
        if self.stage is not None:
            return self.stage.tick
        return int(self.stage_status.get("tick", 0))

    @property
    def fault(self) -> str:
        if self.stage is not None:
            return self.stage.fault or ""
        return self.stage_status.get("fault", "")

    def check_interrupted(self) -> None:
        if self.interrupted:
            raise RunError(f"interrupted by {self.interrupted[0]} during start-up")

    def wait_connected(self, timeout: float) -> None:
        """Until every recorded topic has its publisher and the enable service is up."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.spin(0.05)
            self.check_interrupted()
            dead = self.dead_children()
            if dead:
                raise RunError("a node died during start-up: " + "; ".join(dead))
            missing = [t for t, n in self.recorder.publisher_counts().items()
                       if n == 0 and not (t == topics.CLOCK and self.opts.drive != "sim")
                       and not (t == topics.SETPOINT and "/planner" in self.deferred)]
            if not missing and self.enable_client.service_is_ready():
                return
        raise RunError(f"the graph did not connect within {timeout:.0f} s; no publisher on: "
                       + ", ".join(missing or ["(enable service)"]))

    def enable(self, timeout: float = 10.0) -> None:
        """Servo on. A bridge refuses until its drive has identified itself: ask again.
        Done when the answer says so, or when the drive's diagnostics report it enabled
        (a loaded machine can deliver the answer late)."""
        from std_srvs.srv import SetBool
        deadline = time.monotonic() + timeout
        answer = None
        while time.monotonic() < deadline:
            future = self.enable_client.call_async(SetBool.Request(data=True))
            while not future.done() and time.monotonic() < deadline:
                self.spin(0.05)
                self.check_interrupted()
                if self.reports_enabled():
                    return
            answer = future.result() if future.done() else None
            if answer is not None and answer.success:
                return
            end = time.monotonic() + 0.2
            while time.monotonic() < end:
                self.spin(0.05)
        raise RunError("the drive did not accept the enable request"
                       + (f": {answer.message}" if answer is not None else ""))

    def reports_enabled(self) -> bool:
        if self.stage is not None:
            return bool(self.stage.enabled)
        return self.stage_status.get("enabled") == "True"

    def shutdown(self) -> None:
        import rclpy
        for p in self.children.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        deadline = time.monotonic() + 5.0
        for p in self.children.values():
            try:
                p.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        if self.stage is not None:
            self.stage.stop()
        self.recorder.close()
        for node in self.nodes:
            self.executor.remove_node(node)
            node.destroy_node()
        planner = getattr(self, "planner", None)
        if planner is not None and planner not in self.nodes:
            planner.destroy_node()           # created, never started (the run ended first)
        self.executor.shutdown()
        if rclpy.ok():
            rclpy.shutdown()


def expected_counts(nodes: dict) -> dict:
    ticks = nodes["/stage"]["max_ticks"] + 1
    counts = {topics.JOINT_STATES: ticks, topics.CLOCK: ticks, topics.SETPOINT: ticks}
    for axis in topics.AXES:
        counts[topics.command_topic(axis)] = ticks
        counts[topics.controller_state_topic(axis)] = ticks
    return counts


def run_graph(opts: RunOptions) -> dict:
    """Run the graph once; returns the summary (also written to ``summary.json``)."""
    out = Path(opts.out)
    if out.exists():
        raise RunError(f"{out} exists already; choose a new --out (runs are never overwritten)")
    nodes = resolved_parameters(opts)
    out.mkdir(parents=True)
    params_file = out / "params.yaml"
    write_parameter_file(params_file, nodes)
    sink = None
    rrd = out / "recording.rrd" if opts.rerun == "file" else None
    if opts.rerun and opts.rerun != "file":
        # live to a viewer: stream during the run (an .rrd file is written from the bag after
        # the run instead, which costs the 1 kHz loop nothing)
        from xy_stage_bringup.rerun_sink import RerunSink
        sink = RerunSink(opts.rerun, recording_name=out.name)
    bag_path = out / "bag"
    interrupted: list[str] = []
    previous = {s: signal.signal(s, lambda n, f: interrupted.append(signal.Signals(n).name))
                for s in (signal.SIGINT, signal.SIGTERM)}
    graph = None
    outcome = "finished"
    start_wall = None
    try:
        graph = Graph(opts, params_file, bag_path, sink, interrupted)
        graph.wait_connected(timeout=CONNECT_TIMEOUT)
        from stage_contract.ros import freeze_heap
        freeze_heap()                  # no full garbage collection of the start-up heap mid-run
        graph.enable()
        if graph.deferred:
            graph.start_planner()
            graph.wait_connected(timeout=CONNECT_TIMEOUT)
        start_wall = time.monotonic()
        deadline = start_wall + opts.timeout
        last_report = start_wall
        fault_since = None
        total = nodes["/stage"]["max_ticks"]
        while not graph.finished:
            turn_end = time.monotonic() + 0.1
            while time.monotonic() < turn_end and not graph.finished:
                graph.spin(0.05)
            now = time.monotonic()
            if interrupted:
                outcome = f"interrupted by {interrupted[0]}"
                break
            dead = graph.dead_children()
            if dead:
                outcome = "node died: " + "; ".join(dead)
                break
            if now > deadline:
                outcome = f"timed out after {opts.timeout:.0f} s at tick {graph.tick}"
                break
            if graph.fault and fault_since is None:
                fault_since = now
            if opts.mode == "lockstep" and fault_since is not None and now - fault_since > 2.0:
                outcome = f"fault: {graph.fault}"     # lockstep stops ticking once at rest
                break
            if opts.progress and now - last_report >= 1.0:
                last_report = now
                rtf = graph.tick * opts.preset.sample_time / (now - start_wall)
                print(f"  tick {graph.tick}/{total} ({100 * graph.tick / max(total, 1):.0f} %),"
                      f" RTF {rtf:.2f}" + (f", FAULT: {graph.fault}" if graph.fault else ""),
                      file=sys.stderr, flush=True)
        wall = time.monotonic() - start_wall
        # let the recorder drain what is still in flight
        expected = expected_counts(nodes) if opts.mode == "lockstep" else {}
        drain_until = time.monotonic() + (3.0 if expected else 0.3)
        while time.monotonic() < drain_until:
            graph.spin(0.02)
            if expected and all(graph.recorder.counts[t] >= n for t, n in expected.items()):
                break
        realtime = graph.stage.stats.summary(opts.preset.sample_time) \
            if (graph.stage is not None and opts.mode == "realtime") else None
        if realtime is None and opts.mode == "realtime":
            realtime = {k: _number(v) for k, v in graph.stage_status.items()
                        if k.startswith(("ticks", "tick_rate", "deadline", "late", "missing",
                                         "latency", "lost", "bad_packets", "stale"))}
        fault = graph.fault
        counts = dict(graph.recorder.counts)
    except RunError as exc:
        outcome = f"failed: {exc}"
        wall, realtime, fault, counts = 0.0, None, "", {}
    finally:
        if graph is not None:
            graph.shutdown()
        elif sink is not None:
            sink.close()
        for s, handler in previous.items():
            signal.signal(s, handler)
    summary = {"outcome": outcome, "preset": opts.preset.name, "contour": opts.contour,
               "controller": opts.controller, "mode": opts.mode,
               "processes": "one per node" if opts.processes else "one",
               "ROS_DOMAIN_ID": os.environ.get("ROS_DOMAIN_ID"),
               "bag": str(bag_path), "rrd": str(rrd) if rrd else None,
               "params": str(params_file),
               "wall_time_s": wall, "fault": fault, "messages": counts}
    if bag_path.exists():
        try:
            summary.update(bag_metrics(bag_path, opts, nodes))
            if rrd is not None:
                from xy_stage_bringup.rerun_sink import rrd_from_bag
                rrd_from_bag(bag_path, rrd, recording_name=out.name)
        except BagError as exc:
            summary["bag_error"] = str(exc)
        if summary.get("ticks") and wall > 0:
            summary["rtf"] = summary["ticks"] * opts.preset.sample_time / wall
    if realtime is not None:
        summary["realtime"] = realtime
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def _number(text: str):
    try:
        return float(text)
    except ValueError:
        return text


def bag_metrics(bag_path: Path, opts: RunOptions, nodes: dict) -> dict:
    """ATE, TESD, TV, HF and contour error of a run, from its bag (see ``runs``)."""
    from xy_stage_bringup.batch import trace_metrics
    from xy_stage_bringup.runs import trace_from_bag

    with BagReader(bag_path) as reader:
        recorded = trace_from_bag(reader, opts.preset.sample_time)
    metrics = trace_metrics(recorded.trace, opts.preset.sample_time,
                            opts.preset.contour(opts.contour))
    metrics["ticks"] = len(recorded.ticks) - 1
    return metrics
