"""Parameters of the stage node (``/stage`` in ``config/*.yaml``): one source of truth.

Each entry: name -> dict(default, description, and ``range`` (inclusive) or ``choices``).
The type is the default's type, as ROS 2 infers it from the declared default. Per-axis
entries appear once per joint, prefixed ``x.`` and ``y.``.
"""
from __future__ import annotations

from xy_stage_sim.plant import MAX_MEASUREMENT_DELAY, AxisPlant

AXES = ("x", "y")

STAGE_PARAMETERS = {
    "sample_time": dict(default=0.001, range=(1e-5, 0.1),
                        description="control sample time Ts: the command is held (ZOH) for Ts [s]"),
    "substeps": dict(default=10, range=(1, 1000),
                     description="RK4 sub-steps per sample (10 gives 10 kHz at Ts = 1 ms)"),
    "noise_seed": dict(default=0, range=(0, 2**31 - 1),
                       description="seed of the position noise: the noise of tick k on an "
                                   "axis is a pure function of (seed, axis, k)"),
    # node behaviour (the drive contract): none of these change the physics
    "mode": dict(default="lockstep", choices=("lockstep", "realtime"),
                 description="lockstep: step when every axis answered the tick and publish "
                             "/clock; realtime: tick on the wall clock at 1/Ts"),
    "joint_names": dict(default=("x", "y"), length=2,
                        description="JointState names of the x and y axes"),
    "max_ticks": dict(default=0, range=(0, 10**9),
                      description="stop after this many plant steps (0: run until shut down)"),
    "auto_enable": dict(default=False, description="servo on at start (else: call enable)"),
    "expected_subscribers": dict(default=1, range=(0, 100),
                                 description="lockstep: matched /joint_states subscribers "
                                             "to wait for before tick 0"),
    "command_timeout": dict(default=1.0, range=(1e-3, 3600.0),
                            description="a command older than this (wall time) faults the "
                                        "stage [s]"),
    "start_delay": dict(default=0.1, range=(0.0, 60.0),
                        description="realtime: wall time between enable and tick 0 [s]"),
    "diagnostics_period": dict(default=0.1, range=(1e-3, 60.0),
                               description="period of /diagnostics in stage time [s]"),
}

AXIS_PARAMETERS = {
    "mass": dict(default=3.0, range=(1e-6, 1e4), description="moving mass M [kg]"),
    "viscous": dict(default=100.0, range=(0.0, 1e6), description="viscous coefficient B [N s/m]"),
    "load_force": dict(default=0.1, range=(-1e4, 1e4),
                       description="constant load F_L opposing +axis [N]"),
    "coulomb_friction": dict(default=0.15, range=(0.0, 1e4), description="Coulomb friction F_C [N]"),
    "static_friction": dict(default=0.24, range=(0.0, 1e4),
                            description="static (breakaway) friction F_S [N]"),
    "stribeck_velocity": dict(default=0.010, range=(1e-9, 1e3),
                              description="Stribeck velocity v_S of Eq. 2 [m/s]"),
    "friction_viscous": dict(default=0.0, range=(0.0, 1e6),
                             description="K_v of Eq. 2 [N s/m] (0: B already is the viscous term)"),
    "force_constant": dict(default=0.96, range=(1e-6, 1e4), description="force constant Kt [N/A]"),
    "current_limit": dict(default=10.0, range=(1e-6, 1e4),
                          description="drive current limit |i_q*| [A]"),
    "mass_uncertainty": dict(default=0.0, range=(-1e4, 1e4),
                             description="Delta M added to the mass [kg]"),
    "viscous_uncertainty": dict(default=0.0, range=(-1e6, 1e6),
                                description="Delta B added to B [N s/m]"),
    "disturbance_force": dict(default=0.0, range=(-1e4, 1e4),
                              description="extra constant load along +axis [N]"),
    "disturbance_amplitude": dict(default=0.0, range=(0.0, 1e4),
                                  description="amplitude of a sinusoidal extra load [N]"),
    "disturbance_frequency": dict(default=0.0, range=(0.0, 1e4),
                                  description="frequency of the sinusoidal load [Hz]"),
    "cross_coupling": dict(default=0.0, range=(-10.0, 10.0),
                           description="force from the other axis as a fraction of its Kt i_q*"),
    "encoder_resolution": dict(default=0.0, range=(0.0, 1.0),
                               description="encoder step [m] (0: no quantisation); with no "
                                           "step, noise or delay the stage reports the exact "
                                           "position and velocity, otherwise the reading and "
                                           "its backward difference"),
    "position_noise": dict(default=0.0, range=(0.0, 1e-3),
                           description="RMS of white noise added to the position before the "
                                       "encoder quantises it [m] (seeded: noise_seed)"),
    "measurement_delay": dict(default=0, range=(0, MAX_MEASUREMENT_DELAY),
                              description="transport delay of the position reading [whole "
                                          "samples]"),
    "current_loop": dict(default=False,
                         description="simulate the PMSM q-axis with a PI current loop (Eq. 3-6)"),
    "resistance": dict(default=1.2, range=(1e-6, 1e4), description="stator resistance R [Ohm]"),
    "inductance": dict(default=0.005, range=(1e-9, 10.0), description="q-axis inductance L_q [H]"),
    "back_emf": dict(default=0.96, range=(0.0, 1e4), description="back-emf constant [V s/m]"),
    "current_bandwidth": dict(default=1000.0, range=(1.0, 1e6),
                              description="bandwidth of the PI current loop [Hz]"),
    "voltage_limit": dict(default=100.0, range=(1e-3, 1e5), description="|V_q| limit [V]"),
    # drive-side limits and start (not part of the physics)
    "initial_position": dict(default=0.0, range=(-1.0, 1.0),
                             description="position at start, at rest and stuck [m]"),
    "travel_min": dict(default=-0.13, range=(-10.0, 10.0),
                       description="lower travel limit; beyond it the stage faults [m]"),
    "travel_max": dict(default=0.13, range=(-10.0, 10.0),
                       description="upper travel limit [m] (paper: 260 mm x, 350 mm y)"),
    "following_error_limit": dict(default=0.005, range=(0.0, 10.0),
                                  description="|setpoint - position| beyond this faults the "
                                              "stage [m]; 0 disables the check"),
}


AXIS_DEFAULT_OVERRIDES = {"y": {"travel_min": -0.175, "travel_max": 0.175}}


def stage_parameter_schema() -> dict:
    """The flat schema of the stage node: global entries plus ``x.*`` and ``y.*``."""
    schema = dict(STAGE_PARAMETERS)
    for axis in AXES:
        for name, spec in AXIS_PARAMETERS.items():
            override = AXIS_DEFAULT_OVERRIDES.get(axis, {}).get(name)
            schema[f"{axis}.{name}"] = spec if override is None else dict(spec, default=override)
    return schema


DERIVED_FIELDS = ("noise_seed", "noise_stream")   # AxisPlant fields that are not x.* / y.*


def axis_plant(values: dict, axis: str) -> AxisPlant:
    """Build the ``AxisPlant`` of ``axis`` from validated flat stage parameters: the
    ``axis.*`` entries, the stage's ``noise_seed`` and the axis' index as noise stream."""
    fields = {name: values[f"{axis}.{name}"] for name in AxisPlant._fields
              if name not in DERIVED_FIELDS}
    return AxisPlant(**fields, noise_seed=int(values["noise_seed"]),
                     noise_stream=AXES.index(axis))
