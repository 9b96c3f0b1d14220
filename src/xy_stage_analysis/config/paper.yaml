# paper: Section 4 taken literally. It does not work, and is kept so that anyone can see
# that: read in SI the masses are 3 g, the Stribeck velocities 10 m/s and 5 m/s, the
# switching gain eta_Delta = 1 m/s^2 moves 3 mN, and the stage never breaks away from
# its 0.24 N of static friction. README.md ("Presets") lists every literal reading.
# The laws beyond the paper (docs/sensing.md) take the rules of reference.yaml
# on these literal numbers (SI: Kt/M = 0.96 / 0.003 = 320 m/s^2/A); they are not the paper's.
/**:
  ros__parameters:
    sample_time: 0.001

/stage:
  ros__parameters:
    substeps: 10
    x:
      mass: 0.003                   # M_x = 3e-3 N s^2/m, as printed
      viscous: 0.1                  # B_x = 0.1 N s/m
      load_force: 0.1
      coulomb_friction: 0.15
      static_friction: 0.24
      stribeck_velocity: 10.0       # V_sx = 10 m/s
      friction_viscous: 0.0
      force_constant: 0.96
      current_limit: 10.0
      current_loop: false
    y:
      mass: 0.0028
      viscous: 0.12
      load_force: 0.1
      coulomb_friction: 0.15
      static_friction: 0.20
      stribeck_velocity: 5.0
      friction_viscous: 0.0
      force_constant: 0.96
      current_limit: 10.0
      current_loop: false

/planner:
  ros__parameters:
    contour: star
    duration: 10.0
    ramp_time: 0.5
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

/x/controller:
  ros__parameters:
    controller: afsmc
    length_unit: 1.0                # the paper's numbers in SI
    k1: 10.0
    r1: 0.08
    r2: 0.09
    r3: 0.07
    eta: 1.0                        # eta_Delta = 1, as printed
    disturbance_bound: 0.0
    boundary_layer: 0.05
    bound_f: 20.0
    bound_g: 20.0
    bound_p: 80.0
    theta_g_initial: 0.0            # theta(0) = 0 as printed ...
    theta_g_floor: 32.0             # ... but g^ = 0 divides by zero: the paper gives no
                                    # epsilon, we take 0.1 Kt/M and start there
    theta_p_initial_scale: 0.0
    ball_at_initial: false          # |theta| <= M about the origin
    position_universe: 0.5235987755982988   # pi/6 m
    position_width: 0.1308996938995747
    velocity_universe: 0.5235987755982988
    velocity_width: 0.1308996938995747
    clip_inputs: false
    psi_slope: 5.0
    psi_breakpoint: 3.0
    psi_zero_width: 1.0
    psi_pm_printed: true            # Eq. 40's PM set as printed
    use_error_in_equivalent: true   # k1 e in Eq. 14/18 as printed
    projection_printed: true        # Eq. 22-25 as printed (Eq. 25 with the wrong sign)
    current_limit: 10.0
    # -- the other laws and the estimator (docs/sensing.md) --
    phi_boundary_layer: 1.0                 # sat_phi: the paper's ZO width w [m/s, as printed]
    position_bandwidth: 10.0                # pid_ff: w_p = k1 [rad/s]
    velocity_bandwidth: 40.0                # pid_ff: w_v = 4 w_p (a cascade's inner loop 4x faster)
    velocity_integral_corner: 10.0          # pid_ff: w_i = w_v / 4 (PI corner below w_v)
    model_gain: 320.0                       # nominal Kt/M (pid_ff's 1/b, observer)
    model_damping: 33.333333333333336       # nominal B/M [1/s] (observer)
    estimator: difference                   # the drive's reading
    observer_bandwidth: 300.0               # not used by the difference estimator
    observer_delay: 0

/y/controller:
  ros__parameters:
    controller: afsmc
    length_unit: 1.0
    k1: 10.0
    r1: 0.08
    r2: 0.09
    r3: 0.07
    eta: 1.0
    disturbance_bound: 0.0
    boundary_layer: 0.05
    bound_f: 20.0
    bound_g: 20.0
    bound_p: 80.0
    theta_g_initial: 0.0
    theta_g_floor: 34.285714285714285
    theta_p_initial_scale: 0.0
    ball_at_initial: false
    position_universe: 0.5235987755982988
    position_width: 0.1308996938995747
    velocity_universe: 0.5235987755982988
    velocity_width: 0.1308996938995747
    clip_inputs: false
    psi_slope: 5.0
    psi_breakpoint: 3.0
    psi_zero_width: 1.0
    psi_pm_printed: true
    use_error_in_equivalent: true
    projection_printed: true
    current_limit: 10.0
    # -- the other laws and the estimator (docs/sensing.md) --
    phi_boundary_layer: 1.0                 # sat_phi: as x
    position_bandwidth: 10.0                # pid_ff: w_p = k1 [rad/s]
    velocity_bandwidth: 40.0                # pid_ff: w_v = 4 w_p (a cascade's inner loop 4x faster)
    velocity_integral_corner: 10.0          # pid_ff: w_i = w_v / 4 (PI corner below w_v)
    model_gain: 342.85714285714283          # nominal Kt/M (pid_ff's 1/b, observer)
    model_damping: 42.857142857142854       # nominal B/M [1/s] (observer)
    estimator: difference                   # the drive's reading
    observer_bandwidth: 300.0               # not used by the difference estimator
    observer_delay: 0
