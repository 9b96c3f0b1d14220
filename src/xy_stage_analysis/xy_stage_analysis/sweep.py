"""Robustness sweeps: Monte Carlo over plant uncertainty and disturbances, on the batch engine.

A *scenario* is one randomly drawn true plant (the stage as it really is); the
controllers keep the preset's nominal gains and models, which is what robustness means.
Each scenario is run once with every controller on the same contour (common random
numbers), so the controllers are compared on identical plants, pair by pair.

What one scenario draws (uniformly within the ``SweepSpec`` ranges):

* ``mass_change``      true moving mass = preset mass x (1 + mass_change), both axes
                       (a payload or a wrong identification changes both alike);
* ``friction_change``  F_S and F_C both scaled by (1 + friction_change), both axes:
                       the friction level changes (lubrication, temperature, wear) while
                       the Stribeck shape keeps F_C <= F_S; scaling F_S alone by -50 %
                       would put it below F_C (a breakaway force smaller than the sliding
                       friction), which is not a physical stage;
* ``load_x/_y``        an extra constant load force [N] on each axis, added to the
                       preset's ``disturbance_force``;
* ``amplitude_x/_y``, ``frequency_x/_y``  a sinusoidal load [N, Hz] on each axis; the
                       plant has one sinusoidal term, so a drawn amplitude > 0 replaces
                       the preset's sinusoid, an amplitude of 0 keeps it;
* ``cross_coupling_x/_y``  force from the other axis as a fraction of its Kt i_q*, added
                       to the preset's;
* ``encoder_resolution``  one of the given encoder steps [m] (0: the preset's own), both axes.

A zero-width range draws exactly its value, so a spec with every range at zero and the
encoder choice 0 runs the preset's own plant (bit-identical to ``batch.run_case``).

Work runs on any ``concurrent.futures.Executor``: a local process or thread pool, or a
Dask distributed cluster through ``distributed.Client(address).get_executor()``. This
module only cuts the work into chunks of scenarios and collects the results; it has no
scheduler of its own. Rows come back in scenario order whatever the executor, so a
parallel sweep equals the serial one.
"""
from __future__ import annotations

import concurrent.futures
import contextlib
import dataclasses
import json
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from afsmc_controller.controller import CONTROLLER_NAMES
from contour_planner.contours import CONTOUR_NAMES
from xy_stage_analysis.batch import contour_reference, simulate_reference, trace_metrics
from xy_stage_analysis.files import write_text_atomic
from xy_stage_analysis.metrics import METRIC
from xy_stage_analysis.outputs import staged_folder
from xy_stage_analysis.presets import Preset, load_preset
from xy_stage_sim.plant import AxisPlant

# the metrics (keys of metrics.METRICS) whose distribution a sweep summarises
SUMMARY_METRICS = ("ATE_um", "contour_error_um", "max_error_um", "TV_A_per_s", "HF_mA")
DEFAULT_CHUNK_SCENARIOS = 4      # one task = 4 scenarios x 3 controllers, about 0.5 s of work
LOCAL_EXECUTORS = ("processes", "threads")
# A sweep keeps every run's row until it writes them (the summary needs them all). Measured
# with tracemalloc (Python 3.11): ~0.5 kB per drawn scenario (its draws and its task) and, at
# the peak (rows, then sweep.json's text), ~6 kB per run. A sweep whose estimate exceeds the
# budget is refused before anything is drawn.
BYTES_PER_SCENARIO = 600
BYTES_PER_RUN = 6_000
MEMORY_BUDGET = 2 * 2 ** 30
WORKERS_PER_CPU = 4             # more local workers than this only cost memory
MAX_SCHEDULER_TIMEOUT = 3600.0  # [s]


class SweepError(ValueError):
    """A sweep that cannot run: bad ranges or counts, unknown names, no cluster."""


Range = tuple[float, float]


@dataclass(frozen=True)
class SweepSpec:
    """What a sweep samples and runs. Ranges are (low, high), drawn uniformly."""

    scenarios: int = 100                        # scenarios; runs = scenarios x controllers
    seed: int = 0
    mass_change: Range = (-0.5, 0.5)            # relative change of the moving mass
    friction_change: Range = (-0.5, 0.5)        # relative change of F_S and F_C
    load: Range = (-0.5, 0.5)                   # extra constant load per axis [N]
    disturbance_amplitude: Range = (0.0, 0.3)   # sinusoidal load amplitude per axis [N]
    disturbance_frequency: Range = (0.5, 5.0)   # its frequency [Hz]
    cross_coupling: Range = (-0.05, 0.05)       # per axis, fraction of the other Kt i_q*
    encoder_resolutions: tuple[float, ...] = (0.0, 1e-7, 1e-6, 5e-6)   # choices [m]
    contours: tuple[str, ...] = CONTOUR_NAMES   # scenario i runs paths[i % len]
    controllers: tuple[str, ...] = CONTROLLER_NAMES
    toolpaths: tuple[str, ...] = ()             # names of toolpaths the preset carries
    #   (``Preset.with_toolpaths``): run after the contours, paths = contours + toolpaths

    def __post_init__(self):
        if isinstance(self.scenarios, bool) or not isinstance(self.scenarios, int) \
                or self.scenarios <= 0:
            raise SweepError(f"the number of scenarios must be a positive integer, "
                             f"got {self.scenarios!r}")
        for name in ("mass_change", "friction_change", "load", "disturbance_amplitude",
                     "disturbance_frequency", "cross_coupling"):
            low, high = getattr(self, name)
            if not (math.isfinite(low) and math.isfinite(high) and low <= high):
                raise SweepError(f"{name}: expected finite (low, high) with low <= high, "
                                 f"got ({low}, {high})")
        if self.mass_change[0] <= -1.0:
            raise SweepError(f"mass_change: low end {self.mass_change[0]} must be > -1 "
                             "(the mass must stay positive)")
        if self.friction_change[0] < -1.0:
            raise SweepError(f"friction_change: low end {self.friction_change[0]} must be "
                             ">= -1 (friction cannot be negative)")
        for name in ("disturbance_amplitude", "disturbance_frequency"):
            if getattr(self, name)[0] < 0.0:
                raise SweepError(f"{name}: low end {getattr(self, name)[0]} must be >= 0")
        if not (-10.0 <= self.cross_coupling[0] and self.cross_coupling[1] <= 10.0):
            raise SweepError(f"cross_coupling: {self.cross_coupling} must lie in [-10, 10]")
        if not self.encoder_resolutions or any(
                not (0.0 <= r <= 1.0) for r in self.encoder_resolutions):
            raise SweepError("encoder_resolutions: give one or more steps in [0, 1] m, "
                             f"got {self.encoder_resolutions!r}")
        if not (isinstance(self.seed, int) and self.seed >= 0):
            raise SweepError(f"seed: a non-negative integer, got {self.seed!r}")
        if self.contours or not self.toolpaths:
            _check_names(self.contours, CONTOUR_NAMES, "contour")
        if self.toolpaths:
            _check_names(self.toolpaths, self.toolpaths, "toolpath")
            taken = sorted(set(self.toolpaths) & set(CONTOUR_NAMES))
            if taken:
                raise SweepError(f"toolpath {', '.join(taken)}: the name of a contour")
        _check_names(self.controllers, CONTROLLER_NAMES, "controller")
        need = estimated_memory(self.scenarios, len(self.controllers))
        if need > MEMORY_BUDGET:
            fit = max_scenarios(len(self.controllers))
            raise SweepError(
                f"{self.scenarios} scenarios x {len(self.controllers)} "
                f"controller{'s' if len(self.controllers) > 1 else ''} would need "
                f"~{need / 1e9:.3g} GB of memory for their results; at most {fit} scenarios "
                f"fit the sweep's budget of {MEMORY_BUDGET / 2 ** 30:g} GiB (run several "
                "sweeps with other seeds instead)")

    @property
    def paths(self) -> tuple[str, ...]:
        """The contours, then the toolpaths: scenario i runs paths[i % len(paths)]."""
        return tuple(self.contours) + tuple(self.toolpaths)

    @property
    def runs(self) -> int:
        """Simulated runs: every scenario once per controller."""
        return self.scenarios * len(self.controllers)

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def _check_names(names, valid, what):
    unknown = [n for n in names if n not in valid]
    if unknown or not names:
        raise SweepError(f"unknown {what} {', '.join(map(str, unknown)) or '(none given)'}; "
                         f"valid: {', '.join(valid)}")
    twice = sorted({n for n in names if list(names).count(n) > 1})
    if twice:
        raise SweepError(f"{what} {', '.join(map(str, twice))} given twice")


def estimated_memory(scenarios: int, controllers: int) -> int:
    """Bytes a sweep of this size holds at its peak (see ``BYTES_PER_RUN``)."""
    return scenarios * (BYTES_PER_SCENARIO + controllers * BYTES_PER_RUN)


def max_scenarios(controllers: int) -> int:
    """The largest number of scenarios whose estimate fits ``MEMORY_BUDGET``."""
    return MEMORY_BUDGET // (BYTES_PER_SCENARIO + controllers * BYTES_PER_RUN)


def check_workers(workers: int) -> int:
    """Local workers: at most ``WORKERS_PER_CPU`` per CPU of this machine (each process
    holds its own compiled engine; more of them than CPUs run no faster)."""
    limit = WORKERS_PER_CPU * (os.cpu_count() or 1)
    if workers > limit:
        raise SweepError(f"--workers {workers}: at most {limit} on this machine "
                         f"({WORKERS_PER_CPU} per CPU, {os.cpu_count() or 1} CPUs)")
    return workers


@dataclass(frozen=True)
class Scenario:
    """One drawn true plant (see the module docstring for each field) and its contour."""

    index: int
    contour: str
    mass_change: float
    friction_change: float
    load_x: float
    load_y: float
    amplitude_x: float
    amplitude_y: float
    frequency_x: float
    frequency_y: float
    cross_coupling_x: float
    cross_coupling_y: float
    encoder_resolution: float


# the order of the uniform draws in one scenario's row; never reorder (seeds would change)
_DRAWS = ("mass_change", "friction_change", "load_x", "load_y", "amplitude_x", "amplitude_y",
          "frequency_x", "frequency_y", "cross_coupling_x", "cross_coupling_y",
          "encoder_resolution")
_RANGE_OF = {"mass_change": "mass_change", "friction_change": "friction_change",
             "load_x": "load", "load_y": "load",
             "amplitude_x": "disturbance_amplitude", "amplitude_y": "disturbance_amplitude",
             "frequency_x": "disturbance_frequency", "frequency_y": "disturbance_frequency",
             "cross_coupling_x": "cross_coupling", "cross_coupling_y": "cross_coupling"}


def sample_scenarios(spec: SweepSpec, rng: np.random.Generator | None = None) -> list[Scenario]:
    """Draw ``spec.scenarios`` scenarios, deterministic for a seed.

    ``rng`` defaults to ``np.random.default_rng(spec.seed)``. One row of uniform numbers
    per scenario, so the first N scenarios of a larger sweep with the same seed are the
    same N scenarios (a sweep can be extended). Contours are assigned in turn.
    """
    rng = np.random.default_rng(spec.seed) if rng is None else rng
    uniform = rng.random((spec.scenarios, len(_DRAWS)))
    scenarios = []
    for i, row in enumerate(uniform):
        values = {}
        for name, u in zip(_DRAWS, row):
            if name == "encoder_resolution":
                choices = spec.encoder_resolutions
                values[name] = float(choices[min(int(u * len(choices)), len(choices) - 1)])
            else:
                low, high = getattr(spec, _RANGE_OF[name])
                values[name] = float(low + (high - low) * u) if high > low else float(low)
        scenarios.append(Scenario(index=i, contour=spec.paths[i % len(spec.paths)],
                                  **values))
    return scenarios


def perturbed_plant(plant: AxisPlant, scenario: Scenario, axis: str) -> AxisPlant:
    """The true plant of one axis in ``scenario``: ``plant`` (the preset's) perturbed."""
    true_mass = plant.mass + plant.mass_uncertainty
    amplitude = getattr(scenario, f"amplitude_{axis}")
    changes = dict(
        mass_uncertainty=plant.mass_uncertainty + scenario.mass_change * true_mass,
        static_friction=plant.static_friction * (1.0 + scenario.friction_change),
        coulomb_friction=plant.coulomb_friction * (1.0 + scenario.friction_change),
        disturbance_force=plant.disturbance_force + getattr(scenario, f"load_{axis}"),
        cross_coupling=plant.cross_coupling + getattr(scenario, f"cross_coupling_{axis}"),
        encoder_resolution=(scenario.encoder_resolution if scenario.encoder_resolution > 0.0
                            else plant.encoder_resolution))
    if amplitude > 0.0:
        changes.update(disturbance_amplitude=amplitude,
                       disturbance_frequency=getattr(scenario, f"frequency_{axis}"))
    return plant._replace(**changes)


def perturbed_plants(preset: Preset, scenario: Scenario) -> tuple[AxisPlant, AxisPlant]:
    """(plant_x, plant_y) of ``scenario``; pass them to ``batch.run_case`` to rerun it."""
    return (perturbed_plant(preset.plant("x"), scenario, "x"),
            perturbed_plant(preset.plant("y"), scenario, "y"))


def run_scenarios(preset: Preset, scenarios: list[Scenario], controllers) -> list[dict]:
    """One task: every scenario with every controller; one row per run.

    A row holds the scenario's fields (``index`` as ``scenario``), ``controller`` and the
    metrics of ``batch.trace_metrics``. Each contour's reference is sampled once per task.
    """
    references = {}
    rows = []
    for scenario in scenarios:
        if scenario.contour not in references:
            references[scenario.contour] = contour_reference(preset, scenario.contour)
        reference, path = references[scenario.contour]
        plant_x, plant_y = perturbed_plants(preset, scenario)
        fields = dataclasses.asdict(scenario)
        fields = {"scenario": fields.pop("index"), **fields}
        for controller in controllers:
            trace = simulate_reference(preset, reference, controller, plant_x, plant_y)
            rows.append({**fields, "controller": controller,
                         **trace_metrics(trace, preset.sample_time, path)})
    return rows


def warm_up(preset: Preset | None = None) -> float:
    """Compile the batch loop, or load it from numba's cache; returns the seconds it took.

    Called in this process before a sweep (not timed), in each local worker process as it
    starts (the pool's initializer) and on every Dask worker before any task (both inside
    the sweep's wall time), so that no task carries the compile time.
    """
    start = time.perf_counter()
    preset = load_preset("reference") if preset is None else preset
    simulate_reference(preset, np.zeros((3, 6)), CONTROLLER_NAMES[0])
    return time.perf_counter() - start


def chunks(scenarios: list[Scenario], size: int) -> list[list[Scenario]]:
    """Consecutive groups of ``size`` scenarios (the last one may be shorter)."""
    if size <= 0:
        raise SweepError(f"chunk size must be positive, got {size}")
    return [scenarios[i:i + size] for i in range(0, len(scenarios), size)]


def run_sweep(preset: Preset, spec: SweepSpec, executor: concurrent.futures.Executor | None = None,
              progress: bool = True, chunk_scenarios: int = DEFAULT_CHUNK_SCENARIOS) -> list[dict]:
    """Sample the scenarios of ``spec`` and run each with every controller.

    ``executor``: None runs in this process, one task after the other; otherwise any
    ``concurrent.futures.Executor`` (``local_executor``, ``dask_executor``). ``progress``
    shows a tqdm bar of runs on stderr. Returns one row per run (``run_scenarios``), in
    scenario order, then controller order.
    """
    tasks = chunks(sample_scenarios(spec), chunk_scenarios)
    bar = _progress_bar(spec.runs, progress)
    results = [None] * len(tasks)
    try:
        if executor is None:
            for i, task in enumerate(tasks):
                results[i] = run_scenarios(preset, task, spec.controllers)
                bar.update(len(results[i]))
        else:
            futures = {executor.submit(run_scenarios, preset, task, spec.controllers): i
                       for i, task in enumerate(tasks)}
            try:
                for future in concurrent.futures.as_completed(futures):
                    try:
                        results[futures[future]] = future.result()
                    except (ImportError, ModuleNotFoundError) as exc:
                        raise SweepError(f"a worker cannot import this project ({exc}): run "
                                         "the workers from this project's .venv") from exc
                    bar.update(len(results[futures[future]]))
            except BaseException:
                for future in futures:
                    future.cancel()
                raise
    finally:
        bar.close()
    return [row for rows in results for row in rows]


def _progress_bar(total: int, enabled: bool):
    interactive = sys.stderr.isatty()
    return tqdm(total=total, unit="run", desc="sweep", file=sys.stderr, disable=not enabled,
                mininterval=0.2 if interactive else 5.0, smoothing=0.1)


@contextlib.contextmanager
def local_executor(workers: int, kind: str = "processes", preset: Preset | None = None):
    """A pool of ``workers`` on this machine: ``processes`` or ``threads`` (the compiled
    loop releases the GIL; metrics and reference run in Python). ``workers <= 1`` yields
    None: run in this process.

    The pool starts its processes lazily: each one starts, and warms up (``warm_up``,
    its initializer), when the first tasks are submitted, so inside a timed sweep.
    Threads share this process's compiled loop and need no warm-up."""
    if kind not in LOCAL_EXECUTORS:
        raise SweepError(f"unknown local executor {kind!r}; valid: {', '.join(LOCAL_EXECUTORS)}")
    if workers <= 1:
        yield None
        return
    if kind == "threads":
        pool = concurrent.futures.ThreadPoolExecutor(max_workers=workers)
    else:
        pool = concurrent.futures.ProcessPoolExecutor(max_workers=workers, initializer=warm_up,
                                                      initargs=(preset,))
    try:
        yield pool
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def check_timeout(timeout: float) -> float:
    """A timeout in seconds must be positive, finite and at most ``MAX_SCHEDULER_TIMEOUT``
    (Dask waits on, silently, for as long as it is given)."""
    if isinstance(timeout, bool) or not isinstance(timeout, (int, float)) \
            or not (math.isfinite(timeout) and 0.0 < timeout <= MAX_SCHEDULER_TIMEOUT):
        raise SweepError(f"the scheduler timeout must be a positive number of seconds, at "
                         f"most {MAX_SCHEDULER_TIMEOUT:g}, got {timeout!r}")
    return float(timeout)


def close_client(client) -> None:
    """Close a Dask client, also one whose connection failed half-way; never raises.
    A half-built client left to the garbage collector would try to close itself at exit
    and print 'Exception ignored in Client.__del__ ... TimeoutError'."""
    with contextlib.suppress(Exception):
        client.close()


@contextlib.contextmanager
def dask_executor(address: str, timeout: float = 10.0, preset: Preset | None = None):
    """A ``concurrent.futures`` executor on an existing Dask distributed cluster.

    ``address``: the scheduler, e.g. ``tcp://127.0.0.1:8786``. Fails with ``SweepError``
    if the scheduler does not answer, or has no worker, within ``timeout`` seconds (a
    positive number). Every worker is warmed up (``warm_up``) here, before any task is
    submitted; the workers must be able to import this project (the same venv, or the
    packages installed).
    """
    timeout = check_timeout(timeout)
    # distributed takes ~0.4 s to import: only a sweep on a cluster needs it
    try:
        from distributed import Client
    except ImportError as exc:   # pragma: no cover - pinned in requirements.txt
        raise SweepError(f"--scheduler needs the 'distributed' package: {exc}") from exc
    # Built in two steps so that a client whose connection fails can still be closed.
    client = Client.__new__(Client)
    try:
        client.__init__(address, timeout=timeout, set_as_default=False)
    except Exception as exc:
        close_client(client)
        raise SweepError(f"cannot reach the Dask scheduler at {address} within {timeout:g} s: "
                         f"{exc}") from exc
    try:
        try:
            client.wait_for_workers(1, timeout=timeout)
        except (OSError, TimeoutError) as exc:
            raise SweepError(f"the Dask scheduler at {address} has no worker "
                             f"(waited {timeout:g} s)") from exc
        try:
            client.run(warm_up, preset)
        except Exception as exc:
            raise SweepError(f"the Dask workers at {address} could not run the batch engine "
                             f"({type(exc).__name__}: {exc}); are they started from this "
                             "project's .venv?") from exc
        yield client.get_executor()
    finally:
        close_client(client)


def percentile(values, q: float) -> float:
    """The q-th percentile (numpy's default 'linear' interpolation between order statistics)."""
    return float(np.percentile(np.asarray(values, dtype=float), q))


def summarize(rows: list[dict], metrics=SUMMARY_METRICS, by=("controller",)) -> list[dict]:
    """Distribution of each metric per group (default: per controller, over every scenario).

    One entry per group: the group keys, ``runs``, and per metric ``median``, ``p95``,
    ``worst`` (the maximum) and ``worst_scenario`` (its scenario index, to rerun it).
    Groups keep the order in which they first appear.
    """
    groups: dict[tuple, list[dict]] = {}
    for row in rows:
        groups.setdefault(tuple(row[k] for k in by), []).append(row)
    summary = []
    for key, members in groups.items():
        entry = {**dict(zip(by, key)), "runs": len(members)}
        for metric in metrics:
            values = np.array([r[metric] for r in members], dtype=float)
            worst = int(np.argmax(np.where(np.isnan(values), np.inf, values)))
            entry[metric] = {"median": percentile(values, 50.0),
                             "p95": percentile(values, 95.0),
                             "worst": float(values[worst]),
                             "worst_scenario": members[worst]["scenario"]}
        summary.append(entry)
    return summary


def paired_wins(rows: list[dict], metric: str = "ATE_um") -> dict:
    """Pairwise comparison on the same scenarios (common random numbers).

    ``result["afsmc"]["sgn"]`` is the fraction of scenarios in which afsmc has a smaller
    ``metric`` than sgn (ties count one half).
    """
    by_scenario: dict[int, dict[str, float]] = {}
    for row in rows:
        by_scenario.setdefault(row["scenario"], {})[row["controller"]] = row[metric]
    controllers = list(dict.fromkeys(r["controller"] for r in rows))
    wins = {}
    for a in controllers:
        wins[a] = {}
        for b in controllers:
            if a == b:
                continue
            pairs = [(v[a], v[b]) for v in by_scenario.values() if a in v and b in v]
            score = sum(1.0 if x < y else 0.5 if x == y else 0.0 for x, y in pairs)
            wins[a][b] = score / len(pairs) if pairs else float("nan")
    return wins


def format_paired(wins: dict, metric: str) -> str:
    """A Markdown table of ``paired_wins``: row beats column in this fraction of scenarios."""
    names = list(wins)
    lines = [f"| smaller {metric} than -> | " + " | ".join(names) + " |",
             "|" + "---|" * (len(names) + 1)]
    for a in names:
        cells = ["" if a == b else f"{wins[a][b] * 100:.0f} %" for b in names]
        lines.append(f"| {a} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def format_summary(summary: list[dict], metrics=SUMMARY_METRICS) -> str:
    """A Markdown table: one line per group, median / p95 / worst of each metric."""
    keys = [k for k in summary[0] if k != "runs" and k not in metrics]
    header = "| " + " | ".join(keys) + " | runs | " + " | ".join(
        f"{m} median / p95 / worst" for m in metrics) + " |"
    lines = [header, "|" + "---|" * (len(keys) + 1 + len(metrics))]
    for entry in summary:
        cells = [str(entry[k]) for k in keys] + [str(entry["runs"])]
        cells += [f"{entry[m]['median']:.4g} / {entry[m]['p95']:.4g} / {entry[m]['worst']:.4g}"
                  for m in metrics]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot_sweep(rows: list[dict], path, title: str = "robustness sweep") -> Path:
    """A PNG of the distributions: ATE and TV per controller (boxes: median, quartiles,
    whiskers at p5 and p95), the ECDF of the contour error, and ATE against the mass change."""
    # matplotlib takes ~0.4 s to import: kept off the start of every xystage command
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    controllers = list(dict.fromkeys(r["controller"] for r in rows))
    column = {c: {m: np.array([r[m] for r in rows if r["controller"] == c], dtype=float)
                  for m in ("ATE_um", "TV_A_per_s", "contour_error_um", "mass_change")}
              for c in controllers}
    figure = Figure(figsize=(11, 8), layout="constrained")
    FigureCanvasAgg(figure)
    (ate, tv), (ecdf, scatter) = figure.subplots(2, 2)
    for axes, metric, label in ((ate, "ATE_um", METRIC["ATE_um"].short_label),
                                (tv, "TV_A_per_s", METRIC["TV_A_per_s"].label)):
        axes.boxplot([column[c][metric] for c in controllers], tick_labels=controllers,
                     whis=(5, 95), showfliers=True)
        axes.set_ylabel(label)
        axes.set_yscale("log")
        axes.grid(True, which="both", alpha=0.3)
    ate.set_title("tracking: ATE per controller (box: quartiles, whiskers: p5-p95)",
                  fontsize="medium")
    tv.set_title("chattering: TV of the current command", fontsize="medium")
    ecdf.set_title("contour error: fraction of runs at or below (dashed: p95)",
                   fontsize="medium")
    scatter.set_title("ATE against the true mass (same scenario for every controller)",
                      fontsize="medium")
    for c in controllers:
        values = np.sort(column[c]["contour_error_um"])
        ecdf.step(values, np.arange(1, values.size + 1) / values.size, where="post", label=c)
        scatter.scatter(column[c]["mass_change"] * 100.0, column[c]["ATE_um"], s=8, alpha=0.6,
                        label=c)
    ecdf.set_xlabel(f"mean {METRIC['contour_error_um'].short_label}")
    ecdf.set_ylabel("fraction of runs")
    ecdf.set_xscale("log")
    ecdf.axhline(0.95, color="grey", lw=0.8, ls="--")
    ecdf.legend()
    ecdf.grid(True, which="both", alpha=0.3)
    scatter.set_xlabel("mass change [%]")
    scatter.set_ylabel(METRIC["ATE_um"].short_label)
    scatter.set_yscale("log")
    scatter.legend()
    scatter.grid(True, which="both", alpha=0.3)
    figure.suptitle(f"{title}: {len(rows)} runs")
    path = Path(path)
    figure.savefig(path, dpi=110)
    return path


# --- outputs ----------------------------------------------------------------------------

OUTPUT_NAMES = ("sweep.json", "sweep.png", "summary.md")


def write_outputs(out: Path, document: dict, rows: list[dict], summary_text: str) -> list[Path]:
    """sweep.json, sweep.png and summary.md in ``out`` (new, or an empty folder), all three
    or none: they are written in a temporary folder beside (or inside) ``out`` and put in
    place at the end (``outputs.staged_folder``)."""
    with staged_folder(out) as work:
        write_text_atomic(work / "sweep.json",
                          json.dumps({**document, "cases": rows}, indent=1) + "\n")
        plot_sweep(rows, work / "sweep.png", f"sweep of {document['preset']}")
        write_text_atomic(work / "summary.md", summary_text + "\n")
    return [out / name for name in OUTPUT_NAMES]
