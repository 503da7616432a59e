"""The dynamics core (eqs. 2.9-2.10) against analytic results: static deflection G/k, the
two-mass frequency response (eq. 2.7) of each joint with the others locked, energy
conservation, brakes, locks, hard stops, transmission error, bad input."""
import math

import numpy as np
import pinocchio as pin
import pytest

from flexbot_description import linearize as lin
from flexbot_sim.dynamics import (OSC_LIMIT, RATE_LIMIT, FlexibleJointRobot, default_substeps,
                                  fastest_eigenvalues, measure_joint_frf)

DT = 5e-4


@pytest.fixture
def robot(params):
    return FlexibleJointRobot(params, q0=params.posture('identification'))


def _state(r):
    return (r._z.copy(), r._a.copy(), r.time, r.brakes.copy(), r.locked.copy(),
            r.limit_hits.copy(), r.payload_mass)


def _same_state(a, b):
    return all(np.array_equal(x, y) for x, y in zip(a, b))


def run(r, tau, seconds):
    for _ in range(int(round(seconds / DT))):
        r.step(tau, DT)


# ---------------------------------------------------------------- (a) static deflection
def test_static_deflection_equals_gravity_over_stiffness(params, robot):
    """Released from an undeflected state (theta = N q) with the brakes holding the motors,
    the arm sags and settles; at rest the reducer deflection of J2 and J3 is G_i(q)/k_i
    (everything on: friction, damping, transmission error)."""
    q0 = params.posture('identification')
    robot.set_brakes(True)
    robot.reset(q0, theta=params.gear_ratio * q0)
    assert np.max(np.abs(robot.deflection())) < 2e-4          # only the tiny TE
    run(robot, np.zeros(6), 4.0)
    assert np.max(np.abs(robot.dq)) < 1e-6
    G = robot.gravity_torque()
    expected = G / params.joint_stiffness
    for i in (1, 2):
        assert abs(expected[i]) > 5e-4                         # a real sag, not ~0
        assert abs(robot.deflection()[i] / expected[i] - 1) < 0.01, i
    # and the reducer deflection is what moved the load: q sagged by about G/k
    assert np.allclose(robot.q[1:3], q0[1:3] - expected[1:3], rtol=0.02, atol=2e-4)


def test_reset_places_static_equilibrium(params, robot):
    """reset(): holding torque G/N keeps the robot still (with friction, TE, everything)."""
    q0 = params.posture('identification')
    robot.reset(q0)
    hold = robot.gravity_torque() / params.gear_ratio
    run(robot, hold, 0.5)
    assert np.max(np.abs(robot.q - q0)) < 1e-9
    assert np.max(np.abs(robot.dq)) < 1e-8
    # the fixed point includes the transmission error: theta/N - q - G/k = q~(theta)
    p = params
    te = p.te_amplitude * np.sin(p.te_harmonic * robot.theta + p.te_phase)
    assert np.allclose(robot.theta / p.gear_ratio - robot.q - robot.gravity_torque()
                       / p.joint_stiffness, te, atol=1e-12)


# ---------------------------------------------------------------- (b) two-mass response
@pytest.mark.parametrize('joint', range(6))
def test_locked_joint_frf_matches_two_mass_model(params, robot, joint):
    """With the other joints locked rigid, friction, TE and the drive (flexbot_sim.drive) off,
    the measured u -> dtheta_m response of each joint has the antiresonance and resonance of
    eq. 2.7 within 2 %."""
    robot.set_switches(friction=False, transmission_error=False, drive=False)
    q = params.posture('identification')
    tm = lin.two_mass_parameters(params, joint, q)
    f_ar, f_r = lin.antiresonance_resonance(tm)
    f, H = measure_joint_frf(robot, joint, q, f_lo=0.5 * f_ar, f_hi=2.0 * f_r, period=2.0,
                             settle=2.0)
    model = lin.two_mass_tf(tm, 'dtheta_m/u')
    # the fitted eq. 2.7 structure: zero / pole natural frequencies within 2 %
    fit = lin.fit_dtheta_m_u(f, H)
    fit_ar, fit_r = lin.tf_antiresonance_resonance(fit)
    assert abs(fit_ar / f_ar - 1) < 0.02, (fit_ar, f_ar)
    assert abs(fit_r / f_r - 1) < 0.02, (fit_r, f_r)
    # the raw response: notch and peak at the model's (damped) extrema, within one line
    # (0.5 Hz) or 2 %, and the magnitude follows eq. 2.7 over the band
    m_notch, m_peak = lin.response_extrema(model, f[0], f[-1])
    notch, peak = f[np.argmin(np.abs(H))], f[np.argmax(np.abs(H))]
    assert abs(notch - m_notch) <= max(0.5, 0.02 * m_notch)
    assert abs(peak - m_peak) <= max(0.5, 0.02 * m_peak)
    rel = np.abs(np.abs(H) / np.abs(model(2j * np.pi * f)) - 1)
    assert np.median(rel) < 0.01
    # the locks held the other joints exactly
    others = np.arange(6) != joint
    assert np.array_equal(robot.q[others], q[others])


# ---------------------------------------------------------------- (c) energy
def test_energy_conserved_without_friction_damping_te(params):
    """Free motion without gravity (no input, nothing dissipative): total energy (kinetic
    both sides + springs) stays within 0.1 % over 10 s, with the springs excited."""
    r = FlexibleJointRobot(params, q0=params.posture('identification'))
    r.set_switches(friction=False, damping=False, transmission_error=False)
    r.model.gravity.linear = np.zeros(3)
    q0 = params.posture('identification')
    dq0 = np.array([0.12, 0.05, -0.06, 0.2, 0.15, 0.3])
    # start with every reducer deflected by 0.5 mrad so that all modes ring
    r.reset(q0, dq0, theta=params.gear_ratio * (q0 + 5e-4))
    e0 = r.total_energy()
    spring0 = 0.5 * np.sum(params.joint_stiffness * r.deflection() ** 2)
    assert spring0 > 0.05 * e0 and r.kinetic_energy() > 0.05 * e0
    worst = 0.0
    moved = 0.0
    for k in range(int(10.0 / DT)):
        r.step(np.zeros(6), DT)
        if k % 20 == 0:
            worst = max(worst, abs(r.total_energy() - e0))
            moved = max(moved, np.max(np.abs(r.q - q0)))
    assert worst / e0 < 1e-3, worst / e0
    assert moved > 0.5                       # a real motion (the Coriolis terms act)
    assert not r.limit_hits.any()


def test_energy_conserved_with_gravity_and_brakes(params):
    """With gravity and the motors braked, the arm swings on its springs: kinetic + spring +
    gravity potential is constant to 0.1 % of the energy that is exchanged."""
    r = FlexibleJointRobot(params)
    r.set_switches(friction=False, damping=False, transmission_error=False)
    q0 = params.posture('identification')
    r.set_brakes(True)
    r.reset(q0, theta=params.gear_ratio * q0)
    e0 = r.total_energy()
    swing = 0.0
    worst = 0.0
    for k in range(int(2.0 / DT)):
        r.step(np.zeros(6), DT)
        if k % 10 == 0:
            swing = max(swing, r.kinetic_energy())
            worst = max(worst, abs(r.total_energy() - e0))
    assert swing > 0.1
    assert worst / swing < 1e-3, worst / swing


def test_damping_dissipates(params):
    r = FlexibleJointRobot(params)
    r.set_switches(friction=False, transmission_error=False)
    r.model.gravity.linear = np.zeros(3)
    q0 = params.posture('identification')
    r.reset(q0, theta=params.gear_ratio * (q0 + 5e-4))
    e0 = r.total_energy()
    run(r, np.zeros(6), 1.0)
    assert r.total_energy() < 0.2 * e0


# ---------------------------------------------------------------- integrator
def test_default_substeps_from_the_stiffest_mode(params):
    w_osc, w_rate = fastest_eigenvalues(params)
    n = default_substeps(params, DT)
    h = DT / n
    assert w_osc * h <= OSC_LIMIT + 1e-12 and w_rate * h <= RATE_LIMIT + 1e-12
    if n > 1:                                  # and it is the smallest such number
        h1 = DT / (n - 1)
        assert w_osc * h1 > OSC_LIMIT or w_rate * h1 > RATE_LIMIT
    # the stiffest mode is a wrist reducer mode without payload (well above 10 Hz)
    assert 2 * np.pi * 60 < w_osc < 2 * np.pi * 400


def test_default_substeps_converged(params):
    """The default step matches a 4x finer step closely on a motion with every joint moving
    (differences come from the phase of the fast wrist vibration, second order in h)."""
    n = default_substeps(params, DT)
    a = FlexibleJointRobot(params, substeps=n)
    b = FlexibleJointRobot(params, substeps=4 * n)
    q0 = a.q.copy()
    hold = a.gravity_torque() / params.gear_ratio
    t = np.arange(int(0.5 / DT)) * DT
    for tk in t:
        tau = hold + 0.1 * params.torque_limit * np.sin(2 * np.pi * 3.0 * tk + np.arange(6))
        a.step(tau, DT)
        b.step(tau, DT)
    motion = np.max(np.abs(b.q - q0))
    assert motion > 0.1
    assert np.max(np.abs(a.q - b.q)) < 1e-3 * motion
    assert np.max(np.abs(a.dtheta - b.dtheta)) < 2e-3 * np.max(np.abs(b.dtheta))


def test_too_large_dt_rejected(params):
    r = FlexibleJointRobot(params, substeps=1)
    before = _state(r)
    with pytest.raises(ValueError, match='substep'):
        r.step(np.zeros(6), 10 * r.h_max)
    assert _same_state(before, _state(r))


# ---------------------------------------------------------------- brakes, locks, stops
def test_brakes_hold_the_motor(params, robot):
    q0 = params.posture('identification')
    robot.reset(q0)
    robot.set_brakes([False, True, False, False, False, False])
    th = robot.theta.copy()
    tau = np.zeros(6)
    tau[1] = 20.0                                     # J2 motor pushes against its brake
    hold = robot.gravity_torque() / params.gear_ratio
    run(robot, hold + tau, 0.2)
    assert robot.theta[1] == th[1] and robot.dtheta[1] == 0.0
    assert robot.tau_applied[1] == 0.0
    robot.set_brakes(False)
    run(robot, hold + tau, 0.05)
    assert robot.dtheta[1] > 1.0                      # released: the torque accelerates it


def test_locked_joints_do_not_move(params, robot):
    q0 = params.posture('identification')
    robot.lock_joints([True, True, False, True, True, True])
    robot.reset(q0)
    tau = np.full(6, 2.0)
    run(robot, tau, 0.2)
    locked = np.arange(6) != 2
    assert np.array_equal(robot.q[locked], q0[locked])
    assert not robot.dq[locked].any() and not robot.dtheta[locked].any()
    assert abs(robot.q[2] - q0[2]) > 1e-3
    robot.lock_joints(False)
    assert not robot.locked.any()


def test_hard_stop_clamps_and_counts(params):
    r = FlexibleJointRobot(params)
    q0 = params.posture('home')
    q0[0] = params.position_upper[0] - 0.01
    r.reset(q0)
    tau = r.gravity_torque() / params.gear_ratio
    tau[0] = 2.0                                      # drive J1 into its upper stop
    peak = -np.inf
    for _ in range(int(0.5 / DT)):
        r.step(tau, DT)
        peak = max(peak, r.q[0])
    assert peak <= params.position_upper[0]
    # the load stops dead; the motor winds the reducer up and may bounce it off again, so a
    # contact can repeat: each new contact counts
    hits = r.limit_hits[0]
    assert hits >= 1 and r.limit_hits[1:].sum() == 0
    if r.limit_active[0]:
        assert r.dq[0] == 0.0                         # pressed on the stop: no outward motion
    tau[0] = -2.0                                     # back off
    run(r, tau, 0.3)
    assert not r.limit_active[0] and r.q[0] < params.position_upper[0] - 1e-3
    assert r.limit_hits[0] == hits


def test_torque_limit_saturates_and_counts(params, robot):
    tau = robot.gravity_torque() / params.gear_ratio
    tau[3] = 1e3
    robot.step(tau, DT)
    assert robot.tau_applied[3] == params.torque_limit[3]
    assert robot.saturation_count[3] == 1 and robot.saturation_count.sum() == 1


# ---------------------------------------------------------------- transmission error
def test_transmission_error_ripple_at_its_harmonic(params):
    """J1 turning at a steady motor speed w_m (others locked, friction off): the reducer
    deflection ripples at h w_m = 8 w_m (RV reducer)."""
    r = FlexibleJointRobot(params)
    r.set_switches(friction=False)
    q0 = params.posture('identification')
    r.lock_joints([False, True, True, True, True, True])
    r.reset(q0)
    w_m = 4.0                                          # motor rad/s -> TE at 32 rad/s
    kv = 0.5
    tau = np.zeros(6)
    defl = []
    n = int(4.0 / DT)
    for k in range(n):
        tau[0] = kv * (w_m - r.dtheta[0])              # a velocity loop on the motor
        r.step(tau, DT)
        if k >= n // 2:
            defl.append(r.theta[0] / params.gear_ratio[0] - r.q[0])
    defl = np.asarray(defl) - np.mean(defl)
    spec = np.abs(np.fft.rfft(defl * np.hanning(defl.size)))
    freqs = np.fft.rfftfreq(defl.size, DT)
    f_peak = freqs[np.argmax(spec[1:]) + 1]
    assert abs(f_peak - 8 * w_m / (2 * np.pi)) < 0.6
    # amplitude: quasi-static load following the TE (k/(k - Jl w^2)) within 20 %
    tm = lin.two_mass_parameters(params, 0, q0)
    w = 8 * w_m
    expected = params.te_amplitude[0] * tm.kj / abs(tm.kj - tm.Jl * w ** 2)
    amp = np.sqrt(2) * np.std(defl)
    assert abs(amp / expected - 1) < 0.2, (amp, expected)


# ---------------------------------------------------------------- payload
def test_payload_changes_gravity_and_equilibrium(params, robot):
    q0 = params.posture('identification')
    g_before = robot.gravity_torque(q0)
    robot.set_payload(20.0, [0.0, 0.0, 0.1])
    g_after = robot.gravity_torque(q0)
    model = robot.model
    data = model.createData()
    pin.framesForwardKinematics(model, data, q0)
    # J2 holds the extra 18 kg at the horizontal lever of the payload's COM (tool down)
    com = data.oMf[model.getFrameId('tool0')].act(np.array([0, 0, 0.1]))
    j2 = data.oMi[model.getJointId('joint_2')].translation
    extra = (20.0 - params.payload.mass) * params.gravity * (com[0] - j2[0])
    assert abs(abs(g_after[1] - g_before[1]) - extra) < 0.05 * extra


# ---------------------------------------------------------------- bad input
@pytest.mark.parametrize('tau', [np.full(6, np.nan), [0.0] * 5, np.array([0, 0, np.inf, 0, 0, 0]),
                                 [[0.0] * 6], 'abc', np.zeros(7)])
def test_bad_torque_rejected_without_state_change(robot, tau):
    before = _state(robot)
    with pytest.raises(ValueError):
        robot.step(tau, DT)
    assert _same_state(before, _state(robot))


@pytest.mark.parametrize('dt', [0.0, -1e-3, float('nan'), float('inf')])
def test_bad_dt_rejected(robot, dt):
    before = _state(robot)
    with pytest.raises(ValueError, match='dt'):
        robot.step(np.zeros(6), dt)
    assert _same_state(before, _state(robot))


def test_bad_reset_payload_masks_rejected(params, robot):
    before = _state(robot)
    bad_q = params.posture('home')
    bad_q[4] = 3.0                                    # beyond J5's 2.4435 rad
    for call in (lambda: robot.reset(bad_q),
                 lambda: robot.reset([0.0] * 5),
                 lambda: robot.reset([0, 0, 0, 0, float('nan'), 0]),
                 lambda: robot.reset(params.posture('home'), dq=[1.0] * 4),
                 lambda: robot.set_payload(-2.0, [0, 0, 0]),
                 lambda: robot.set_payload(1.0, [0, 0]),
                 lambda: robot.set_brakes([True] * 5),
                 lambda: robot.set_brakes([2] * 6),
                 lambda: robot.lock_joints('yes'),
                 lambda: robot.set_switches(friction='off')):
        with pytest.raises(ValueError):
            call()
        assert _same_state(before, _state(robot))
    with pytest.raises(ValueError, match='joint_5'):
        robot.reset(bad_q)


def test_substeps_argument_validated(params):
    for bad in (0, -1, 1.5, 'two', True):
        with pytest.raises(ValueError, match='substeps'):
            FlexibleJointRobot(params, substeps=bad)


def test_step_is_deterministic(params):
    a = FlexibleJointRobot(params)
    b = FlexibleJointRobot(params)
    rng = np.random.default_rng(3)
    for _ in range(400):
        tau = rng.normal(0, 1.0, 6)
        a.step(tau, DT)
        b.step(tau, DT)
    assert np.array_equal(a._z, b._z) and math.isclose(a.time, b.time)
