"""Batch engine: any contour x controller x preset on the core objects, without ROS.

One case is the loop of design.md §5.7, compiled with numba: at each sample t_k the
sensor is read (``plant.measure``: encoder, seeded noise, delay), each axis controller
estimates its state (``estimator``), computes u_k and adapts, then the stage holds u_k
over one sample while RK4 integrates the plant. The same core functions run in the ROS
nodes, so a graph run reproduces a batch run.

Samples k = 0..n are recorded (n = duration / Ts); the plant is stepped n times.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from stage_contract.kernels import njit

from afsmc_controller.controller import (CONTROLLER_NAMES, controller_step,
                                         initial_adaptive_state)
from afsmc_controller.estimator import initial_estimator_state
from contour_planner.contours import CONTOUR_NAMES
from xy_stage_analysis.metrics import tracking_metrics
from xy_stage_analysis.presets import Preset
from xy_stage_sim.plant import (I, V, X, AxisPlant, SENSOR_SIZE, initial_state, measure,
                                saturate, step_two_axes)

# x, y, vx, vy: the true stage; meas_*: the drive's position reading; est_*: the position,
# velocity and disturbance estimate the law worked on (the reading itself, the drive's
# velocity and 0 with the difference estimator)
COLUMNS = ("t", "ref_x", "ref_y", "x", "y", "vx", "vy", "meas_x", "meas_y",
           "u_x", "u_y", "iq_x", "iq_y", "s_x", "s_y", "f_hat_x", "f_hat_y",
           "g_hat_x", "g_hat_y", "u_p_x", "u_p_y",
           "est_x", "est_y", "est_vx", "est_vy", "est_dx", "est_dy")
COLUMN = {name: i for i, name in enumerate(COLUMNS)}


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
        row[0] = t
        row[1] = r[0]
        row[2] = r[1]
        row[3] = state_x[X]
        row[4] = state_y[X]
        row[5] = state_x[V]
        row[6] = state_y[V]
        row[7] = meas_x
        row[8] = meas_y
        row[9] = ux
        row[10] = uy
        row[11] = state_x[I] if plant_x.current_loop else carried_x
        row[12] = state_y[I] if plant_y.current_loop else carried_y
        row[13] = sx
        row[14] = sy
        row[15] = fx
        row[16] = fy
        row[17] = gx
        row[18] = gy
        row[19] = px
        row[20] = py
        row[21] = hx
        row[22] = hy
        row[23] = hvx
        row[24] = hvy
        row[25] = hdx
        row[26] = hdy
        carried_x = saturate(ux, plant_x.current_limit)
        carried_y = saturate(uy, plant_y.current_limit)
        if k + 1 < samples:
            step_two_axes(plant_x, plant_y, state_x, state_y, ux, uy, t, sample_time, substeps)


@dataclass
class CaseResult:
    """One simulated case: its trace (columns of ``COLUMNS``) and its metrics."""

    preset: str
    contour: str
    controller: str
    trace: np.ndarray
    metrics: dict

    def column(self, name: str) -> np.ndarray:
        return self.trace[:, COLUMN[name]]


def simulate_reference(preset: Preset, reference: np.ndarray, controller: str,
                       plant_x: AxisPlant | None = None, plant_y: AxisPlant | None = None
                       ) -> np.ndarray:
    """Run ``reference`` ((n+1, 6): y_m, y_m', y_m'' of x and y at t_k) through one
    controller law on both axes; returns the trace (n+1, len(COLUMNS)).

    The plants default to the preset's; pass others (``AxisPlant._replace``) for a
    what-if, e.g. a robustness sweep. The controllers always come from the preset.
    """
    plant_x = preset.plant("x") if plant_x is None else plant_x
    plant_y = preset.plant("y") if plant_y is None else plant_y
    ctrl_x, ctrl_y = preset.controller("x", controller), preset.controller("y", controller)
    state_x, state_y = initial_state(reference[0, 0]), initial_state(reference[0, 1])
    trace = np.zeros((reference.shape[0], len(COLUMNS)))
    simulate(plant_x, plant_y, ctrl_x, ctrl_y, initial_adaptive_state(ctrl_x),
             initial_adaptive_state(ctrl_y), initial_estimator_state(ctrl_x),
             initial_estimator_state(ctrl_y), state_x, state_y,
             np.ascontiguousarray(reference, dtype=np.float64), preset.sample_time,
             preset.substeps, trace)
    return trace


def trace_metrics(trace: np.ndarray, sample_time: float, contour=None) -> dict:
    """The metrics of ``tracking_metrics`` for a trace of ``COLUMNS``."""
    return tracking_metrics(trace[:, 1:3], trace[:, 3:5], trace[:, 9:11], sample_time, contour)


def contour_reference(preset: Preset, contour: str) -> tuple[np.ndarray, object]:
    """The sampled reference (n+1, 6) of one contour of the preset, and the contour."""
    path = preset.contour(contour)
    ts = preset.sample_time
    samples = int(round(path.duration / ts)) + 1
    return path.sample(np.arange(samples) * ts), path


def run_case(preset: Preset, contour: str, controller: str,
             plant_x: AxisPlant | None = None, plant_y: AxisPlant | None = None) -> CaseResult:
    """Simulate one contour with one controller law on both axes."""
    reference, path = contour_reference(preset, contour)
    trace = simulate_reference(preset, reference, controller, plant_x, plant_y)
    return CaseResult(preset.name, contour, controller, trace,
                      trace_metrics(trace, preset.sample_time, path))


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
