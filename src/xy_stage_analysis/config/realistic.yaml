# realistic: the `tuned` stage and controllers as a real stage measures them. The drive
# has no velocity sensor: position comes from a 0.1 um encoder with a few nm RMS of
# (seeded) position noise, and every law takes position and velocity from an
# extended-state observer on the nominal model (Kt/M, B/M) instead of the backward
# difference. Every value that differs from tuned.yaml carries a "realistic:" comment;
# docs/sensing.md derives each one and shows what they change.
# How each law is tuned (all on the same stage, timing, current limit and observer):
#   sgn, sat   tuned's constants, the reference's switch (sat: Delta = 0.05 mm/s);
#   sat_phi    sat with AFSMC's boundary layer Phi = eta_D Ts (the fair sat);
#   pid_ff     a servo drive's position mode: w_p = k1 = 0.1/Ts, w_v = 4 w_p,
#              w_i = w_v / 4, velocity and acceleration feed-forward (1/b = M/Kt nominal);
#   afsmc      tuned.yaml's design, unchanged.
# The observer (every law): a triple pole at w_o = 3 k1 = 300 rad/s, three times the
# sliding dynamics it serves (the usual ESO rule w_o = 3-10 w_c, at its low end because
# the encoder's quantisation noise grows with w_o: docs/sensing.md).
# Symbols: Ts = 1 ms, eta_D = D + eta (x: 781, y: 965.29 mm/s^2),
# Phi = eta_D Ts (x: 0.781, y: 0.96529 mm/s) the boundary layer of the fuzzy switch.
/**:
  ros__parameters:
    sample_time: 0.001              # 1 kHz control, zero-order hold (paper §4)

/stage:
  ros__parameters:
    substeps: 10                    # RK4 at 10 kHz (design.md §5.7)
    noise_seed: 1                   # realistic: the position noise is seeded (reproducible)
    x:                              # §4 X-axis numbers read with length in mm (design.md §5.1)
      mass: 3.0                     # M_x = 3e-3 N s^2/mm = 3 kg
      viscous: 100.0                # B_x = 0.1 N s/mm = 100 N s/m
      load_force: 0.1               # F_Lx, opposing +x
      coulomb_friction: 0.15
      static_friction: 0.24
      stribeck_velocity: 0.010      # v_sx = 10 mm/s
      friction_viscous: 0.0         # K_v of Eq. 2 = 0: B is the viscous term
      force_constant: 0.96
      current_limit: 10.0           # our choice: the paper gives none; never reached here
      current_loop: true            # tuned: PMSM q-axis + PI current loop (Eq. 3-6), design.md §5.9
      resistance: 1.2               # current-loop parameters: the schema defaults, written out
      inductance: 0.005
      back_emf: 0.96
      current_bandwidth: 1000.0     # [Hz]; the PI cancels the R-L pole: lag 0.16 ms << Ts
      voltage_limit: 100.0
      encoder_resolution: 1.0e-7    # realistic: a 0.1 um linear encoder
      position_noise: 5.0e-9        # realistic: 5 nm RMS white noise, before quantisation
      measurement_delay: 0          # no transport delay (lockstep: read at t_k)
    y:
      mass: 2.8
      viscous: 120.0
      load_force: 0.1
      coulomb_friction: 0.15
      static_friction: 0.20
      stribeck_velocity: 0.005
      friction_viscous: 0.0
      force_constant: 0.96
      current_limit: 10.0
      current_loop: true            # tuned: as x
      resistance: 1.2
      inductance: 0.005
      back_emf: 0.96
      current_bandwidth: 1000.0
      voltage_limit: 100.0
      encoder_resolution: 1.0e-7    # realistic: as x
      position_noise: 5.0e-9        # realistic: as x
      measurement_delay: 0

/planner:
  ros__parameters:
    contour: star
    duration: 10.0                  # each contour lasts T = 10 s, then holds its end point
    ramp_time: 0.5                  # T_r = min(0.5 s, T_g / 3)
    star_side: 0.025
    circle_radius: 0.025
    four_leaf_radius: 0.0075
    window_side: 0.05
    window_corner_radius: 0.01
    offset_x: 0.0                   # shift of the whole contour [m]
    offset_y: 0.0
    # a toolpath instead of the contour (docs/cli.md, "Toolpaths"): '' streams the contour;
    # else a G-code, DXF or SVG file, in the stage's frame [m], planned under these limits
    toolpath: ""
    feed_velocity_x: 0.02           # per axis [m/s]: the reference contours' ~20 mm/s (rapids too)
    feed_velocity_y: 0.02
    feed_acceleration_x: 0.1        # per axis [m/s^2]: the contours' ramps reach ~0.08
    feed_acceleration_y: 0.1
    feed_jerk_x: 5.0                # per axis [m/s^3]: 20 ms to full acceleration (the approach's)
    feed_jerk_y: 5.0
    corner_tolerance: 1.0e-5        # the reference may cut a corner by 10 um instead of stopping
    default_feed: 0.02              # [m/s]: a move whose file programs no feed (DXF, SVG)
    chord_tolerance: 1.0e-6         # splines and Beziers as lines and arcs within 1 um

# Controller constants in mm-based units (length_unit = 1e-3 m), design.md §5.1-5.6.
/x/controller:
  ros__parameters:
    controller: afsmc
    length_unit: 0.001
    k1: 100.0                       # tuned: k1 Ts = 0.1, a decade below the 1/Ts bandwidth of the switch (ref 10)
    r1: 100000.0                    # tuned: 0.1/Ts^2: integral corner of theta_f a decade below 1/Ts (ref 0.08)
    r2: 0.09                        # unchanged: g^ starts at the true Kt/M (docs/tuned_preset.md)
    r3: 100000.0                    # tuned: 0.1/Ts^2, as r1 (ref 0.07)
    eta: 1.0                        # eta [mm/s^2]
    disturbance_bound: 780.0        # D = (F_L + F_s + B V_design)/M, V_design = 20 mm/s [mm/s^2]
    boundary_layer: 0.05            # Delta [mm/s] of FSMC-sat, unchanged (not part of AFSMC)
    bound_f: 3900.0                 # tuned: M_f = 5 D = sqrt(25) D >= |theta_f*| (ref 20)
    bound_g: 20.0                   # M_g
    bound_p: 781.0                  # tuned: M_p = eta_D: theta_p may move by one eta_D (ref 80)
    theta_g_initial: 320.0          # Kt/M [mm/s^2/A], so g^ starts at the true g
    theta_g_floor: 32.0             # epsilon = 0.1 Kt/M
    theta_p_initial_scale: 1.0      # theta_p(0) = eta_Delta [-1, 0, 1]
    ball_at_initial: true           # balls of radius M centred at theta(0)
    position_universe: 25.0         # tuned: [mm] half-size of the contours (ref pi/6)
    position_width: 6.25            # tuned: [mm] universe/4, the paper's width:universe ratio (ref pi/24)
    velocity_universe: 20.0         # tuned: [mm/s] V_design of design.md §5.4 (ref pi/6)
    velocity_width: 5.0             # tuned: [mm/s] universe/4 (ref pi/24)
    clip_inputs: true
    psi_slope: 5.121638924455826    # tuned: [s/mm] 4/Phi: slope of u_p at s = 0 is eta_D/Phi = 1/Ts (ref 5)
    psi_breakpoint: 0.0             # tuned: [mm/s] NM/PM centred on s = 0: no dead zone (ref 3)
    psi_zero_width: 0.781           # tuned: [mm/s] Phi = eta_D Ts (ref 1)
    psi_pm_printed: false           # PM = [1 + e^{-a(s-b)}]^-1, the mirror of NM
    use_error_in_equivalent: false  # k1 e' in Eq. 14/18 (as Eq. 33 has it)
    projection_printed: false       # Euclidean projection, Eq. 25's sign corrected
    current_limit: 10.0
    # -- the other laws and the estimator (docs/sensing.md) --
    phi_boundary_layer: 0.781       # sat_phi: Phi = eta_D Ts, AFSMC's boundary layer (= psi_zero_width)
    position_bandwidth: 100.0       # pid_ff: w_p = k1 = 0.1/Ts, the surface's time scale [rad/s]
    velocity_bandwidth: 400.0       # pid_ff: w_v = 4 w_p (a cascade's inner loop 4x faster)
    velocity_integral_corner: 100.0 # pid_ff: w_i = w_v / 4 (PI corner below w_v)
    model_gain: 320.0               # nominal Kt/M [mm/s^2/A] (pid_ff's 1/b, observer)
    model_damping: 33.333333333333336   # nominal B/M [1/s] (observer)
    estimator: observer             # realistic: every law works on the observer's estimate
    observer_bandwidth: 300.0       # realistic: w_o = 3 k1 [rad/s], poles at exp(-w_o Ts)
    observer_delay: 0               # = the stage's measurement_delay

/y/controller:
  ros__parameters:
    controller: afsmc
    length_unit: 0.001
    k1: 100.0                       # tuned: as x
    r1: 100000.0                    # tuned: as x
    r2: 0.09
    r3: 100000.0                    # tuned: as x
    eta: 1.0
    disturbance_bound: 964.2857142857143    # (0.1 + 0.20 + 120 * 0.02) / 2.8 [mm/s^2]
    boundary_layer: 0.05
    bound_f: 4821.428571428572      # tuned: 5 D
    bound_g: 20.0
    bound_p: 965.2857142857143      # tuned: eta_D
    theta_g_initial: 342.85714285714283     # 0.96 / 2.8 [mm/s^2/A]
    theta_g_floor: 34.285714285714285
    theta_p_initial_scale: 1.0
    ball_at_initial: true
    position_universe: 25.0         # tuned: as x
    position_width: 6.25            # tuned: as x
    velocity_universe: 20.0         # tuned: as x
    velocity_width: 5.0             # tuned: as x
    clip_inputs: true
    psi_slope: 4.143850821370431    # tuned: 4/Phi
    psi_breakpoint: 0.0             # tuned: as x
    psi_zero_width: 0.9652857142857143  # tuned: Phi = eta_D Ts
    psi_pm_printed: false
    use_error_in_equivalent: false
    projection_printed: false
    current_limit: 10.0
    # -- the other laws and the estimator (docs/sensing.md) --
    phi_boundary_layer: 0.9652857142857143  # sat_phi: Phi = eta_D Ts (= psi_zero_width)
    position_bandwidth: 100.0       # pid_ff: as x
    velocity_bandwidth: 400.0
    velocity_integral_corner: 100.0
    model_gain: 342.85714285714283  # nominal Kt/M
    model_damping: 42.85714285714286    # nominal B/M [1/s]
    estimator: observer             # realistic: as x
    observer_bandwidth: 300.0       # realistic: as x
    observer_delay: 0
