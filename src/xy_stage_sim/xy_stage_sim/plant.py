"""Plant core of one stage axis: Eq. 1-6 of the paper, with stick-slip friction.

No ROS in here. Every function is compiled with numba (``njit``) so the batch
engine can run thousands of steps per millisecond; the plain-Python original of
each function stays reachable as ``function.py_func`` and computes the same numbers.

Per axis (Eq. 1, Eq. 2, Eq. 6), in SI units::

    M x'' = Kt i_q - B x' - F_L - F_f(x') + F_ext
    F_f(v) = F_C sgn(v) + (F_S - F_C) exp(-(v/v_S)^2) sgn(v) + K_v v

``F_L`` is a constant force opposing +x (design.md §5.1), ``F_ext`` collects the
optional disturbance and cross-coupling forces (positive along +x).

The optional q-axis model (Eq. 3, with i_d = 0 so Eq. 4-5 reduce to F_e = Kt i_q)::

    L_q di_q/dt = V_q - R i_q - K_e x'
    V_q = sat(K_p (i* - i_q) + K_i z),  z' = i* - i_q  (PI current loop)

Stick-slip (design.md §5.7, Karnopp-style): within one RK4 sub-step the sign of the
friction force is frozen (sign of v, or of the applied force at breakaway). If the
velocity changes sign inside a sub-step, the axis stops there (position
interpolated linearly) and sticks until |Kt i_q - F_L + F_ext| > F_S.

State vector of one axis (float64[5]): position x [m], velocity v [m/s],
current i_q [A], PI integral z [A s], stuck flag (1.0 stuck, 0.0 sliding).

Sensing (``measure``, design.md §5.7 and docs/sensing.md): what the drive
reports at sampling instant t_k, per axis::

    r_k = Q(x(t_k) + sigma n_k)           raw reading: white noise, then the encoder
    y_k = r_(k - d)   (r_0 while k < d)   a transport delay of d whole samples
    v_k = (y_k - y_(k-1)) / Ts            no velocity sensor: the backward difference

with Q the rounding to ``encoder_resolution`` (none when 0), sigma = ``position_noise``
and n_k ~ N(0, 1) drawn by a counter-based generator keyed by (``noise_seed``, axis,
k): the same reading for the same tick wherever the plant core runs (stage node, batch
engine, drive emulator), with no generator state to keep in step. With no encoder, no
noise and no delay the sensing is exact: y_k = x(t_k), v_k = x'(t_k).
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from stage_contract.kernels import njit

X, V, I, Z, STUCK = 0, 1, 2, 3, 4
STATE_SIZE = 5
MAX_MEASUREMENT_DELAY = 32          # [samples]
SENSOR_RING = MAX_MEASUREMENT_DELAY + 1
SENSOR_SIZE = SENSOR_RING + 1       # ring of raw readings r_k, then the last reported y
MASK32 = 0xFFFFFFFF


class AxisPlant(NamedTuple):
    """Physical parameters of one axis (SI units), see ``config/*.yaml`` ``/stage``."""

    mass: float                 # M [kg] (nominal; the true mass adds mass_uncertainty)
    viscous: float              # B [N s/m]
    load_force: float           # F_L [N], opposing +x
    coulomb_friction: float     # F_C [N]
    static_friction: float      # F_S [N]
    stribeck_velocity: float    # v_S [m/s]
    friction_viscous: float     # K_v of Eq. 2 [N s/m] (0: B is the viscous term)
    force_constant: float       # Kt [N/A]
    current_limit: float        # |i_q*| <= current_limit [A]
    mass_uncertainty: float     # Delta M [kg]
    viscous_uncertainty: float  # Delta B [N s/m]
    disturbance_force: float    # constant extra load [N], along +x
    disturbance_amplitude: float  # sinusoidal extra load amplitude [N]
    disturbance_frequency: float  # [Hz]
    cross_coupling: float       # force from the other axis, as a fraction of its Kt i_q*
    encoder_resolution: float   # [m]; 0: no quantisation
    position_noise: float       # sigma of the white position noise [m] (0: none)
    measurement_delay: int      # transport delay of the position reading [samples]
    noise_seed: int             # seed of the noise (the stage's noise_seed)
    noise_stream: int           # the axis' index (0 x, 1 y): a second key of the noise
    current_loop: bool          # True: PMSM q-axis with PI current loop; False: i_q = i_q*
    resistance: float           # R [Ohm]
    inductance: float           # L_q [H]
    back_emf: float             # K_e [V s/m]
    current_bandwidth: float    # PI bandwidth [Hz] (K_p = L w_c, K_i = R w_c)
    voltage_limit: float        # |V_q| <= voltage_limit [V]


@njit(cache=True)
def stribeck_friction(velocity, coulomb, static, stribeck_velocity, viscous, sign):
    """Eq. 2 with the sign of the velocity given (frozen) as ``sign``: F_f [N]."""
    ratio = velocity / stribeck_velocity
    return sign * (coulomb + (static - coulomb) * math.exp(-ratio * ratio)) + viscous * velocity


@njit(cache=True)
def saturate(value, limit):
    """Clip ``value`` to [-limit, limit]."""
    if value > limit:
        return limit
    if value < -limit:
        return -limit
    return value


@njit(cache=True)
def current_loop_gains(p):
    """PI gains (K_p [V/A], K_i [V/(A s)]) that cancel the R-L pole: bandwidth w_c."""
    w_c = 2.0 * math.pi * p.current_bandwidth
    return p.inductance * w_c, p.resistance * w_c


@njit(cache=True)
def axis_derivatives(p, velocity, current, integral, current_ref, external_force, sign, stuck):
    """Right-hand side (dx, dv, di, dz) of one axis with the friction sign frozen."""
    mass = p.mass + p.mass_uncertainty
    viscous = p.viscous + p.viscous_uncertainty
    if p.current_loop:
        kp, ki = current_loop_gains(p)
        error = current_ref - current
        voltage = kp * error + ki * integral
        if voltage > p.voltage_limit or voltage < -p.voltage_limit:
            voltage = saturate(voltage, p.voltage_limit)
            # conditional integration (anti-windup): only integrate back towards the range
            dz = error if error * voltage < 0.0 else 0.0
        else:
            dz = error
        di = (voltage - p.resistance * current - p.back_emf * velocity) / p.inductance
        force = p.force_constant * current
    else:
        di = 0.0
        dz = 0.0
        force = p.force_constant * current_ref
    if stuck:
        return 0.0, 0.0, di, dz
    friction = stribeck_friction(velocity, p.coulomb_friction, p.static_friction,
                                 p.stribeck_velocity, p.friction_viscous, sign)
    dv = (force - viscous * velocity - p.load_force - friction + external_force) / mass
    return velocity, dv, di, dz


@njit(cache=True)
def rk4_substep(p, state, current_ref, external_force, sign, stuck, h):
    """One classical RK4 step of length h; returns (x, v, i, z)."""
    x, v, i, z = state[X], state[V], state[I], state[Z]
    k1 = axis_derivatives(p, v, i, z, current_ref, external_force, sign, stuck)
    k2 = axis_derivatives(p, v + 0.5 * h * k1[1], i + 0.5 * h * k1[2], z + 0.5 * h * k1[3],
                          current_ref, external_force, sign, stuck)
    k3 = axis_derivatives(p, v + 0.5 * h * k2[1], i + 0.5 * h * k2[2], z + 0.5 * h * k2[3],
                          current_ref, external_force, sign, stuck)
    k4 = axis_derivatives(p, v + h * k3[1], i + h * k3[2], z + h * k3[3],
                          current_ref, external_force, sign, stuck)
    w = h / 6.0
    return (x + w * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0]),
            v + w * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1]),
            i + w * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2]),
            z + w * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3]))


@njit(cache=True)
def drive_force(p, state, current_ref, external_force):
    """Force that friction must hold at rest: Kt i_q - F_L + F_ext [N]."""
    current = state[I] if p.current_loop else current_ref
    return p.force_constant * current - p.load_force + external_force


@njit(cache=True)
def stick_slip_substep(p, state, current_ref, external_force, h):
    """Advance ``state`` in place by one sub-step h with Karnopp-style stick-slip."""
    stuck = state[STUCK] != 0.0 or state[V] == 0.0
    if stuck:
        applied = drive_force(p, state, current_ref, external_force)
        if abs(applied) <= p.static_friction:
            x, v, i, z = rk4_substep(p, state, current_ref, external_force, 0.0, True, h)
            state[V] = 0.0
            state[I] = i
            state[Z] = z
            state[STUCK] = 1.0
            return
        sign = 1.0 if applied > 0.0 else -1.0   # breakaway
    else:
        sign = 1.0 if state[V] > 0.0 else -1.0
    x_new, v_new, i_new, z_new = rk4_substep(p, state, current_ref, external_force,
                                             sign, False, h)
    if v_new * sign <= 0.0:
        # the velocity reached zero inside the sub-step: stop there and stick
        v_old = state[V]
        fraction = v_old / (v_old - v_new) if v_old != v_new else 0.0
        state[X] = state[X] + fraction * (x_new - state[X])
        state[V] = 0.0
        state[STUCK] = 1.0
    else:
        state[X] = x_new
        state[V] = v_new
        state[STUCK] = 0.0
    state[I] = i_new
    state[Z] = z_new


@njit(cache=True)
def disturbance(p, t):
    """Extra load force on the axis at time t [N] (constant plus sinusoid)."""
    force = p.disturbance_force
    if p.disturbance_amplitude != 0.0:
        force += p.disturbance_amplitude * math.sin(2.0 * math.pi * p.disturbance_frequency * t)
    return force


@njit(cache=True)
def plant_step(p, state, current_command, other_force_command, t, sample_time, substeps):
    """Hold ``current_command`` (ZOH) over one sample and integrate ``substeps`` RK4 steps.

    ``other_force_command`` is Kt i_q* of the other axis (for the cross-coupling hook).
    The command is clipped to the drive's current limit. ``state`` changes in place.
    """
    current_ref = saturate(current_command, p.current_limit)
    h = sample_time / substeps
    for n in range(substeps):
        external = disturbance(p, t + n * h) + p.cross_coupling * other_force_command
        stick_slip_substep(p, state, current_ref, external, h)


@njit(cache=True)
def encoder_position(p, position):
    """Position as the encoder reports it: quantised to ``encoder_resolution``."""
    if p.encoder_resolution > 0.0:
        return math.floor(position / p.encoder_resolution + 0.5) * p.encoder_resolution
    return position


def initial_state(position: float = 0.0) -> np.ndarray:
    """An axis at rest and stuck at ``position`` (design.md §5.7: start on the trajectory)."""
    state = np.zeros(STATE_SIZE)
    state[X] = position
    state[STUCK] = 1.0
    return state


def initial_sensor() -> np.ndarray:
    """The sensor's memory (``measure``): past raw readings and the last reported position.
    Start one per axis and run, and give it to ``measure`` once per tick, in tick order."""
    return np.zeros(SENSOR_SIZE)


@njit(cache=True)
def mix32(h):
    """A bijective 32-bit integer hash on 0 <= h < 2^32 (Wellons' "triple32", one of the
    least biased 32-bit mixers known).

    Written with int64 arithmetic and explicit masks, so the compiled code (whose int64
    products wrap) and the plain-Python original compute the same low 32 bits."""
    h = h ^ (h >> 17)
    h = (h * 0xED5AD4BB) & MASK32
    h = h ^ (h >> 11)
    h = (h * 0xAC4C1B51) & MASK32
    h = h ^ (h >> 15)
    h = (h * 0x31848BAB) & MASK32
    return h ^ (h >> 14)


@njit(cache=True)
def counter_uniform(seed, stream, counter, lane):
    """A uniform number in (0, 1), a pure function of (seed, stream, counter, lane), for
    0 <= counter < 2^62 and lane 0 or 1; resolution 2^-32.

    A key is hashed from (seed, stream, counter // 2^31); the low 31 bits of the counter
    and the lane form a 32-bit word that two keyed rounds of ``mix32`` turn into the
    output, so neighbouring counters and the two lanes give unrelated numbers."""
    key = mix32((seed & MASK32) ^ 0x9E3779B9)
    key = mix32(key ^ ((seed >> 32) & MASK32))
    key = mix32(key ^ (stream & MASK32))
    key = mix32(key ^ ((counter >> 31) & MASK32))
    h = mix32((((counter & 0x7FFFFFFF) << 1) | (lane & 1)) ^ key)
    h = mix32(h ^ key)
    return (h + 0.5) / 4294967296.0


@njit(cache=True)
def counter_gaussian(seed, stream, counter):
    """A standard normal number, a pure function of (seed, stream, counter): Box-Muller
    on two counter-based uniforms (|n| <= 6.7 by the 2^-32 resolution)."""
    u1 = counter_uniform(seed, stream, counter, 0)
    u2 = counter_uniform(seed, stream, counter, 1)
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)


@njit(cache=True)
def exact_sensing(p):
    """True when the drive reports the exact position and velocity (no encoder step,
    no noise, no delay)."""
    return p.encoder_resolution == 0.0 and p.position_noise == 0.0 and p.measurement_delay == 0


@njit(cache=True)
def sensor_reading(p, position, tick):
    """The raw reading r_k of tick k: position plus its noise, then quantised."""
    if p.position_noise > 0.0:
        position = position + p.position_noise * counter_gaussian(p.noise_seed, p.noise_stream,
                                                                  tick)
    return encoder_position(p, position)


@njit(cache=True)
def measure(p, state, sensor, tick, sample_time):
    """The drive's reading (position [m], velocity [m/s]) at sampling instant t_k.

    The sensing model of the module docstring. ``sensor`` (``initial_sensor``) keeps the
    raw readings of the last ``MAX_MEASUREMENT_DELAY`` ticks and the last reported
    position, and changes in place: call this once per tick, k = 0, 1, 2, ... Exact
    position and velocity when ``exact_sensing(p)`` (the reference preset).
    """
    if exact_sensing(p):
        return state[X], state[V]
    raw = sensor_reading(p, state[X], tick)
    sensor[tick % SENSOR_RING] = raw
    delay = min(max(p.measurement_delay, 0), MAX_MEASUREMENT_DELAY)
    position = sensor[(tick - delay) % SENSOR_RING] if tick >= delay else sensor[0]
    previous = sensor[SENSOR_RING] if tick > 0 else position
    sensor[SENSOR_RING] = position
    return position, (position - previous) / sample_time


@njit(cache=True)
def step_two_axes(plant_x, plant_y, state_x, state_y, current_x, current_y, t, sample_time,
                  substeps):
    """One sample of the stage: x, then y. Through the cross-coupling hook each axis feels
    the force the other drive applies, Kt i_q* after its current limit."""
    force_x = plant_x.force_constant * saturate(current_x, plant_x.current_limit)
    force_y = plant_y.force_constant * saturate(current_y, plant_y.current_limit)
    plant_step(plant_x, state_x, current_x, force_y, t, sample_time, substeps)
    plant_step(plant_y, state_y, current_y, force_x, t, sample_time, substeps)
