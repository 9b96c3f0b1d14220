"""Controller core: FSMC-sgn, FSMC-sat and AFSMC of Section 3 (Eq. 11-25), and pid_ff.

The four sliding-mode laws share the sliding surface and the adaptive fuzzy estimates of
f and g::

    e = y_m - x,  s = -(k1 e + e')                                   (Eq. 11)
    u = [-f^(x) + k1 e' + y_m'' - u_p] / g^(x)                       (Eq. 18, design.md §5.2)
    f^ = theta_f' xi(x),  g^ = theta_g' xi(x)                        (Eq. 16-17)
    theta_f' = r1 s xi,  theta_g' = r2 s xi u                        (Eq. 19-20)

and differ in the switching term u_p:

    sgn:     u_p = eta_D sgn(s)                                      (Eq. 14)
    sat:     u_p = eta_D sat(s / Delta)          Delta = boundary_layer
    sat_phi: u_p = eta_D sat(s / Phi)            Phi = phi_boundary_layer, AFSMC's layer
    afsmc:   u_p = theta_p' psi(s),  theta_p' = r3 s psi             (Eq. 18, 21)

with eta_D = D + eta. ``sat_phi`` is FSMC-sat with the boundary layer of AFSMC's fuzzy
switch: where psi has its slope at s = 0 equal to eta_D / Phi (the tuned presets: b = 0,
ZO width Phi, slope 4/Phi), sat_phi is the linear part of AFSMC's switch without its
adaptation, so a comparison with it shows what the adaptive switch adds over a boundary
layer of the same width (docs/sensing.md).

``pid_ff`` is the industrial baseline, a servo drive's position mode: a P position loop,
a PI velocity loop, velocity and acceleration feed-forward from the reference, the same
current limit, and no adaptation::

    v_cmd = y_m' + w_p e                       P position loop + velocity feed-forward
    e_v = v_cmd - x'                           (= e' + w_p e, i.e. -s with k1 = w_p)
    a_cmd = y_m'' + w_v (e_v + w_i integral(e_v) dt)      PI velocity loop + accel. FF
    u = a_cmd / b                              b = model_gain, the nominal Kt/M

with w_p = ``position_bandwidth``, w_v = ``velocity_bandwidth`` and w_i =
``velocity_integral_corner`` [rad/s]; the integral is held while u is at the current limit
and e_v would drive it further (anti-windup).

The controller works in its own length unit (``length_unit`` metres, 1e-3 for the presets
of design.md §5.1): positions, s, f^, g^ and every dimensional constant are in that unit;
its output u is the current command i_q* [A].

One call of ``control_step`` is one control sample (design.md §5.7): compute u_k from the
position and velocity given, then update theta by one Euler step of Ts with s_k, xi_k,
u_k, psi_k, project each theta onto its ball and apply the floor theta_g,i >= epsilon (for
pid_ff: one Euler step of the integral). ``controller_step`` is the whole sample as the node
and the batch engine run it: the estimator (``afsmc_controller.estimator``: the drive's
reading, or the observer) gives the position and velocity, then ``control_step``, then the
command goes back to the estimator. No ROS; compiled with numba, with the plain-Python
originals as ``.py_func``.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from stage_contract.kernels import njit

from afsmc_controller.estimator import estimate, record_input
from afsmc_controller.fuzzy import PSI_COUNT, RULE_COUNT, fuzzy_basis, switching_basis

SGN, SAT, SAT_PHI, PID_FF, AFSMC = 0, 1, 2, 3, 4     # ControllerParams.law: the index in LAWS


class Law(NamedTuple):
    """A control law of the registry, as parameters, tables and figures name and show it.

    ``title``: what the ``controller`` parameter's description says it is ('' for none);
    ``colour``: its line in the report's figures (a matplotlib colour); ``constants``: the
    constants of its own that the report lists, as (symbol, ControllerParams field, format)
    with their ``constants_unit``; ``adaptive_switch``: theta_p is adapted (AFSMC), so the
    Rerun view shows the theta norms.
    """

    name: str
    title: str
    colour: str
    constants: tuple = ()
    constants_unit: str = ""
    adaptive_switch: bool = False


# The laws, in the order of the tables; a law's index here is its ``law`` id (SGN ...).
LAWS = (
    Law("sgn", "FSMC-sgn", "tab:red"),
    Law("sat", "FSMC-sat with Delta", "tab:orange"),
    Law("sat_phi", "FSMC-sat with AFSMC's boundary layer Phi", "tab:olive",
        (("Φ", "phi_boundary_layer", ".4g"),)),
    Law("pid_ff", "servo-drive position mode", "tab:green",
        (("ω_p", "position_bandwidth", "g"), ("ω_v", "velocity_bandwidth", "g"),
         ("ω_i", "velocity_integral_corner", "g")), "rad/s"),
    Law("afsmc", "", "tab:blue", adaptive_switch=True),
)
LAW = {law.name: law for law in LAWS}
CONTROLLER_NAMES = tuple(LAW)


class ControllerParams(NamedTuple):
    """Gains and design constants of one axis controller (see ``config/*.yaml``)."""

    law: int                      # SGN, SAT, SAT_PHI, PID_FF or AFSMC
    sample_time: float            # Ts [s]
    length_unit: float            # the controller's length unit [m]
    k1: float                     # sliding surface slope [1/s]
    r1: float                     # adaptation rate of theta_f
    r2: float                     # adaptation rate of theta_g
    r3: float                     # adaptation rate of theta_p (AFSMC)
    eta: float                    # eta: reaching margin [unit/s^2]
    disturbance_bound: float      # D: bound of |d(t)| [unit/s^2]; eta_D = D + eta
    boundary_layer: float         # Delta of sat(s/Delta) [unit/s]
    bound_f: float                # M_f: radius of the theta_f ball
    bound_g: float                # M_g
    bound_p: float                # M_p
    theta_g_initial: float        # theta_g,i(0) for every rule [unit/s^2/A]
    theta_g_floor: float          # epsilon of Eq. 23 [unit/s^2/A]
    theta_p_initial_scale: float  # theta_p(0) = scale * eta_D * [-1, 0, 1]
    ball_at_initial: bool         # True: balls centred at theta(0); False: at the origin
    position_universe: float      # membership universe of x: [-a, a] [unit]
    position_width: float         # Gaussian width sigma for x [unit]
    velocity_universe: float      # membership universe of x' [unit/s]
    velocity_width: float         # Gaussian width for x' [unit/s]
    clip_inputs: bool             # clip (x, x') to the universes before fuzzification
    psi_slope: float              # 5 in Eq. 40 [s/unit]
    psi_breakpoint: float         # 3 in Eq. 40 [unit/s]
    psi_zero_width: float         # width of the ZO set of Eq. 40 [unit/s]
    psi_pm_printed: bool          # use the PM set as printed (a typo) instead of its mirror
    use_error_in_equivalent: bool  # k1 e in Eq. 14/18 as printed, instead of k1 e'
    projection_printed: bool      # Eq. 22-25 conditions as printed (continuous-time form)
    current_limit: float          # |u| <= current_limit [A]
    phi_boundary_layer: float     # Phi of sat_phi: AFSMC's boundary layer [unit/s]
    position_bandwidth: float     # w_p of pid_ff [rad/s]
    velocity_bandwidth: float     # w_v of pid_ff [rad/s]
    velocity_integral_corner: float  # w_i of pid_ff [rad/s]
    estimator: int                # estimator.DIFFERENCE or estimator.OBSERVER
    observer_bandwidth: float     # w_o: the observer's triple pole [rad/s]
    observer_delay: int           # transport delay the observer compensates [samples]
    model_gain: float             # b = Kt/M, nominal [unit/s^2/A] (observer, pid_ff)
    model_damping: float          # a = B/M, nominal [1/s] (observer)


class AdaptiveState(NamedTuple):
    """The adapted parameter vectors, the centres of their projection balls, and the
    velocity-loop integral of pid_ff."""

    theta_f: np.ndarray   # (25,)
    theta_g: np.ndarray   # (25,)
    theta_p: np.ndarray   # (3,)
    centre_f: np.ndarray
    centre_g: np.ndarray
    centre_p: np.ndarray
    integral: np.ndarray  # (1,): integral of e_v dt [unit] (pid_ff)


def eta_delta(p: ControllerParams) -> float:
    """Switching gain eta_D = D + eta (Eq. 14, design.md §5.4)."""
    return p.disturbance_bound + p.eta


def initial_adaptive_state(p: ControllerParams) -> AdaptiveState:
    """theta_f(0) = 0, theta_g(0) = theta_g_initial (floored), theta_p(0) = scale eta_D [-1, 0, 1]."""
    theta_f = np.zeros(RULE_COUNT)
    theta_g = np.full(RULE_COUNT, max(p.theta_g_initial, p.theta_g_floor))
    theta_p = p.theta_p_initial_scale * eta_delta(p) * np.array([-1.0, 0.0, 1.0])
    if p.ball_at_initial:
        centres = (theta_f.copy(), theta_g.copy(), theta_p.copy())
    else:
        centres = (np.zeros(RULE_COUNT), np.zeros(RULE_COUNT), np.zeros(PSI_COUNT))
    return AdaptiveState(theta_f, theta_g, theta_p, *centres, np.zeros(1))


@njit(cache=True)
def sign(value):
    """sgn of Eq. 14: 1, 0 or -1."""
    if value > 0.0:
        return 1.0
    if value < 0.0:
        return -1.0
    return 0.0


@njit(cache=True)
def project_onto_ball(theta, centre, radius):
    """Euclidean projection of ``theta`` (in place) onto {|theta - centre| <= radius}."""
    d2 = 0.0
    for i in range(theta.shape[0]):
        d = theta[i] - centre[i]
        d2 += d * d
    if d2 > radius * radius:
        scale = radius / math.sqrt(d2)
        for i in range(theta.shape[0]):
            theta[i] = centre[i] + scale * (theta[i] - centre[i])


@njit(cache=True)
def printed_projection_step(theta, centre, radius, rate, project_when_positive):
    """Eq. 22/24/25 as printed, one Euler step of theta' = ``rate`` (a vector).

    Inside the ball (or moving inwards) theta' = rate; on or outside the boundary the
    radial part of ``rate`` is removed, P[rate] = rate - theta theta' rate / |theta|^2,
    when s theta'(...) is > 0 (Eq. 22, 24) or < 0 (Eq. 25 as printed): pass the
    quantity's required sign in ``project_when_positive``.
    """
    n = theta.shape[0]
    d2 = 0.0
    radial = 0.0
    for i in range(n):
        d = theta[i] - centre[i]
        d2 += d * d
        radial += d * rate[i]
    on_boundary = d2 >= radius * radius and d2 > 0.0
    outward = radial > 0.0 if project_when_positive else radial < 0.0
    if on_boundary and outward:
        for i in range(n):
            theta[i] += rate[i] - (theta[i] - centre[i]) * radial / d2
    else:
        for i in range(n):
            theta[i] += rate[i]


@njit(cache=True)
def adapt(p, st, s, xi, u, psi):
    """One Euler step of the adaptive laws Eq. 19-21 with projection and the epsilon floor."""
    ts = p.sample_time
    n = xi.shape[0]
    rate_f = np.empty(n)
    rate_g = np.empty(n)
    for i in range(n):
        rate_f[i] = ts * p.r1 * s * xi[i]
        rate_g[i] = ts * p.r2 * s * xi[i] * u
    rate_p = np.empty(psi.shape[0])
    for i in range(psi.shape[0]):
        rate_p[i] = ts * p.r3 * s * psi[i]
    if not p.projection_printed:
        # design.md §5.3: Euler step, Euclidean projection onto the ball, then the floor
        for i in range(n):
            st.theta_f[i] += rate_f[i]
            st.theta_g[i] += rate_g[i]
        project_onto_ball(st.theta_f, st.centre_f, p.bound_f)
        project_onto_ball(st.theta_g, st.centre_g, p.bound_g)
        for i in range(n):
            if st.theta_g[i] < p.theta_g_floor:
                st.theta_g[i] = p.theta_g_floor
        if p.law == AFSMC:
            for i in range(psi.shape[0]):
                st.theta_p[i] += rate_p[i]
            project_onto_ball(st.theta_p, st.centre_p, p.bound_p)
        return
    # The paper's conditions, literally: Eq. 22, Eq. 23 (elements at epsilon move only
    # when s xi_i u < 0) and Eq. 24, and Eq. 25 with its printed (opposite) sign.
    printed_projection_step(st.theta_f, st.centre_f, p.bound_f, rate_f, True)
    at_floor = np.empty(n, dtype=np.bool_)
    for i in range(n):
        at_floor[i] = st.theta_g[i] <= p.theta_g_floor
        if at_floor[i]:
            rate_g[i] = rate_g[i] if s * xi[i] * u < 0.0 else 0.0
    held = st.theta_g.copy()
    printed_projection_step(st.theta_g, st.centre_g, p.bound_g, rate_g, True)
    for i in range(n):
        if at_floor[i]:
            st.theta_g[i] = held[i] + rate_g[i]
    if p.law == AFSMC:
        printed_projection_step(st.theta_p, st.centre_p, p.bound_p, rate_p, False)


@njit(cache=True)
def pid_ff_step(p, st, e, e_dot, ref_velocity, ref_acceleration):
    """pid_ff in controller units: (u [A], e_v, PI output [unit/s^2]); updates the integral."""
    e_v = e_dot + p.position_bandwidth * e        # v_cmd - v with v_cmd = y_m' + w_p e
    feedback = p.velocity_bandwidth * (e_v + p.velocity_integral_corner * st.integral[0])
    demand = (ref_acceleration + feedback) / p.model_gain
    u = min(p.current_limit, max(-p.current_limit, demand))
    if u == demand or e_v * demand < 0.0:         # anti-windup: hold it while it would wind up
        st.integral[0] += p.sample_time * e_v
    return u, e_v, feedback


@njit(cache=True)
def control_step(p, st, position, velocity, ref_position, ref_velocity, ref_acceleration):
    """One control sample. Inputs in SI (m, m/s, m/s^2); returns
    (u [A], e, e', s, f^, g^, u_p) with e, e', s, f^, g^, u_p in controller units.
    ``st`` (the theta vectors) is updated in place. For pid_ff: s = -e_v, f^ = 0,
    g^ = model_gain and u_p = the PI output of the velocity loop.
    """
    unit = p.length_unit
    x = position / unit
    v = velocity / unit
    e = ref_position / unit - x
    e_dot = ref_velocity / unit - v
    if p.law == PID_FF:
        u, e_v, feedback = pid_ff_step(p, st, e, e_dot, ref_velocity / unit,
                                       ref_acceleration / unit)
        return u, e, e_dot, -e_v, 0.0, p.model_gain, feedback
    s = -(p.k1 * e + e_dot)
    xi = fuzzy_basis(x, v, p.position_universe, p.position_width,
                     p.velocity_universe, p.velocity_width, p.clip_inputs)
    f_hat = 0.0
    g_hat = 0.0
    for i in range(xi.shape[0]):
        f_hat += st.theta_f[i] * xi[i]
        g_hat += st.theta_g[i] * xi[i]
    gain = p.disturbance_bound + p.eta
    if p.law == SGN:
        psi = np.zeros(3)
        u_p = gain * sign(s)
    elif p.law == SAT or p.law == SAT_PHI:
        psi = np.zeros(3)
        layer = p.boundary_layer if p.law == SAT else p.phi_boundary_layer
        u_p = gain * min(1.0, max(-1.0, s / layer))
    else:
        psi = switching_basis(s, p.psi_slope, p.psi_breakpoint, p.psi_zero_width,
                              p.psi_pm_printed)
        u_p = 0.0
        for i in range(psi.shape[0]):
            u_p += st.theta_p[i] * psi[i]
    equivalent = p.k1 * e if p.use_error_in_equivalent else p.k1 * e_dot
    numerator = -f_hat + equivalent + ref_acceleration / unit - u_p
    if g_hat != 0.0:
        u = numerator / g_hat
    else:
        u = math.copysign(math.inf, numerator)
    u = min(p.current_limit, max(-p.current_limit, u))
    adapt(p, st, s, xi, u, psi)
    return u, e, e_dot, s, f_hat, g_hat, u_p


@njit(cache=True)
def controller_step(p, st, est, position, velocity, ref_position, ref_velocity,
                    ref_acceleration):
    """One whole control sample: estimate, control law, command back to the estimator.

    ``position``, ``velocity``: the drive's reading of this tick (SI); ``est`` an
    ``estimator.EstimatorState``. Returns (u, e, e', s, f^, g^, u_p) as ``control_step``,
    then the position [m], velocity [m/s] and disturbance [m/s^2] the law worked on.
    """
    x_hat, v_hat, d_hat = estimate(p, est, position, velocity)
    u, e, e_dot, s, f_hat, g_hat, u_p = control_step(p, st, x_hat, v_hat, ref_position,
                                                     ref_velocity, ref_acceleration)
    record_input(p, est, u)
    return u, e, e_dot, s, f_hat, g_hat, u_p, x_hat, v_hat, d_hat


@njit(cache=True)
def theta_norms(st):
    """|theta_f|, |theta_g|, |theta_p| (Euclidean) of an ``AdaptiveState``: what a
    controller reports with each command (ControllerState.theta_*_norm)."""
    return euclidean_norm(st.theta_f), euclidean_norm(st.theta_g), euclidean_norm(st.theta_p)


@njit(cache=True)
def euclidean_norm(vector):
    """sqrt(v' v), summed in index order (numba's ``@`` needs a BLAS, and a plain sum keeps
    the norm the same in the node and in a test)."""
    total = 0.0
    for value in vector:
        total += value * value
    return math.sqrt(total)
