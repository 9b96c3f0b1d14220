"""The drive bridge and the networked drive: conformance, a contour, injected faults."""
import json
import socket
import subprocess
import sys
import time

import pytest
import rclpy

from xy_stage_drive.conformance import BridgeLink, run_conformance
from xy_stage_bringup.graph import RunOptions, run_graph
from xy_stage_analysis.presets import load_preset
from xy_stage_drive.fault_proxy import UdpFaultProxy, free_udp_port
from xy_stage_drive.bridge_node import BRIDGE_PARAMETERS, DriveBridgeNode
from xy_stage_drive import auth
from xy_stage_drive import protocol as proto

from contour_planner.contours import APPROACH_CONTOUR
from stage_contract import topics
from xy_stage_analysis.bag import read_messages

from support.bag_tools import assert_one_wall_clock_time_base

# Wall-clock timing on a shared 2-core VM (stalls of 35-150 ms now and then): a failure
# that repeats three times is real, a single one may be the machine.
pytestmark = pytest.mark.flaky(reruns=2, reruns_delay=1)

ERROR = 2


# The product defaults throughout: the bridge's and the drive's 200 ms watchdogs, the
# reference preset at its full speeds.
TIMEOUT = BRIDGE_PARAMETERS["command_timeout"]["default"]
assert TIMEOUT == BRIDGE_PARAMETERS["state_timeout"]["default"] == 0.2


def start_emulator(port, *extra):
    process = subprocess.Popen([sys.executable, "-m", "xy_stage_bringup.cli", "drive-emulator",
                                "--port", str(port), "--duration", "900", *extra],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(1.0)
    assert process.poll() is None, process.communicate()
    return process


@pytest.fixture(scope="module")
def drive_key(tmp_path_factory):
    """A key file of the drive's secret (the emulator's and the bridge's)."""
    path = tmp_path_factory.mktemp("key") / "drive.key"
    auth.write_key_file(path)
    return str(path)


@pytest.fixture(scope="module")
def emulator(drive_key):
    """An emulator with a secret key (xystage drive-emulator --key-file)."""
    port = free_udp_port()
    process = start_emulator(port, "--key-file", drive_key)
    yield port
    process.terminate()
    process.communicate(timeout=10)


def test_simulated_stage_passes_conformance():
    results = run_conformance("sim")
    assert all(r.passed for r in results), [(r.name, r.detail) for r in results if not r.passed]
    assert len(results) == 8


def test_bridge_and_emulator_pass_conformance(emulator, drive_key):
    results = run_conformance(f"udp://127.0.0.1:{emulator}", drive_id="xy-emulator",
                              key_file=drive_key)
    assert all(r.passed for r in results), [(r.name, r.detail) for r in results if not r.passed]
    assert len(results) == 11          # the contract's 8, and forged, replayed, stranger
    assert [r.name for r in results[-3:]] == ["forged packets are rejected",
                                              "replayed packets are rejected",
                                              "a stranger cannot take the drive"]
    print("\n" + "\n".join(f"{r.name}: {r.detail}" for r in results[-3:]))


def test_bridge_refuses_a_drive_it_does_not_expect(emulator, drive_key):
    results = run_conformance(f"udp://127.0.0.1:{emulator}", drive_id="the-lab-x-axis",
                              key_file=drive_key)
    assert not results[0].passed
    assert "wrong drive: it reports 'xy-emulator', expected 'the-lab-x-axis'" in results[0].detail


def test_a_key_mismatch_fails_the_run_safely(tmp_path, drive_key):
    """The bridge with the drive's key file, the drive without it (the loopback key): no
    handshake, so no session, no enable, no motion, and the run says why."""
    preset = load_preset("reference")
    port = free_udp_port()
    process = start_emulator(port)
    try:
        summary = run_graph(RunOptions(preset=preset, contour="circle", controller="afsmc",
                                       out=tmp_path / "run", mode="realtime", rerun=None,
                                       drive=f"udp://127.0.0.1:{port}", drive_id="xy-emulator",
                                       key_file=drive_key, progress=False))
    finally:
        process.terminate()
        out, _ = process.communicate(timeout=10)
    assert summary["outcome"] == "failed", summary
    assert "no answer to" in summary["reason"] and "another key than key file " \
        f"{drive_key}" in summary["reason"], summary["reason"]
    stats = json.loads(out)
    assert stats["sessions"] == 0 and stats["enabled_ticks"] == 0
    assert stats["rejected_packets"] > 10               # every HELLO failed its HMAC


def test_bridge_refuses_to_start_unnamed():
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        with pytest.raises(ValueError, match="expected_drive_id does not name the drive"):
            DriveBridgeNode(context=context)
    finally:
        rclpy.shutdown(context=context)


def run_through_the_bridge(preset, contour: str, controller: str, out, emulator_at: str):
    """A real-time run with product defaults through the bridge to a fresh emulator whose
    axes start at ``emulator_at``'s start point; its summary."""
    port = free_udp_port()
    process = start_emulator(port, "--contour", emulator_at)
    try:
        return run_graph(RunOptions(preset=preset, contour=contour, controller=controller,
                                    out=out, mode="realtime", rerun=None,
                                    drive=f"udp://127.0.0.1:{port}", drive_id="xy-emulator",
                                    progress=False))
    finally:
        process.terminate()
        process.communicate(timeout=10)


def test_contour_through_the_bridge_tracks_like_the_simulated_stage(tmp_path):
    # the reference circle (10 s, full speed) with every product default, as a user runs
    # it: `xystage drive-emulator --contour circle` + `xystage run --drive udp://...`
    preset = load_preset("reference")
    bridge = run_through_the_bridge(preset, "circle", "afsmc", tmp_path / "bridge",
                                    emulator_at="circle")
    sim = run_graph(RunOptions(preset=preset, contour="circle", controller="afsmc",
                               out=tmp_path / "sim", mode="realtime", rerun=None, progress=False))
    lockstep = run_graph(RunOptions(preset=preset, contour="circle", controller="afsmc",
                                    out=tmp_path / "lockstep", rerun=None, progress=False))
    assert bridge["outcome"] == "finished" and sim["outcome"] == "finished", (bridge, sim)
    assert not bridge["fault"], bridge["fault"]
    rt = bridge["realtime"]
    assert rt["ticks"] > 9000 and rt["lost_state_packets"] == 0 and rt["bad_packets"] == 0
    # a guard against the backlog this once was (p50 28-51 ms, 98 % late or missing, a
    # command timeout within a second), not a performance target: those are measured by
    # bench/bench_drive.py (round trip p50 0.43-0.60 ms, the bridge's late or missing
    # 0.1-5.7 % on a shared 2-core machine, see docs/drive_timing.md), never asserted here
    assert rt["latency_p50_us"] < 5000 and rt["drive_round_trip_p50_us"] < 5000, rt
    assert rt["late_or_missing_rate"] < 0.6, rt
    assert_one_wall_clock_time_base(tmp_path / "bridge" / "bag")
    # the bridge must track like the simulated stage in real time (which shares this
    # machine's stalls; a faulted one is no yardstick) and stay near the deterministic
    # lockstep result
    reference = lockstep["ATE_um"]
    print(f"\nATE lockstep {reference:.1f} µm, real-time stage {sim['ATE_um']:.1f} µm, "
          f"bridge + emulator "
          f"{bridge['ATE_um']:.1f} µm; bridge latency p50 {rt['latency_p50_us']:.0f} us, "
          f"drive round trip p50 {rt['drive_round_trip_p50_us']:.0f} us, late or missing "
          f"{100 * rt['late_or_missing_rate']:.2f} %")
    if not sim["fault"]:
        assert bridge["ATE_um"] < 1.5 * sim["ATE_um"] + 20.0
    assert 0.5 * reference < bridge["ATE_um"] < 3.0 * reference + 50.0


def test_a_drive_left_at_another_start_is_approached_then_runs_the_contour(tmp_path):
    # the case: the emulator's axes at the star's start, then a circle run, every
    # product default; the planner approaches from the drive's measured position and the
    # bridge ends the run on the contour's last setpoint (the approach's length is the
    # drive's business, not known when the run starts)
    preset = load_preset("reference")
    summary = run_through_the_bridge(preset, "circle", "sat", tmp_path / "run", emulator_at="star")
    assert summary["outcome"] == "finished" and not summary["fault"], summary
    setpoints = [m for _, _, m in read_messages(tmp_path / "run" / "bag", {topics.SETPOINT})]
    names = [m.contour for m in sorted(setpoints, key=lambda m: m.tick)]
    approach = names.count(APPROACH_CONTOUR)
    assert approach > 500 and names[:approach] == [APPROACH_CONTOUR] * approach
    assert set(names[approach:]) == {"circle"} and sorted(setpoints, key=lambda m: m.tick)[-1].last
    contour_ticks = int(round(preset.contour("circle").duration / preset.sample_time))
    assert summary["ticks"] <= contour_ticks + 1          # the metrics: the contour only
    assert summary["ATE_um"] < 1000.0                     # it tracked (the lockstep: ~60)


@pytest.fixture
def link(emulator, drive_key):
    """Bridge -> fault proxy -> emulator, with a tester playing the controllers, x moving."""
    proxy = UdpFaultProxy(("127.0.0.1", emulator))
    link = BridgeLink(f"udp://127.0.0.1:{proxy.address[1]}", key_file=drive_key)
    problem = link.enable_and_move(1.0)
    assert problem is None, problem
    yield proxy, link.bridge, link.tester
    link.close()
    proxy.close()


def time_to_safe_state(tester, limit=3.0):
    """Seconds until an ERROR on /diagnostics and both axes at rest (None: not reached)."""
    start = time.monotonic()
    if not tester.spin_for(limit, lambda: tester.level() == ERROR and tester.at_rest()):
        return None
    return time.monotonic() - start


def test_dropped_commands_stop_the_drive(link):
    proxy, bridge, tester = link
    proxy.to_drive.drop = 1.0
    elapsed = time_to_safe_state(tester)
    assert elapsed is not None and TIMEOUT < elapsed < TIMEOUT + 1.0
    assert "COMMAND_TIMEOUT" in tester.status.message
    print(f"\nfault injection: all commands dropped -> safe state in {elapsed * 1e3:.0f} ms")


def test_lost_state_packets_stop_the_drive(link):
    proxy, bridge, tester = link
    proxy.to_host.drop = 1.0
    start = time.monotonic()
    assert tester.spin_for(TIMEOUT + 1.5, lambda: tester.level() == ERROR)
    assert "drive silent" in tester.status.message
    elapsed = time.monotonic() - start
    proxy.to_host.drop = 0.0                 # look again: the drive has stopped by now
    assert tester.spin_for(2.0, tester.at_rest)
    print(f"\nfault injection: drive's state lost -> bridge fault in {elapsed * 1e3:.0f} ms")


def test_delayed_state_stops_the_drive(link):
    proxy, bridge, tester = link
    proxy.to_host.delay = 1.0
    elapsed = time_to_safe_state(tester, limit=4.0)
    assert elapsed is not None
    print(f"\nfault injection: state delayed 1 s -> safe state in {elapsed * 1e3:.0f} ms")


def test_corrupt_and_duplicated_commands_are_dropped_without_harm(link):
    proxy, bridge, tester = link
    rejected_before = bridge.drive["rejected"]
    proxy.to_drive.corrupt = 0.3
    proxy.to_drive.duplicate = 0.3
    tester.spin_for(1.0)
    assert bridge.drive["rejected"] - rejected_before > 100      # HMAC and repeated sequence
    assert tester.level() != ERROR and tester.latest().velocity[0] > 0.001   # still moving
    proxy.to_host.corrupt = 0.3
    tester.spin_for(0.5)
    assert bridge.stats.bad_packets > 50 and tester.level() != ERROR
    print(f"\nfault injection: 30 % corrupt + 30 % duplicate: {bridge.drive['rejected']} "
          f"commands and {bridge.stats.bad_packets} states dropped, motion continued")


def test_a_stranger_during_a_run_changes_nothing(link, emulator):
    """A second client without the key, while x moves through the bridge: its HELLO and
    its reset, servo-off and enable commands are dropped; the motion goes on, and no state
    packet goes to the stranger."""
    proxy, bridge, tester = link
    rejected_before = bridge.drive["rejected"]
    wrong = auth.Sealer(bytes(range(32)))
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger:
        stranger.connect(("127.0.0.1", emulator))
        stranger.send(auth.build_hello(wrong.key, bytes(16)))
        for i in range(50):
            flags = (0, proto.RESET, proto.ENABLE | proto.RESET)[i % 3]
            stranger.send(proto.build_command(wrong, i + 1, bridge.drive_tick, flags, (-5.0, 5.0)))
            tester.spin_for(0.01)
        tester.spin_for(0.3)
        stranger.setblocking(False)
        with pytest.raises(BlockingIOError):
            stranger.recv(2048)                       # nothing came back
    assert bridge.drive["rejected"] - rejected_before >= 51
    assert tester.level() != ERROR and bridge.drive["flags"] & proto.ENABLED
    assert tester.latest().velocity[0] > 0.001 and abs(tester.latest().velocity[1]) < 1e-9
    print(f"\nstranger during a run: {bridge.drive['rejected'] - rejected_before} packets "
          f"rejected, motion continued")


def test_nan_from_a_controller_stops_the_drive(link):
    proxy, bridge, tester = link
    tester.current = lambda axis: float("nan") if axis == "y" else 1.0
    elapsed = time_to_safe_state(tester)
    assert elapsed is not None and "invalid command on axis y" in tester.status.message
    print(f"\nfault injection: NaN command -> safe state in {elapsed * 1e3:.0f} ms")


def test_silent_controllers_stop_the_drive(link):
    proxy, bridge, tester = link
    tester.current = None                    # as if every controller process were killed
    elapsed = time_to_safe_state(tester)
    assert elapsed is not None and "no controller command" in tester.status.message
    print(f"\nfault injection: controllers silent -> safe state in {elapsed * 1e3:.0f} ms")


def test_fault_mid_run_leaves_a_readable_bag(tmp_path, make_preset):
    """Commands stop reaching the drive mid-run: the drive disables itself, the run reports
    the fault, the bag closes readable."""
    import threading

    from xy_stage_analysis.bag import read_messages

    preset_path = make_preset(duration=4.0, ramp=0.3, name="fault_run")   # reference speeds
    port = free_udp_port()
    process = start_emulator(port, "--preset", str(preset_path), "--contour", "star")
    proxy = UdpFaultProxy(("127.0.0.1", port))
    stop = threading.Event()

    def drop_mid_run():
        # mid-run by progress, not wall time: once 1500 packets (commands, 1.5 s of the
        # 4 s contour) have reached the drive, however long the start took
        while not stop.wait(0.01):
            if proxy.counts["to_drive"] >= 1500:
                proxy.to_drive.drop = 1.0
                return

    dropper = threading.Thread(target=drop_mid_run, daemon=True)
    dropper.start()
    try:
        summary = run_graph(RunOptions(
            preset=load_preset(preset_path), contour="star", controller="afsmc",
            out=tmp_path / "run", mode="realtime", rerun=None, progress=False,
            drive=f"udp://127.0.0.1:{proxy.address[1]}", drive_id="xy-emulator"))
    finally:
        stop.set()
        dropper.join(timeout=5)
        proxy.close()
        process.terminate()
        process.communicate(timeout=10)
    assert "COMMAND_TIMEOUT" in summary["fault"], summary
    states = list(read_messages(tmp_path / "run" / "bag", {"/joint_states"}))
    assert len(states) > 500
    assert all(v == 0.0 for v in states[-1][2].velocity)          # ended at rest


def test_late_commands_stop_the_drive(link):
    proxy, bridge, tester = link
    proxy.to_drive.delay = 0.15              # every answer 150 ticks late: under the 0.2 s
                                             # timeout, over the 100-tick age limit
    elapsed = time_to_safe_state(tester)
    assert elapsed is not None and "COMMAND_TIMEOUT" in tester.status.message
    assert bridge.drive["rejected"] > 50     # dropped as late, never applied
    print(f"\nfault injection: commands 300 ms late -> safe state in {elapsed * 1e3:.0f} ms")


def test_following_error_stops_the_drive(link):
    from stage_contract.ros import SETPOINT_QOS
    from stage_interfaces.msg import ContourSetpoint
    proxy, bridge, tester = link
    publisher = tester.node.create_publisher(ContourSetpoint, topics.SETPOINT, SETPOINT_QOS)
    assert tester.spin_for(2.0, lambda: publisher.get_subscription_count() > 0)
    now = bridge.origin_ns // bridge.sample_ns + bridge.drive_tick
    # a setpoint 20 mm away from where x is, for the next 0.4 s: published from the thread
    # that also spins the bridge, so a longer burst (2000 took > 200 ms on a loaded CI
    # machine) would starve the drive of commands and fault it on its command timeout first
    for tick in range(now, now + 400):
        publisher.publish(ContourSetpoint(tick=tick, x=0.02, y=0.0))
    elapsed = time_to_safe_state(tester)
    tester.node.destroy_publisher(publisher)  # its transient-local history must not outlive us
    assert elapsed is not None and "following error on axis x" in tester.status.message


def test_a_restarted_drive_faults_and_comes_back_after_reset():
    port = free_udp_port()
    first = start_emulator(port)
    second = None
    link = BridgeLink(f"udp://127.0.0.1:{port}")
    try:
        assert link.enable_and_move(1.0) is None
        before = link.bridge.state_sequence
        first.kill()
        first.communicate(timeout=10)
        second = start_emulator(port)
        tester = link.tester
        assert tester.spin_for(5.0, lambda: link.bridge.stats.drive_restarts == 1)
        assert tester.spin_for(2.0, lambda: tester.level() == ERROR and tester.at_rest())
        assert "drive restarted" in link.bridge.bridge_fault or \
            "drive silent" in link.bridge.bridge_fault     # whichever it noticed first
        assert link.bridge.state_sequence < before        # it follows the new numbering
        assert link.enable_and_move(1.0) is None          # reset + enable: moving again
        assert link.bridge.stats.drive_restarts == 1
    finally:
        link.close()
        for process in (first, second):
            if process is not None and process.poll() is None:
                process.terminate()
                process.communicate(timeout=10)
