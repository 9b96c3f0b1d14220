"""Plant core against analytic results (Eq. 1-6 and design.md §5.7)."""
import math

import numpy as np
import pytest

from xy_stage_sim.plant import (I, MAX_MEASUREMENT_DELAY, STUCK, V, X, AxisPlant,
                                counter_gaussian, counter_uniform, encoder_position,
                                exact_sensing, initial_sensor, initial_state, measure,
                                plant_step, sensor_reading, stribeck_friction)
from xy_stage_sim.parameters import AXIS_PARAMETERS, axis_plant, stage_parameter_schema

TS = 1e-3


def make_plant(**changes) -> AxisPlant:
    values = {name: spec["default"] for name, spec in AXIS_PARAMETERS.items()
              if name in AxisPlant._fields}
    values.update(noise_seed=0, noise_stream=0)
    values.update(changes)
    return AxisPlant(**values)


def run(plant, current, seconds, state=None, substeps=10):
    state = initial_state(0.0) if state is None else state
    for k in range(int(round(seconds / TS))):
        plant_step(plant, state, current, 0.0, k * TS, TS, substeps)
    return state


def test_stribeck_friction_matches_eq_2():
    v = 0.004
    expected = 0.15 + (0.24 - 0.15) * math.exp(-(v / 0.01) ** 2) + 2.0 * v
    assert stribeck_friction(v, 0.15, 0.24, 0.01, 2.0, 1.0) == pytest.approx(expected, rel=1e-15)
    assert stribeck_friction(0.0, 0.15, 0.24, 0.01, 0.0, -1.0) == -0.24


def test_terminal_velocity_under_constant_force():
    plant = make_plant()
    current = 2.0
    state = run(plant, current, 1.0)   # M/B = 30 ms: 1 s is ~33 time constants

    def net_force(v):
        return (plant.force_constant * current - plant.viscous * v - plant.load_force
                - stribeck_friction(v, plant.coulomb_friction, plant.static_friction,
                                    plant.stribeck_velocity, 0.0, 1.0))

    low, high = 1e-9, 1.0
    for _ in range(200):   # the root of the steady-state force balance
        mid = 0.5 * (low + high)
        low, high = (mid, high) if net_force(mid) > 0 else (low, mid)
    assert state[V] == pytest.approx(low, rel=1e-9)
    assert state[STUCK] == 0.0


@pytest.mark.parametrize("applied", [0.0, 0.2, -0.2, 0.2399, -0.2399])
def test_no_motion_while_applied_force_is_below_static_friction(applied):
    plant = make_plant()
    current = (applied + plant.load_force) / plant.force_constant   # Kt i - F_L = applied
    state = run(plant, current, 1.0, initial_state(0.01))
    assert state[X] == 0.01 and state[V] == 0.0 and state[STUCK] == 1.0


def test_breakaway_just_above_static_friction():
    plant = make_plant()
    current = (0.2401 + plant.load_force) / plant.force_constant
    state = run(plant, current, 0.05)
    assert state[V] > 0.0 and state[X] > 0.0


def test_stopping_distance_without_stribeck_hump():
    # F_S = F_C: M v' = -B v - F0 with F0 = F_L + F_C, from v0 with no current.
    plant = make_plant(static_friction=0.15, coulomb_friction=0.15)
    v0, m, b = 0.02, plant.mass, plant.viscous
    f0 = plant.load_force + plant.coulomb_friction
    state = initial_state(0.0)
    state[V], state[STUCK] = v0, 0.0
    state = run(plant, 0.0, 0.5, state)
    distance = (m / b) * (v0 - (f0 / b) * math.log(1.0 + b * v0 / f0))
    assert state[V] == 0.0 and state[STUCK] == 1.0
    assert state[X] == pytest.approx(distance, rel=1e-6)


def test_reversal_stops_then_sticks_under_load():
    # moving towards -x with no current: the load F_L (towards -x) is below F_S, so it stops
    plant = make_plant()
    state = initial_state(0.0)
    state[V], state[STUCK] = -0.01, 0.0
    state = run(plant, 0.0, 0.3, state)
    assert state[V] == 0.0 and state[STUCK] == 1.0 and state[X] < 0.0


def test_current_loop_step_response_is_first_order():
    # PI with K_p = L w_c, K_i = R w_c cancels the R-L pole: i(t) = i* (1 - e^{-w_c t})
    plant = make_plant(current_loop=True, static_friction=1e3, coulomb_friction=1e3)
    state = initial_state(0.0)
    w_c = 2 * math.pi * plant.current_bandwidth
    h = TS / 100
    for k in range(1, 401):
        plant_step(plant, state, 1.0, 0.0, 0.0, h, 1)
        assert state[I] == pytest.approx(1.0 - math.exp(-w_c * k * h), abs=2e-6)
    assert state[X] == 0.0


def test_current_loop_saturates_voltage():
    plant = make_plant(current_loop=True, voltage_limit=1.0, static_friction=1e3,
                       coulomb_friction=1e3)
    state = run(plant, 5.0, 0.002)
    # |di/dt| <= (V_max - R i)/L: from 0, after 2 ms at most V_max/R (1 - e^{-R t/L})
    bound = 1.0 / plant.resistance * (1 - math.exp(-plant.resistance * 0.002 / plant.inductance))
    assert 0.0 < state[I] <= bound + 1e-9


def test_rk4_converges_at_fourth_order_on_smooth_motion():
    plant = make_plant(current_loop=True)   # sliding all the way: a smooth ODE
    start = initial_state(0.0)
    start[V], start[STUCK] = 0.02, 0.0

    def final(substeps):
        return run(plant, 1.5, 0.05, start.copy(), substeps)[[X, V, I]]

    exact = final(256)
    errors = [np.abs(final(n) - exact).max() for n in (4, 8, 16)]
    assert errors[0] > errors[1] > errors[2]
    assert errors[0] / errors[1] > 10.0 and errors[1] / errors[2] > 10.0


def test_stick_slip_converges_when_substeps_grow():
    plant = make_plant()
    def final(substeps):
        state = initial_state(0.0)
        for k in range(300):   # a current that reverses: stops, sticks and breakaways
            current = 0.6 * math.sin(2 * math.pi * 5 * k * TS)
            plant_step(plant, state, current, 0.0, k * TS, TS, substeps)
        return state[X]
    exact = final(400)
    errors = [abs(final(n) - exact) for n in (5, 10, 20, 40)]
    assert all(a > b for a, b in zip(errors, errors[1:]))
    assert errors[-1] < 1e-3 * abs(exact)


def test_current_limit_clips_the_command():
    limited = run(make_plant(current_limit=1.0), 5.0, 0.2)
    reference = run(make_plant(), 1.0, 0.2)
    assert limited[V] == reference[V] and limited[X] == reference[X]


def test_mass_uncertainty_changes_the_dynamics():
    nominal = run(make_plant(), 2.0, 0.01)
    heavier = run(make_plant(mass_uncertainty=3.0), 2.0, 0.01)
    assert 0.0 < heavier[V] < nominal[V]


def test_cross_coupling_and_disturbance_add_force():
    plant = make_plant(cross_coupling=0.5)
    state = initial_state(0.0)
    for k in range(100):   # no own current; the other axis pushes with 1 N: 0.5 N > F_L + F_S
        plant_step(plant, state, 0.0, 1.0, k * TS, TS, 10)
    assert state[X] > 0.0
    pushed = run(make_plant(disturbance_force=-1.0), 0.0, 0.05)
    assert pushed[X] < 0.0


def test_encoder_quantises_position_and_differences_velocity():
    plant = make_plant(encoder_resolution=1e-6)
    assert encoder_position(plant, 1.2345678e-3) == pytest.approx(1.235e-3, abs=1e-15)
    sensor = initial_sensor()
    first, v0 = measure(plant, initial_state(1.9996e-3), sensor, 0, TS)
    assert first == pytest.approx(2.0e-3, abs=1e-15) and v0 == 0.0     # tick 0: at rest
    position, velocity = measure(plant, initial_state(2.0006e-3), sensor, 1, TS)
    assert position == pytest.approx(2.001e-3, abs=1e-15)
    assert velocity == pytest.approx(1e-6 / TS, rel=1e-9)
    exact = make_plant()
    state = initial_state(2.0004e-3)
    state[V] = 0.0123
    assert exact_sensing(exact) and not exact_sensing(plant)
    assert measure(exact, state, initial_sensor(), 5, TS) == (state[X], state[V])


def positions_read(plant, positions):
    """The (position, velocity) readings of ``positions`` at ticks 0, 1, 2, ..."""
    sensor = initial_sensor()
    readings = []
    for k, x in enumerate(positions):
        readings.append(measure(plant, initial_state(x), sensor, k, TS))
    return np.array(readings)


def test_counter_noise_is_standard_normal_white_and_keyed():
    n = np.array([counter_gaussian(3, 0, k) for k in range(40000)])
    assert abs(n.mean()) < 4.0 / math.sqrt(n.size)
    assert abs(n.std() - 1.0) < 4.0 / math.sqrt(2 * n.size)
    assert abs(np.corrcoef(n[1:], n[:-1])[0, 1]) < 4.0 / math.sqrt(n.size)
    other_axis = np.array([counter_gaussian(3, 1, k) for k in range(40000)])
    other_seed = np.array([counter_gaussian(4, 0, k) for k in range(40000)])
    for other in (other_axis, other_seed):
        assert abs(np.corrcoef(n, other)[0, 1]) < 4.0 / math.sqrt(n.size)
    # a pure function of its keys: the same number whenever and wherever it is drawn
    assert counter_gaussian(3, 0, 12345) == n[12345]
    for key in ((0, 0, 0, 0), (2**31 - 1, 1, 2**40 + 7, 1), (9, 1, 10**9, 0)):
        assert counter_uniform(*key) == counter_uniform.py_func(*key)
        assert 0.0 < counter_uniform(*key) < 1.0


def test_position_noise_has_the_given_rms_and_is_seeded():
    sigma = 5e-9
    plant = make_plant(position_noise=sigma, noise_seed=11)
    readings = positions_read(plant, np.full(20000, 1e-3))[:, 0]
    error = readings - 1e-3
    assert np.std(error) == pytest.approx(sigma, rel=0.05)
    assert abs(np.mean(error)) < 4 * sigma / math.sqrt(error.size)
    np.testing.assert_array_equal(readings, positions_read(plant, np.full(20000, 1e-3))[:, 0])
    again = positions_read(plant._replace(noise_seed=12), np.full(200, 1e-3))[:, 0]
    assert not np.array_equal(again, readings[:200])
    y_axis = positions_read(plant._replace(noise_stream=1), np.full(200, 1e-3))[:, 0]
    assert not np.array_equal(y_axis, readings[:200])
    # noise first, then the encoder: every reading is a whole number of encoder steps
    coarse = make_plant(position_noise=3e-8, encoder_resolution=1e-7, noise_seed=11)
    steps = positions_read(coarse, np.full(500, 1.23e-3))[:, 0] / 1e-7
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-6)
    assert len(set(np.round(steps))) > 1


@pytest.mark.parametrize("delay", [0, 1, 3, MAX_MEASUREMENT_DELAY])
def test_transport_delay_reports_the_reading_of_d_samples_ago(delay):
    plant = make_plant(measurement_delay=delay, encoder_resolution=1e-9, position_noise=1e-9,
                       noise_seed=5)
    positions = 1e-3 * np.sin(np.arange(120) * 0.05)
    raw = np.array([sensor_reading(plant, x, k) for k, x in enumerate(positions)])
    readings = positions_read(plant, positions)
    expected = np.concatenate([np.full(delay, raw[0]), raw[:raw.size - delay]])
    np.testing.assert_array_equal(readings[:, 0], expected)
    np.testing.assert_allclose(readings[:, 1], np.diff(expected, prepend=expected[0]) / TS,
                               rtol=1e-12, atol=1e-12)


def test_sensing_parameters_reach_the_plant():
    schema = stage_parameter_schema()
    values = {name: spec["default"] for name, spec in schema.items()}
    values.update({"noise_seed": 42, "y.position_noise": 2e-9, "y.measurement_delay": 2})
    x, y = axis_plant(values, "x"), axis_plant(values, "y")
    assert (x.noise_seed, x.noise_stream, y.noise_seed, y.noise_stream) == (42, 0, 42, 1)
    assert (y.position_noise, y.measurement_delay) == (2e-9, 2) and exact_sensing(x)
    assert schema["x.measurement_delay"]["range"] == (0, MAX_MEASUREMENT_DELAY)


def test_sensing_compiled_and_plain_python_agree():
    plant = make_plant(encoder_resolution=1e-7, position_noise=4e-9, measurement_delay=2,
                       noise_seed=8, noise_stream=1)
    a, b = initial_sensor(), initial_sensor()
    for k in range(60):
        state = initial_state(1e-3 * math.cos(0.1 * k))
        assert measure(plant, state, a, k, TS) == measure.py_func(plant, state, b, k, TS)
    np.testing.assert_array_equal(a, b)


def test_numba_and_plain_python_agree():
    plant = make_plant(current_loop=True)
    a, b = initial_state(0.0), initial_state(0.0)
    for k in range(50):
        current = 1.0 * math.sin(2 * math.pi * 10 * k * TS)
        plant_step(plant, a, current, 0.0, k * TS, TS, 10)
        plant_step.py_func(plant, b, current, 0.0, k * TS, TS, 10)
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-15)
