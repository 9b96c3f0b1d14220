# reference: Section 4 of the paper with the minimum corrections of design.md §5.
# ROS 2 parameter file: `--ros-args --params-file config/reference.yaml` loads it on the
# nodes; `xystage batch --preset reference` runs it without ROS. SI units unless noted.
# Every correction is a parameter; README.md ("Presets") explains each one.
# The laws beyond the paper (docs/sensing.md): sat_phi is FSMC-sat with
# AFSMC's boundary layer (here the paper's ZO width, 1 mm/s: AFSMC's switch has a dead zone,
# not a linear layer); pid_ff is a servo drive's position mode with gains from bandwidths on
# the sliding laws' time scale (w_p = k1, w_v = 4 w_p, w_i = w_v / 4); no estimator (the
# stage measures exactly).
/**:
  ros__parameters:
    sample_time: 0.001              # 1 kHz control, zero-order hold (paper §4)

/stage:
  ros__parameters:
    substeps: 10                    # RK4 at 10 kHz (design.md §5.7)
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
      current_loop: false           # ideal current source: F_e = Kt i_q* (design.md §5.7)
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
      current_loop: false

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
    # the approach from wherever the stage is to the contour's start (none when it is there)
    approach: true
    approach_speed: 0.02            # per axis [m/s]: V_design of D (the laws' design speed)
    approach_acceleration: 0.2      # per axis [m/s^2]: (M a + B v + F_L + F_S)/Kt < 3.1 A of 10 A
    approach_jerk: 5.0              # per axis [m/s^3]: 40 ms to full acceleration
    approach_tolerance: 1.0e-5      # closer than 10 um on both axes: the contour starts at once
    x.travel_min: -0.13             # the travel the approach stays in: = /stage's
    x.travel_max: 0.13              # (the stage's default: paper, 260 mm x 350 mm)
    y.travel_min: -0.175
    y.travel_max: 0.175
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
    k1: 10.0
    r1: 0.08
    r2: 0.09
    r3: 0.07
    eta: 1.0                        # eta [mm/s^2]
    disturbance_bound: 780.0        # D = (F_L + F_s + B V_design)/M, V_design = 20 mm/s [mm/s^2]
    boundary_layer: 0.05            # Delta [mm/s]
    bound_f: 20.0                   # M_f
    bound_g: 20.0                   # M_g
    bound_p: 80.0                   # M_p
    theta_g_initial: 320.0          # Kt/M [mm/s^2/A], so g^ starts at the true g
    theta_g_floor: 32.0             # epsilon = 0.1 Kt/M
    theta_p_initial_scale: 1.0      # theta_p(0) = eta_Delta [-1, 0, 1]
    ball_at_initial: true           # balls of radius M centred at theta(0)
    position_universe: 0.5235987755982988   # pi/6 [mm]
    position_width: 0.1308996938995747      # pi/24 [mm]
    velocity_universe: 0.5235987755982988   # pi/6 [mm/s]
    velocity_width: 0.1308996938995747      # pi/24 [mm/s]
    clip_inputs: true
    psi_slope: 5.0
    psi_breakpoint: 3.0             # [mm/s]
    psi_zero_width: 1.0             # [mm/s]
    psi_pm_printed: false           # PM = [1 + e^{-5(s-3)}]^-1, the mirror of NM
    use_error_in_equivalent: false  # k1 e' in Eq. 14/18 (as Eq. 33 has it)
    projection_printed: false       # Euclidean projection, Eq. 25's sign corrected
    current_limit: 10.0
    # -- the other laws and the estimator (docs/sensing.md) --
    phi_boundary_layer: 1.0                 # sat_phi: the paper's ZO width w [mm/s] (no linear layer in AFSMC here)
    position_bandwidth: 10.0                # pid_ff: w_p = k1: the surface's time scale [rad/s]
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
    length_unit: 0.001
    k1: 10.0
    r1: 0.08
    r2: 0.09
    r3: 0.07
    eta: 1.0
    disturbance_bound: 964.2857142857143    # (0.1 + 0.20 + 120 * 0.02) / 2.8 [mm/s^2]
    boundary_layer: 0.05
    bound_f: 20.0
    bound_g: 20.0
    bound_p: 80.0
    theta_g_initial: 342.85714285714283     # 0.96 / 2.8 [mm/s^2/A]
    theta_g_floor: 34.285714285714285
    theta_p_initial_scale: 1.0
    ball_at_initial: true
    position_universe: 0.5235987755982988
    position_width: 0.1308996938995747
    velocity_universe: 0.5235987755982988
    velocity_width: 0.1308996938995747
    clip_inputs: true
    psi_slope: 5.0
    psi_breakpoint: 3.0
    psi_zero_width: 1.0
    psi_pm_printed: false
    use_error_in_equivalent: false
    projection_printed: false
    current_limit: 10.0
    # -- the other laws and the estimator (docs/sensing.md) --
    phi_boundary_layer: 1.0                 # sat_phi: as x
    position_bandwidth: 10.0                # pid_ff: w_p = k1 [rad/s]
    velocity_bandwidth: 40.0                # pid_ff: w_v = 4 w_p (a cascade's inner loop 4x faster)
    velocity_integral_corner: 10.0          # pid_ff: w_i = w_v / 4 (PI corner below w_v)
    model_gain: 342.85714285714283          # nominal Kt/M (pid_ff's 1/b, observer)
    model_damping: 42.85714285714286        # nominal B/M [1/s] (observer)
    estimator: difference                   # the drive's reading
    observer_bandwidth: 300.0               # not used by the difference estimator
    observer_delay: 0
