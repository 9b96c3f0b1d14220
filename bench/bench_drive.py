"""Benchmark of the networked drive (issue: drive bridge timing), side by side in one run.

    .venv/bin/python bench/bench_drive.py [--contours star,circle,four_leaf,window]
        [--laws sgn,sat,afsmc] [--no-faults] [--json FILE] [--drive-cpu N]

1. Every contour x law of the reference preset, product defaults (200 ms watchdogs, full
   speed), in real time: through the bridge to the drive emulator (a separate process, as
   ``xystage drive-emulator --contour C`` + ``xystage run --drive udp://...``), and right
   after it the simulated stage in real time, each pair after 2 s of a bare Python 1 kHz
   loop (absolute deadlines, time.sleep until the deadline) as the floor of what the
   machine's scheduler allows at that moment, and the Python speed of the machine then
   (bench_graph.python_speed_us: a fixed pure-Python statement's time, which the real-time
   figures follow; it varies by 1.7x within an hour on a shared VM). Reported per run:
   fault, the drive's round
   trip (state sent -> its command received, measured by the drive), command latency
   through the graph, late-or-missing commands (the bridge's: states it got no answer to;
   the drive's: deadlines it served without the answer to the state before, which also
   counts answers that came after the deadline), ATE; then a table of the ratios bridge /
   simulated stage and the targets.
   With ``--drive-cpu N`` the emulator runs on CPU N alone and the benchmark (graph, bare
   loop, simulated stage) on the other CPUs: a real drive computes on a processor of its
   own, not on the host's; without it, both share every CPU (the harder case).
2. Fault injection through a UDP proxy (bridge <-> proxy <-> emulator), each fault from
   steady motion: the time until an ERROR on /diagnostics and both axes at rest; and the
   authenticated link: a key mismatch (no session, never enabled) and a stranger without
   the key during motion (nothing changes).
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_graph import deadline_loop_baseline, python_speed_us  # noqa: E402

from stage_contract.runtime import DEFAULT_RT_PRIORITY, realtime_thread  # noqa: E402
from xy_stage_bringup.ros_env import isolate  # noqa: E402
from contour_planner.contours import CONTOUR_NAMES  # noqa: E402

CONTOURS = CONTOUR_NAMES
LAWS = ("sgn", "sat", "afsmc")
# the targets of the issue
RTT_P50_US, RTT_P99_US, LATE_RATE, ATE_RATIO = 1000.0, 5000.0, 0.005, 1.25


DRIVE_CPU: int | None = None      # --drive-cpu: the emulator's own CPU (None: shared)
RT_PRIORITY = DEFAULT_RT_PRIORITY   # --rt-priority: of the graph's loop, the emulator and the floor


def start_emulator(port: int, contour: str) -> subprocess.Popen:
    process = subprocess.Popen([sys.executable, "-m", "xy_stage_bringup.cli", "drive-emulator",
                                "--port", str(port), "--contour", contour, "--duration", "120",
                                "--rt-priority", str(RT_PRIORITY)],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    if DRIVE_CPU is not None:
        os.sched_setaffinity(process.pid, {DRIVE_CPU})
    time.sleep(1.0)
    if process.poll() is not None:
        raise RuntimeError(f"drive emulator did not start: {process.communicate()[1].strip()}")
    return process


def one_run(work: Path, contour: str, law: str, drive: str) -> dict:
    from xy_stage_bringup.graph import RunOptions, run_graph
    from xy_stage_analysis.presets import load_preset
    from xy_stage_drive.fault_proxy import free_udp_port
    emulator = None
    if drive == "udp":
        port = free_udp_port()
        emulator = start_emulator(port, contour)
        drive = f"udp://127.0.0.1:{port}"
    drive_stats = {}
    try:
        s = run_graph(RunOptions(preset=load_preset("reference"), contour=contour,
                                 controller=law, out=work / f"{contour}-{law}-{drive[:3]}",
                                 mode="realtime", rerun=None, progress=False, drive=drive,
                                 drive_id="xy-emulator", rt_priority=RT_PRIORITY))
    finally:
        if emulator is not None:
            emulator.terminate()
            out, _ = emulator.communicate(timeout=10)
            drive_stats = json.loads(out) if out.strip() else {}
    rt = s["realtime"] or {}
    return {"outcome": s["outcome"], "fault": s["fault"], "ATE_um": s.get("ATE_um"),
            # the drive's view: deadlines served without the answer to the last state
            "drive_stale_rate": drive_stats.get("stale_tick_rate"),
            "drive_state_lateness_p50_us": drive_stats.get("state_lateness_p50_us"),
            "drive_state_lateness_p99_us": drive_stats.get("state_lateness_p99_us"),
            **{k: rt.get(k) for k in ("tick_rate_hz", "deadline_miss_rate", "late_or_missing_rate",
                                      "latency_p50_us", "latency_p99_us",
                                      "drive_round_trip_p50_us", "drive_round_trip_p99_us",
                                      "superseded_states", "lost_state_packets")}}


def contour_matrix(work: Path, contours, laws) -> list[dict]:
    rows = []
    for contour in contours:
        for law in laws:
            speed = python_speed_us()                # the machine's Python speed now
            with realtime_thread(RT_PRIORITY):      # as the graph's loop and the emulator
                floor = deadline_loop_baseline(2.0)
            bridge = one_run(work, contour, law, "udp")
            sim = one_run(work, contour, law, "sim")
            rows.append({"contour": contour, "law": law, "floor": floor, "bridge": bridge,
                         "sim": sim, "python_speed_us": speed})
            print(f"  {contour:<9} {law:<5}: " + run_line("bridge", bridge) + "; "
                  + run_line("sim", sim) + f"; floor miss {100 * floor['deadline_miss_rate']:.2f} %"
                  f"; Python speed {speed:.1f} us", flush=True)
    return rows


def _f(value, scale=1.0, digits=0, none="-") -> str:
    return none if value is None else f"{value * scale:.{digits}f}"


def run_line(label: str, r: dict) -> str:
    fault = f" FAULT {r['fault']}" if r["fault"] else ""
    rtt = ""
    if r.get("drive_round_trip_p50_us") is not None:
        rtt = (f" rtt {_f(r['drive_round_trip_p50_us'], 1e-3, 2)}/"
               f"{_f(r['drive_round_trip_p99_us'], 1e-3, 2)} ms")
    stale = ""
    if r.get("drive_stale_rate") is not None:
        stale = f" (drive: {_f(r['drive_stale_rate'], 100, 2)} % without the answer)"
    return (f"{label}{fault}{rtt} latency {_f(r['latency_p50_us'], 1e-3, 2)}/"
            f"{_f(r['latency_p99_us'], 1e-3, 2)} ms late/missing "
            f"{_f(r['late_or_missing_rate'], 100, 2)} %{stale} ATE {_f(r['ATE_um'], 1, 1)} µm")


def verdict(row: dict) -> list[str]:
    """The targets this bridge run misses (empty: all met)."""
    b, sim = row["bridge"], row["sim"]
    misses = []
    if b["fault"] or b["outcome"] != "finished":
        misses.append("fault")
    if (b["drive_round_trip_p50_us"] or 1e9) > RTT_P50_US:
        misses.append("rtt p50")
    if (b["drive_round_trip_p99_us"] or 1e9) > RTT_P99_US:
        misses.append("rtt p99")
    late = max(1.0 if b["late_or_missing_rate"] is None else b["late_or_missing_rate"],
               b["drive_stale_rate"] or 0.0)       # (a rate of 0.0 is met, None is not)
    if late > LATE_RATE:
        misses.append("late")
    if b["ATE_um"] is None or sim["ATE_um"] is None or b["ATE_um"] > ATE_RATIO * sim["ATE_um"]:
        misses.append("ATE")
    return misses


def table(rows: list[dict]) -> str:
    """A markdown table: absolute numbers of the bridge, its ratios to the simulated stage."""
    head = ("| contour | law | fault | rtt p50 / p99 [ms] | latency p50 / p99 [ms] bridge (sim) | "
            "late+missing [%] bridge / drive (sim) | ATE [µm] bridge / sim = ratio | "
            "floor misses [%] | Python speed [µs] | targets missed |")
    lines = [head, "|" + "---|" * 10]
    for row in rows:
        b, s, floor = row["bridge"], row["sim"], row["floor"]
        ratio = (b["ATE_um"] / s["ATE_um"]) if b["ATE_um"] and s["ATE_um"] else None
        lines.append(
            f"| {row['contour']} | {row['law']} | {'yes' if b['fault'] else 'no'}"
            f"{' (sim: yes)' if s['fault'] else ''} | "
            f"{_f(b['drive_round_trip_p50_us'], 1e-3, 2)} / {_f(b['drive_round_trip_p99_us'], 1e-3, 2)} | "
            f"{_f(b['latency_p50_us'], 1e-3, 2)} / {_f(b['latency_p99_us'], 1e-3, 2)} "
            f"({_f(s['latency_p50_us'], 1e-3, 2)} / {_f(s['latency_p99_us'], 1e-3, 2)}) | "
            f"{_f(b['late_or_missing_rate'], 100, 2)} / {_f(b['drive_stale_rate'], 100, 2)} "
            f"({_f(s['late_or_missing_rate'], 100, 2)}) | "
            f"{_f(b['ATE_um'], 1, 1)} / {_f(s['ATE_um'], 1, 1)} = {_f(ratio, 1, 2)} | "
            f"{_f(floor['deadline_miss_rate'], 100, 2)} | {_f(row.get('python_speed_us'), 1, 1)} | "
            f"{', '.join(verdict(row)) or 'none'} |")
    return "\n".join(lines)


def fault_injection() -> list[str]:
    from xy_stage_drive.conformance import BridgeLink
    from xy_stage_analysis.presets import load_preset
    from xy_stage_drive.fault_proxy import UdpFaultProxy
    from xy_stage_drive.emulator import DriveEmulator

    cases = [
        ("all commands dropped", lambda p, t, b: setattr(p.to_drive, "drop", 1.0)),
        ("drive's state lost", lambda p, t, b: setattr(p.to_host, "drop", 1.0)),
        ("state delayed 500 ms", lambda p, t, b: setattr(p.to_host, "delay", 0.5)),
        ("commands delayed 150 ms", lambda p, t, b: setattr(p.to_drive, "delay", 0.15)),
        ("30 % commands corrupt", lambda p, t, b: setattr(p.to_drive, "corrupt", 0.3)),
        ("30 % commands duplicated", lambda p, t, b: setattr(p.to_drive, "duplicate", 0.3)),
        ("NaN from a controller", lambda p, t, b: setattr(t, "current", float("nan"))),
        ("controllers silent (killed)", lambda p, t, b: setattr(t, "current", None)),
        ("bridge killed", None),
        ("stranger during motion", stranger_packets),
        ("key mismatch", None),
    ]
    values = dict(load_preset("reference").nodes["/stage"])
    lines = []
    for name, inject in cases:
        if name == "key mismatch":       # the drive has a secret, the bridge the loopback key
            lines.append(f"{name:<28}: {key_mismatch(values)}")
            continue
        emu = DriveEmulator(values, port=0)
        stop = threading.Event()
        thread = threading.Thread(target=emu.run, kwargs=dict(stop=stop.is_set), daemon=True)
        thread.start()
        proxy = UdpFaultProxy(emu.address)
        link = BridgeLink(f"udp://127.0.0.1:{proxy.address[1]}")
        bridge, tester = link.bridge, link.tester
        problem = link.enable_and_move(1.0)
        if problem:
            lines.append(f"{name:<28}: could not start: {problem}")
        started = time.monotonic()
        if inject is None:
            kill_tick = emu.tick
            bridge.running = False             # killed: no goodbye packet, the socket just closes
            bridge.sock.close()
            time.sleep(1.0)
            timeout = [e for e in emu.events if "COMMAND_TIMEOUT" in e[1]]
            if timeout:
                elapsed = timeout[0][0] - kill_tick * emu.sample_time
                rest = all(emu.states[a][1] == 0.0 for a in ("x", "y"))
                lines.append(f"{name:<28}: drive disabled itself after {elapsed * 1e3:.0f} ms "
                             f"(its timeout {emu.timeout_ns / 1e6:.0f} ms), at rest: {rest}")
            else:
                lines.append(f"{name:<28}: the drive did NOT disable itself")
        elif name == "stranger during motion":
            rejected = bridge.drive["rejected"]
            inject(proxy, tester, bridge)
            tester.spin_for(1.0)
            moving = tester.latest().velocity[0] > 0.001 and tester.level() != 2
            lines.append(f"{name:<28}: {bridge.drive['rejected'] - rejected} packets rejected, "
                         f"{'motion continued, no fault' if moving else 'MOTION CHANGED'}")
        elif name == "drive's state lost":
            inject(proxy, tester, bridge)
            faulted = tester.spin_for(3.0, lambda: tester.level() == 2)
            elapsed = time.monotonic() - started
            proxy.to_host.drop = 0.0           # look again: has the drive stopped?
            rest = tester.spin_for(2.0, tester.at_rest)
            lines.append(f"{name:<28}: bridge fault after {elapsed * 1e3:.0f} ms "
                         f"({tester.status.message if faulted else 'none'}), drive at rest "
                         f"after {(time.monotonic() - started) * 1e3:.0f} ms: {rest}")
        else:
            inject(proxy, tester, bridge)
            safe = tester.spin_for(3.0, lambda: tester.level() == 2 and tester.at_rest())
            elapsed = time.monotonic() - started
            if safe:
                lines.append(f"{name:<28}: safe state (ERROR + at rest) after {elapsed * 1e3:.0f} "
                             f"ms: {tester.status.message}")
            else:
                lines.append(f"{name:<28}: no fault within 3 s, motion continued "
                             f"(rejected commands {bridge.drive.get('rejected', 0)}, bad state "
                             f"packets {bridge.stats.bad_packets})")
        link.close()
        proxy.close()
        stop.set()
        thread.join(timeout=2)
        emu.close()
    return lines


def stranger_packets(proxy, tester, bridge) -> None:
    """A second client without the key: a HELLO, then reset, servo off and enable at 5 A,
    straight to the drive (past the proxy)."""
    from xy_stage_drive import auth
    from xy_stage_drive import protocol as proto
    wrong = auth.Sealer(os.urandom(auth.KEY_SIZE))
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger:
        stranger.connect(proxy.drive)
        stranger.send(auth.build_hello(wrong.key, os.urandom(auth.NONCE_SIZE)))
        for i in range(60):
            flags = (proto.RESET, 0, proto.ENABLE | proto.RESET)[i % 3]
            stranger.send(proto.build_command(wrong, i + 1, bridge.drive_tick, flags, (5.0, 5.0)))
            tester.spin_for(0.005)


def key_mismatch(values: dict) -> str:
    """The drive with a secret key, the bridge without it: what the bridge and drive do."""
    from xy_stage_drive.conformance import BridgeLink
    from xy_stage_drive.emulator import DriveEmulator
    emu = DriveEmulator(values, port=0, key=os.urandom(32))
    stop = threading.Event()
    thread = threading.Thread(target=emu.run, kwargs=dict(stop=stop.is_set), daemon=True)
    thread.start()
    link = BridgeLink(f"udp://127.0.0.1:{emu.address[1]}")
    try:
        started = time.monotonic()
        problem = link.enable_and_move(1.0, timeout=2.0)
        answer = link.tester.call(link.tester.enable_client,
                                  link.tester.SetBool.Request(data=True), timeout=1.0)
        return (f"{problem or 'MOVED'} after {time.monotonic() - started:.1f} s; enable: "
                f"{answer.message if answer else 'no answer'}; drive sessions "
                f"{emu.sessions_started}, enabled ticks {emu.active_ticks}, rejected "
                f"{emu.rejected}")
    finally:
        link.close()
        stop.set()
        thread.join(timeout=2)
        emu.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--contours", default=",".join(CONTOURS))
    parser.add_argument("--laws", default=",".join(LAWS))
    parser.add_argument("--no-faults", action="store_true", help="skip the fault injection")
    parser.add_argument("--json", default=None, help="write every number here too")
    parser.add_argument("--drive-cpu", type=int, default=None,
                        help="run the emulator on this CPU alone, the rest on the others")
    parser.add_argument("--rt-priority", type=int, default=DEFAULT_RT_PRIORITY,
                        help="SCHED_FIFO priority of the graph's loop, the emulator and the "
                             "bare loop (default: the product's, 50; 0: normal scheduling)")
    args = parser.parse_args()
    isolate()
    global DRIVE_CPU, RT_PRIORITY
    RT_PRIORITY = args.rt_priority
    if args.drive_cpu is not None:
        others = os.sched_getaffinity(0) - {args.drive_cpu}
        if args.drive_cpu not in os.sched_getaffinity(0) or not others:
            parser.error(f"--drive-cpu {args.drive_cpu}: needs one of the CPUs "
                         f"{sorted(os.sched_getaffinity(0))} and at least one more")
        DRIVE_CPU = args.drive_cpu
        os.sched_setaffinity(0, others)
        print(f"emulator on CPU {DRIVE_CPU}; graph, bare loop and simulated stage on CPU(s) "
              f"{', '.join(map(str, sorted(others)))}")
    contours, laws = args.contours.split(","), args.laws.split(",")
    print(f"machine: {os.cpu_count()} cores (nproc), load average "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print("reference preset, product defaults, real time at 1 kHz, one process for the graph; "
          + (f"SCHED_FIFO {RT_PRIORITY}" if RT_PRIORITY else "normal scheduling")
          + " for the graph's loop, the emulator and the bare loop:")
    work = Path(tempfile.mkdtemp(prefix="xystage-drive-bench-"))
    started = time.monotonic()
    try:
        rows = contour_matrix(work, contours, laws)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    print(f"\n{len(rows)} pairs in {time.monotonic() - started:.0f} s; targets: rtt p50 <= "
          f"{RTT_P50_US / 1e3:g} ms, p99 <= {RTT_P99_US / 1e3:g} ms, late+missing <= "
          f"{100 * LATE_RATE:g} %, ATE <= {ATE_RATIO:g} x the simulated stage; load average now "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}\n")
    print(table(rows))
    met = sum(not verdict(r) for r in rows)
    faults = sum(bool(r["bridge"]["fault"]) for r in rows)
    print(f"\nbridge runs meeting every target: {met}/{len(rows)}; bridge runs with a fault: "
          f"{faults}/{len(rows)}; simulated-stage runs with a fault: "
          f"{sum(bool(r['sim']['fault']) for r in rows)}/{len(rows)}")
    if args.json:
        from xy_stage_analysis.files import write_json_atomic
        write_json_atomic(Path(args.json), rows)
    if not args.no_faults:
        print("\nfault injection (from steady motion at 1 A on x):")
        print("\n".join("  " + line for line in fault_injection()))


if __name__ == "__main__":
    main()
