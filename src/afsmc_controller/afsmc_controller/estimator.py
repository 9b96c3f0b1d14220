"""State estimation: the position and velocity every control law works on.

Chosen per controller node (parameter ``estimator``):

``difference``
    The drive's own reading, as it comes in ``/joint_states``: position and velocity.
    A drive without a velocity sensor reports the backward difference of its encoder
    (the simulated stage does whenever its sensing is not exact), hence the name; with
    exact sensing (the reference preset) these are the exact position and velocity.

``observer``
    An extended-state observer (ESO) of position x, velocity v and a lumped disturbance
    d from the measured position y and the current command u the controller applied,
    on the nominal model of one axis (Eq. 1 with b = Kt/M and a = B/M; friction, load,
    cross-coupling and any model error are lumped into d)::

        x' = v
        v' = -a v + b u + d          a = model_damping [1/s], b = model_gain [unit/s^2/A]
        d' = 0                       (d is modelled as constant between samples)

    Sampled exactly with u held over one sample (zero-order hold): z_{k+1} = A z_k + B u_k,
    z = (x, v, d). The observer runs in the current-estimator (predictor-corrector) form,
    so the estimate of tick k already uses the reading of tick k::

        z-_k = A z^_{k-1} + B u_{k-1}                 predict
        z^_k = z-_k + L (y_k - x-_k)                  correct with the innovation

    The estimation error then follows e_k = (A - L C A) e_{k-1} (C = [1 0 0]) whatever
    the control law does (separation principle). **Design rule** (bandwidth
    parameterisation, Gao 2003, in discrete time): all three eigenvalues of A - L C A at
    z = exp(-w_o Ts), the sampled image of a triple pole at s = -w_o with
    w_o = ``observer_bandwidth`` [rad/s]; L follows from Ackermann's formula on the pair
    (A, C A). One number sets the trade-off between noise rejection (low w_o) and how
    fast the estimate follows a changing disturbance (high w_o).

    With a transport delay of n = ``observer_delay`` samples (the reading of tick k is
    the position of tick k - n), the observer estimates z at t_{k-n} with the inputs of
    then and predicts it n samples forward with the inputs applied since:
    z^(k) = A^n z^_{k-n} + sum_j A^(n-1-j) B u_{k-n+j}.

    Start: z^_0 = (y_0, 0, 0), the stage at rest where it is read.

Units: the observer works in the controller's length unit; ``estimate`` takes and returns
SI (m, m/s, m/s^2). ``observer_design`` (plain numpy, once per node) computes A, B, L;
``estimate`` and ``record_input`` are compiled with numba, with the plain-Python
originals as ``.py_func`` giving the same numbers.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from stage_contract.kernels import njit

DIFFERENCE, OBSERVER = 0, 1
ESTIMATOR_NAMES = ("difference", "observer")
MAX_OBSERVER_DELAY = 32                 # [samples]
INPUT_RING = MAX_OBSERVER_DELAY + 2     # u_{k-n-1} .. u_{k-1}: at most n + 1 inputs


class EstimatorState(NamedTuple):
    """The observer's model, gain and memory (all arrays, changed in place)."""

    a_matrix: np.ndarray     # (3, 3) A of the sampled model
    b_vector: np.ndarray     # (3,) B of the sampled model [unit per A]
    gain: np.ndarray         # (3,) L
    z: np.ndarray            # (3,) z^ at t_{k-n}: x [unit], v [unit/s], d [unit/s^2]
    inputs: np.ndarray       # (INPUT_RING,) past commands u_j at j % INPUT_RING [A]
    count: np.ndarray        # (1,) int64: samples estimated so far (the next tick k)


def sampled_model(damping: float, gain: float, sample_time: float
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH sampling (A, B) of x' = v, v' = -a v + b u + d, d' = 0 (a = ``damping``)."""
    ts = sample_time
    at = damping * ts
    if abs(at) < 1e-6:          # series: (1 - e^-aT)/a and (T - (1 - e^-aT)/a)/a near a = 0
        g1 = ts * (1.0 - at / 2.0 + at * at / 6.0)
        g2 = ts * ts * (0.5 - at / 6.0 + at * at / 24.0)
    else:
        g1 = -math.expm1(-at) / damping
        g2 = (ts - g1) / damping
    a = np.array([[1.0, g1, g2],
                  [0.0, math.exp(-at), g1],
                  [0.0, 0.0, 1.0]])
    b = gain * np.array([g2, g1, 0.0])
    return a, b


def observer_gain(a: np.ndarray, bandwidth: float, sample_time: float) -> np.ndarray:
    """L that puts every eigenvalue of A - L C A at exp(-bandwidth Ts) (Ackermann)."""
    pole = math.exp(-bandwidth * sample_time)
    h = a[0]                                        # C A
    observability = np.array([h, h @ a, h @ a @ a])
    phi = np.linalg.matrix_power(a - pole * np.eye(3), 3)   # (A - p I)^3
    return phi @ np.linalg.solve(observability, np.array([0.0, 0.0, 1.0]))


def observer_design(p) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, L) of the observer for the controller parameters ``p``."""
    a, b = sampled_model(p.model_damping, p.model_gain, p.sample_time)
    return a, b, observer_gain(a, p.observer_bandwidth, p.sample_time)


def initial_estimator_state(p) -> EstimatorState:
    """A fresh estimator for the controller parameters ``p`` (any ``estimator``)."""
    a, b, gain = observer_design(p)
    return EstimatorState(a, b, gain, np.zeros(3), np.zeros(INPUT_RING),
                          np.zeros(1, dtype=np.int64))


@njit(cache=True)
def _predict(a, b, z, u, out):
    """out = A z + B u (out may not be z)."""
    for i in range(3):
        out[i] = a[i, 0] * z[0] + a[i, 1] * z[1] + a[i, 2] * z[2] + b[i] * u


@njit(cache=True)
def _input(est, j):
    """u_j, the command applied over [t_j, t_j+1]; 0 before the first sample."""
    if j < 0:
        return 0.0
    return est.inputs[j % INPUT_RING]


@njit(cache=True)
def estimate(p, est, position, velocity):
    """The (position [m], velocity [m/s], disturbance [m/s^2]) a law works on at this tick.

    ``difference``: ``position`` and ``velocity`` as given, and 0 for the disturbance.
    ``observer``: one predict-correct step with the reading ``position`` (``velocity`` is
    not used) and the commands ``record_input`` stored, then the forward prediction over
    the delay. Call once per tick, then ``record_input`` with the command of this tick.
    """
    if p.estimator == DIFFERENCE:
        return position, velocity, 0.0
    unit = p.length_unit
    y = position / unit
    k = est.count[0]
    n = min(max(p.observer_delay, 0), MAX_OBSERVER_DELAY)
    z = est.z
    if k == 0:
        z[0] = y
        z[1] = 0.0
        z[2] = 0.0
    else:
        predicted = np.empty(3)
        _predict(est.a_matrix, est.b_vector, z, _input(est, k - n - 1), predicted)
        innovation = y - predicted[0]
        for i in range(3):
            z[i] = predicted[i] + est.gain[i] * innovation
    current = z.copy()
    ahead = np.empty(3)
    for j in range(k - n, k):
        _predict(est.a_matrix, est.b_vector, current, _input(est, j), ahead)
        current[:] = ahead
    return current[0] * unit, current[1] * unit, current[2] * unit


@njit(cache=True)
def record_input(p, est, u):
    """Store the command u_k [A] of this tick (held over [t_k, t_k+1]) and move on to k+1."""
    k = est.count[0]
    est.inputs[k % INPUT_RING] = u
    est.count[0] = k + 1
