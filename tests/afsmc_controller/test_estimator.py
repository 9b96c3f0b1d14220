"""State estimation (afsmc_controller.estimator): the sampled model, the gain's design
rule, and the observer on the plant core: convergence, noise rejection, mass error, delay."""
import math

import numpy as np
import pytest

from afsmc_controller.controller import controller_step, initial_adaptive_state
from afsmc_controller.estimator import (estimate, initial_estimator_state, observer_gain,
                                        record_input, sampled_model)
from afsmc_controller.parameters import CONTROLLER_PARAMETERS, controller_params
from xy_stage_sim.parameters import AXIS_PARAMETERS
from xy_stage_sim.plant import AxisPlant, V, X, initial_sensor, initial_state, measure, plant_step

TS = 1e-3
MODEL_GAIN, MODEL_DAMPING = 320.0, 100.0 / 3.0      # Kt/M [mm/s^2/A], B/M [1/s] of the x axis


def params(**changes):
    values = {name: spec["default"] for name, spec in CONTROLLER_PARAMETERS.items()}
    values.update(controller="pid_ff", estimator="observer", observer_bandwidth=300.0,
                  model_gain=MODEL_GAIN, model_damping=MODEL_DAMPING, theta_g_initial=320.0,
                  theta_g_floor=32.0)
    values.update(changes)
    return controller_params(values)


def plant(**changes):
    values = {name: spec["default"] for name, spec in AXIS_PARAMETERS.items()
              if name in AxisPlant._fields}
    values.update(noise_seed=3, noise_stream=0)
    values.update(changes)
    return AxisPlant(**values)


def closed_loop(p, axis, seconds=2.0, amplitude=2e-3, period=1.0):
    """pid_ff + estimator on the plant core, tracking a sinusoid: arrays of the true
    position, true velocity, reading, its velocity, estimate (x, v, d) per tick."""
    st, est = initial_adaptive_state(p), initial_estimator_state(p)
    state, sensor = initial_state(0.0), initial_sensor()
    w = 2 * math.pi / period
    rows = []
    for k in range(int(round(seconds / TS))):
        t = k * TS
        ref = (amplitude * math.sin(w * t), amplitude * w * math.cos(w * t),
               -amplitude * w * w * math.sin(w * t))
        y, y_dot = measure(axis, state, sensor, k, TS)
        u, *_, x_hat, v_hat, d_hat = controller_step(p, st, est, y, y_dot, *ref)
        rows.append((state[X], state[V], y, y_dot, x_hat, v_hat, d_hat))
        plant_step(axis, state, u, 0.0, t, TS, 10)
    return np.array(rows)


def open_loop(p, axis, current=1.0, seconds=1.0, ripple=0.0):
    """The plant core driven from rest by a current (``current`` plus a 2 Hz sinusoid of
    amplitude ``ripple``), read by its sensor and estimated: arrays of true x, true v,
    reading, its velocity, estimate (x, v, d)."""
    est, state, sensor = initial_estimator_state(p), initial_state(0.0), initial_sensor()
    rows = []
    for k in range(int(round(seconds / TS))):
        current_k = current + ripple * math.sin(2 * math.pi * 2.0 * k * TS)
        y, y_dot = measure(axis, state, sensor, k, TS)
        x_hat, v_hat, d_hat = estimate(p, est, y, y_dot)
        record_input(p, est, current_k)
        rows.append((state[X], state[V], y, y_dot, x_hat, v_hat, d_hat))
        plant_step(axis, state, current_k, 0.0, k * TS, TS, 10)
    return np.array(rows)


def test_sampled_model_is_the_exact_zoh_discretisation():
    a, b = sampled_model(MODEL_DAMPING, MODEL_GAIN, TS)
    # integrate x' = v, v' = -a v + b u + d finely (RK4) from z0 with u held
    z0, u = np.array([0.3, -2.0, 50.0]), 0.7
    f = np.array([[0.0, 1.0, 0.0], [0.0, -MODEL_DAMPING, 1.0], [0.0, 0.0, 0.0]])
    g = np.array([0.0, MODEL_GAIN * u, 0.0])
    z, h = z0.copy(), TS / 1000
    for _ in range(1000):
        k1 = f @ z + g
        k2 = f @ (z + 0.5 * h * k1) + g
        k3 = f @ (z + 0.5 * h * k2) + g
        k4 = f @ (z + h * k3) + g
        z = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    np.testing.assert_allclose(a @ z0 + b * u, z, rtol=1e-12, atol=1e-14)
    # no damping: the double integrator (with the series branch near a = 0)
    a0, b0 = sampled_model(0.0, 2.0, TS)
    np.testing.assert_allclose(a0, [[1, TS, TS * TS / 2], [0, 1, TS], [0, 0, 1]], rtol=1e-15)
    np.testing.assert_allclose(b0, [TS * TS, 2 * TS, 0.0], rtol=1e-15)
    near = sampled_model(1e-5, 2.0, TS)[0]
    np.testing.assert_allclose(near, sampled_model(1e-3, 2.0, TS)[0], rtol=1e-5)


@pytest.mark.parametrize("bandwidth", [50.0, 300.0, 1000.0])
def test_gain_puts_every_error_eigenvalue_at_the_bandwidth_pole(bandwidth):
    a, _ = sampled_model(MODEL_DAMPING, MODEL_GAIN, TS)
    gain = observer_gain(a, bandwidth, TS)
    error = a - np.outer(gain, a[0])                    # A - L C A
    pole = math.exp(-bandwidth * TS)
    np.testing.assert_allclose(np.poly(error), np.poly([pole] * 3), atol=1e-9)


def test_difference_passes_the_reading_through():
    p = params(estimator="difference")
    est = initial_estimator_state(p)
    assert estimate(p, est, 1.5e-3, -2e-3) == (1.5e-3, -2e-3, 0.0)


def test_estimate_converges_on_the_plant_without_noise():
    axis = plant()                                     # exact sensing: y = x
    rows = open_loop(params(), axis)                   # 1 A: accelerates to ~7 mm/s
    x, v, _, _, x_hat, v_hat, d_hat = rows.T
    settled = slice(300, None)                         # after 0.3 s = 90 time constants
    assert v[-1] > 5e-3
    assert np.abs(x_hat - x)[settled].max() < 1e-10    # [m]
    assert np.abs(v_hat - v)[settled].max() < 1e-4 * v[-1]
    # the disturbance: what the nominal model leaves out, load and friction: -(F_L + F_f)/M
    friction = np.array([axis.load_force + axis.coulomb_friction + (
        axis.static_friction - axis.coulomb_friction) * math.exp(-(w / axis.stribeck_velocity) ** 2)
        for w in v])
    np.testing.assert_allclose(d_hat[settled], -friction[settled] / axis.mass, rtol=1e-3)


def test_observer_rejects_encoder_noise_better_than_the_backward_difference():
    p = params()
    # a speed that varies (4-9 mm/s), so the encoder's steps come irregularly
    clean = open_loop(p, plant(), seconds=2.0, ripple=0.6)
    noisy = open_loop(p, plant(encoder_resolution=1e-7, position_noise=5e-9), seconds=2.0,
                      ripple=0.6)
    np.testing.assert_array_equal(clean[:, :2], noisy[:, :2])   # the same motion, read apart
    settled = slice(300, None)
    # what the sensor's noise does to each velocity: the noisy minus the exact reading's
    exact_difference = np.diff(clean[:, 0], prepend=0.0) / TS
    difference = noisy[settled, 3] - exact_difference[settled]   # backward difference
    observer = noisy[settled, 5] - clean[settled, 5]             # observer
    rms = lambda e: np.sqrt(np.mean(e ** 2))
    assert rms(difference) == pytest.approx(1e-7 * math.sqrt(2 / 12) / TS, rel=0.15)
    assert rms(observer) < rms(difference) / 5                   # measured: 1/7.9
    # and its sample-to-sample steps, what the TV of a command is made of: measured 1/13
    assert np.mean(np.abs(np.diff(observer))) < np.mean(np.abs(np.diff(difference))) / 8
    assert rms(noisy[settled, 4] - noisy[settled, 0]) < 1e-7 / math.sqrt(12)   # [m]


@pytest.mark.parametrize("mass_change", [-0.5, 0.5])
def test_loop_with_observer_stays_stable_with_50_percent_mass_error(mass_change):
    # the true mass 0.5 M or 1.5 M, the observer and the laws on the nominal M
    axis = plant(encoder_resolution=1e-7, position_noise=5e-9, mass_uncertainty=3.0 * mass_change)
    for law in ("pid_ff", "afsmc"):
        p = params(controller=law, k1=100.0, disturbance_bound=780.0, theta_p_initial_scale=1.0,
                   ball_at_initial=True, psi_breakpoint=0.0, psi_zero_width=0.781,
                   psi_slope=4 / 0.781, r1=1e5, r3=1e5, bound_f=3900.0, bound_p=781.0,
                   position_universe=25.0, position_width=6.25, velocity_universe=20.0,
                   velocity_width=5.0)
        rows = closed_loop(p, axis, seconds=4.0)
        x, v, _, _, x_hat, v_hat, _ = rows.T
        error = np.abs(2e-3 * np.sin(2 * np.pi * np.arange(x.size) * TS) - x)
        per_second = [error[i:i + 1000].max() for i in range(0, 4000, 1000)]
        assert np.all(np.isfinite(rows)), law
        # it settles and stays: no growth from one period of the sinusoid to the next
        assert per_second[3] < 1.05 * per_second[2] < 1.1 * per_second[1], (law, per_second)
        assert per_second[3] < 1e-5, law            # [m]; measured 2.5-5.3 um (at reversals)
        assert np.abs(x_hat - x)[1000:].max() < 5e-7, law


@pytest.mark.parametrize("delay", [1, 4])
def test_delay_compensation_estimates_the_present_position(delay):
    axis = plant(measurement_delay=delay)              # exact readings, n samples late
    known = open_loop(params(observer_delay=delay), axis)
    unknown = open_loop(params(observer_delay=0), axis)
    settled = slice(300, None)
    compensated = np.abs(known[:, 4] - known[:, 0])[settled].max()
    lagging = np.abs(unknown[:, 4] - unknown[:, 0])[settled].max()
    assert lagging > 0.9 * delay * TS * known[-1, 1]   # it estimates where the stage was
    assert compensated < 1e-10                          # [m]: and this where it is


def test_record_input_fills_the_ring_in_tick_order():
    p = params(observer_delay=3)
    est = initial_estimator_state(p)
    for k in range(40):
        estimate(p, est, 0.0, 0.0)
        record_input(p, est, float(k))
    assert est.count[0] == 40
    ring = est.inputs.size
    assert [est.inputs[k % ring] for k in range(40 - ring, 40)] == list(range(40 - ring, 40))


def test_estimate_compiled_and_plain_python_agree():
    p = params(observer_delay=2)
    a, b = initial_estimator_state(p), initial_estimator_state(p)
    rng = np.random.default_rng(4)
    for _ in range(30):
        y, u = rng.uniform(-1e-3, 1e-3), rng.uniform(-2, 2)
        assert estimate(p, a, y, 0.0) == estimate.py_func(p, b, y, 0.0)
        record_input(p, a, u)
        record_input.py_func(p, b, u)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
