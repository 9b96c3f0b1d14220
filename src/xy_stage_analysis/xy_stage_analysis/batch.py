"""Batch engine: any contour x controller on the core objects, without ROS.

One case is the loop of design.md §5.7, compiled with numba: at each sample t_k the
sensor is read (``plant.measure``: encoder, seeded noise, delay), each axis controller
estimates its state (``estimator``), computes u_k and adapts, then the stage holds u_k
over one sample while RK4 integrates the plant. The same core functions run in the ROS
nodes, so a graph run reproduces a batch run.

Samples k = 0..n are recorded (n = duration / Ts); the plant is stepped n times.

The engine takes the core objects (``ClosedLoop``: the plant, with its sensing, and the
controller of each axis, Ts and the RK4 sub-steps; a ``Contour`` or a sampled reference).
A preset builds them (``presets.Preset.closed_loop``); ``simulate_reference``,
``contour_reference``, ``run_case`` and ``run_batch`` are the thin entries that take a
preset for the callers that start from one.

The trace has one column table, ``COLUMNS``: ``Column.u_x`` (an ``IntEnum``, also inside
the compiled loop) or ``COLUMN["u_x"]`` is the index of a column, ``column(trace, name)``
one column and ``columns(trace, *names)`` several.
"""
from __future__ import annotations

import enum
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from stage_contract.kernels import njit

from afsmc_controller.controller import (CONTROLLER_NAMES, ControllerParams, controller_step,
                                         initial_adaptive_state)
from afsmc_controller.estimator import initial_estimator_state
from contour_planner.contours import CONTOUR_NAMES, Contour
from contour_planner.paths import sampled
from xy_stage_analysis.metrics import tracking_metrics
from xy_stage_sim.plant import (I, V, X, AxisPlant, SENSOR_SIZE, initial_state, measure,
                                saturate, step_two_axes)

if TYPE_CHECKING:         # for the annotations only: the engine does not depend on presets
    from xy_stage_analysis.presets import Preset

# x, y, vx, vy: the true stage; meas_*: the drive's position reading; u_*: the current
# command i_q*; iq_*: the current the stage holds; s, f^, g^, u_p: the law's internals;
# est_*: the position, velocity and disturbance estimate the law worked on (the reading
# itself, the drive's velocity and 0 with the difference estimator)
COLUMNS = ("t", "ref_x", "ref_y", "x", "y", "vx", "vy", "meas_x", "meas_y",
           "u_x", "u_y", "iq_x", "iq_y", "s_x", "s_y", "f_hat_x", "f_hat_y",
           "g_hat_x", "g_hat_y", "u_p_x", "u_p_y",
           "est_x", "est_y", "est_vx", "est_vy", "est_dx", "est_dy")
Column = enum.IntEnum("Column", [(name, i) for i, name in enumerate(COLUMNS)])
COLUMN = {name: i for i, name in enumerate(COLUMNS)}


def column(trace: np.ndarray, name: str) -> np.ndarray:
    """One column of a trace of ``COLUMNS`` (a view)."""
    return trace[:, COLUMN[name]]


def columns(trace: np.ndarray, *names: str) -> np.ndarray:
    """Columns of a trace of ``COLUMNS``, (rows, len(names)), in the order named: a view
    where they are neighbours in that order (``"ref_x", "ref_y"``), else a copy. (A view
    and a copy hold the same numbers, but numpy's reductions may add them in another
    order; the metrics are taken from views, as they always were.)"""
    indices = [COLUMN[name] for name in names]
    first = indices[0]
    if indices == list(range(first, first + len(indices))):
        return trace[:, first:first + len(indices)]
    return trace[:, indices]


def empty_trace(samples: int, fill: float = 0.0) -> np.ndarray:
    """A trace of ``samples`` rows of ``COLUMNS``, every value ``fill``."""
    return np.full((samples, len(COLUMNS)), fill)


@njit(cache=True, nogil=True)
def simulate(plant_x, plant_y, ctrl_x, ctrl_y, adapt_x, adapt_y, est_x, est_y, state_x,
             state_y, reference, sample_time, substeps, trace):
    """Run one case in place: ``reference`` (n+1, 6) -> ``trace`` (n+1, len(COLUMNS))."""
    samples = reference.shape[0]
    sensor_x = np.zeros(SENSOR_SIZE)
    sensor_y = np.zeros(SENSOR_SIZE)
    carried_x = 0.0     # ideal current source: the current held since t_(k-1), as the
    carried_y = 0.0     # stage reports it (JointState effort / Kt); 0 before the first
    for k in range(samples):
        t = k * sample_time
        meas_x, vel_x = measure(plant_x, state_x, sensor_x, k, sample_time)
        meas_y, vel_y = measure(plant_y, state_y, sensor_y, k, sample_time)
        r = reference[k]
        ux, _, _, sx, fx, gx, px, hx, hvx, hdx = controller_step(
            ctrl_x, adapt_x, est_x, meas_x, vel_x, r[0], r[2], r[4])
        uy, _, _, sy, fy, gy, py, hy, hvy, hdy = controller_step(
            ctrl_y, adapt_y, est_y, meas_y, vel_y, r[1], r[3], r[5])
        row = trace[k]
        row[Column.t] = t
        row[Column.ref_x] = r[0]
        row[Column.ref_y] = r[1]
        row[Column.x] = state_x[X]
        row[Column.y] = state_y[X]
        row[Column.vx] = state_x[V]
        row[Column.vy] = state_y[V]
        row[Column.meas_x] = meas_x
        row[Column.meas_y] = meas_y
        row[Column.u_x] = ux
        row[Column.u_y] = uy
        row[Column.iq_x] = state_x[I] if plant_x.current_loop else carried_x
        row[Column.iq_y] = state_y[I] if plant_y.current_loop else carried_y
        row[Column.s_x] = sx
        row[Column.s_y] = sy
        row[Column.f_hat_x] = fx
        row[Column.f_hat_y] = fy
        row[Column.g_hat_x] = gx
        row[Column.g_hat_y] = gy
        row[Column.u_p_x] = px
        row[Column.u_p_y] = py
        row[Column.est_x] = hx
        row[Column.est_y] = hy
        row[Column.est_vx] = hvx
        row[Column.est_vy] = hvy
        row[Column.est_dx] = hdx
        row[Column.est_dy] = hdy
        carried_x = saturate(ux, plant_x.current_limit)
        carried_y = saturate(uy, plant_y.current_limit)
        if k + 1 < samples:
            step_two_axes(plant_x, plant_y, state_x, state_y, ux, uy, t, sample_time, substeps)


@dataclass(frozen=True)
class ClosedLoop:
    """What one case runs: the true plant of each axis (Eq. 1-6, with its sensing: encoder,
    noise, delay), the controller of each axis (its law, gains and estimator), the sample
    time Ts [s] and the RK4 sub-steps of the plant per sample."""

    plant_x: AxisPlant
    plant_y: AxisPlant
    controller_x: ControllerParams
    controller_y: ControllerParams
    sample_time: float
    substeps: int

    @property
    def law(self) -> str:
        """The law of the x controller, by name (``CONTROLLER_NAMES``)."""
        return CONTROLLER_NAMES[self.controller_x.law]


def simulate_loop(loop: ClosedLoop, reference: np.ndarray) -> np.ndarray:
    """Run ``reference`` ((n+1, 6): y_m, y_m', y_m'' of x and y at t_k) through ``loop``
    from rest at the reference's start; returns the trace (n+1, len(COLUMNS))."""
    ctrl_x, ctrl_y = loop.controller_x, loop.controller_y
    state_x, state_y = initial_state(reference[0, 0]), initial_state(reference[0, 1])
    trace = empty_trace(reference.shape[0])
    simulate(loop.plant_x, loop.plant_y, ctrl_x, ctrl_y, initial_adaptive_state(ctrl_x),
             initial_adaptive_state(ctrl_y), initial_estimator_state(ctrl_x),
             initial_estimator_state(ctrl_y), state_x, state_y,
             np.ascontiguousarray(reference, dtype=np.float64), loop.sample_time,
             loop.substeps, trace)
    return trace


def sampled_reference(contour: Contour, sample_time: float) -> np.ndarray:
    """The reference (n+1, 6) of ``contour`` (or of a toolpath: its table) at t_k = k Ts,
    k = 0..n, n = duration / Ts (``paths.sampled``, as the planner streams it)."""
    return sampled(contour, sample_time)


def trace_metrics(trace: np.ndarray, sample_time: float, contour=None) -> dict:
    """The metrics of ``tracking_metrics`` for a trace of ``COLUMNS``."""
    return tracking_metrics(columns(trace, "ref_x", "ref_y"), columns(trace, "x", "y"),
                            columns(trace, "u_x", "u_y"), sample_time, contour)


def run_contour(loop: ClosedLoop, contour: Contour) -> tuple[np.ndarray, dict]:
    """Simulate ``contour`` on ``loop``: its trace and its metrics."""
    trace = simulate_loop(loop, sampled_reference(contour, loop.sample_time))
    return trace, trace_metrics(trace, loop.sample_time, contour)


@dataclass
class CaseResult:
    """One simulated case: its trace (columns of ``COLUMNS``) and its metrics."""

    preset: str
    contour: str
    controller: str
    trace: np.ndarray
    metrics: dict

    def column(self, name: str) -> np.ndarray:
        return column(self.trace, name)


# --- from a preset: the thin entries for callers that start from one ---------------------

def simulate_reference(preset: Preset, reference: np.ndarray, controller: str,
                       plant_x: AxisPlant | None = None, plant_y: AxisPlant | None = None
                       ) -> np.ndarray:
    """``simulate_loop`` on the preset's closed loop with ``controller`` on both axes.

    The plants default to the preset's; pass others (``AxisPlant._replace``) for a
    what-if, e.g. a robustness sweep. The controllers always come from the preset.
    """
    return simulate_loop(preset.closed_loop(controller, plant_x, plant_y), reference)


def contour_reference(preset: Preset, contour: str) -> tuple[np.ndarray, Contour]:
    """The sampled reference (n+1, 6) of one contour of the preset, and the contour."""
    path = preset.contour(contour)
    return sampled_reference(path, preset.sample_time), path


def run_case(preset: Preset, contour: str, controller: str,
             plant_x: AxisPlant | None = None, plant_y: AxisPlant | None = None) -> CaseResult:
    """Simulate one contour of the preset with one controller law on both axes."""
    trace, metrics = run_contour(preset.closed_loop(controller, plant_x, plant_y),
                                 preset.contour(contour))
    return CaseResult(preset.name, contour, controller, trace, metrics)


def run_batch(preset: Preset, contours=CONTOUR_NAMES, controllers=CONTROLLER_NAMES,
              progress=None) -> tuple[list[CaseResult], float]:
    """Every contour x controller; returns the results and the wall time [s]. Every
    contour and controller is checked (``PresetError``) before the first case runs."""
    for contour in contours:
        preset.contour(contour)
    for controller in controllers:
        preset.controller("x", controller)
    start = time.perf_counter()
    results = []
    for contour in contours:
        for controller in controllers:
            results.append(run_case(preset, contour, controller))
            if progress:
                progress(len(results), len(contours) * len(controllers))
    return results, time.perf_counter() - start
