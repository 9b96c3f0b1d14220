"""Parameters of an axis controller node (``/x/controller``, ``/y/controller``).

Each entry: name -> dict(default, description, and ``range`` (inclusive) or ``choices``).
Dimensional constants are in the controller's length unit (``length_unit`` metres).
"""
from __future__ import annotations

import math

from afsmc_controller.controller import CONTROLLER_NAMES, LAWS, ControllerParams
from afsmc_controller.estimator import ESTIMATOR_NAMES, MAX_OBSERVER_DELAY

DYNAMIC = ("k1", "r1", "r2", "r3", "eta", "disturbance_bound", "boundary_layer", "current_limit",
           "phi_boundary_layer", "position_bandwidth", "velocity_bandwidth",
           "velocity_integral_corner")


def law_choices() -> str:
    """The laws of ``controller.LAWS`` in words: ``sgn (FSMC-sgn), ... or afsmc``."""
    names = [f"{law.name} ({law.title})" if law.title else law.name for law in LAWS]
    return ", ".join(names[:-1]) + " or " + names[-1]


NODE_PARAMETERS = {
    "axis": dict(default="x", choices=("x", "y"), description="the axis this node controls"),
    "joint_name": dict(default="", description="JointState name of the axis (empty: the axis)"),
    "force_constant": dict(default=0.96, range=(1e-6, 1e4),
                           description="nominal Kt [N/A], for the force field of AxisCommand"),
    "command_readers": dict(default=0, range=(0, 100),
                            description="lockstep: matched readers of its command to wait for "
                                        "before it answers a state (the stage sends an "
                                        "unanswered state again); 0: none"),
    "controller_state_readers": dict(default=0, range=(0, 100),
                                     description="lockstep: the same for its ControllerState"),
}

CONTROLLER_PARAMETERS = {
    "controller": dict(default="afsmc", choices=CONTROLLER_NAMES,
                       description="control law: " + law_choices()),
    "sample_time": dict(default=0.001, range=(1e-5, 0.1),
                        description="control sample time Ts, the Euler step of the adaptive laws [s]"),
    "length_unit": dict(default=0.001, range=(1e-9, 1.0),
                        description="the controller's length unit [m] (1e-3: millimetres)"),
    "k1": dict(default=10.0, range=(0.0, 1e6), description="sliding-surface slope k1 [1/s]"),
    "r1": dict(default=0.08, range=(0.0, 1e9), description="adaptation rate r1 of theta_f (Eq. 19)"),
    "r2": dict(default=0.09, range=(0.0, 1e9), description="adaptation rate r2 of theta_g (Eq. 20)"),
    "r3": dict(default=0.07, range=(0.0, 1e9), description="adaptation rate r3 of theta_p (Eq. 21)"),
    "eta": dict(default=1.0, range=(0.0, 1e9), description="reaching margin eta [unit/s^2]"),
    "disturbance_bound": dict(default=0.0, range=(0.0, 1e9),
                              description="bound D of |d(t)|; eta_Delta = D + eta [unit/s^2]"),
    "boundary_layer": dict(default=0.05, range=(1e-12, 1e9),
                           description="Delta of sat(s/Delta) [unit/s]"),
    "bound_f": dict(default=20.0, range=(0.0, 1e12), description="radius M_f of the theta_f ball"),
    "bound_g": dict(default=20.0, range=(0.0, 1e12), description="radius M_g of the theta_g ball"),
    "bound_p": dict(default=80.0, range=(0.0, 1e12), description="radius M_p of the theta_p ball"),
    "theta_g_initial": dict(default=0.0, range=(0.0, 1e12),
                            description="theta_g,i(0) of every rule [unit/s^2/A] (Kt/M)"),
    "theta_g_floor": dict(default=1e-3, range=(1e-12, 1e12),
                          description="floor epsilon of every theta_g,i (Eq. 23) [unit/s^2/A]"),
    "theta_p_initial_scale": dict(default=0.0, range=(-1e3, 1e3),
                                  description="theta_p(0) = scale * eta_Delta * [-1, 0, 1]"),
    "ball_at_initial": dict(default=False,
                            description="centre the projection balls at theta(0) instead of 0"),
    "position_universe": dict(default=math.pi / 6, range=(1e-12, 1e12),
                              description="membership universe [-a, a] of x (Eq. 39) [unit]"),
    "position_width": dict(default=math.pi / 24, range=(1e-12, 1e12),
                           description="Gaussian width of the x sets (Eq. 39) [unit]"),
    "velocity_universe": dict(default=math.pi / 6, range=(1e-12, 1e12),
                              description="membership universe of x' (Eq. 39) [unit/s]"),
    "velocity_width": dict(default=math.pi / 24, range=(1e-12, 1e12),
                           description="Gaussian width of the x' sets [unit/s]"),
    "clip_inputs": dict(default=True,
                        description="clip (x, x') to the universes before fuzzification"),
    "psi_slope": dict(default=5.0, range=(1e-12, 1e12),
                      description="slope of the NM/PM sets of Eq. 40 [s/unit]"),
    "psi_breakpoint": dict(default=3.0, range=(0.0, 1e12),
                           description="breakpoint of the NM/PM sets of Eq. 40 [unit/s]"),
    "psi_zero_width": dict(default=1.0, range=(1e-12, 1e12),
                           description="width of the ZO set of Eq. 40 [unit/s]"),
    "psi_pm_printed": dict(default=False,
                           description="use Eq. 40's PM set as printed (a typo) instead of NM's mirror"),
    "use_error_in_equivalent": dict(default=False,
                                    description="k1 e in Eq. 14/18 as printed instead of k1 e'"),
    "projection_printed": dict(default=False,
                               description="projection conditions of Eq. 22-25 as printed"),
    "current_limit": dict(default=10.0, range=(1e-9, 1e6),
                          description="limit of the current command |i_q*| [A]"),
    "phi_boundary_layer": dict(default=1.0, range=(1e-12, 1e9),
                               description="Phi of sat_phi's sat(s/Phi): AFSMC's boundary "
                                           "layer, eta_Delta over the slope of its fuzzy "
                                           "switch at s = 0 [unit/s]"),
    "position_bandwidth": dict(default=100.0, range=(0.0, 1e6),
                               description="pid_ff: gain w_p of the P position loop [rad/s]"),
    "velocity_bandwidth": dict(default=400.0, range=(0.0, 1e6),
                               description="pid_ff: bandwidth w_v of the PI velocity loop "
                                           "[rad/s]"),
    "velocity_integral_corner": dict(default=100.0, range=(0.0, 1e6),
                                     description="pid_ff: corner w_i of the velocity loop's "
                                                 "integral action [rad/s]"),
    "estimator": dict(default="difference", choices=ESTIMATOR_NAMES,
                      description="what the law takes as position and velocity: difference "
                                  "(the drive's reading: its position and its velocity, a "
                                  "backward difference unless sensing is exact) or observer "
                                  "(an extended-state observer on the nominal model)"),
    "observer_bandwidth": dict(default=300.0, range=(1e-3, 1e6),
                               description="observer: its triple pole w_o [rad/s], at "
                                           "z = exp(-w_o Ts)"),
    "observer_delay": dict(default=0, range=(0, MAX_OBSERVER_DELAY),
                           description="observer: transport delay of the position reading it "
                                       "compensates [samples]"),
    "model_gain": dict(default=320.0, range=(1e-9, 1e12),
                       description="nominal b = Kt/M of the observer and pid_ff "
                                   "[unit/s^2/A]"),
    "model_damping": dict(default=100.0 / 3.0, range=(0.0, 1e6),
                          description="nominal a = B/M of the observer [1/s]"),
}


for _name in DYNAMIC:   # gains that are safe to change while running
    CONTROLLER_PARAMETERS[_name] = dict(CONTROLLER_PARAMETERS[_name], dynamic=True)
CONTROLLER_NODE_PARAMETERS = {**NODE_PARAMETERS, **CONTROLLER_PARAMETERS}


def controller_params(values: dict) -> ControllerParams:
    """Build ``ControllerParams`` from validated flat controller parameters."""
    fields = {name: values[name] for name in ControllerParams._fields
              if name not in ("law", "estimator")}
    return ControllerParams(law=CONTROLLER_NAMES.index(values["controller"]),
                            estimator=ESTIMATOR_NAMES.index(values["estimator"]), **fields)
