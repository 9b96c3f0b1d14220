"""Run the ROS 2 graph: stage, planner, two axis controllers and the recorder.

``run_graph`` resolves a preset into one parameter file, checks that the ROS domain holds
nothing of ours, starts the nodes (all in this process on the EventsExecutor, or one OS
process per node talking over DDS), waits until the graph is connected, enables the
stage, runs the contour and writes a run folder:

    <out>/params.yaml     the resolved parameters of every node (ROS 2 parameter file)
    <out>/toolpath/FILE   a toolpath run: a copy of the toolpath file, which the planner
                          streams (its path is the planner's ``toolpath`` in params.yaml;
                          the summary's ``toolpath`` names the source and its SHA-256)
    <out>/bag/            rosbag2, MCAP: every topic of the run
    <out>/recording.rrd   the Rerun recording (unless Rerun goes to a viewer or is off)
    <out>/summary.json    outcome, metrics and timing

The summary's ``outcome`` is one word (``OUTCOMES``) and ``reason`` says why in one line.
``params.yaml``, ``summary.json`` and the ``.rrd`` are written whole or not at all (a
temporary name, then a rename). Once the run folder exists, SIGINT and SIGTERM only set a
flag until ``run_graph`` returns, so the summary is written whatever happens after the
last tick (the ``.rrd`` is then skipped, and the summary says so).
"""
from __future__ import annotations

import copy
import importlib
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray      # message classes: no rclpy
from std_srvs.srv import SetBool

from contour_planner.approach import ApproachError, approach_needed, plan_approach
from contour_planner.parameters import file_digest, planner_approach_limits, planner_travel
from stage_contract import topics
from stage_contract.cdr import CdrError, decode_diagnostics
from stage_contract.runtime import (DEFAULT_RT_PRIORITY, RT_PRIORITY_ENV, enter_realtime,
                                    freeze_heap, set_thread_normal)
from xy_stage_analysis import files
from xy_stage_analysis.bag import BagError, BagReader, recorded_topics
from xy_stage_analysis.batch import trace_metrics
from xy_stage_analysis import outputs
from xy_stage_analysis.outputs import write_failure
from xy_stage_analysis.presets import (TOOLPATH_FOLDER, Preset, PresetError, toolpath_name,
                                       write_parameter_file)
from xy_stage_analysis.runs import trace_from_bag
from xy_stage_bringup.drives import drive_kind
from xy_stage_bringup.local_delivery import (LocalDelivery, connect_publishers,
                                             connect_subscribers)
from xy_stage_bringup.ros_env import DomainInUse, check_domain_id
from xy_stage_sim.drive import DriveReport, parse_report

NODE_MODULES = {   # node name -> (python module, extra ROS args); /stage: the DriveKind's
    "/stage": (None, []),
    "/planner": ("contour_planner.planner_node", []),
    "/x/controller": ("afsmc_controller.controller_node", ["-r", "__ns:=/x"]),
    "/y/controller": ("afsmc_controller.controller_node", ["-r", "__ns:=/y"]),
}
REALTIME_LEAD_TICKS = 200
RECORDED_TOPICS = frozenset(entry.name for entry in topics.TOPICS)
# in one process the planner's top-up waits until the commands answering a state are out
PLANNER_LATER = frozenset({(f"/{topics.PLANNER_NODE}", topics.JOINT_STATES)})
# and the drive's inputs, the commands, reach it in the controllers' publish
DRIVE_INPUTS = frozenset((f"/{topics.STAGE_NODE}", topics.command_topic(axis))
                         for axis in topics.AXES)
CONNECT_TIMEOUT = 60.0     # wall seconds for every node to appear
LAUNCHER_NODE = "xystage"  # this process's own node: enables the stage, reads diagnostics
OUR_NODES = ("/stage", "/planner", "/x/controller", "/y/controller",
             f"/{topics.RECORDER_NODE}", f"/{LAUNCHER_NODE}")
# Three guards keep a run from sharing its domain: (1) another xystage run on this host
# holds the domain's lock file (ros_env.DomainInUse): refused at once, exactly; (2) before
# anything starts, this process looks at the domain's graph for BUSY_CHECK_WINDOW seconds
# for our node names and publishers on our topics (anything else: a replay, another tool,
# a run on another host with a wider discovery range); (3) during start-up and the whole
# run, a publisher on a recorded topic that is not one of this run's nodes ends the run
# as failed (Graph.check_publishers).
# The window, measured here (Fast DDS 2.14, LOCALHOST, a fresh process looking at a running
# graph): it is seen within ~0.1 s in about a third to a half of the starts; otherwise
# only when the other side next announces itself (Fast DDS: every 3 s), i.e. after up to
# ~2.9 s. A window of 3 s would see nearly every graph but cost every run 3 s; 1.0 s sees
# about half of them for a third of that, and guard (3) catches the rest a moment later.
BUSY_CHECK_WINDOW = 1.0
# A new publisher's node name comes with its node's discovery info, a moment after the
# publisher itself; one still unnamed after this long is not a ROS node's [s]
UNNAMED_PUBLISHER_GRACE = 5.0
OUTCOMES = ("finished", "faulted", "disabled", "interrupted", "timed_out", "node_died",
            "failed")


class RunError(RuntimeError):
    """A run that could not start; the message says why (``xystage run`` exits 2)."""


class DomainBusy(RunError):
    """The ROS domain already holds nodes or publishers of ours: refused before any start."""


class OutputError(RunError):
    """An output could not be written (a full disk): exit 1, nothing that looks complete."""


class StartInterrupted(RunError):
    """SIGINT or SIGTERM before the contour started."""


def join_name(namespace: str, name: str) -> str:
    return f"{namespace.rstrip('/')}/{name}"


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
    key_file: str = ""               # with a udp drive: its secret key file ("": loopback key)
    busy_check_window: float = BUSY_CHECK_WINDOW   # look at the domain this long first [s]
    start: tuple[float, float] | None = None    # the simulated stage's position at tick 0 [m]
    #   (None: the contour's start); the planner approaches the contour's start from there
    toolpath: Path | None = None     # a G-code, DXF or SVG file to run instead of ``contour``
    rt_priority: int = DEFAULT_RT_PRIORITY   # realtime: SCHED_FIFO priority of the loop (0: off)

    @property
    def path_name(self) -> str:
        """What runs: the contour's name, or the toolpath's (its file's stem)."""
        return toolpath_name(self.toolpath) if self.toolpath is not None else self.contour


def run_preset(opts: RunOptions) -> Preset:
    """The preset of the run: with a toolpath, one whose planner streams it (read,
    feed-planned and checked against the travel: ``Preset.with_toolpaths``)."""
    if opts.toolpath is None:
        return opts.preset
    return opts.preset.with_toolpaths(opts.toolpath, planner=True)


def run_path(opts: RunOptions):
    """The contour or toolpath of the run, checked against the travel (``PresetError``)."""
    return run_preset(opts).contour(opts.path_name)


def toolpath_copy(out: Path, toolpath: Path) -> Path:
    """Where a run folder keeps its copy of the toolpath file (absolute)."""
    return (Path(out) / TOOLPATH_FOLDER / Path(toolpath).name).absolute()


def resolved_parameters(opts: RunOptions) -> dict:
    """The parameters of every node for this run, from the preset and the options."""
    try:
        contour = run_path(opts)
    except PresetError as exc:
        if opts.toolpath is None:
            raise
        raise RunError(f"--toolpath: {exc}") from exc        # refused before anything starts
    nodes = copy.deepcopy(opts.preset.nodes)
    ticks = int(round(contour.duration / opts.preset.sample_time))
    lead = REALTIME_LEAD_TICKS if opts.mode == "realtime" else 0
    stage = nodes["/stage"]
    # /joint_states goes to both controllers, the planner and the recorder on DDS; in one
    # process to none of them on DDS (local_delivery)
    stage.update(mode=opts.mode, max_ticks=lead + ticks, auto_enable=False,
                 expected_subscribers=4 if opts.processes else 0)
    planner = nodes["/planner"]
    planner.update(contour=opts.contour, lead_ticks=lead,
                   **{f"{a}.{k}": stage[f"{a}.{k}"] for a in topics.AXES
                      for k in ("travel_min", "travel_max")})    # the approach stays in them
    if opts.toolpath is not None:        # the planner streams the run folder's copy
        planner["toolpath"] = str(toolpath_copy(opts.out, opts.toolpath))
    start = contour.start if opts.start is None else opts.start
    stage["x.initial_position"], stage["y.initial_position"] = map(float, start)
    for axis in topics.AXES:
        nodes[f"/{axis}/controller"].update(controller=opts.controller, axis=axis)
        if opts.processes and opts.mode == "lockstep":
            # its first answers must reach the stage and the recorder, its ControllerState
            # the recorder (design.md §7: the start with one process per node)
            nodes[f"/{axis}/controller"].update(command_readers=2, controller_state_readers=1)
    kind = drive_kind(opts.drive)
    if kind.placed_by_run:
        stage["max_ticks"] += approach_ticks(planner, start, contour.start, opts.preset.sample_time)
    else:               # wherever it was left: a bound, the run ends on the last setpoint
        stage["max_ticks"] += max(
            approach_ticks(planner, (x, y), contour.start, opts.preset.sample_time)
            for x in (planner["x.travel_min"], planner["x.travel_max"])
            for y in (planner["y.travel_min"], planner["y.travel_max"]))
    try:
        kind.check_mode(opts.mode)
        nodes["/stage"] = kind.parameters(stage, opts)
    except ValueError as exc:
        raise RunError(str(exc)) from exc
    return nodes


def approach_ticks(planner: dict, start, target, sample_time: float) -> int:
    """The ticks the planner streams before the contour when the stage starts at ``start``
    (its approach plan less the last row, which is the contour's first); 0 within the
    planner's ``approach_tolerance`` or with ``approach: false``. A start or a move
    outside the travel is a RunError, before anything starts."""
    if not planner["approach"] or not approach_needed(start, target, planner["approach_tolerance"]):
        return 0
    try:
        rows = plan_approach(start, (0.0, 0.0), target, planner_approach_limits(planner),
                             sample_time, planner_travel(planner))
    except ApproachError as exc:
        raise RunError(f"--start: {exc}") from exc
    return max(len(rows) - 1, 0)


class Graph:
    """The running nodes and how to watch them.

    Made in two steps: ``Graph(...)`` initialises ROS and creates only this process's own
    node, so that ``domain_users`` can look at the domain before anything of the run
    exists; ``start(...)`` then creates (or spawns) the nodes and the recorder."""

    def __init__(self, opts: RunOptions, params_file: Path, interrupted: list | None = None):
        # rclpy only where the graph runs: every xystage command imports this module at its
        # start (cli/run.py), and the commands without ROS must start without rclpy
        import rclpy
        from rclpy.experimental import EventsExecutor
        from rclpy.signals import SignalHandlerOptions   # (all three: see the comment above)

        self.opts = opts
        self.interrupted = interrupted if interrupted is not None else []
        self.children: dict[str, subprocess.Popen] = {}
        self.drive = drive_kind(opts.drive)
        self.stage = None
        self.planner = None
        self.recorder = None
        self.local = None        # one process: the intra-process delivery (start)
        # the drive's state: from its /diagnostics, whether it runs in this process or not
        self.report = DriveReport()
        self.publisher_baseline: dict[str, int] = {}
        self.unknown_since: float | None = None   # a publisher without a node name since
        self.params_file = params_file
        self.context_args = ["--ros-args", "--params-file", str(params_file)]
        # signals are ours: SIGINT/SIGTERM end the run cleanly (the bag is closed)
        rclpy.init(args=["xystage", *self.context_args],
                   signal_handler_options=SignalHandlerOptions.NO)
        self.executor = EventsExecutor()
        self.launcher = rclpy.create_node(LAUNCHER_NODE)
        self.nodes = [self.launcher]
        self.executor.add_node(self.launcher)
        self.spinning = False
        self.deferred = {"/planner"} if self.drive.planner_waits_for_enable else set()

    def domain_users(self, window: float) -> list[str]:
        """What of ours the domain already holds (our node names, publishers on our topics),
        looking for up to ``window`` seconds (see BUSY_CHECK_WINDOW); [] if nothing."""
        deadline = time.monotonic() + window
        while True:
            found = self._ours_on_domain()
            if found or time.monotonic() >= deadline:
                break
            self.check_interrupted()
            time.sleep(0.02)
        # a publisher's node name arrives a moment after the publisher: wait a little for it
        named_by = time.monotonic() + 0.5
        while any("_UNKNOWN_" in f for f in found) and time.monotonic() < named_by:
            time.sleep(0.05)
            found = self._ours_on_domain() or found
        return [f.replace("_NODE_NAMESPACE_UNKNOWN_/_NODE_NAME_UNKNOWN_", "a node not yet named")
                for f in found]

    def _ours_on_domain(self) -> list[str]:
        names = [join_name(ns, n) for n, ns in self.launcher.get_node_names_and_namespaces()]
        found = []
        for name in OUR_NODES:
            others = names.count(name) - (1 if name == f"/{LAUNCHER_NODE}" else 0)
            if others > 0:
                found.append(f"node {name}")
        for topic, _ in recorded_topics():
            publishers = sorted({join_name(p.node_namespace, p.node_name) for p in
                                 self.launcher.get_publishers_info_by_topic(topic)})
            if publishers:
                found.append(f"{topic} (published by {', '.join(publishers)})")
        return found

    def start(self, bag_path: Path, sink) -> None:
        """Create (or spawn) the nodes and the recorder."""
        # these import rclpy: here, not at the top (see __init__)
        from stage_contract.ros import DIAGNOSTICS_QOS
        from xy_stage_bringup.recorder import RecorderNode

        opts = self.opts
        new = []
        if opts.processes:
            self.start_processes()
        else:
            # the node modules import rclpy (see __init__); only a run in one process needs them
            from afsmc_controller.controller_node import ControllerNode
            # the drive's node module, by its description: imported only when it runs here
            node_class = getattr(importlib.import_module(self.drive.module),
                                 self.drive.node_class)
            self.stage = node_class()
            from contour_planner.planner_node import PlannerNode   # rclpy (see above)
            new += [self.stage, ControllerNode(namespace="/x"), ControllerNode(namespace="/y")]
            # created now (creating a node blocks the spinning thread for a while), spun
            # from start_planner() on; its state subscription keeps only the newest state
            self.planner = PlannerNode()
            if not self.deferred:
                new.append(self.planner)
        if not opts.processes:
            # the nodes hand each other the topics they publish (intra-process; DDS still
            # carries every message for every reader outside: local_delivery)
            self.local = LocalDelivery(defer=self.executor.create_task)
            connect_publishers(self.local, new if self.planner in new else [*new, self.planner],
                               RECORDED_TOPICS)
            connect_subscribers(self.local, new, later=PLANNER_LATER, at_once=DRIVE_INPUTS)
        self.recorder = RecorderNode(bag_path, sink, local=self.local)
        new.append(self.recorder)
        self.enable_client = self.launcher.create_client(SetBool, topics.ENABLE_SERVICE)
        self.launcher.create_subscription(DiagnosticArray, topics.DIAGNOSTICS,
                                          self.on_diagnostics, DIAGNOSTICS_QOS, raw=True)
        for node in new:
            self.nodes.append(node)
            self.executor.add_node(node)
        self.spinning = True

    def start_planner(self) -> None:
        self.deferred.discard("/planner")
        if self.opts.processes:
            self.start_processes(only="/planner")
            return
        self.nodes.append(self.planner)
        if self.local is not None:
            connect_subscribers(self.local, [self.planner], later=PLANNER_LATER)
        if self.spinning:
            self.executor.add_node(self.planner)

    def start_processes(self, only: str | None = None) -> None:
        """One process per node, each tied to this one (``node_process``: it gets SIGTERM
        when this process dies, even by SIGKILL)."""
        for name, (module, extra) in NODE_MODULES.items():
            if (only is not None and name != only) or (only is None and name in self.deferred):
                continue
            if name == "/stage":
                module = self.drive.module
            command = [sys.executable, "-m", "xy_stage_bringup.node_process", str(os.getpid()),
                       module, *self.context_args, *extra]
            env = os.environ.copy()
            if self.opts.mode == "realtime":        # each node's spinning thread (spin_node)
                env[RT_PRIORITY_ENV] = str(self.opts.rt_priority)
            self.children[name] = subprocess.Popen(command, env=env)

    def on_diagnostics(self, data: bytes) -> None:
        """A /diagnostics message as CDR bytes (no message object: it arrives in the burst
        before a 1 kHz deadline); one that does not decode is logged and skipped."""
        try:
            _, _, statuses = decode_diagnostics(data)
        except CdrError as exc:
            self.launcher.get_logger().warning(f"/diagnostics: a message skipped: {exc}",
                                               throttle_duration_sec=10.0)
            return
        for status in statuses:
            if status.hardware_id == "xy_stage_sim":
                self.report = parse_report(status.values, status.level, status.message)

    def spin(self, seconds: float = 0.05) -> None:
        from stage_contract.ros import spin_for   # imports rclpy (see __init__)
        spin_for(self.executor, self.nodes, seconds)

    def dead_children(self) -> list[str]:
        return [f"{name} exited with code {p.returncode}" for name, p in self.children.items()
                if p.poll() is not None]

    # The drive's state, as its last /diagnostics report says (one process or many)
    @property
    def finished(self) -> bool:
        return self.report.finished

    @property
    def tick(self) -> int:
        return self.report.tick

    @property
    def fault(self) -> str:
        return self.report.fault

    @property
    def fault_tick(self) -> int | None:
        return self.report.fault_tick

    @property
    def disabled_at_tick(self) -> int | None:
        """The tick at which the stage was switched off from outside (None: it never was)."""
        return self.report.disabled_at_tick

    def check_interrupted(self) -> None:
        if self.interrupted:
            raise StartInterrupted(f"{self.interrupted[0]} during start-up")

    def check_publishers(self) -> str:
        """'' while every publisher on the recorded topics is a node of this run; else what
        is not: a node name that is not ours, or one of ours twice (a second graph on the
        domain). Cheap when nothing changed (publisher counts only)."""
        counts = self.recorder.publisher_counts()
        if all(n <= self.publisher_baseline.get(t, 0) for t, n in counts.items()):
            return ""
        foreign, unknown = [], False
        for topic in counts:
            seen: dict[str, int] = {}
            for info in self.launcher.get_publishers_info_by_topic(topic):
                name = join_name(info.node_namespace, info.node_name)
                seen[name] = seen.get(name, 0) + 1
            for name, n in seen.items():
                if "_NODE_NAME_UNKNOWN_" in name:
                    unknown = True          # discovery info not in yet: look again next time
                elif name not in OUR_NODES or n > 1:
                    foreign.append(f"{topic} from {name}" + (f" ({n} publishers)" if n > 1 else ""))
        now = time.monotonic()
        if unknown:
            self.unknown_since = self.unknown_since or now
            if now - self.unknown_since > UNNAMED_PUBLISHER_GRACE:
                foreign.append("a publisher that has no ROS node name (not a ROS 2 node)")
        else:
            self.unknown_since = None
        if foreign:
            return ("publishers this run did not start: " + ", ".join(foreign)
                    + f" (another graph on ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID')}?)")
        if not unknown:
            self.publisher_baseline = counts
        return ""

    def wait_connected(self, timeout: float) -> None:
        """Until every recorded topic has its publisher and the enable service is up."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.spin(0.05)
            self.check_interrupted()
            dead = self.dead_children()
            if dead:
                raise RunError("a node died during start-up: " + "; ".join(dead))
            foreign = self.check_publishers()
            if foreign:
                raise RunError(foreign)
            missing = [t for t, n in self.recorder.publisher_counts().items()
                       if n == 0 and not (t == topics.CLOCK and not self.drive.owns_clock)
                       and not (t == topics.SETPOINT and "/planner" in self.deferred)]
            if not missing and self.enable_client.service_is_ready():
                return
        raise RunError(f"the graph did not connect within {timeout:.0f} s; no publisher on: "
                       + ", ".join(missing or ["(enable service)"]))

    def enable(self, timeout: float = 10.0) -> None:
        """Servo on. A bridge refuses until its drive has identified itself: ask again.
        Done when the answer says so, or when the drive's diagnostics report it enabled
        (a loaded machine can deliver the answer late)."""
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
        return self.report.enabled

    def shutdown(self) -> None:
        import rclpy                      # not at the top (see __init__)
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
        if self.local is not None and self.recorder is not None:
            self.local.close(keep=self.recorder.record.values())   # into the bag: all sent
        if self.recorder is not None:
            self.recorder.close()
        for node in self.nodes:
            self.executor.remove_node(node)
            node.destroy_node()
        if self.planner is not None and self.planner not in self.nodes:
            self.planner.destroy_node()      # created, never started (the run ended first)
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
    """Run the graph once; returns the summary (also written to ``summary.json``).

    Raises ``RunError`` when the run is refused before anything started (``--out`` exists,
    a bad option, the domain is busy: then nothing is left on disk) and ``OutputError``
    when an output cannot be written (a full disk): then there is no summary, or one that
    says the run failed. Every other ending is in the summary's ``outcome``."""
    out = Path(opts.out)
    try:
        outputs.check_new_folder(out, "--out", empty_ok=False)
    except outputs.OutputError as exc:
        raise RunError(str(exc)) from None
    nodes = resolved_parameters(opts)
    domain = check_domain_id(os.environ.get("ROS_DOMAIN_ID", "0") or "0", "ROS_DOMAIN_ID ")
    held = DomainInUse(domain)
    if not held.held:
        raise DomainBusy(f"ROS_DOMAIN_ID={domain} is in use by another xystage run on this "
                         f"host ({held.path} is locked); wait for it or choose another "
                         "--domain-id")
    interrupted: list[str] = []
    # from here until the summary is written, SIGINT and SIGTERM only ask the run to stop
    previous = {s: signal.signal(s, lambda n, f: interrupted.append(signal.Signals(n).name))
                for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        return _run(opts, out, nodes, interrupted)
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        held.release()


def _make_run_folder(out: Path, nodes: dict, keep: Path, toolpath: Path | None = None) -> Path:
    """Create ``out`` (and its missing parents below ``keep``), its copy of the toolpath
    file (if any) and its params.yaml; on a failed write nothing of it is left."""
    params_file = out / "params.yaml"
    try:
        out.mkdir(parents=True)
    except FileExistsError:
        raise RunError(f"{out} exists already; choose a new --out "
                       "(runs are never overwritten)") from None
    except OSError as exc:
        _remove_run_folder(out.parent, keep)
        raise OutputError(write_failure(exc, out, prefer_path=True)) from exc
    if toolpath is not None:
        copied = toolpath_copy(out, toolpath)
        try:
            copied.parent.mkdir()
            shutil.copyfile(toolpath, copied)
        except OSError as exc:
            _remove_run_folder(out, keep)
            raise OutputError(write_failure(exc, copied, prefer_path=True)) from exc
    try:
        write_parameter_file(params_file, nodes)
    except OSError as exc:
        _remove_run_folder(out, keep)
        raise OutputError(write_failure(exc, params_file, prefer_path=True)) from exc
    return params_file


def _remove_run_folder(out: Path, keep: Path) -> None:
    """Remove ``out`` and the (then empty) parents ``mkdir`` made for it, up to ``keep``."""
    if out == keep:
        return
    shutil.rmtree(out, ignore_errors=True)
    parent = out.parent
    while parent != keep and parent.exists():
        try:
            parent.rmdir()
        except OSError:
            break
        parent = parent.parent


def _run(opts: RunOptions, out: Path, nodes: dict, interrupted: list[str]) -> dict:
    keep = out.parent                    # the deepest folder that exists already
    while not keep.exists():
        keep = keep.parent
    if interrupted:                      # before anything is written: nothing to keep
        raise StartInterrupted(f"{interrupted[0]} before the run started")
    params_file = _make_run_folder(out, nodes, keep, opts.toolpath)
    sink = None
    rrd = out / "recording.rrd" if opts.rerun == "file" else None
    bag_path = out / "bag"
    graph = None
    outcome, reason = "finished", ""
    wall, realtime, fault, counts, tick_us, short = 0.0, None, "", {}, None, {}
    fault_tick = disabled_tick = None
    scheduling, fifo = None, False
    try:
        if opts.rerun and opts.rerun != "file":
            # live to a viewer: stream during the run (an .rrd file is written from the bag
            # after the run instead, which costs the 1 kHz loop nothing); rerun_sink is
            # imported here: rerun takes ~0.5 s to import, and every xystage command imports graph
            from xy_stage_analysis.rerun_sink import RerunSink
            sink = RerunSink.for_run(opts, recording_name=out.name)
        graph = Graph(opts, params_file, interrupted)
        busy = graph.domain_users(opts.busy_check_window)
        if busy:
            raise DomainBusy(
                f"ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID')} is in use: "
                + "; ".join(busy) + " (another xystage run, a replay or a drive?); "
                "stop it or choose another --domain-id")
        graph.start(bag_path, sink)
        sink = None                                  # the recorder closes it
        graph.wait_connected(timeout=CONNECT_TIMEOUT)
        freeze_heap()                  # no full garbage collection of the start-up heap mid-run
        if opts.mode == "realtime":
            # this thread spins the graph (one process) or the launcher: SCHED_FIFO for the
            # run, as ros2_control's controller manager runs its loop, on any kernel
            scheduling = enter_realtime(opts.rt_priority, warn)
            fifo = scheduling["set"]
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
            if interrupted and not graph.finished:
                outcome, reason = "interrupted", f"{interrupted[0]} at tick {graph.tick}"
                break
            if graph.recorder.error is not None:
                outcome, reason = "failed", write_failure(graph.recorder.error, bag_path, prefer_path=True)
                break
            foreign = graph.check_publishers()
            if foreign:
                outcome, reason = "failed", f"at tick {graph.tick}: {foreign}"
                break
            dead = graph.dead_children()
            if dead:
                outcome, reason = "node_died", "; ".join(dead)
                break
            if now > deadline:
                outcome, reason = "timed_out", f"after {opts.timeout:g} s at tick {graph.tick}"
                break
            if graph.fault:
                fault = fault or graph.fault
                fault_tick = fault_tick if fault_tick is not None else (
                    graph.fault_tick if graph.fault_tick is not None else graph.tick)
                if fault_since is None:
                    fault_since = now
            if opts.mode == "lockstep" and fault_since is not None and now - fault_since > 2.0:
                break                                  # lockstep stops ticking once at rest
            if opts.progress and now - last_report >= 1.0:
                last_report = now
                rtf = graph.tick * opts.preset.sample_time / (now - start_wall)
                disabled = graph.disabled_at_tick
                print(f"  tick {graph.tick}/{total} ({100 * graph.tick / max(total, 1):.0f} %),"
                      f" RTF {rtf:.2f}" + (f", FAULT: {graph.fault}" if graph.fault else "")
                      + (f", DISABLED at tick {disabled}" if disabled is not None else ""),
                      file=sys.stderr, flush=True)
        wall = time.monotonic() - start_wall
        # let the recorder drain what is still in flight; a lockstep run is done once its
        # bag holds every message (its wall time counts the recorder's work too)
        expected = expected_counts(nodes) if opts.mode == "lockstep" else {}
        drain_until = time.monotonic() + (3.0 if expected else 0.3)
        complete = False
        while time.monotonic() < drain_until and graph.recorder.error is None:
            complete = bool(expected) and all(graph.recorder.counts[t] >= n
                                              for t, n in expected.items())
            if complete:
                break
            graph.spin(0.005 if expected else 0.02)
        if expected:
            wall = time.monotonic() - start_wall
            first = graph.report.statistics.get("first_answer_monotonic_ns")
            if complete and first and total:
                # the tick cost: from the first state's answers until the bag is complete
                tick_us = (time.monotonic_ns() - first) / total / 1e3
            if not complete and graph.finished and graph.recorder.error is None:
                # every tick was sent, the bag lacks messages (one process per node: a
                # controller's first answers can go out before its publisher matched the
                # recorder): said, and kept in the summary
                short = {t: [graph.recorder.counts[t], n] for t, n in expected.items()
                         if graph.recorder.counts[t] < n}
                warn("the bag lacks messages the run sent: " + ", ".join(
                    f"{t} {got} of {n}" for t, (got, n) in short.items()))
        if fifo:
            set_thread_normal()        # the summary, metrics and .rrd: normal work
            fifo = False
        realtime = dict(graph.report.statistics) if opts.mode == "realtime" else None
        if graph.fault and not fault:
            fault = graph.fault
        if fault and fault_tick is None:
            fault_tick = graph.fault_tick if graph.fault_tick is not None else graph.tick
        disabled_tick = graph.disabled_at_tick
        counts = dict(graph.recorder.counts)
    except DomainBusy:
        if graph is not None:
            graph.shutdown()
            graph = None
        if sink is not None:
            sink.close()
            sink = None
        _remove_run_folder(out, keep)                # refused: nothing of the run is left
        raise
    except StartInterrupted as exc:
        outcome, reason = "interrupted", str(exc)
    except RunError as exc:
        outcome, reason = "failed", str(exc)
    except OSError as exc:                           # the bag could not be created, ...
        outcome, reason = "failed", write_failure(exc, prefer_path=True)
    finally:
        if fifo:
            set_thread_normal()
        shutdown_problem = ""
        if graph is not None:
            try:
                graph.shutdown()
            except Exception as exc:     # kept in the summary: it must be written anyway
                shutdown_problem = f"stopping the graph failed: {exc!r}"
        if sink is not None:
            sink.close()
    if graph is not None and graph.recorder is not None and graph.recorder.error is not None \
            and outcome != "failed":
        outcome, reason = "failed", write_failure(graph.recorder.error, bag_path, prefer_path=True)
    if outcome == "finished" and fault:
        outcome, reason = "faulted", f"stage fault at tick {fault_tick}: {fault}"
    elif outcome == "finished" and disabled_tick is not None:
        outcome, reason = "disabled", (
            f"the stage was switched off from outside at tick {disabled_tick} "
            f"(t = {disabled_tick * opts.preset.sample_time:.3f} s): zero current from then on")
    summary = {"outcome": outcome, "reason": reason, "preset": opts.preset.name,
               "contour": opts.path_name, "controller": opts.controller, "mode": opts.mode,
               "processes": "one per node" if opts.processes else "one",
               "ROS_DOMAIN_ID": os.environ.get("ROS_DOMAIN_ID"),
               "discovery_range": os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE"),
               "bag": str(bag_path), "rrd": None, "params": str(params_file),
               "wall_time_s": wall, "fault": fault, "fault_tick": fault_tick,
               "disabled_at_tick": disabled_tick,
               "disabled_at_s": None if disabled_tick is None
               else disabled_tick * opts.preset.sample_time,
               "signal": None, "messages": counts}
    if shutdown_problem:
        summary["shutdown_error"] = shutdown_problem
    if opts.toolpath is not None:
        copied = toolpath_copy(out, opts.toolpath)
        summary["toolpath"] = {"file": str(copied.relative_to(out.absolute())),
                               "source": str(Path(opts.toolpath).absolute()),
                               "sha256": file_digest(copied)}
    if bag_path.exists():
        try:
            summary.update(bag_metrics(bag_path, opts, nodes))
        except BagError as exc:
            summary["bag_error"] = str(exc)
        except Exception as exc:      # a partial bag of a failed run: the summary still comes
            summary["bag_error"] = f"{bag_path}: cannot compute the metrics: {exc!r}"
        if summary.get("ticks") and wall > 0:
            summary["rtf"] = summary["ticks"] * opts.preset.sample_time / wall
    if tick_us is not None:
        summary["lockstep_tick_us"] = tick_us
    if short:
        summary["bag_incomplete"] = short   # topic -> [recorded, sent]
    if realtime is not None:
        summary["realtime"] = realtime
    if scheduling is not None:
        summary["scheduling"] = scheduling
    if rrd is not None:
        summary["rrd_skipped"] = "not written: the run stopped while it was being written"
    _write_summary(out, summary, interrupted)
    if rrd is not None:
        skipped = _write_rrd(bag_path, rrd, out.name, summary, interrupted)
        if skipped:
            summary["rrd_skipped"] = skipped
        else:
            summary["rrd"] = str(rrd)
            del summary["rrd_skipped"]
        _write_summary(out, summary, interrupted)
    return summary


def warn(text: str) -> None:
    print(f"xystage: warning: {text}", file=sys.stderr, flush=True)


def _write_rrd(bag_path: Path, rrd: Path, name: str, summary: dict, interrupted: list) -> str:
    """Write the .rrd from the bag; '' when written, else why not (a signal, before or
    while it is written, skips it; a failed write, e.g. a full disk, makes the run failed)."""
    if interrupted:
        return f"interrupted by {interrupted[0]}"
    if summary["outcome"] == "failed":
        return "the run failed"
    if not bag_path.exists() or "bag_error" in summary:
        return "no readable bag"
    # rerun takes ~0.5 s to import: not at the start of every xystage command (cli/run.py)
    from xy_stage_analysis.rerun_sink import rrd_from_bag
    try:
        written = rrd_from_bag(bag_path, rrd, recording_name=name, stop=lambda: bool(interrupted))
    except (OSError, RuntimeError) as exc:    # Rerun's writer says RuntimeError on a full disk
        if isinstance(exc, OSError):
            text = write_failure(exc, rrd, prefer_path=True)
        elif _disk_full(rrd.parent):
            text = f"{rrd}: no space left on device"
        else:
            text = f"{rrd}: the Rerun writer failed: {exc}"
        summary["outcome"], summary["reason"] = "failed", text
        return text
    if written is None:
        return f"interrupted by {interrupted[0]}"
    return ""


def _disk_full(folder: Path) -> bool:
    try:
        st = os.statvfs(folder)
    except OSError:
        return False
    return st.f_bavail * st.f_frsize < 64 * 1024


def _write_summary(out: Path, summary: dict, interrupted: list) -> None:
    summary["signal"] = interrupted[0] if interrupted else None
    target = out / "summary.json"
    try:
        files.write_json_atomic(target, summary)
    except OSError as exc:
        # the one written before the .rrd must not stay to claim more than is true
        target.unlink(missing_ok=True)
        text = write_failure(exc, target, prefer_path=True)
        if summary.get("outcome") == "failed":          # say the first cause first
            text = f"{summary['reason']}; no summary.json either ({text})"
        raise OutputError(text) from exc


def bag_metrics(bag_path: Path, opts: RunOptions, nodes: dict) -> dict:
    """ATE, TESD, TV, HF and contour error of a run, from its bag (see ``runs``)."""
    with BagReader(bag_path) as reader:
        recorded = trace_from_bag(reader, opts.preset.sample_time)
    # a toolpath's contour error is the distance to its programmed path
    metrics = trace_metrics(recorded.trace, opts.preset.sample_time, run_path(opts))
    metrics["ticks"] = len(recorded.ticks) - 1
    return metrics
