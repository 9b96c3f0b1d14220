"""Controller core against its equations (Eq. 11-25, design.md §5.2-5.5)."""

import numpy as np
import pytest

from afsmc_controller.controller import (AFSMC, CONTROLLER_NAMES, LAW, LAWS, PID_FF, SAT,
                                         SAT_PHI, SGN, AdaptiveState, ControllerParams,
                                         adapt, control_step, controller_step, eta_delta,
                                         initial_adaptive_state, project_onto_ball,
                                         theta_norms)
from afsmc_controller.estimator import initial_estimator_state
from afsmc_controller.fuzzy import fuzzy_basis, switching_basis
from afsmc_controller.parameters import CONTROLLER_PARAMETERS, controller_params

RNG = np.random.default_rng(20261212)


def params(**changes) -> ControllerParams:
    values = {name: spec["default"] for name, spec in CONTROLLER_PARAMETERS.items()}
    values.update(dict(theta_g_initial=320.0, theta_g_floor=32.0, disturbance_bound=780.0,
                       theta_p_initial_scale=1.0, ball_at_initial=True))
    values.update(changes)
    return controller_params(values)


def random_measurement():
    x, v = RNG.uniform(-0.03, 0.03), RNG.uniform(-0.03, 0.03)
    return x, v, x + RNG.uniform(-1e-4, 1e-4), v + RNG.uniform(-1e-3, 1e-3), RNG.uniform(-0.1, 0.1)


@pytest.mark.parametrize("law", ["sgn", "sat", "sat_phi", "afsmc"])
def test_sliding_condition_holds_when_f_and_g_are_known(law):
    # plant x'' = f + g u with f, g constant; theta_f = f, theta_g = g and no adaptation,
    # so f^ = f and g^ = g exactly (sum xi = 1): the law of Eq. 14 gives s s' <= -eta |s|.
    f, g = -250.0, 320.0   # [mm/s^2], [mm/s^2/A]
    p = params(controller=law, r1=0.0, r2=0.0, r3=0.0, current_limit=1e9, eta=1.0)
    for _ in range(200):
        st = initial_adaptive_state(p)
        st.theta_f[:] = f
        st.theta_g[:] = g
        x, v, ym, vm, am = random_measurement()
        u, e, e_dot, s, f_hat, g_hat, u_p = control_step(p, st, x, v, ym, vm, am)
        assert f_hat == pytest.approx(f) and g_hat == pytest.approx(g)
        accel = f + g * u                                  # x'' [mm/s^2]
        s_dot = -p.k1 * e_dot - am / p.length_unit + accel  # Eq. 13
        assert s_dot == pytest.approx(-u_p, abs=1e-9 * (1 + abs(u_p)))
        if (law != "sat" or abs(s) >= p.boundary_layer) and \
                (law != "sat_phi" or abs(s) >= p.phi_boundary_layer):
            if law != "afsmc" or abs(s) > 6.0:             # the fuzzy switch saturates only far out
                assert s * s_dot <= -p.eta * abs(s) + 1e-9


def test_surface_and_equivalent_control_match_eq_11_and_18():
    p = params(controller="sgn", r1=0.0, r2=0.0)
    st = initial_adaptive_state(p)
    x, v, ym, vm, am = 0.001, 0.002, 0.00105, 0.0021, 0.05
    u, e, e_dot, s, f_hat, g_hat, u_p = control_step(p, st, x, v, ym, vm, am)
    assert e == pytest.approx(0.05) and e_dot == pytest.approx(0.1)        # mm, mm/s
    assert s == pytest.approx(-(10.0 * 0.05 + 0.1))
    assert u_p == eta_delta(p) * -1.0
    assert u == pytest.approx((0.0 + 10.0 * 0.1 + 50.0 + eta_delta(p)) / 320.0)


def test_printed_equivalent_term_uses_e():
    p = params(controller="sgn", r1=0.0, r2=0.0, use_error_in_equivalent=True)
    st = initial_adaptive_state(p)
    u, e, e_dot, *_ = control_step(p, st, 0.0, 0.0, 0.0001, 0.0, 0.0)
    assert u == pytest.approx((10.0 * e + eta_delta(p)) / 320.0)


def test_sat_is_linear_inside_the_boundary_layer():
    p = params(controller="sat", r1=0.0, r2=0.0)
    st = initial_adaptive_state(p)
    *_, s, _, _, u_p = control_step(p, st, 0.0, 0.0, 0.0, 0.00001, 0.0)   # s = -0.01 mm/s
    assert u_p == pytest.approx(eta_delta(p) * s / p.boundary_layer)


def test_sat_phi_uses_afsmcs_boundary_layer():
    p = params(controller="sat_phi", r1=0.0, r2=0.0, phi_boundary_layer=0.781)
    *_, s, _, _, u_p = control_step(p, initial_adaptive_state(p), 0.0, 0.0, 0.0, 0.0002, 0.0)
    assert s == pytest.approx(-0.2) and u_p == pytest.approx(eta_delta(p) * s / 0.781)
    # the tuned switch (b = 0, ZO width Phi, slope 4/Phi) has sat_phi's slope at s = 0
    phi = 0.781
    afsmc = params(controller="afsmc", r1=0.0, r2=0.0, r3=0.0, psi_breakpoint=0.0,
                   psi_zero_width=phi, psi_slope=4.0 / phi)
    tiny = 1e-6
    *_, u_p_afsmc = control_step(afsmc, initial_adaptive_state(afsmc), 0.0, 0.0, 0.0,
                                 -tiny * 1e-3, 0.0)
    assert u_p_afsmc / tiny == pytest.approx(eta_delta(afsmc) / phi, rel=1e-6)


def pid(**changes):
    return params(controller="pid_ff", position_bandwidth=100.0, velocity_bandwidth=400.0,
                  velocity_integral_corner=100.0, model_gain=320.0, **changes)


def test_pid_ff_is_a_cascade_with_feed_forward():
    p = pid()
    st = initial_adaptive_state(p)
    x, v, ym, vm, am = 0.001, 0.002, 0.00101, 0.0025, 0.03      # e = 0.01 mm, e' = 0.5 mm/s
    u, e, e_dot, s, f_hat, g_hat, u_p = control_step(p, st, x, v, ym, vm, am)
    e_v = 0.5 + 100.0 * 0.01                                     # v_cmd - v [mm/s]
    assert (e, e_dot, s) == pytest.approx((0.01, 0.5, -e_v))
    assert u_p == pytest.approx(400.0 * e_v)                     # integral still 0
    assert u == pytest.approx((30.0 + 400.0 * e_v) / 320.0)      # a_ref + PI, over Kt/M
    assert st.integral[0] == pytest.approx(1e-3 * e_v)           # one Euler step
    u2, *_ = control_step(p, st, x, v, ym, vm, am)
    assert u2 == pytest.approx((30.0 + 400.0 * (e_v + 100.0 * 1e-3 * e_v)) / 320.0)
    assert np.all(st.theta_f == 0.0) and np.all(st.theta_g == p.theta_g_initial)   # no adaptation


def test_pid_ff_holds_its_integral_at_the_current_limit():
    p = pid(current_limit=0.5)
    st = initial_adaptive_state(p)
    for _ in range(50):          # 1 mm behind: the demand is far beyond 0.5 A
        u, *_ = control_step(p, st, 0.0, 0.0, 0.001, 0.0, 0.0)
        assert u == 0.5
    assert st.integral[0] == 0.0
    u, *_ = control_step(p, st, 0.0, 0.0, -0.001, 0.0, 0.0)      # saturated the other way
    assert u == -0.5 and st.integral[0] == 0.0
    u, *_ = control_step(p, st, 0.0, 0.0, 1e-6, 0.0, 0.0)        # inside the limit: integrates
    assert 0.0 < u < 0.5 and st.integral[0] > 0.0


def test_pid_ff_tracks_a_ramp_on_a_mass_with_friction():
    # x'' = b u - a x' + d with a wrong d: the integral removes the steady error
    p, b, a, d = pid(), 320.0, 33.3, -150.0
    st = initial_adaptive_state(p)
    x = v = 0.0
    ts = p.sample_time
    for k in range(3000):
        t = k * ts
        u, *_ = control_step(p, st, x * 1e-3, v * 1e-3, 10.0 * t * 1e-3, 10.0 * 1e-3, 0.0)
        for _ in range(10):
            acc = b * u - a * v + d
            x, v = x + 0.1 * ts * v, v + 0.1 * ts * acc
    assert abs(10.0 * 3000 * ts - x) < 1e-3            # [mm]: below a micrometre


@pytest.mark.parametrize("law", CONTROLLER_NAMES)
def test_controller_step_is_estimate_then_law(law):
    p = params(controller=law)
    a, b = initial_adaptive_state(p), initial_adaptive_state(p)
    est = initial_estimator_state(p)
    for _ in range(5):
        m = random_measurement()
        whole = controller_step(p, a, est, *m)
        assert whole[:7] == control_step(p, b, *m)    # difference: the reading as it is
        assert whole[7:] == (m[0], m[1], 0.0)
    assert est.count[0] == 5 and est.inputs[4] == whole[0]


def test_afsmc_switch_starts_at_the_minimiser_of_eq_28():
    p = params(controller="afsmc")
    st = initial_adaptive_state(p)
    np.testing.assert_allclose(st.theta_p, eta_delta(p) * np.array([-1.0, 0.0, 1.0]))
    *_, s, _, _, u_p = control_step(p, initial_adaptive_state(p), 0.0, 0.0, 0.0, -0.02, 0.0)
    assert s == pytest.approx(20.0) and u_p == pytest.approx(eta_delta(p), rel=1e-6)


def test_current_limit_bounds_the_output():
    p = params(controller="sgn", current_limit=0.5)
    u, *_ = control_step(p, initial_adaptive_state(p), 0.0, 0.0, 0.01, 0.0, 0.0)
    assert u == 0.5


def test_adaptive_laws_are_one_euler_step_of_eq_19_to_21():
    p = params(controller="afsmc", bound_f=1e9, bound_g=1e9, bound_p=1e9)
    st = initial_adaptive_state(p)
    before = [a.copy() for a in st[:3]]
    x, v, ym, vm, am = 0.0001, 0.0002, 0.0003, 0.0001, 0.0
    u, e, e_dot, s, *_ = control_step(p, st, x, v, ym, vm, am)
    xi = fuzzy_basis(x / 1e-3, v / 1e-3, p.position_universe, p.position_width,
                     p.velocity_universe, p.velocity_width, True)
    psi = switching_basis(s, 5.0, 3.0, 1.0, False)
    ts = p.sample_time
    np.testing.assert_allclose(st.theta_f - before[0], ts * p.r1 * s * xi, rtol=1e-12, atol=1e-30)
    np.testing.assert_allclose(st.theta_g - before[1], ts * p.r2 * s * xi * u, rtol=1e-9,
                               atol=1e-12)   # theta_g ~ 320: differences lose ~1e-13
    np.testing.assert_allclose(st.theta_p - before[2], ts * p.r3 * s * psi, rtol=1e-9,
                               atol=1e-12)


def test_adaptation_cancels_the_lyapunov_cross_terms():
    # Eq. 35: with phi = theta* - theta, s phi' xi + (1/r1) phi' phi_dot = 0 when
    # phi_dot = -theta_dot = -r1 s xi; likewise for theta_g (with u) and theta_p.
    p = params(controller="afsmc", bound_f=1e9, bound_g=1e9, bound_p=1e9,
               theta_g_initial=1.0, theta_g_floor=1e-6, theta_p_initial_scale=0.0)
    for _ in range(50):
        st = initial_adaptive_state(p)
        star_f, star_g, star_p = RNG.normal(size=(3, 25))[0], 1 + RNG.normal(size=25), RNG.normal(size=3)
        before = [a.copy() for a in st[:3]]
        x, v, ym, vm, am = random_measurement()
        u, e, e_dot, s, *_ = control_step(p, st, x, v, ym, vm, am)
        xi = fuzzy_basis(x / 1e-3, v / 1e-3, p.position_universe, p.position_width,
                         p.velocity_universe, p.velocity_width, True)
        psi = switching_basis(s, 5.0, 3.0, 1.0, False)
        ts = p.sample_time
        for star, old, new, rate, regressor in (
                (star_f, before[0], st.theta_f, p.r1, xi),
                (star_g, before[1], st.theta_g, p.r2, xi * u),
                (star_p, before[2], st.theta_p, p.r3, psi)):
            phi = star - old
            phi_dot = -(new - old) / ts
            first, second = s * phi @ regressor, phi @ phi_dot / rate
            assert first + second == pytest.approx(0.0, abs=1e-9 * (1e-12 + abs(first)))


def test_lagging_axis_pushes_harder_after_adaptation():
    p = params(controller="sgn")
    st = initial_adaptive_state(p)
    u_first, *_ = control_step(p, st, 0.0, 0.0, 0.0001, 0.0, 0.0)
    for _ in range(100):   # the axis stays 0.1 mm behind: s < 0
        u_later, *_ = control_step(p, st, 0.0, 0.0, 0.0001, 0.0, 0.0)
    assert np.all(st.theta_f < 0.0)        # f^ decreases
    assert u_later > u_first > 0.0


def test_projection_keeps_every_theta_in_its_ball_and_above_the_floor():
    p = params(controller="afsmc", r1=1e5, r2=1e3, r3=1e5, current_limit=10.0)
    st = initial_adaptive_state(p)
    centres = [st.centre_f, st.centre_g, st.centre_p]
    for _ in range(2000):
        x, v, ym, vm, am = random_measurement()
        control_step(p, st, x, v, ym + RNG.normal() * 1e-3, vm, am)
        for theta, centre, bound in zip(st[:3], centres, (p.bound_f, p.bound_g, p.bound_p)):
            assert np.linalg.norm(theta - centre) <= bound * (1 + 1e-12)
        assert st.theta_g.min() >= p.theta_g_floor


def test_project_onto_ball_is_euclidean():
    theta, centre = np.array([3.0, 4.0]), np.array([0.0, 0.0])
    project_onto_ball(theta, centre, 1.0)
    np.testing.assert_allclose(theta, [0.6, 0.8])
    inside = np.array([0.1, 0.2])
    project_onto_ball(inside, centre, 1.0)
    np.testing.assert_array_equal(inside, [0.1, 0.2])


def test_floor_lets_theta_g_only_move_up():
    p = params(controller="sgn", theta_g_initial=32.0)
    st = initial_adaptive_state(p)
    xi = np.full(25, 1 / 25)
    adapt(p, st, -5.0, xi, 1.0, np.zeros(3))     # s xi u < 0: would decrease
    assert np.all(st.theta_g == p.theta_g_floor)
    adapt(p, st, 5.0, xi, 1.0, np.zeros(3))      # s xi u > 0: moves up
    assert np.all(st.theta_g > p.theta_g_floor)


def test_printed_projection_follows_eq_25_sign():
    # on the boundary, moving outwards (s theta_p' psi > 0): the printed law does not project
    p = params(controller="afsmc", projection_printed=True, ball_at_initial=False,
               theta_p_initial_scale=0.0, bound_p=1.0)
    st = AdaptiveState(np.zeros(25), np.full(25, 320.0), np.array([0.0, 0.0, 1.0]),
                       np.zeros(25), np.zeros(25), np.zeros(3), np.zeros(1))
    psi = np.array([0.0, 0.0, 1.0])
    adapt(p, st, 10.0, np.full(25, 1 / 25), 0.0, psi)
    assert np.linalg.norm(st.theta_p) > 1.0          # left the ball, as printed
    corrected = params(controller="afsmc", ball_at_initial=False, theta_p_initial_scale=0.0,
                       bound_p=1.0)
    st2 = AdaptiveState(np.zeros(25), np.full(25, 320.0), np.array([0.0, 0.0, 1.0]),
                        np.zeros(25), np.zeros(25), np.zeros(3), np.zeros(1))
    adapt(corrected, st2, 10.0, np.full(25, 1 / 25), 0.0, psi)
    assert np.linalg.norm(st2.theta_p) == pytest.approx(1.0)


@pytest.mark.parametrize("law", CONTROLLER_NAMES)
@pytest.mark.parametrize("estimator", ["difference", "observer"])
def test_numba_and_plain_python_control_steps_agree(law, estimator):
    p = params(controller=law, estimator=estimator, observer_delay=2)
    a, b = initial_adaptive_state(p), initial_adaptive_state(p)
    ea, eb = initial_estimator_state(p), initial_estimator_state(p)
    for _ in range(20):
        m = random_measurement()
        out_a = controller_step(p, a, ea, *m)
        out_b = controller_step.py_func(p, b, eb, *m)
        np.testing.assert_allclose(out_a, out_b, rtol=1e-13, atol=1e-15)
    for x, y in zip((*a, *ea), (*b, *eb)):
        np.testing.assert_allclose(x, y, rtol=1e-13)


def test_the_law_registry_gives_each_law_its_id_and_its_constants():
    assert [LAWS.index(LAW[name]) for name in ("sgn", "sat", "sat_phi", "pid_ff", "afsmc")] == [
        SGN, SAT, SAT_PHI, PID_FF, AFSMC]
    assert CONTROLLER_NAMES == tuple(law.name for law in LAWS)
    fields = set(ControllerParams._fields)
    for law in LAWS:
        assert all(field in fields for _, field, _ in law.constants), law.name
    assert [law.name for law in LAWS if law.adaptive_switch] == ["afsmc"]


def test_theta_norms_are_the_euclidean_norms():
    st = initial_adaptive_state(params())
    rng = np.random.default_rng(3)
    for theta in (st.theta_f, st.theta_g, st.theta_p):
        theta[:] = rng.normal(size=theta.size) * 10.0 ** rng.integers(-6, 6)
    expected = [np.linalg.norm(t) for t in (st.theta_f, st.theta_g, st.theta_p)]
    assert theta_norms(st) == pytest.approx(expected, rel=1e-14)
