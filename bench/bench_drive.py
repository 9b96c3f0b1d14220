"""Benchmark of the networked drive (issue: drive bridge), side by side in one run.

    .venv/bin/python bench/bench_drive.py

1. The full 10 s star (AFSMC, reference plant) through the bridge to the drive emulator
   (a separate process), next to the simulated stage in real time and the no-ROS baseline:
   tick rate, deadline misses, command latency through the graph, the drive's own
   round trip (state sent -> its command received), ATE.
2. Fault injection through a UDP proxy (bridge <-> proxy <-> emulator), each fault from
   steady motion: the time until an ERROR on /diagnostics and both axes at rest.
"""
from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_graph import deadline_loop_baseline  # noqa: E402

from xy_stage_bringup.ros_env import isolate  # noqa: E402


def contour_runs(work: Path) -> list[str]:
    from xy_stage_bringup.graph import RunOptions, run_graph
    from xy_stage_bringup.presets import load_preset
    from xy_stage_bringup.udp_fault_proxy import free_udp_port
    preset = load_preset("reference")
    port = free_udp_port()
    emulator = subprocess.Popen([sys.executable, "-m", "xy_stage_bringup.cli", "drive-emulator",
                                 "--port", str(port), "--duration", "60"],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(1.0)
    lines = []
    try:
        for label, drive in (("bridge + emulator", f"udp://127.0.0.1:{port}"),
                             ("simulated stage  ", "sim")):
            s = run_graph(RunOptions(preset=preset, contour="star", controller="afsmc",
                                     out=work / label.strip().replace(" ", "_"), mode="realtime",
                                     rerun=None, progress=False, drive=drive,
                                     drive_id="xy-emulator"))
            rt = s["realtime"]
            extra = ""
            if rt.get("drive_round_trip_p50_us") is not None:
                extra = (f", drive round trip p50 {rt['drive_round_trip_p50_us']:.0f} us "
                         f"p99 {rt['drive_round_trip_p99_us']:.0f} us, lost states "
                         f"{rt['lost_state_packets']}")
            lines.append(f"{label}: {s['outcome']}, {rt['tick_rate_hz']:.1f} Hz, deadline misses "
                         f"{100 * rt['deadline_miss_rate']:.2f} %, late/missing "
                         f"{100 * rt['late_or_missing_rate']:.2f} %, command latency p50 "
                         f"{rt['latency_p50_us']:.0f} us p99 {rt['latency_p99_us']:.0f} us"
                         f"{extra}, ATE {s['ATE_um']:.1f} um")
    finally:
        emulator.terminate()
        emulator.communicate(timeout=10)
    b = deadline_loop_baseline(5.0)
    lines.append(f"baseline (no ROS) : miss rate {100 * b['deadline_miss_rate']:.2f} %, wake-up p99 "
                 f"{b['wake_p99_us']:.0f} us")
    return lines


def fault_injection() -> list[str]:
    from xy_stage_bringup.conformance import BridgeLink
    from xy_stage_bringup.presets import load_preset
    from xy_stage_bringup.udp_fault_proxy import UdpFaultProxy
    from xy_stage_sim.drive_emulator import DriveEmulator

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
    ]
    values = dict(load_preset("reference").nodes["/stage"])
    lines = []
    for name, inject in cases:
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


def main() -> None:
    isolate()
    work = Path(tempfile.mkdtemp(prefix="xystage-drive-bench-"))
    try:
        lines = contour_runs(work)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    print("10 s star, AFSMC, real time at 1 kHz, one process for the graph:")
    print("\n".join("  " + line for line in lines))
    print("fault injection (from steady motion at 1 A on x):")
    print("\n".join("  " + line for line in fault_injection()))


if __name__ == "__main__":
    main()
