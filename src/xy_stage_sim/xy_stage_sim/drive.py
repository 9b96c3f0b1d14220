"""The drive core: the safety rules and tick statistics every drive of the graph shares.

No ROS in here. Three shells run on it: the simulated stage (``xy_stage_sim.stage_node``),
the emulated networked drive (``xy_stage_drive.emulator``, no ROS either) and the drive
bridge (``xy_stage_drive.bridge_node``, which adds only what a bridge has: the network side
and its state timeout). The rules of the drive contract (design.md §3) live here once:

- ``Fault`` and ``FaultKind``: why a drive stopped, in one line a user reads
- ``travel_fault``, ``following_fault``, ``command_fault``: the three checks of a tick and of
  a command (travel limit, following error, NaN/inf or a current beyond the limit)
- ``Servo``: enable, the fault latch and the rules between them (a fault zeroes the current
  until a reset; a reset is refused while its cause holds)
- ``Watchdog``: a command timeout (time since the last sign of life)
- ``SetpointBuffer``: the planner's setpoints by tick, for the following-error check
- ``SimulatedAxes``: the two plant axes and their encoders, stepped as the batch engine does
- ``TickStatistics``, ``AnswerTracker``: per-tick timing, latency and late-or-missing counts
- ``report_values`` / ``parse_report``: the drive's state on ``/diagnostics``, written and
  read back by one pair of functions (the graph reads every drive this way)

Times are integer nanoseconds of a monotonic clock, positions metres, currents amperes.
"""
from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass, field


from stage_contract import topics
from stage_contract.kernels import specialised
from xy_stage_sim.parameters import AXES, axis_plant
from xy_stage_sim.plant import I, V, X, initial_sensor, initial_state, measure, step_two_axes

# Relative tolerance on the current limit: a command computed as exactly the limit may come
# out one ulp above it, and is no fault.
CURRENT_LIMIT_TOLERANCE = 1e-9


class FaultKind(enum.Enum):
    """Why a drive is in fault. The first three are also the networked drive's wire codes
    (``xy_stage_drive.protocol.FaultCode``, the same names)."""
    COMMAND_TIMEOUT = "command timeout"      # no (valid) command for the timeout
    BAD_COMMAND = "bad command"              # NaN/inf, or |i_q*| beyond the current limit
    TRAVEL_LIMIT = "travel limit"            # an axis outside its travel
    FOLLOWING_ERROR = "following error"      # |setpoint - position| beyond its limit
    STATE_TIMEOUT = "state timeout"          # bridge: the drive went silent
    WRONG_DRIVE = "wrong drive"              # bridge: the drive is not the one expected
    DRIVE_RESTARTED = "drive restarted"      # bridge: the drive lost its session


@dataclass(frozen=True)
class Fault:
    """A fault: its kind and the one line a user reads (published on /diagnostics as is)."""
    kind: FaultKind
    text: str

    def __str__(self) -> str:
        return self.text


# ------------------------------------------------------------------ checks

def travel_fault(positions: Sequence[float], travel: Sequence[tuple[float, float]]) -> Fault | None:
    """The first axis (x, y order) outside its travel ``(low, high)`` [m], else None."""
    for axis, position, (low, high) in zip(AXES, positions, travel):
        if not low <= position <= high:
            return Fault(FaultKind.TRAVEL_LIMIT,
                         f"travel limit on axis {axis}: {position * 1e3:.3f} mm outside "
                         f"[{low * 1e3:g}, {high * 1e3:g}] mm")
    return None


def following_fault(setpoint: Sequence[float] | None, positions: Sequence[float],
                    limits: Sequence[float]) -> Fault | None:
    """The first axis whose |setpoint - position| exceeds its limit [m] (a limit of 0 turns
    the check off for that axis); None without a setpoint for this tick."""
    if setpoint is None:
        return None
    for axis, ref, position, limit in zip(AXES, setpoint, positions, limits):
        error = ref - position
        if limit > 0 and abs(error) > limit:
            return Fault(FaultKind.FOLLOWING_ERROR,
                         f"following error on axis {axis}: {error * 1e3:.3f} mm > "
                         f"{limit * 1e3:g} mm")
    return None


def command_fault(axis: str, current: float, force: float, limit: float) -> Fault | None:
    """A command the drive must refuse: non-finite, or |i_q*| above ``limit`` [A]."""
    if not math.isfinite(current) or not math.isfinite(force):
        return Fault(FaultKind.BAD_COMMAND,
                     f"non-finite command on axis {axis}: current {current}, force {force}")
    if abs(current) > limit * (1 + CURRENT_LIMIT_TOLERANCE):
        return Fault(FaultKind.BAD_COMMAND,
                     f"command out of range on axis {axis}: |{current}| A > {limit} A")
    return None


def clip(current: float, limit: float) -> float:
    """``current`` within ±``limit`` (what a drive applies of an accepted command)."""
    return max(-limit, min(limit, current))


# ------------------------------------------------------------------ enable and fault latch

class Servo:
    """Enable and the fault latch, and the rules between them (design.md §3).

    A fault latches: the first one is kept (later ones are not, until a reset) and the
    drive applies zero current while it holds. ``fault_tick`` is the tick of the first fault
    of the run and ``disabled_at_tick`` the first switch-off after an enable; both survive a
    reset, so a run can tell what happened. Two rules differ between drives:

    ``disable_on_fault``  a fault also switches the servo off (a real drive does; the
                          simulated stage keeps it on, with zero current)
    ``enable_in_fault``   an enable request is accepted while in fault (the stage: it
                          takes effect after the reset) or refused (the bridge)
    """

    def __init__(self, enabled: bool = False, disable_on_fault: bool = False,
                 enable_in_fault: bool = True):
        self.enabled = enabled
        self.disable_on_fault = disable_on_fault
        self.enable_in_fault = enable_in_fault
        self.fault: Fault | None = None
        self.fault_tick: int | None = None
        self.disabled_at_tick: int | None = None

    @property
    def active(self) -> bool:
        """True when the drive applies the commands: enabled and not in fault."""
        return self.enabled and self.fault is None

    @property
    def fault_text(self) -> str | None:
        return None if self.fault is None else self.fault.text

    def latch(self, fault: Fault, tick: int) -> bool:
        """Latch ``fault`` unless one holds already; True if it was latched."""
        if self.fault is not None:
            return False
        self.fault = fault
        if self.fault_tick is None:
            self.fault_tick = tick
        if self.disable_on_fault:
            self.enabled = False
        return True

    def switch(self, on: bool, tick: int) -> str | None:
        """Servo on or off at ``tick``; None if done, else why it is refused."""
        if on and self.fault is not None and not self.enable_in_fault:
            return f"refused: fault ({self.fault}); reset first"
        if self.enabled and not on and self.disabled_at_tick is None:
            self.disabled_at_tick = tick
        self.enabled = on
        return None

    def reset(self, cause: Fault | None = None) -> tuple[bool, Fault | None]:
        """Clear the fault unless ``cause`` (a condition that still holds, e.g. an axis
        outside its travel) forbids it. Returns (cleared, the fault there was)."""
        previous = self.fault
        if cause is not None:
            return False, previous
        self.fault = None
        return True, previous


class Watchdog:
    """Time since the last sign of life (a command, a state) against a timeout."""

    def __init__(self, timeout_s: float, now_ns: int | None = None):
        self.timeout_ns = topics.seconds_to_ns(timeout_s)
        self.last_ns = now_ns       # None: nothing seen yet (the age is then 0)

    def feed(self, now_ns: int) -> None:
        self.last_ns = now_ns

    def age_ns(self, now_ns: int) -> int:
        return 0 if self.last_ns is None else now_ns - self.last_ns

    def expired(self, now_ns: int) -> bool:
        return self.age_ns(now_ns) > self.timeout_ns


class SetpointBuffer:
    """The planner's setpoints (x_d, y_d) by tick, for the following-error check. The
    planner streams a window ahead; the oldest half is dropped beyond ``CAPACITY``."""
    CAPACITY = 20000

    def __init__(self):
        self.by_tick: dict[int, tuple[float, float]] = {}

    def put(self, tick: int, x: float, y: float) -> None:
        self.by_tick[tick] = (x, y)
        if len(self.by_tick) > self.CAPACITY:
            for old in sorted(self.by_tick)[:self.CAPACITY // 2]:
                del self.by_tick[old]

    def get(self, tick: int) -> tuple[float, float] | None:
        return self.by_tick.get(tick)


# ------------------------------------------------------------------ the simulated plant

class SimulatedAxes:
    """The two plant axes with their encoders (Eq. 1-6; design.md §5.7, §5.9): the currents
    are held over one sample, x then y (the batch engine's order, so the graph reproduces
    it bit for bit), then both encoders are read at the new tick."""

    def __init__(self, values: dict, sample_time: float, substeps: int):
        self.sample_time = sample_time
        self.substeps = substeps
        self.plants = {a: axis_plant(values, a) for a in AXES}
        self.states = {a: initial_state(values[f"{a}.initial_position"]) for a in AXES}
        self.sensors = {a: initial_sensor() for a in AXES}
        self.tick = 0
        self.measured: dict[str, float] = {}
        self.velocity: dict[str, float] = {}
        self.read_encoders()                      # the reading of tick 0

    # the compiled kernels, called without numba's type dispatch once warm_up has run
    # (``stage_contract.kernels.specialised``: ~10 us less per tick)
    step_two_axes = staticmethod(step_two_axes)
    measures = {a: measure for a in AXES}

    def warm_up(self) -> None:
        """Compile (or load: ~0.2 s on the first call) the kernels for the types of these
        plants now, not at tick 0."""
        self.measures = {a: specialised(measure, self.plants[a], initial_state(0.0),
                                        initial_sensor(), 0, self.sample_time) for a in AXES}
        self.step_two_axes = specialised(step_two_axes, self.plants["x"], self.plants["y"],
                                         initial_state(0.0), initial_state(0.0), 0.0, 0.0, 0.0,
                                         self.sample_time, self.substeps)

    def read_encoders(self) -> None:
        for a in AXES:
            self.measured[a], self.velocity[a] = self.measures[a](
                self.plants[a], self.states[a], self.sensors[a], self.tick, self.sample_time)

    def step(self, current_x: float, current_y: float) -> None:
        """Hold the currents over [t_k, t_k+1]; then tick k+1 and its reading."""
        t = self.tick * self.sample_time
        self.step_two_axes(self.plants["x"], self.plants["y"], self.states["x"],
                           self.states["y"], current_x, current_y, t, self.sample_time,
                           self.substeps)
        self.tick += 1
        self.read_encoders()

    def positions(self) -> list[float]:
        """The true positions [m], x and y (the checks use these, not the readings)."""
        return [float(self.states[a][X]) for a in AXES]

    def velocities(self) -> list[float]:
        return [float(self.states[a][V]) for a in AXES]

    def at_rest(self) -> bool:
        return all(self.states[a][V] == 0.0 for a in AXES)

    def current_limits(self) -> list[float]:
        return [self.plants[a].current_limit for a in AXES]

    def carried_current(self, axis: str, applied: float) -> float:
        """The current the axis actually carries [A]: i_q of the current loop (Eq. 3-6)
        if it has one, else the applied command."""
        plant = self.plants[axis]
        return float(self.states[axis][I] if plant.current_loop else applied)


# ------------------------------------------------------------------ statistics

def percentiles_us(samples, scale: float = 1.0) -> tuple[float | None, float | None, float | None]:
    """p50, p99 and max of ``samples * scale`` [us]; Nones when there are none.

    Linear interpolation between the closest ranks, as ``numpy.percentile``'s default;
    in plain Python because the live reports work out two of them on the spinning thread
    every 100 ticks: 16 us for 250 samples, where numpy took ~100 us."""
    values = sorted(samples)
    if not values:
        return None, None, None
    last = len(values) - 1

    def at(fraction: float) -> float:
        rank = fraction * last
        low = int(rank)
        high = min(low + 1, last)
        return float(values[low] * scale + (values[high] * scale - values[low] * scale)
                     * (rank - low))

    return at(0.50), at(0.99), float(values[-1] * scale)


class TickStatistics:
    """Tick timing and command latency of a real-time run (design.md §4).

    ``count_answer`` is called at each deadline per axis: the command the drive holds
    either answers the last state, is older (late) or there is none (missing). ``summary``
    is what the run's ``realtime`` summary and the drive's diagnostics carry."""
    LIVE_WINDOW = 1000          # live: percentiles of the newest samples only (1 kHz path),
    #                             worked out again once this many new ones have come (a
    #                             percentile of 1000 samples costs ~0.1 ms: not every 0.1 s)

    def __init__(self, answers_per_tick: int = len(AXES)):
        self.answers_per_tick = answers_per_tick
        self.ticks = 0
        self.deadline_misses = 0     # a tick computed more than one period late
        self.late_commands = 0       # an axis answered tick k after deadline k+1
        self.missing_commands = 0    # an axis had not answered at all
        self.latencies_ns: list[int] = []
        self.started_ns = 0
        self.finished_ns = 0
        self.live_percentiles = (None, None, None)
        self.live_counted = 0       # len(latencies_ns) when live_percentiles were worked out

    def count_answer(self, answered_tick: int | None, tick: int) -> None:
        """At the deadline after ``tick``: the held command answers ``answered_tick``."""
        if answered_tick is None:
            self.missing_commands += 1
        elif answered_tick < tick:
            self.late_commands += 1

    def deadline_count(self) -> int:
        return self.deadline_misses

    def missing_count(self) -> int:
        return self.missing_commands

    def late_or_missing_count(self) -> int:
        return self.late_commands + self.missing_commands

    def summary(self, sample_time: float, live: bool = False) -> dict:
        """``live``: latency percentiles of the last LIVE_WINDOW samples only, as they were
        when they were last worked out (at most LIVE_WINDOW samples ago)."""
        wall = max(self.finished_ns - self.started_ns, 1) / 1e9
        if live:
            count = len(self.latencies_ns)
            if count - self.live_counted >= self.LIVE_WINDOW or (count and not self.live_counted):
                self.live_percentiles = percentiles_us(self.latencies_ns[-self.LIVE_WINDOW:], 1e-3)
                self.live_counted = count
            p50, p99, worst = self.live_percentiles
        else:
            p50, p99, worst = percentiles_us(self.latencies_ns, 1e-3)
        misses = self.deadline_count()
        answers = max(self.ticks * self.answers_per_tick, 1)
        return {
            "ticks": self.ticks,
            "tick_rate_hz": self.ticks / wall if self.ticks else 0.0,
            "nominal_rate_hz": 1.0 / sample_time,
            "deadline_misses": misses,
            "deadline_miss_rate": misses / max(self.ticks, 1),
            "late_commands": self.late_commands,
            "missing_commands": self.missing_count(),
            "late_or_missing_rate": self.late_or_missing_count() / answers,
            "latency_p50_us": p50, "latency_p99_us": p99, "latency_max_us": worst,
        }


class AnswerTracker:
    """A drive's own late-or-missing count: at deadline k+1 the command it applies should
    answer state k, else it applies an older one (the answer came late, or never). Counted
    once answers flow (two deadlines in a row served in time), not while the host only
    keeps the link alive."""

    def __init__(self):
        self.active_ticks = 0       # ticks stepped enabled, once answers flow
        self.stale_ticks = 0        # ... of them without the answer to the last state
        self.answering = False
        self.last_timely = False

    def count(self, command_tick: int | None, tick: int) -> None:
        """One enabled tick: the applied command answers ``command_tick``, the last state
        was ``tick``."""
        timely = command_tick is not None and command_tick >= tick
        self.answering = self.answering or (timely and self.last_timely)
        self.last_timely = timely
        if self.answering:
            self.active_ticks += 1
            self.stale_ticks += not timely

    @property
    def stale_rate(self) -> float:
        return self.stale_ticks / max(self.active_ticks, 1)


# ------------------------------------------------------------------ diagnostics

# The keys of a drive's diagnostics that are tick statistics (TickStatistics.summary, and
# what the bridge adds about its network side): the run's ``realtime`` summary; and in
# lockstep when the first state was answered (the run's ``lockstep_tick_us``).
STATISTICS = ("ticks", "tick_rate_hz", "nominal_rate_hz", "deadline_misses",
              "deadline_miss_rate", "late_commands", "missing_commands", "late_or_missing_rate",
              "latency_p50_us", "latency_p99_us", "latency_max_us",
              "lost_state_packets", "bad_packets", "stale_packets", "superseded_states",
              "drive_restarts", "drive_round_trip_p50_us", "drive_round_trip_p99_us",
              "first_answer_monotonic_ns")


def report_values(tick: int, mode: str, servo: Servo, finished: bool,
                  fault: str | None = None) -> dict:
    """The state every drive reports on /diagnostics (values are sent as ``str(v)``).
    ``fault``: the text to report when it is not the servo's own (the bridge's adds the
    drive's)."""
    return {"tick": tick, "mode": mode, "enabled": servo.enabled,
            "fault": (servo.fault_text or "") if fault is None else fault,
            "finished": finished}


def status_line(fault: str, enabled: bool, finished: bool,
                running: str = "running") -> tuple[str, str]:
    """(level, message) of a drive's report: ERROR "fault: ..." in fault, WARN "disabled",
    else OK "finished" or ``running``."""
    if fault:
        return "ERROR", f"fault: {fault}"
    if not enabled:
        return "WARN", "disabled"
    return "OK", "finished" if finished else running


def _number(text: str):
    """A reported statistic's value: an int, a float, or the text itself (e.g. "None").
    Digits are tested first: an ``int()`` of a float's text raises (~3 us each, ~20 values
    a report on the graph's thread)."""
    digits = text[1:] if text[:1] == "-" else text
    if digits.isascii() and digits.isdigit():
        return int(text)
    try:
        return float(text)
    except ValueError:
        return text


def _tick(text: str | None) -> int | None:
    return int(text) if text and text.isdigit() else None


@dataclass
class DriveReport:
    """A drive's diagnostics read back: the one way the graph learns a drive's state, in
    one process as with one process per node."""
    tick: int = 0
    enabled: bool = False
    fault: str = ""
    finished: bool = False
    fault_tick: int | None = None          # the first fault of the run (None: none, or the
    disabled_at_tick: int | None = None    # drive does not say) and the first switch-off
    level: int = 0
    message: str = ""
    statistics: dict = field(default_factory=dict)


def parse_report(values: dict[str, str], level: int = 0, message: str = "") -> DriveReport:
    """The key/value strings of a drive's DiagnosticStatus as a DriveReport."""
    return DriveReport(
        tick=int(values.get("tick", 0)), enabled=values.get("enabled") == "True",
        fault=values.get("fault", ""), finished=values.get("finished") == "True",
        fault_tick=_tick(values.get("fault_tick")),
        disabled_at_tick=_tick(values.get("disabled_at_tick")),
        level=level, message=message,
        statistics={k: _number(values[k]) for k in STATISTICS if k in values})
