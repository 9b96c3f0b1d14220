"""What the bridge's own calls on the state-to-command path cost, without the graph.

    .venv/bin/python bench/bench_bridge_calls.py [--states 10000]

A bridge node (``DriveBridgeNode``, product parameters, enabled) in its own ROS context,
connected to a fake drive (a UDP socket that answers the handshake); then, with nothing
spinning: ``accept_state`` on N sealed states of consecutive ticks, and per tick
``publish_state`` (nobody subscribed), ``on_command_cdr`` for x and for y (the second
forwards the sealed command). Medians in us, with the machine's Python speed
(``bench_graph.python_speed_us``) before and after.
"""
from __future__ import annotations

import argparse
import socket
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_graph import python_speed_us  # noqa: E402


def fake_drive_session(bridge, executor, sock):
    """Answer the bridge's HELLO and let its first command open the session."""
    from xy_stage_drive import auth
    sessions = auth.DriveSessions(auth.LOOPBACK_KEY, "xy-emulator")
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.01)
        try:
            data, sender = sock.recvfrom(2048)
        except BlockingIOError:
            continue
        if auth.is_handshake(data):
            sock.sendto(sessions.on_hello(data, sender), sender)
        elif bridge.session.established:
            sessions.open_command(data, sender)
            return sessions
    raise SystemExit("the bridge did not open a session with the fake drive")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--states", type=int, default=10000)
    args = parser.parse_args()
    from xy_stage_bringup.ros_env import isolate
    isolate()
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.parameter import Parameter

    from stage_contract import cdr
    from xy_stage_drive import protocol as proto
    from xy_stage_drive.bridge_node import DriveBridgeNode

    speed_before = python_speed_us()
    context = rclpy.Context()
    rclpy.init(context=context)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    bridge = DriveBridgeNode(context=context, parameter_overrides=[
        Parameter("drive_address", value=f"udp://127.0.0.1:{sock.getsockname()[1]}"),
        Parameter("expected_drive_id", value="xy-emulator"),
        Parameter("following_error_limit", value=0.0)])
    executor = EventsExecutor(context=context)
    executor.add_node(bridge)
    sessions = fake_drive_session(bridge, executor, sock)
    executor.remove_node(bridge)             # nothing spins from here on
    bridge.enabled = True

    def sealed_state(sequence: int, tick: int) -> bytes:
        packet, _ = sessions.seal_state(proto.state_body(
            sequence=sequence, tick=tick, drive_id="xy-emulator", flags=proto.ENABLED, fault=0,
            command_sequence=tick, round_trip_us=500, deadline_misses=0, rejected=0,
            position=[tick * 1e-6, 0.0], velocity=[0.0, 0.0], current=[0.0, 0.0]))
        return packet

    n = args.states
    packets = [sealed_state(k, k) for k in range(1, n + 1)]
    accept = []
    for packet in packets:
        start = time.perf_counter_ns()
        bridge.accept_state(packet, time.monotonic_ns())
        accept.append(time.perf_counter_ns() - start)
    encoder = cdr.CommandEncoder()
    publish, command_x, command_y = [], [], []
    wire_origin = bridge.origin_ns // bridge.sample_ns
    for k in range(n + 1, n + 1 + min(n, 2000)):
        state = bridge.accept_state(sealed_state(k, k), time.monotonic_ns())
        stamp = (wire_origin + k) * bridge.sample_ns
        x = encoder.encode(stamp, wire_origin + k, 0.1, 0.2)
        a = time.perf_counter_ns()
        bridge.publish_state(state, time.monotonic_ns())
        b = time.perf_counter_ns()
        bridge.on_command_cdr("x", x)
        c = time.perf_counter_ns()
        bridge.on_command_cdr("y", x)
        d = time.perf_counter_ns()
        publish.append(b - a)
        command_x.append(c - b)
        command_y.append(d - c)
    speed_after = python_speed_us()
    med = statistics.median
    print(f"Python speed: {speed_before:.1f} us before, {speed_after:.1f} us after")
    print("| call | median [us] |")
    print("|---|---:|")
    for label, values in (("accept_state (a sealed state checked)", accept),
                          ("publish_state (nobody subscribed)", publish),
                          ("on_command_cdr x", command_x),
                          ("on_command_cdr y (forwards the sealed command)", command_y)):
        print(f"| {label} | {med(values) / 1e3:.1f} |")
    bridge.destroy_node()
    executor.shutdown()
    rclpy.shutdown(context=context)
    sock.close()


if __name__ == "__main__":
    main()
