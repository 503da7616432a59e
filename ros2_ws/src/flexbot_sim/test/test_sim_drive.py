"""The drive of the truth (flexbot_sim.drive: current loop, transport delay, drive-train shafts)
against analytic results: the exact window means of eq. D.1, the simulator's locked-joint
frequency response against the linear joint model with the drive, the wrist's departure from
the damped inertia above 10 Hz (Figs 3.6-3.8), the sampled closed-loop Kv limits of the
dissertation (sec. 3.7, Table 4.1), equilibrium, energy, and the switch back to eqs. 2.9-2.10."""
import math

import numpy as np
import pytest

from flexbot_description import linearize as lin
from flexbot_sim.drive import (DriveParams, frequency_response, kv_limit, sampled_frequency_response,
                               sampled_loop_poles, window_means)
from flexbot_sim.dynamics import FlexibleJointRobot, default_substeps, measure_joint_frf

DT = 5e-4
T31_INITIAL = [(10, .23, .1), (10, .2, .1), (10, .0507, .01), (20, .056, .2), (15, .002, .002),
               (20, .004, .004)]


@pytest.fixture(scope='module')
def drive(params):
    return DriveParams.of(params)


# ---------------------------------------------------------------- eq. D.1
def test_window_means_are_the_exact_solution_of_the_current_loop():
    """Mean of tau_m over windows against a fine numerical integration of D.1 (u_old before
    the delay, u_new after), for a finite bandwidth and for the ideal limit."""
    bw = np.array([1500.0, 800.0, 3000.0, 1500.0, np.inf, 1500.0])
    td = np.array([2.5e-4, 0.0, 1e-4, 5e-4, 2.5e-4, 3.3e-4])
    wins = [(0.0, 1e-4), (1e-4, 3e-4), (2e-4, 5e-4), (4.2e-4, 5e-4)]
    C = window_means(bw, td, DT, wins)
    tau0, u_old, u_new = 0.3, -1.0, 2.0
    t = np.linspace(0, DT, 200001)
    for j in range(6):
        u = np.where(t < td[j], u_old, u_new)
        if np.isfinite(bw[j]):
            T = 1 / (2 * np.pi * bw[j])
            tau = np.empty_like(t)
            tau[0] = tau0
            h = t[1] - t[0]
            a = math.exp(-h / T)
            for k in range(1, t.size):          # exact for the held input between grid points
                tau[k] = u[k - 1] + (tau[k - 1] - u[k - 1]) * a
        else:
            tau = u
        for n, (lo, hi) in enumerate(wins):
            m = (t >= lo) & (t <= hi)
            expect = np.trapezoid(tau[m], t[m]) / (hi - lo)
            got = C[n, 0, j] * tau0 + C[n, 1, j] * u_old + C[n, 2, j] * u_new
            assert got == pytest.approx(expect, abs=2e-4), (j, n)
        end = C[-1, 0, j] * tau0 + C[-1, 1, j] * u_old + C[-1, 2, j] * u_new
        assert end == pytest.approx(tau[-1], abs=1e-4), j
    # a constant input is a fixed point: the coefficients of each window sum to one
    np.testing.assert_allclose(C.sum(axis=1), 1.0, atol=1e-12)
    with pytest.raises(ValueError, match='delay'):
        window_means(bw, np.full(6, 2 * DT), DT, wins)


def test_drive_section_read_and_validated(params):
    d = DriveParams.of(params)
    assert list(d.has_shaft) == [False, False, False, False, True, True]
    assert np.all((d.current_loop_bandwidth_hz >= 1000) & (d.current_loop_bandwidth_hz <= 2000))
    assert np.all((d.transport_delay > 0) & (d.transport_delay < DT))
    raw = dict(params.raw['drive'])
    raw['shaft_inertia_fraction'] = [0, 0, 0, 0, 1.2, 0.5]
    with pytest.raises(ValueError, match='shaft_inertia_fraction'):
        DriveParams.from_raw(raw)
    raw = dict(params.raw['drive'])
    raw.pop('transport_delay')
    with pytest.raises(ValueError, match='drive.transport_delay'):
        DriveParams.from_raw(raw)
    assert not DriveParams.from_raw(None).has_shaft.any()


# ---------------------------------------------------------------- frequency responses
@pytest.mark.parametrize('joint', [3, 4, 5])
def test_wrist_frf_matches_the_linear_joint_with_the_drive(params, drive, joint):
    """Other joints locked, Coulomb friction and TE off, drive on: the simulator's command ->
    rotor-velocity response is the sampled linear joint of flexbot_sim.drive (two-mass +
    shaft + current loop + delay) from 8 to 400 Hz (below, gravity's position dependence, which
    eq. 2.7 leaves out, adds a few % on J4/J5).  With the default substeps: magnitude
    within 4 % (median) and 12 % (worst line, beside the lightly damped shaft mode, where the
    leapfrog's frequency error (w h)^2 / 24 and the kick-window torque shift the peak), phase
    within 15 deg, the shaft mode's peak within 2 %; with 4x the substeps within 1 % / 3 % /
    3 deg: the residue is the integrator's, second order in h, not a model error."""
    q = params.posture('identification')
    tm = lin.two_mass_parameters(params, joint, q)
    G = None
    for substeps, med, worst, phase in ((None, 0.04, 0.12, 15.0), ('x4', 0.01, 0.03, 3.0)):
        robot = FlexibleJointRobot(params, q0=q)
        if substeps:
            robot = FlexibleJointRobot(params, q0=q, substeps=4 * robot.substeps)
        robot.set_switches(friction=False, transmission_error=False)
        f, H = measure_joint_frf(robot, joint, q, f_lo=8.0, f_hi=400.0, period=2.0, settle=3.0)
        G = sampled_frequency_response(tm, drive, joint, f, DT)
        rel = np.abs(np.abs(H) / np.abs(G) - 1)
        assert np.median(rel) < med and np.max(rel) < worst, (substeps, np.median(rel),
                                                              np.max(rel))
        dphi = np.degrees(np.angle(H / G))
        assert np.max(np.abs(dphi)) < phase, (substeps, np.max(np.abs(dphi)))
        if drive.has_shaft[joint]:
            band = f > 100.0
            fm = f[band][np.argmax(np.abs(H[band]))]
            fg = f[band][np.argmax(np.abs(G[band]))]
            assert abs(fm / fg - 1) < 0.02, (fm, fg)


@pytest.mark.parametrize('joint', [3, 4, 5])
def test_wrist_is_a_damped_inertia_to_10_hz_and_departs_above(params, drive, joint):
    """Figs 3.6-3.8: the response with the drive follows 1/(J s + D) (eq. 3.17) within 1 dB
    and 10 deg up to 10 Hz, and departs above: by more than 20 deg of phase within 10-100 Hz
    (the delay and current loop; the reducer and shaft modes in magnitude) and more than 6 dB
    of magnitude somewhere within 10-400 Hz."""
    tm = lin.two_mass_parameters(params, joint, 'identification')
    di = lin.two_mass_tf(tm, 'damped_inertia')
    low = np.geomspace(1.0, 10.0, 50)
    Hl = frequency_response(tm, drive, joint, low)
    Dl = di(2j * np.pi * low)
    assert np.max(np.abs(20 * np.log10(np.abs(Hl / Dl)))) < 1.0
    assert np.max(np.abs(np.degrees(np.angle(Hl / Dl)))) < 10.0
    high = np.geomspace(10.0, 400.0, 400)
    Hh = frequency_response(tm, drive, joint, high)
    Dh = di(2j * np.pi * high)
    assert np.max(np.abs(np.degrees(np.angle(Hh / Dh)))[high <= 100]) > 20.0
    assert np.max(np.abs(20 * np.log10(np.abs(Hh / Dh)))) > 6.0


# ---------------------------------------------------------------- what limits the gains
def test_kv_limits_of_the_sampled_loop_with_the_drive(params, drive):
    """The sampled P-PI loop (eq. 2.12 as the servo runs it) on the joint with the drive, others
    at Table 3.1's initial gains, at the arc's start posture:
    J4 stable beyond Kv 0.25 and unstable by 0.5 (Table 4.1); J6 unstable within 3x of its
    Table 3.1 final Kv 0.0069 (sec. 3.7); J5 unstable within 3x of 0.0025 but stable at the
    Table 2.1 holding Kv 0.0046; J1-J3 finite limits far above their tuned gains.  Without the
    drive the limits are 2-4x higher (sampling alone)."""
    lims = {}
    for j in range(6):
        tm = lin.two_mass_parameters(params, j, 'home')
        kp, kv, ki = T31_INITIAL[j]
        lims[j], f = kv_limit(tm, drive, j, kp, ki, kv)
        bare, _ = kv_limit(tm, drive, j, kp, ki, kv, actuator=False)
        assert 150.0 < f < 500.0, (j, f)           # high-frequency chatter
        assert lims[j] < 0.6 * bare, (j, lims[j], bare)
    assert 0.25 < lims[3] < 0.5
    assert 0.0069 < lims[5] < 0.02
    assert 0.0046 < lims[4] < 0.0075
    for j, tuned in ((0, 0.3493), (1, 0.225), (2, 0.101)):
        assert 3 * tuned < lims[j] < math.inf


def test_table_gains_stable_with_the_drive(params, drive, table_3_1, table_2_1):
    """Tables 3.1 (initial, final) and 2.1 (holding gains, Ki = 0) keep every joint's sampled
    loop with the drive stable at the identification and home postures."""
    kp_rows, kv_rows = table_2_1
    for posture in ('identification', 'home'):
        for j in range(6):
            tm = lin.two_mass_parameters(params, j, posture)
            cases = list(table_3_1[j]) + [(kp_rows[r][j], kv_rows[r][j], 0.0) for r in range(6)
                                          if r != j]
            for kp, kv, ki in cases:
                p = sampled_loop_poles(tm, drive, j, kp, kv, ki, DT)
                assert np.max(np.abs(p)) < 1.0, (posture, j, kp, kv, ki)


# ---------------------------------------------------------------- the core with the drive
def test_substeps_resolve_the_shaft_modes(params):
    n_drive = default_substeps(params, DT)
    n_bare = default_substeps(params, DT, drive=False)
    assert n_drive >= n_bare
    r = FlexibleJointRobot(params)
    d = DriveParams.of(params)
    fastest_shaft = 2 * np.pi * d.shaft_frequency_hz.max()
    assert r.omega_max >= fastest_shaft
    assert r.omega_max * DT / r.substeps <= 0.3 + 1e-12


def test_equilibrium_with_the_drive_and_twisted_shafts(params):
    """reset() in equilibrium: the current loop at the holding torque, the shafts twisted by
    G/(N k_s); the holding command keeps everything still (friction, TE and drive on)."""
    q0 = params.posture('identification').copy()
    q0[4] = -1.0                              # J5 carries gravity here
    r = FlexibleJointRobot(params, q0=q0)
    hold = r.gravity_torque() / params.gear_ratio
    np.testing.assert_allclose(r.tau_motor, hold)
    _, _, ks, _ = DriveParams.of(params).shaft_coefficients(params.motor_inertia)
    assert abs(hold[4]) > 0.02
    assert r.theta[4] - r.theta_in[4] == pytest.approx(hold[4] / ks[4], rel=1e-9)
    for _ in range(1000):
        r.step(hold, DT)
    assert np.max(np.abs(r.q - q0)) < 1e-9
    assert np.max(np.abs(r.dtheta)) < 1e-7 and np.max(np.abs(r.dtheta_in)) < 1e-7


def test_energy_conserved_with_the_shafts(params):
    """Damping, friction and TE off, no current loop input (brakes off, zero command with zero
    torque state): the shaft modes exchange energy without drift."""
    r = FlexibleJointRobot(params, q0=params.posture('identification'))
    r.set_switches(friction=False, damping=False, transmission_error=False)
    r.reset(params.posture('identification'), theta=params.gear_ratio *
            params.posture('identification'))
    r.theta[4:] += 0.02                       # twist the J5/J6 shafts: a shaft vibration
    r.set_switches()                          # re-evaluate
    e0 = r.total_energy()
    zero = np.zeros(6)
    for _ in range(2000):
        r.step(zero, DT)
    assert abs(r.total_energy() - e0) < 1e-3 * abs(e0) + 1e-6
    assert np.max(np.abs(r.dtheta_in[4:])) > 0.0


def test_drive_off_is_the_plant_of_eqs_2_9_2_10(params):
    """FlexibleJointRobot(drive=False) and set_switches(drive=False) step the same as a
    robot whose file has no drive section (torque = command, rigid shafts)."""
    import copy
    q = params.posture('identification')
    raw = copy.deepcopy(params.raw)
    raw.pop('drive')
    from flexbot_description.params import params_from_dict
    bare = FlexibleJointRobot(params_from_dict(raw), q0=q)
    off = FlexibleJointRobot(params, q0=q, drive=False)
    switched = FlexibleJointRobot(params, q0=q, substeps=bare.substeps)
    switched.set_switches(drive=False)
    switched.reset(q)
    assert off.substeps == bare.substeps
    hold = bare.gravity_torque() / params.gear_ratio
    for k in range(400):
        tau = hold + 0.05 * params.torque_limit * np.sin(0.01 * k + np.arange(6))
        for r in (bare, off, switched):
            r.step(tau, DT)
    np.testing.assert_array_equal(off.q, bare.q)
    np.testing.assert_array_equal(off.theta, bare.theta)
    np.testing.assert_allclose(switched.theta, bare.theta, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(off.tau_motor, off.tau_applied)


def test_current_loop_lags_the_command(params):
    """A torque step on a braked-free joint: tau_motor follows D.1 (no effect before the
    transport delay; first order after it)."""
    r = FlexibleJointRobot(params, q0=params.posture('identification'))
    hold = r.gravity_torque() / params.gear_ratio
    d = DriveParams.of(params)
    step = hold.copy()
    step[3] += 1.0
    r.step(step, DT)
    T = 1 / (2 * np.pi * d.current_loop_bandwidth_hz[3])
    expect = hold[3] + 1.0 * (1 - math.exp(-(DT - d.transport_delay[3]) / T))
    assert r.tau_motor[3] == pytest.approx(expect, rel=1e-12)
    assert r.tau_applied[3] == step[3]
