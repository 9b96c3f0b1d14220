"""The drive core on its own (no rclpy): checks, fault latch, servo rules, watchdog,
setpoints, the simulated axes and the tick statistics."""
import math
import subprocess
import sys

import pytest

from xy_stage_analysis.presets import load_preset
from xy_stage_sim import drive
from xy_stage_sim.drive import Fault, FaultKind, Servo

TRAVEL = [(-0.01, 0.01), (-0.02, 0.02)]


def test_the_core_does_not_need_ros():
    code = "import sys, xy_stage_sim.drive; print('rclpy' in sys.modules)"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60)
    assert done.stdout.strip() == "False", done.stderr


def test_travel_limit_names_the_first_axis_outside():
    assert drive.travel_fault([0.0, 0.0], TRAVEL) is None
    assert drive.travel_fault([0.01, -0.02], TRAVEL) is None           # the bounds are inside
    fault = drive.travel_fault([0.0, 0.025], TRAVEL)
    assert fault.kind is FaultKind.TRAVEL_LIMIT
    assert fault.text == "travel limit on axis y: 25.000 mm outside [-20, 20] mm"
    assert drive.travel_fault([0.5, 0.5], TRAVEL).text.startswith("travel limit on axis x")


def test_following_error_needs_a_setpoint_and_a_limit():
    assert drive.following_fault(None, [0.0, 0.0], [1e-3, 1e-3]) is None
    assert drive.following_fault((0.0, 0.0), [0.0009, 0.0], [1e-3, 1e-3]) is None
    fault = drive.following_fault((0.0, 0.0), [0.0, -0.002], [1e-3, 1e-3])
    assert fault.kind is FaultKind.FOLLOWING_ERROR
    assert str(fault) == "following error on axis y: 2.000 mm > 1 mm"
    assert drive.following_fault((0.0, 0.0), [0.0, -0.002], [1e-3, 0.0]) is None   # 0: off


@pytest.mark.parametrize("current,force,words", [(math.nan, 0.0, "non-finite command on axis x"),
                                                 (0.0, math.inf, "non-finite command on axis x"),
                                                 (10.5, 0.0, "command out of range on axis x")])
def test_bad_commands_are_named(current, force, words):
    fault = drive.command_fault("x", current, force, 10.0)
    assert fault.kind is FaultKind.BAD_COMMAND and fault.text.startswith(words)


def test_a_command_at_the_limit_is_valid_and_clipping_keeps_it_inside():
    assert drive.command_fault("x", 10.0 * (1 + 1e-12), 0.0, 10.0) is None
    assert drive.command_fault("y", -10.0, 0.0, 10.0) is None
    assert drive.clip(10.0 * (1 + 1e-12), 10.0) == 10.0 and drive.clip(-11.0, 10.0) == -10.0


def test_the_first_fault_latches_until_reset_and_fault_tick_stays():
    servo = Servo(enabled=True)
    first = Fault(FaultKind.BAD_COMMAND, "first")
    assert servo.active
    assert servo.latch(first, tick=7)
    assert not servo.latch(Fault(FaultKind.TRAVEL_LIMIT, "second"), tick=8)   # kept: the first
    assert servo.fault is first and servo.fault_text == "first" and not servo.active
    assert servo.enabled                     # the stage stays on, with zero current
    assert servo.reset() == (True, first) and servo.active
    servo.latch(Fault(FaultKind.COMMAND_TIMEOUT, "third"), tick=20)
    assert servo.fault_tick == 7             # the first fault of the run


def test_a_reset_is_refused_while_its_cause_holds():
    servo = Servo(enabled=True)
    servo.latch(Fault(FaultKind.TRAVEL_LIMIT, "out"), tick=1)
    cleared, previous = servo.reset(drive.travel_fault([0.5, 0.0], TRAVEL))
    assert not cleared and previous.text == "out" and servo.fault is not None
    assert servo.reset(drive.travel_fault([0.0, 0.0], TRAVEL))[0] and servo.fault is None


def test_enable_rules_of_the_stage_the_drive_and_the_bridge():
    stage = Servo()
    stage.latch(Fault(FaultKind.BAD_COMMAND, "bad"), tick=0)
    assert stage.switch(True, tick=1) is None and stage.enabled and not stage.active
    real_drive = Servo(enabled=True, disable_on_fault=True)
    real_drive.latch(Fault(FaultKind.COMMAND_TIMEOUT, "silent"), tick=3)
    assert not real_drive.enabled                   # a real drive switches itself off
    bridge = Servo(enable_in_fault=False)
    bridge.latch(Fault(FaultKind.STATE_TIMEOUT, "drive silent for 300 ms"), tick=0)
    assert bridge.switch(True, tick=1) == "refused: fault (drive silent for 300 ms); reset first"
    assert not bridge.enabled
    bridge.reset()
    assert bridge.switch(True, tick=2) is None and bridge.active


def test_disabled_at_tick_is_the_first_switch_off_after_an_enable():
    servo = Servo()
    servo.switch(False, tick=1)
    assert servo.disabled_at_tick is None           # never on: nothing switched off
    servo.switch(True, tick=2)
    servo.switch(False, tick=5)
    servo.switch(True, tick=6)
    servo.switch(False, tick=9)
    assert servo.disabled_at_tick == 5


def test_the_watchdog_expires_after_its_timeout():
    dog = drive.Watchdog(0.2, now_ns=1_000)
    assert not dog.expired(1_000 + 200_000_000)     # exactly the timeout: not yet
    assert dog.expired(1_001 + 200_000_000) and dog.age_ns(1_001 + 200_000_000) == 200_000_001
    dog.feed(500_000_000)
    assert not dog.expired(600_000_000)
    assert drive.Watchdog(0.2).age_ns(10**12) == 0   # nothing seen yet: no age


def test_the_setpoint_buffer_drops_the_oldest_half_beyond_its_capacity(monkeypatch):
    monkeypatch.setattr(drive.SetpointBuffer, "CAPACITY", 10)
    buffer = drive.SetpointBuffer()
    for tick in range(11):
        buffer.put(tick, tick * 1e-3, -tick * 1e-3)
    assert buffer.get(4) is None and buffer.get(5) == (5e-3, -5e-3) and len(buffer.by_tick) == 6


def test_tick_statistics_count_late_and_missing_answers():
    stats = drive.TickStatistics()
    stats.ticks = 4
    for answered, tick in ((3, 3), (2, 3), (None, 3), (3, 3)):
        stats.count_answer(answered, tick)
    stats.deadline_misses = 1
    stats.latencies_ns = [1000 * k for k in range(1, 2001)]       # 1 .. 2000 us
    stats.started_ns, stats.finished_ns = 0, 4_000_000
    summary = stats.summary(0.001)
    assert (summary["late_commands"], summary["missing_commands"]) == (1, 1)
    assert summary["late_or_missing_rate"] == 2 / 8                # per axis answer
    assert summary["deadline_miss_rate"] == 0.25 and summary["tick_rate_hz"] == 1000.0
    assert summary["latency_max_us"] == 2000.0
    assert summary["latency_p50_us"] == pytest.approx(1000.5)
    assert stats.summary(0.001, live=True)["latency_p50_us"] == pytest.approx(1500.5)  # newest 1000
    stats.latencies_ns += [1000 * k for k in range(2001, 3000)]   # 999 new ones:
    assert stats.summary(0.001, live=True)["latency_p50_us"] == pytest.approx(1500.5)  # as was
    stats.latencies_ns.append(3_000_000)                          # the 1000th: worked out anew
    assert stats.summary(0.001, live=True)["latency_p50_us"] == pytest.approx(2500.5)
    assert stats.summary(0.001)["latency_p50_us"] == pytest.approx(1500.5)   # the whole run
    assert set(summary) <= set(drive.STATISTICS)


def test_tick_statistics_without_samples():
    summary = drive.TickStatistics().summary(0.001)
    assert summary["ticks"] == 0 and summary["tick_rate_hz"] == 0.0
    assert summary["latency_p50_us"] is None and summary["late_or_missing_rate"] == 0.0


def test_the_answer_tracker_counts_once_answers_flow():
    tracker = drive.AnswerTracker()
    tracker.count(None, 0)                   # keep-alives only: not counted
    tracker.count(0, 1)
    assert tracker.active_ticks == 0
    for command_tick, tick in ((1, 1), (2, 2), (2, 3), (4, 4)):
        tracker.count(command_tick, tick)
    assert (tracker.active_ticks, tracker.stale_ticks) == (3, 1) and tracker.stale_rate == 1 / 3


def test_the_report_reads_back_what_a_drive_publishes():
    servo = Servo(enabled=True)
    servo.latch(Fault(FaultKind.FOLLOWING_ERROR, "following error on axis x: 2.000 mm > 1 mm"), 12)
    values = drive.report_values(40, "realtime", servo, finished=True)
    values.update(fault_tick=12, disabled_at_tick="", ticks=500, latency_p50_us=812.5,
                  **{"x.position_m": 0.001})
    report = drive.parse_report({k: str(v) for k, v in values.items()}, level=2, message="m")
    assert (report.tick, report.enabled, report.finished) == (40, True, True)
    assert report.fault == "following error on axis x: 2.000 mm > 1 mm"
    assert report.fault_tick == 12 and report.disabled_at_tick is None
    assert report.statistics == {"ticks": 500, "latency_p50_us": 812.5}
    assert drive.status_line(report.fault, True, True) == ("ERROR", f"fault: {report.fault}")
    assert drive.status_line("", False, False) == ("WARN", "disabled")
    assert drive.status_line("", True, False, running="waiting") == ("OK", "waiting")
    empty = drive.parse_report({})
    assert not empty.finished and empty.fault == "" and empty.fault_tick is None


@pytest.mark.parametrize("value", [0, -3, 12345678901234, 0.5, -1e-05, 2.5e+20, math.inf,
                                   -math.inf, None, True, "text"])
def test_a_reported_statistic_reads_back_as_the_value_sent(value):
    back = drive.parse_report({"ticks": str(value)}).statistics["ticks"]
    assert type(back) is (str if value is None or isinstance(value, (bool, str)) else type(value))
    assert back == (str(value) if value is None or isinstance(value, bool) else value)
    assert math.isnan(drive.parse_report({"ticks": "nan"}).statistics["ticks"])
    for text in ("--5", "-", "²", ""):                  # not numbers: kept as they came
        assert drive.parse_report({"ticks": text}).statistics["ticks"] == text


def test_simulated_axes_hold_the_currents_and_read_the_encoders():
    values = dict(load_preset("reference").nodes["/stage"])
    axes = drive.SimulatedAxes(values, values["sample_time"], values["substeps"])
    start = axes.positions()
    assert axes.tick == 0 and axes.at_rest()
    for _ in range(50):
        axes.step(2.0, 0.0)
    assert axes.tick == 50
    assert axes.positions()[0] > start[0] and axes.positions()[1] == start[1]
    assert axes.measured["x"] == pytest.approx(axes.positions()[0], abs=1e-5)
    assert not axes.at_rest()
    assert axes.current_limits() == [values["x.current_limit"], values["y.current_limit"]]


def test_percentiles_are_numpys_linear_ones():
    """percentiles_us (plain Python, for the live reports) against numpy.percentile."""
    import numpy as np
    rng = np.random.default_rng(7)
    for size in (1, 2, 3, 10, 99, 250, 1001):
        samples = [int(v) for v in rng.integers(10_000, 3_000_000, size)]
        p50, p99, worst = drive.percentiles_us(samples, 1e-3)
        scaled = np.asarray(samples, dtype=float) * 1e-3
        np.testing.assert_allclose([p50, p99, worst],
                                   [*np.percentile(scaled, (50, 99)), scaled.max()], rtol=1e-12)
    assert drive.percentiles_us([]) == (None, None, None)
    assert drive.percentiles_us([5, 1, 3]) == (3.0, 4.96, 5.0)
