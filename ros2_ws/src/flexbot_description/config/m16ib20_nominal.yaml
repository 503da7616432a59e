# FlexBot NOMINAL model of the FANUC M-16iB/20-like arm: what a user of the real robot knows.
#
# DESIGN.md section 7: the servo (feedforward, stability check), the tuners' barrier functions,
# the initial-gain formulas and the identification's starting point use THIS file, never the
# simulator's truth (flexbot_sim/config/m16ib20_truth.yaml).  It differs from the truth the way
# a catalogue differs from a robot, and every deviation is stated beside its number:
#   * reducer stiffness k_j: catalogue torsional rigidity, off by 10-25 % per joint (the RV
#     catalogue figure leaves out bearing, link and base compliance, so J1-J3 read stiffer);
#   * reducer damping d_j: a rough guess (a damping ratio assumed, not measured), off by a factor
#     1.5-3 per joint;
#   * link inertias: CAD-like masses and inertias, off by 3-10 % per link (cables, paint, cast
#     tolerances); COMs as in CAD;
#   * rotor inertia: the motor catalogue's rotor inertia, which leaves out the input gear and
#     coupling (-5 %);
#   * friction and motor damping: rough catalogue-class figures; NO transmission error.
# Kinematics, gear ratios, limits, encoder resolution, torque limits and the IMU datasheet are
# what the manufacturer states and are exact here.
# Units SI. "motor side" = before the reducer, "load side" = after it.  Equations refer to
# M. Chan's dissertation.  Regenerate urdf/m16ib20.urdf after editing:
#   python -m flexbot_description.model

joint_names: [joint_1, joint_2, joint_3, joint_4, joint_5, joint_6]   # DESIGN.md sec. 3

# Standard gravity [m/s^2]; ISO 80000-3 conventional value.
gravity: 9.80665

joints:
  # Gear ratio N [-] (eq. 2.1): the manufacturer's figure (418.9 rad/s motor top speed over the
  # joint speed limit, see the truth file); exact.
  gear_ratio: [145.0, 145.0, 137.0, 68.0, 70.0, 46.0]

  # Rotor inertia J_m [kg m^2]: motor catalogue value, without the input gear and coupling the
  # real drive train adds: 5 % below the truth.
  motor_inertia:
    - 0.0038    # J1: truth 0.0040 (-5 %)
    - 0.0038    # J2: truth 0.0040 (-5 %)
    - 0.00114   # J3: truth 0.0012 (-5 %)
    - 0.00019   # J4: truth 0.00020 (-5 %)
    - 0.000057  # J5: truth 0.00006 (-5 %)
    - 0.000019  # J6: truth 0.000020 (-5 %)

  # Motor viscous damping d_m [N m s/rad] (D of eq. 3.17): rough catalogue-class figure,
  # 1.5x the truth.
  motor_damping:
    - 0.0021    # J1: truth 0.0014 (x1.5)
    - 0.0021    # J2: truth 0.0014 (x1.5)
    - 0.00108   # J3: truth 0.00072 (x1.5)
    - 0.00027   # J4: truth 0.00018 (x1.5)
    - 0.00027   # J5: truth 0.00018 (x1.5)
    - 0.000135  # J6: truth 0.00009 (x1.5)

  # Motor-side Coulomb friction [N m]: datasheet-class friction torque, half the truth.
  motor_coulomb:
    - 0.075   # J1: truth 0.15 (x0.5)
    - 0.075   # J2: truth 0.15 (x0.5)
    - 0.04    # J3: truth 0.08 (x0.5)
    - 0.01    # J4: truth 0.02 (x0.5)
    - 0.01    # J5: truth 0.02 (x0.5)
    - 0.005   # J6: truth 0.01 (x0.5)

  # Reducer stiffness k_j [N m/rad], load side (eq. 2.2): catalogue torsional rigidity.
  joint_stiffness:
    - 1.56e5    # J1: truth 1.30e5 (+20 %: catalogue RV rigidity without bearing/base compliance)
    - 5.40e5    # J2: truth 4.50e5 (+20 %)
    - 3.584e4   # J3: truth 3.20e4 (+12 %)
    - 5.28e3    # J4: truth 6.0e3 (-12 %: catalogue harmonic-drive rigidity at rated torque,
                #     the stiffer low-torque region of the real drive not included)
    - 8.26e3    # J5: truth 7.0e3 (+18 %)
    - 1.10e3    # J6: truth 1.0e3 (+10 %)

  # Reducer damping d_j [N m s/rad], load side (eq. 2.2): a damping ratio assumed per joint,
  # off by a factor 1.5-3 from the truth.
  joint_damping:
    - 300.0   # J1: truth 150 (x2)
    - 160.0   # J2: truth 320 (x1/2)
    - 48.0    # J3: truth 32 (x1.5)
    - 3.84    # J4: truth 1.28 (x3)
    - 0.4     # J5: truth 1.0 (x1/2.5)
    - 0.21    # J6: truth 0.105 (x2)

  # Load-side viscous friction D_l [N m s/rad] (eq. 2.9): rough, twice the truth.
  load_damping:
    - 29.4    # J1: truth 14.7 (x2)
    - 29.4    # J2: truth 14.7 (x2)
    - 13.6    # J3: truth 6.8 (x2)
    - 0.84    # J4: truth 0.42 (x2)
    - 0.88    # J5: truth 0.44 (x2)
    - 0.19    # J6: truth 0.095 (x2)

  # Load-side Coulomb friction F_lc [N m] (eq. 2.9): rough, 0.7x the truth.
  load_coulomb:
    - 10.5    # J1: truth 15.0 (x0.7)
    - 10.5    # J2: truth 15.0 (x0.7)
    - 4.9     # J3: truth 7.0 (x0.7)
    - 0.63    # J4: truth 0.9 (x0.7)
    - 0.63    # J5: truth 0.9 (x0.7)
    - 0.14    # J6: truth 0.2 (x0.7)

  # Motor torque limit [N m]: the amplifier's rating; exact.
  torque_limit: [40.0, 40.0, 20.0, 5.0, 5.0, 2.5]

  # Transmission error: NOT in the nominal model (no user knows its amplitude and phase).
  te_amplitude: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
  te_harmonic: [8, 8, 8, 2, 2, 2]     # RV 8x, harmonic drive 2x (sec. 2.2, 2.4); unused at A = 0
  te_phase: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]

  # Encoder counts per motor revolution: 2^20 (pulsecoder datasheet); exact.
  encoder_counts: [1048576, 1048576, 1048576, 1048576, 1048576, 1048576]

  # Joint position and velocity limits [rad, rad/s, load side]: DESIGN.md sec. 4; exact.
  position_lower: [-2.9671, -1.5708, -2.9671, -3.4907, -2.4435, -7.8540]   # DESIGN.md
  position_upper: [2.9671, 2.7925, 5.0615, 3.4907, 2.4435, 7.8540]         # DESIGN.md
  velocity_limit: [2.8798, 2.8798, 3.0543, 6.1087, 5.9341, 9.0757]         # DESIGN.md

  # Coulomb smoothing speed [rad/s, load side] of the friction model (a modelling choice, as in
  # the truth file).
  coulomb_velocity: [0.005, 0.005, 0.005, 0.02, 0.02, 0.05]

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

# Link inertials: CAD-like masses and inertias about the COM, each off by 3-10 % from the truth
# (cables, paint, casting tolerances); COMs as in CAD (equal to the truth's).  Total moving mass
# 148.56 kg against the truth's 150 kg.
links:
  base_link:   # fixed base casting (no dynamic effect): as the truth
    mass: 70.0
    com: [-0.05, 0.0, 0.17]   # CAD, as the truth
    inertia: [2.81, 2.81, 4.20, 0.0, 0.0, 0.0]   # about the COM
  link_1:      # turret: truth 58 kg (-5 %), inertia x0.95
    mass: 55.1
    com: [0.03, -0.02, -0.08]   # CAD, as the truth
    inertia: [1.4915, 1.71, 2.0805, 0.0, 0.0, 0.0]   # about the COM
  link_2:      # lower arm: truth 40 kg (+7 %), inertia x1.07
    mass: 42.8
    com: [0.0, -0.06, 0.33]   # CAD, as the truth
    inertia: [2.3326, 2.2577, 0.3638, 0.0, 0.0, 0.0]   # about the COM
  link_3:      # elbow housing with the wrist motors: truth 30 kg (-8 %), inertia x0.92
    mass: 27.6
    com: [-0.05, 0.0, 0.10]   # CAD, as the truth
    inertia: [0.414, 0.4876, 0.4876, 0.0, 0.0, 0.0]   # about the COM
  link_4:      # forearm tube: truth 15 kg (+4 %), inertia x1.04
    mass: 15.6
    com: [0.40, 0.0, 0.0]   # CAD, as the truth
    inertia: [0.0832, 0.4888, 0.4888, 0.0, 0.0, 0.0]   # about the COM
  link_5:      # wrist housing: truth 5.5 kg (+10 %), inertia x1.10
    mass: 6.05
    com: [0.03, 0.0, 0.0]   # CAD, as the truth
    inertia: [0.0187, 0.0187, 0.022, 0.0, 0.0, 0.0]   # about the COM
  link_6:      # J6 output flange: truth 1.5 kg (-6 %), inertia x0.94
    mass: 1.41
    com: [-0.02, 0.0, 0.0]   # CAD, as the truth
    inertia: [0.001786, 0.001175, 0.001175, 0.0, 0.0, 0.0]   # about the COM

# Default payload on tool0 (rated payload 20 kg, DESIGN.md): what the user mounted and weighed,
# equal to the truth's: the ADIS16400 on an adapter plate plus a small tool / CompuGauge
# attachment, ~2 kg with its COM 0.06 m out along tool0 z.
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
