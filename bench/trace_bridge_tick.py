"""Where a tick's time goes on the bridge path: perf_counter probes around the callbacks
of one real-time run through the bridge to the drive emulator (a diagnostic, not a
benchmark: the probes cost a few us each).

    .venv/bin/python bench/trace_bridge_tick.py [--contour circle] [--law afsmc]

Runs ``bench_drive.one_run`` (product defaults, one process for the graph) with the
bridge's, the controllers' and the planner's callbacks wrapped, and prints, per tick
(medians over the run): the state read -> each mark, the time in each callback, the
usual order of the callbacks, and the slow ticks' worst step. All clocks are
CLOCK_MONOTONIC (``time.monotonic_ns`` and ``time.perf_counter_ns`` on Linux).
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_drive  # noqa: E402
from bench_graph import python_speed_us  # noqa: E402

MARKS = ("accepted", "published", "ctl_x_start", "ctl_x_end", "ctl_y_start", "ctl_y_end",
         "planner_start", "planner_end", "grid_end", "cmd_x", "cmd_y", "sent")
# In one process the nodes hand each other their messages in the publisher's call
# (xy_stage_bringup.local_delivery), and a command reaches the bridge inside the
# controller's publish: the steps in the order they now happen
STEPS = (("read", "accepted", "state checked"),
         ("accepted", "ctl_x_start", "state encoded and handed to the x controller"),
         ("ctl_x_start", "cmd_x", "x controller, to its command at the bridge"),
         ("cmd_x", "ctl_x_end", "x command taken, the rest of the x controller"),
         ("ctl_x_end", "ctl_y_start", "to the y controller"),
         ("ctl_y_start", "cmd_y", "y controller, to its command at the bridge"),
         ("cmd_y", "sent", "both commands -> sealed command sent"),
         ("sent", "ctl_y_end", "the rest of the y controller (after the send)"),
         ("planner_start", "planner_end", "planner's state callback (after the send)"),
         ("read", "sent", "state read -> command sent"))


class Trace:
    """Marks by drive tick: the tick is the state the bridge accepted last."""

    def __init__(self):
        self.ticks: dict[int, dict[str, int]] = {}
        self.tick: int | None = None

    def mark(self, name: str) -> None:
        if self.tick is not None:
            self.ticks.setdefault(self.tick, {}).setdefault(name, time.perf_counter_ns())


def wrap(cls, name: str, before=None, after=None) -> None:
    original = getattr(cls, name)

    def wrapped(self, *args, **kwargs):
        if before:
            before(self, *args)
        result = original(self, *args, **kwargs)
        if after:
            after(self, result, *args)
        return result
    setattr(cls, name, wrapped)


def install(trace: Trace) -> None:
    from afsmc_controller.controller_node import ControllerNode
    from contour_planner.planner_node import PlannerNode
    from xy_stage_drive.bridge_node import DriveBridgeNode

    def accepted(bridge, state, data, received_ns):
        if state is not None:
            trace.tick = state.tick
            marks = trace.ticks.setdefault(state.tick, {})
            marks["read"] = received_ns        # monotonic_ns: the perf_counter clock here
            trace.mark("accepted")
    wrap(DriveBridgeNode, "accept_state", after=accepted)
    wrap(DriveBridgeNode, "publish_state", after=lambda *_: trace.mark("published"))
    wrap(DriveBridgeNode, "on_grid", after=lambda *_: trace.mark("grid_end"))
    wrap(DriveBridgeNode, "on_command_cdr", before=lambda b, axis, *_: trace.mark(f"cmd_{axis}"))
    wrap(DriveBridgeNode, "send",
         after=lambda b, r, *args: trace.mark("sent") if len(args) > 1 and args[1] is not None
         else None)
    wrap(ControllerNode, "on_state", before=lambda c, *_: trace.mark(f"ctl_{c.axis}_start"),
         after=lambda c, *_: trace.mark(f"ctl_{c.axis}_end"))
    wrap(PlannerNode, "on_state", before=lambda *_: trace.mark("planner_start"),
         after=lambda *_: trace.mark("planner_end"))


def percentile(values: list[float], q: float) -> float:
    values = sorted(values)
    return values[min(len(values) - 1, int(len(values) * q))] if values else float("nan")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--contour", default="circle")
    parser.add_argument("--law", default="afsmc")
    args = parser.parse_args()
    from xy_stage_bringup.ros_env import isolate
    isolate()
    trace = Trace()
    install(trace)
    speed = python_speed_us()
    result = bench_drive.one_run(Path(tempfile.mkdtemp()), args.contour, args.law, "udp")
    print(json.dumps({k: result[k] for k in ("fault", "drive_stale_rate", "late_or_missing_rate",
                                             "drive_round_trip_p50_us", "drive_round_trip_p99_us")}))
    print(f"Python speed before the run: {speed:.1f} us")
    rows = [m for m in trace.ticks.values() if "read" in m and "sent" in m and m["sent"] > m["read"]]
    print(f"{len(rows)} ticks answered")
    print("| step | p50 [us] | p90 [us] | p99 [us] |")
    print("|---|---:|---:|---:|")
    for a, b, label in STEPS:
        d = [(m[b] - m[a]) / 1e3 for m in rows if a in m and b in m and m[b] >= m[a]]
        print(f"| {label} | {percentile(d, 0.5):.0f} | {percentile(d, 0.9):.0f} | "
              f"{percentile(d, 0.99):.0f} |")
    orders = Counter(tuple(sorted((k for k in MARKS if k in m), key=m.get)) for m in rows)
    for order, count in orders.most_common(2):
        print(f"{count} ticks: " + " > ".join(order))
    slow = [m for m in rows if m["sent"] - m["read"] > 800_000]
    worst = Counter(max((s for s in STEPS[:-1] if s[0] in m and s[1] in m
                         and m[s[1]] <= m["sent"]),          # the steps before the send
                        key=lambda s: m[s[1]] - m[s[0]])[2] for m in slow)
    print(f"ticks over 0.8 ms: {len(slow)}; their largest step: {worst.most_common(4)}")


if __name__ == "__main__":
    main()
