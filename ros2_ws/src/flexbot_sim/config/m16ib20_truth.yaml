# FlexBot TRUTH: every physical number of the simulated FANUC M-16iB/20-like arm, the plant as it
# is.  Only the simulator reads this file (DESIGN.md section 7); the servo and the tuners work
# from the nominal model of flexbot_description (config/m16ib20_nominal.yaml), which differs
# from this file the way a catalogue differs from a robot.
#
# Units SI. "motor side" = before the reducer (rad of the motor shaft), "load side" = after it.
# Equations refer to M. Chan's dissertation (eqs. 2.1-2.13, 2.9-2.10, 3.17); DESIGN.md = ../shared
# design notes, section 4.  FANUC publishes no link inertias, gear ratios or rotor inertias, so
# most numbers below are ESTIMATES; each carries its source or the reasoning behind it.
# The constraints the estimates must meet (checked by test/test_sim_params.py):
#   * J1-J3: clear antiresonance and resonance near 10 Hz in u -> dtheta_m (eq. 2.7, Figs 2.9-2.11)
#     at the identification posture; J2 much stiffer than J1 and J3 (sec. 5.3);
#   * J4-J6: like the damped inertia 1/(J s + D) of eq. 3.17 up to about 10 Hz (Figs 3.6-3.8),
#     reducer modes above (25-60 Hz);
#   * the gains of Table 2.1 and Table 3.1 (motor side, Kp [1/s], Kv [N m s/rad], Ki [N m/rad],
#     C(s) of eq. 2.12) stabilise eq. 2.3, also with a one-sample (0.5 ms) delay.

joint_names: [joint_1, joint_2, joint_3, joint_4, joint_5, joint_6]   # DESIGN.md sec. 3

# Standard gravity [m/s^2]; source: ISO 80000-3 conventional value.
gravity: 9.80665

joints:
  # Gear ratio N [-] (motor rad per load rad), eq. 2.1.  Estimate: N = motor top speed / joint
  # speed limit, with a 4000 rpm (418.9 rad/s) top speed (the "/4000" class of FANUC alpha-iS
  # servo motors) and the joint speed limits below; rounded.  J1: 418.9/2.8798 = 145.5,
  # J2: same, J3: 418.9/3.0543 = 137.1, J4: 418.9/6.1087 = 68.6, J5: 418.9/5.9341 = 70.6,
  # J6: 418.9/9.0757 = 46.2.  (RV reducers with an input spur stage reach 100-200, harmonic
  # drives 30-160: these are inside both ranges.)
  gear_ratio:
    - 145.0   # J1 (RV): 418.9 rad/s / 2.8798 rad/s
    - 145.0   # J2 (RV): 418.9 rad/s / 2.8798 rad/s
    - 137.0   # J3 (RV): 418.9 rad/s / 3.0543 rad/s
    - 68.0    # J4 (harmonic drive): 418.9 / 6.1087
    - 70.0    # J5 (harmonic drive): 418.9 / 5.9341
    - 46.0    # J6 (harmonic drive): 418.9 / 9.0757

  # Motor rotor inertia J_m [kg m^2] (incl. brake and input gear).  Estimates pinned by the
  # dissertation's gains: the velocity loop of eq. 3.18 has bandwidth ~ Kv/(J_m + J_l/N^2); with
  # the Table 2.1/3.1 Kv values this must be a few Hz for J1-J3 (J1: Kv = 0.23 -> reduced inertia
  # 0.005-0.01 kg m^2) and reach up to ~20 Hz for the wrist (sec. 3.6 "as high as 20 Hz").
  # Table 3.1 J5/J6 (Kv = Ki = 0.002 / 0.004) are only stable (Routh on eq. 2.12 x 1/(s(Js+D)))
  # for reduced inertias below 0.0022 / 0.0042 kg m^2.  Orders of magnitude agree with
  # 2-4 kW (J1-J3) and 0.2-0.75 kW (wrist) servo motors.
  motor_inertia:
    - 0.0040   # J1: reduced inertia 0.0040 + J_l/N^2 = ~0.0066 at the identification posture
    - 0.0040   # J2: same motor class as J1 (J2 carries the largest gravity torque)
    - 0.0012   # J3: Kv = 0.0507 (Tables 2.1, 3.1) -> ~4 Hz velocity loop with J_l/N^2 added
    - 0.00020  # J4: Kv = 0.056 (Table 3.1) -> ~20 Hz velocity loop (sec. 3.6)
    - 0.00006  # J5: Kv = 0.002..0.0046 -> 4-9 Hz velocity loop; Routh bound 0.0022
    - 0.000020 # J6: Kv = 0.004..0.0069 -> ~20-35 Hz velocity loop; Routh bound 0.0042

  # Motor viscous damping d_m [N m s/rad] (D of eq. 3.17).  Estimate: 1.5 % of the motor's
  # peak torque (torque_limit) at its 418.9 rad/s top speed: d_m = 0.015 * torque_limit / 418.9.
  motor_damping:
    - 0.0014    # J1: 0.015 * 40 / 418.9
    - 0.0014    # J2: 0.015 * 40 / 418.9
    - 0.00072   # J3: 0.015 * 20 / 418.9
    - 0.00018   # J4: 0.015 * 5 / 418.9
    - 0.00018   # J5: 0.015 * 5 / 418.9
    - 0.00009   # J6: 0.015 * 2.5 / 418.9

  # Motor-side Coulomb friction F_mc [N m] (eq. 2.10; bearings, seals, brake drag).  Estimate:
  # ~0.4 % of the peak torque, the order of a servo motor's friction torque.
  motor_coulomb:
    - 0.15    # J1: 0.4 % of 40 N m
    - 0.15    # J2: 0.4 % of 40 N m
    - 0.08    # J3: 0.4 % of 20 N m
    - 0.02    # J4: 0.4 % of 5 N m
    - 0.02    # J5: 0.4 % of 5 N m
    - 0.01    # J6: 0.4 % of 2.5 N m

  # Reducer stiffness k_j [N m/rad], load side (eq. 2.2).  Lumped: reducer + bearings + link and
  # base compliance, so lower than RV/harmonic-drive catalogue torsional rigidity (which alone
  # would put the J1 mode near 20 Hz).  Sized from the measured modes: with J_l = M(q)_ii at the
  # identification posture (see the table of scripts/make_sim_figures.py):
  #   J1: antiresonance sqrt(k/J_l)/2pi ~ 8 Hz, resonance ~ 10-11 Hz (Fig. 2.9, "about 10 Hz");
  #   J2: "much stiffer" (sec. 5.3): ~2.5x k of J1, antiresonance ~ 13 Hz;
  #   J3: antiresonance ~ 9 Hz (Fig. 2.11);
  #   J4-J6: modes 25-60 Hz (Figs 3.6-3.8: the damped-inertia model holds up to ~10 Hz). The
  #   wrist values also lump the long drive shafts and bevel gears from the forearm-rear motors.
  joint_stiffness:
    - 1.30e5   # J1: J_l ~ 48 kg m^2 -> f_ar ~ 8.3 Hz
    - 4.50e5   # J2: J_l ~ 63 kg m^2 -> f_ar ~ 13 Hz (3.5x J1, 14x J3)
    - 3.20e4   # J3: J_l ~ 8.9 kg m^2 -> f_ar ~ 9.5 Hz
    - 6.0e3    # J4: J_l ~ 0.17 kg m^2 -> f_ar ~ 30 Hz
    - 7.0e3    # J5: J_l ~ 0.089 kg m^2 -> f_ar ~ 45 Hz
    - 1.0e3    # J6: J_l ~ 0.0069 kg m^2 -> f_ar ~ 60 Hz

  # Reducer damping d_j [N m s/rad], load side (eq. 2.2).  Sized for a damping ratio of the
  # antiresonance zeta = d_j / (2 sqrt(k_j J_l)) ~ 0.03 at the identification posture (J1-J3:
  # a clear notch and peak as in Figs 2.9-2.11) and ~ 0.02 for the wrist (harmonic drives are
  # lightly damped; keeps the wrist's close notch/peak pair visible).
  joint_damping:
    - 150.0   # J1: 2 * 0.03 * sqrt(1.3e5 * 47.8)
    - 320.0   # J2: 2 * 0.03 * sqrt(4.5e5 * 63.2)
    - 32.0    # J3: 2 * 0.03 * sqrt(3.2e4 * 8.91)
    - 1.28    # J4: 2 * 0.02 * sqrt(6e3 * 0.172)
    - 1.0     # J5: 2 * 0.02 * sqrt(7e3 * 0.089)
    - 0.105   # J6: 2 * 0.02 * sqrt(1e3 * 0.0069)

  # Load-side viscous friction D_l [N m s/rad] (eq. 2.9; reducer churning, output seals).
  # Estimate: half the motor's damping reflected to the load, 0.5 * N^2 * d_m.
  load_damping:
    - 14.7    # J1: 0.5 * 145^2 * 0.0014
    - 14.7    # J2
    - 6.8     # J3: 0.5 * 137^2 * 0.00072
    - 0.42    # J4: 0.5 * 68^2 * 0.00018
    - 0.44    # J5: 0.5 * 70^2 * 0.00018
    - 0.095   # J6: 0.5 * 46^2 * 0.00009

  # Load-side Coulomb friction F_lc [N m] (eq. 2.9; reducer meshing f_nl,j, output seals).
  # Estimate: about the motor-side value reflected (N * F_mc / 1.5), so the joint's total
  # Coulomb torque F_lc + N F_mc (eq. 2.11) is ~1 % of its peak torque N * torque_limit.
  load_coulomb:
    - 15.0    # J1: ~ 145 * 0.15 / 1.5
    - 15.0    # J2
    - 7.0     # J3: ~ 137 * 0.08 / 1.5
    - 0.9     # J4: ~ 68 * 0.02 / 1.5
    - 0.9     # J5: ~ 70 * 0.02 / 1.5
    - 0.2     # J6: ~ 46 * 0.01 / 2.3 (lowered: the light J6 output needs a small F_c / v_s)

  # Motor torque limit [N m] (amplifier + motor peak).  Estimate: J2 must hold the arm
  # stretched horizontally with 20 kg (~1000 N m load side = ~7 N m motor side) and accelerate
  # it, J1 the same motor class; J3 about half; wrist motors sized to ~5x the catalogue-class
  # wrist moments of a 20 kg robot (~44 N m J4/J5, ~22 N m J6) divided by N.
  torque_limit:
    - 40.0    # J1
    - 40.0    # J2
    - 20.0    # J3
    - 5.0     # J4: 5 * 68 = 340 N m load side peak
    - 5.0     # J5: 5 * 70 = 350 N m
    - 2.5     # J6: 2.5 * 46 = 115 N m

  # Transmission error q~ = A sin(h theta_m + phi) [rad, load side] (eqs. 2.1, 2.9).
  # Amplitude: RV reducers ~ 1 arcmin angular transmission error class -> A ~ 0.7e-4 rad
  # (~15 arcsec, peak-to-peak 30 arcsec); harmonic drives ~ 1 arcmin accuracy class -> A ~ 1.5e-4.
  te_amplitude:
    - 7.0e-5    # J1 RV
    - 7.0e-5    # J2 RV
    - 7.0e-5    # J3 RV
    - 1.5e-4    # J4 harmonic drive
    - 1.5e-4    # J5 harmonic drive
    - 1.5e-4    # J6 harmonic drive
  # Harmonic h of the motor angle: 8x for RV reducers (sec. 2.4), 2x for harmonic drives (sec. 2.2).
  te_harmonic:
    - 8   # J1 RV, sec. 2.4
    - 8   # J2 RV
    - 8   # J3 RV
    - 2   # J4 harmonic drive, sec. 2.2 ("twice the wave generator rotation")
    - 2   # J5
    - 2   # J6
  # Phase phi [rad]: no data; arbitrary distinct fixed values so runs are repeatable.
  te_phase:
    - 0.0   # J1 arbitrary
    - 1.1   # J2 arbitrary
    - 2.3   # J3 arbitrary
    - 0.5   # J4 arbitrary
    - 1.7   # J5 arbitrary
    - 2.9   # J6 arbitrary

  # Encoder counts per motor revolution: 2^20 (DESIGN.md sec. 4, FANUC alpha-i pulsecoder class).
  encoder_counts:
    - 1048576   # J1: 2^20
    - 1048576   # J2: 2^20
    - 1048576   # J3: 2^20
    - 1048576   # J4: 2^20
    - 1048576   # J5: 2^20
    - 1048576   # J6: 2^20

  # Joint position limits [rad, load side]: DESIGN.md sec. 4 (ROS-Industrial m16ib20 macro).
  position_lower:
    - -2.9671   # J1 DESIGN.md
    - -1.5708   # J2 DESIGN.md
    - -2.9671   # J3 DESIGN.md
    - -3.4907   # J4 DESIGN.md
    - -2.4435   # J5 DESIGN.md
    - -7.8540   # J6 DESIGN.md
  position_upper:
    - 2.9671    # J1 DESIGN.md
    - 2.7925    # J2 DESIGN.md
    - 5.0615    # J3 DESIGN.md
    - 3.4907    # J4 DESIGN.md
    - 2.4435    # J5 DESIGN.md
    - 7.8540    # J6 DESIGN.md
  # Joint velocity limits [rad/s, load side]: DESIGN.md sec. 4.
  velocity_limit:
    - 2.8798   # J1 DESIGN.md
    - 2.8798   # J2 DESIGN.md
    - 3.0543   # J3 DESIGN.md
    - 6.1087   # J4 DESIGN.md
    - 5.9341   # J5 DESIGN.md
    - 9.0757   # J6 DESIGN.md

  # Coulomb smoothing speed v_s [rad/s, load side]: sgn(v) -> tanh(v / v_s) on the load side and
  # tanh(dtheta_m / (N v_s)) on the motor side (same reducer speed).  Small against the joint
  # speeds of the tasks (0.4-1 rad/s) but large enough that the slope F_c / v_s stays within the
  # explicit integrator's margin (dynamics.default_substeps checks it).
  coulomb_velocity:
    - 0.005   # J1: 0.25 % of the speed limit
    - 0.005   # J2
    - 0.005   # J3
    - 0.02    # J4: the light wrist needs a softer slope for the explicit step
    - 0.02    # J5
    - 0.05    # J6: 0.55 % of the speed limit

# The servo drive and the motor-side drive train (flexbot_sim/drive.py, eqs. D.1-D.2 there): what
# limits the real arm's gains (sec. 3.7: J4 and J6 "extremely sensitive to their velocity gain Kv
# ... beyond a certain value [the joint would] abruptly ... chatter significantly"; Table 4.1: the
# plain PID of J4 stable for Kv < 0.25).  Without these the two-mass joint with collocated motor
# feedback is stable for any positive gains in continuous time and only the sampling limits Kv
# (J4 ~0.8, J6 ~0.08: 3x-12x beyond the dissertation).  Chosen as the smallest set that brings
# the limits to the dissertation's (scripts/stable_ranges.py prints them):
#   * current loop + transport delay (all joints): the phase lag every real drive adds; alone it
#     puts J4's limit at ~0.4 (Table 4.1: < 0.25 stable) and gives J1-J3 finite limits;
#   * drive-train shafts (J5, J6 only): the small rotors of the wrist motors behind long shafts
#     and bevel gears to large wave generators; the lightly damped mode they make is what the
#     velocity loop excites (the high-frequency "chatter") at a few times the tuned Kv.  J4's
#     motor drives its reducer at the rear of the forearm directly (no long shaft), and the RV
#     joints J1-J3 have their input stage on the motor shaft (stiff): rigid there.
drive:
  # Current (torque) loop bandwidth [Hz], first order (D.1).  Estimate: FANUC alpha-i class
  # amplifiers close the current loop at 8-16 kHz with a bandwidth of 1-2 kHz (the brief's
  # range for a digital servo amplifier); the middle of that range for every axis.
  current_loop_bandwidth_hz:
    - 1500.0   # J1: 1-2 kHz class, middle
    - 1500.0   # J2: same amplifier class
    - 1500.0   # J3
    - 1500.0   # J4
    - 1500.0   # J5
    - 1500.0   # J6
  # Transport delay [s] from the sample instant until the command takes effect (D.1), a fraction
  # of the 0.5 ms sample.  Sec. 2.3 / Fig. 2.5: the xPC target's torque command goes through the
  # digital-to-analog servo adaptor (DSA) to the robot controller, which converts it to current;
  # the encoders come back over the HSSB serial bus.  Estimate: half a sample for the two
  # transfers and the drive's own computation (0.25 ms).
  transport_delay:
    - 2.5e-4   # J1: DSA + HSSB path, half a 0.5 ms sample (estimate)
    - 2.5e-4   # J2: same path for every axis
    - 2.5e-4   # J3
    - 2.5e-4   # J4
    - 2.5e-4   # J5
    - 2.5e-4   # J6
  # Share of the motor-side inertia J_m behind the drive-train shaft (the reducer input: wave
  # generator, bevel gear pair, shaft) f = J_in / J_m (D.2); the rotor with the encoder keeps
  # (1 - f) J_m.  Harmonic Drive CSF catalogue wave-generator inertias: size 17 0.079e-4,
  # size 25 0.413e-4 kg m^2.  J5 (a size-25 unit for ~350 N m peak): 0.41e-4 + ~0.13e-4 bevel
  # gears and shaft = 0.54e-4 of J_m = 0.6e-4 -> 0.9 (a small ~0.2 kW rotor, 0.6e-5).  J6
  # (size 17): 0.08e-4 + ~0.02e-4 = 0.1e-4 of 0.2e-4 -> 0.5.  J1-J4: 0 (rigid, see above).
  shaft_inertia_fraction:
    - 0.0   # J1: RV input stage on the motor shaft, rigid
    - 0.0   # J2: same
    - 0.0   # J3: same
    - 0.0   # J4: motor drives the J4 reducer directly at the forearm rear, rigid
    - 0.9   # J5: size-25 wave generator + bevel gears + shaft behind a ~0.6e-5 rotor
    - 0.5   # J6: size-17 wave generator + bevel gears + shaft, half of J_m
  # The shaft's own mode sqrt(k_s (1/J_r + 1/J_in)) / 2 pi [Hz] (0 = rigid).  Estimate: a
  # ~0.6 m hollow steel shaft through the forearm tube with a bevel-gear mesh puts the
  # first torsional mode of a wrist drive train at a few hundred Hz, above the 25-65 Hz reducer
  # modes and below the 1 kHz class of a motor's own shaft; 250 / 200 Hz here (J5's longer
  # shaft carries a lighter rotor against a heavier input).  Sized so that chatter begins at
  # 2-3x the Table 3.1 Kv (sec. 3.7).
  shaft_frequency_hz:
    - 0.0     # J1 rigid
    - 0.0     # J2 rigid
    - 0.0     # J3 rigid
    - 0.0     # J4 rigid
    - 250.0   # J5: forearm shaft + bevel gears, torsional mode (estimate)
    - 200.0   # J6: forearm shaft + bevel gears, torsional mode (estimate)
  # Damping ratio of the shaft mode.  Estimate: steel shafts and gear meshes are lightly damped
  # (structural damping 0.02-0.05; the bearings and the grease of the bevel mesh add a little).
  shaft_damping_ratio:
    - 0.0    # J1 (no shaft mode)
    - 0.0    # J2
    - 0.0    # J3
    - 0.0    # J4
    - 0.05   # J5: upper end of structural damping
    - 0.05   # J6: same

kinematics:
  # DESIGN.md sec. 4 (ROS-Industrial fanuc_m16ib_support, m16ib20 macro), all rpy 0.
  base_height: 0.525            # base_link -> base z [m], DESIGN.md
  joint_origin_xyz:             # parent frame -> joint frame [m], DESIGN.md
    - [0.0, 0.0, 0.525]         # joint_1 (base_link -> link_1)
    - [0.150, 0.0, 0.0]         # joint_2 (link_1 -> link_2)
    - [0.0, 0.0, 0.770]         # joint_3 (link_2 -> link_3)
    - [0.0, 0.0, 0.100]         # joint_4 (link_3 -> link_4)
    - [0.740, 0.0, 0.0]         # joint_5 (link_4 -> link_5)
    - [0.100, 0.0, 0.0]         # joint_6 (link_5 -> link_6)
  joint_axis:                   # DESIGN.md
    - [0.0, 0.0, 1.0]           # joint_1
    - [0.0, 1.0, 0.0]           # joint_2
    - [0.0, -1.0, 0.0]          # joint_3
    - [-1.0, 0.0, 0.0]          # joint_4
    - [0.0, -1.0, 0.0]          # joint_5
    - [-1.0, 0.0, 0.0]          # joint_6
  tool0_rpy: [pi, -pi/2, 0]     # flange -> tool0, DESIGN.md (flange = link_6 origin)

# Link inertials (estimates).  Total mechanical mass 220 kg (the usual M-16iB/20 catalogue figure,
# DESIGN.md).  Split by the usual proportions of a 20 kg-class arm: base ~32 %, turret with J1-J3
# drives ~26 %, lower arm ~18 %, elbow with the three wrist motors at the forearm rear ~14 %,
# forearm tube ~7 %, wrist ~3 %.  COM [m] in the link frame, inertia [kg m^2] about the COM in
# link axes [ixx, iyy, izz, ixy, ixz, iyz], from box / cylinder formulas of the stated sizes.
links:
  base_link:   # fixed base casting, 0.6 x 0.6 x 0.35 m box; not moving (no dynamic effect)
    mass: 70.0
    com: [-0.05, 0.0, 0.17]                        # mid-height of the casting, cables behind
    inertia: [2.81, 2.81, 4.20, 0.0, 0.0, 0.0]      # box formulas m (b^2 + c^2) / 12
  link_1:      # turret (J1 rotating part with the J2/J3 motors), 0.5 x 0.45 x 0.35 m box
    mass: 58.0
    com: [0.03, -0.02, -0.08]                       # below J2, slightly behind the J2 offset
    inertia: [1.57, 1.80, 2.19, 0.0, 0.0, 0.0]      # box formulas
  link_2:      # lower arm, 0.77 m beam of 0.2 x 0.25 m section, vertical at q2 = 0
    mass: 40.0
    com: [0.0, -0.06, 0.33]                         # a little below mid-length, side-mounted
    inertia: [2.18, 2.11, 0.34, 0.0, 0.0, 0.0]      # beam formulas m (b^2 + L^2) / 12
  link_3:      # elbow housing with the J4-J6 motors behind the elbow (counterweighting)
    mass: 30.0
    com: [-0.05, 0.0, 0.10]                        # motors behind the elbow, near the J4 axis height
    inertia: [0.45, 0.53, 0.53, 0.0, 0.0, 0.0]      # 0.35 x 0.3 x 0.3 m box
  link_4:      # forearm tube, 0.6 m long, radius 0.08 m, rotating about J4 (x)
    mass: 15.0
    com: [0.40, 0.0, 0.0]                          # tube centre (0.1..0.7 m along x)
    inertia: [0.08, 0.47, 0.47, 0.0, 0.0, 0.0]      # cylinder m (3 r^2 + L^2) / 12, ixx incl. flanks
  link_5:      # wrist housing, 0.15 x 0.15 x 0.12 m
    mass: 5.5
    com: [0.03, 0.0, 0.0]                          # housing centre just ahead of J5
    inertia: [0.017, 0.017, 0.02, 0.0, 0.0, 0.0]    # box formulas
  link_6:      # J6 output flange, disc r = 0.05 m, 0.05 m thick
    mass: 1.5
    com: [-0.02, 0.0, 0.0]                         # disc centre behind the flange face
    inertia: [0.0019, 0.00125, 0.00125, 0.0, 0.0, 0.0]   # disc 0.5 m r^2, m (3 r^2 + t^2) / 12

# Default payload on tool0 (rated payload 20 kg, DESIGN.md).  Estimate of what the dissertation's
# robot carried during its experiments: the ADIS16400 on an adapter plate plus a small tool /
# CompuGauge attachment, ~2 kg with its COM 0.06 m out along tool0 z.
payload:
  mass: 2.0                    # [kg] estimate (see above)
  com: [0.0, 0.0, 0.06]        # [m] in tool0, estimate
  radius_of_gyration: 0.05     # [m], a ~0.1 m body; inertia = mass * r^2 * I3

# IMU at tool0: ADIS16400/16405 datasheet figures (Analog Devices), converted to SI.
imu:
  gyro_noise_density: 8.7266e-4    # 0.05 deg/s/sqrt(Hz) rate noise density (datasheet)
  accel_noise_density: 4.9033e-3   # 0.5 mg/sqrt(Hz) noise density (datasheet)
  bandwidth_hz: 330.0              # sensor bandwidth 330 Hz (datasheet); the per-sample white
                                   # noise has sigma = density * sqrt(pi/2 * bandwidth)
  gyro_bias_sigma: 1.2217e-3       # 0.07 deg/s: 10x the 0.007 deg/s in-run bias stability
                                   # (datasheet), i.e. what is left after the sensor's bias null
                                   # (the raw +-3 deg/s initial bias is nulled before use)
  accel_bias_sigma: 1.9613e-2      # 2 mg: 10x the 0.2 mg in-run bias stability (datasheet),
                                   # residual after calibration of the +-50 mg initial bias

# Named postures [rad, load side].
postures:
  # FANUC zero with the tool pointing down (J5 = -90 deg): upper arm up, forearm horizontal.
  home: [0.0, 0.0, 0.0, 0.0, -1.5708, 0.0]
  # Fig. 2.8-like identification posture: upper arm tilted 0.6 rad forward, forearm horizontal
  # (q3 = q2 keeps it level), tool pointing down (J5 = -90 deg): J1 sees a large inertia, J2 and J3 carry gravity.
  identification: [0.0, 0.6, 0.6, 0.0, -1.5708, 0.0]
  # All joints at zero (ROS-Industrial zero): upper arm up, forearm and tool horizontal.
  zero: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
