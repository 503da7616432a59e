"""Trajectory modification (eqs 5.7-5.10) against closed forms of the single-mass model eq 5.8."""
import numpy as np
import pytest

from scipy.signal import cont2discrete, lfilter, lfilter_zi

from flexbot_tuning.trajectory_modification import (SingleMass, check_reference_limits,
                                                    deflection_reference, derivatives,
                                                    direct_reference, discrete_model,
                                                    load_response, modify_reference,
                                                    motor_for_load, step_response_closed_form)

DT = 0.5e-3
# joint_1-like numbers (J_l ~ 48 kg m^2, k_j 1.3e5 N m/rad, zeta ~ 0.03, N = 145)
M = SingleMass(Jl=48.0, kj=1.3e5, dj=150.0, N=145.0)


def min_jerk_step(n=5000, amp=0.2, rise=0.3, hold=1.0, q0=0.1):
    """The step:<joint> task's shape: a minimum-jerk rise, hold, the same way back."""
    t = np.arange(n) * DT
    q, dq, ddq = np.full(n, q0), np.zeros(n), np.zeros(n)
    for t0, a in ((0.0, amp), (rise + hold, -amp)):
        x = np.clip((t - t0) / rise, 0, 1)
        q += a * x ** 3 * (10 - 15 * x + 6 * x ** 2)
        dq += a * 30 * x ** 2 * (1 - x) ** 2 / rise
        ddq += a * 60 * x * (1 - x) * (1 - 2 * x) / rise ** 2
    return t, q, dq, ddq


@pytest.mark.parametrize('m', [M, SingleMass(17.1, 1.25e5, 538.0, 145.0),
                               SingleMass(9.2, 3.26e4, 1e4, 137.0)],       # overdamped
                         ids=['j1', 'j1_identified', 'overdamped'])
def test_closed_form_discretisations_equal_scipy(m):
    from flexbot_tuning.trajectory_modification import _discrete, _inverse_ode
    b, a, _ = cont2discrete(m.tf(), DT, method='zoh')
    b, a = np.ravel(b), np.ravel(a)
    bz, az = _discrete(m, DT, 'zoh')
    assert np.allclose(az, a, rtol=0, atol=1e-12) and bz[0] == 0.0
    assert np.allclose(bz, b, rtol=1e-9, atol=1e-12 * np.max(np.abs(b)))
    b, a, _ = cont2discrete(([1.0], [m.dj / m.N, m.kj / m.N]), DT, method='foh')
    bf, af = _inverse_ode(m, DT)
    assert np.allclose(bf, np.ravel(b), rtol=1e-9) and np.allclose(af, np.ravel(a), rtol=1e-12)


def test_discrete_step_matches_closed_form_of_eq_5_8():
    # ZOH is exact for a step: the sampled response equals the closed form at every sample
    t = np.arange(4000) * DT
    theta_m = np.concatenate([[0.0], np.ones(t.size - 1)])     # step at sample 1 (rest before)
    y = load_response(M, theta_m, DT)
    exact = step_response_closed_form(M, t - DT)
    assert np.max(np.abs(y - exact)) < 1e-12 * 1 / M.N * 1e3
    # the closed form itself: zeta, omega_n as eq 5.1 defines them, final value 1/N
    assert M.zeta == pytest.approx(150.0 / (2 * np.sqrt(1.3e5 * 48.0)))
    assert M.omega_n == pytest.approx(np.sqrt(1.3e5 / 48.0))
    assert step_response_closed_form(M, np.array([100.0]))[0] == pytest.approx(1 / M.N)


def test_eq_5_8_differs_from_eq_5_1_as_printed_by_the_damper_input_term():
    # eq 5.1 (times k_j, the response without the d_j/N theta_m' input) differs from eq 5.8's
    # step response by (d_j/N) times the impulse response of 1/(J s^2 + d s + k)
    t = np.arange(4000) * DT
    s, wd = M.zeta * M.omega_n, M.omega_d
    eq51 = (1 - np.exp(-s * t) * (np.cos(wd * t) + s / wd * np.sin(wd * t))) / M.N
    impulse = np.exp(-s * t) * np.sin(wd * t) / (M.Jl * wd)
    assert np.allclose(step_response_closed_form(M, t) - eq51, M.dj / M.N * impulse, atol=1e-15)


def test_log_decrement_of_the_simulated_step_gives_back_kj_dj():
    # eqs 5.2-5.6 on the discrete model's own step response: peaks one period apart
    t = np.arange(8000) * DT
    y = load_response(M, np.concatenate([[0.0], np.ones(t.size - 1)]), DT) - 1 / M.N
    peaks = [i for i in range(1, t.size - 1) if y[i] > y[i - 1] and y[i] >= y[i + 1]]
    i1, i2 = peaks[1], peaks[2]
    # parabolic refinement of the sampled peaks
    def refine(i):
        a, b, c = y[i - 1], y[i], y[i + 1]
        off = 0.5 * (a - c) / (a - 2 * b + c)
        return (i + off) * DT, b - 0.25 * (a - c) * off
    (t1, x1), (t2, x2) = refine(i1), refine(i2)
    wd = 2 * np.pi / (t2 - t1)                                       # eq 5.4
    est = SingleMass.from_log_decrement(wd, np.log(x1 / x2), M.Jl, M.N)
    assert est.kj == pytest.approx(M.kj, rel=1e-3)
    assert est.dj == pytest.approx(M.dj, rel=1e-2)


def test_exact_inverse_round_trip_and_modification_tracks_in_the_model():
    t, q, dq, ddq = min_jerk_step()
    mod = modify_reference(M, q, DT, dq, ddq)
    assert np.allclose(mod.theta_dm, M.N * q)                            # eq 5.7
    assert np.allclose(mod.delta_theta_dl, q - mod.theta_l_est)          # eq 5.9
    assert np.allclose(mod.theta_dm_star, mod.theta_dm + mod.delta_theta_dm)   # eq 5.10
    before = q - mod.theta_l_est
    after = q - load_response(M, mod.theta_dm_star, DT, rest=M.N * q[0])
    assert np.max(np.abs(after)) < 1e-12
    assert np.linalg.norm(after) < 1e-9 * np.linalg.norm(before)
    assert np.max(np.abs(before)) > 1e-3                  # the joint does ring without it
    # round trip of the inverse on an arbitrary smooth signal
    y = 0.05 * np.sin(2 * np.pi * 3 * t) * np.sin(np.pi * t / t[-1]) ** 2
    assert np.max(np.abs(load_response(M, motor_for_load(M, y, DT), DT, rest=0.0) - y)) < 1e-13


def test_direct_method_equals_modification_with_the_exact_inverse():
    # linearity: N q + G^-1 (q - G N q) = G^-1 q (the last sample acts on no output)
    _, q, dq, ddq = min_jerk_step()
    mod = modify_reference(M, q, DT, dq, ddq)
    direct = direct_reference(M, q, DT, inverse='discrete')
    assert np.max(np.abs(direct[:-1] - mod.theta_dm_star[:-1])) < 1e-9


def test_direct_continuous_inverse_tracks_up_to_the_zoh_half_sample_lag():
    # the continuous inverse of eq 5.8 is exact for a continuously moving motor; the ZOH model
    # sees the motor dt/2 late, so its residual is ~ dt/2 |dq| (analytic), far below no shaping
    _, q, dq, ddq = min_jerk_step()
    direct = direct_reference(M, q, DT, dq, ddq)
    err_zoh = q - load_response(M, direct, DT, rest=M.N * q[0])
    lag = 0.5 * DT * np.max(np.abs(dq))
    assert 0.8 * lag < np.max(np.abs(err_zoh)) < 1.2 * lag
    err_foh = q - load_response(M, direct, DT, rest=M.N * q[0], hold='foh')
    assert np.max(np.abs(err_foh)) < 0.01 * lag
    # and the ZOH-exact modification carries the same lag the other way round
    mod = modify_reference(M, q, DT, dq, ddq)
    err_mod_foh = q - load_response(M, mod.theta_dm_star, DT, rest=M.N * q[0], hold='foh')
    assert 0.8 * lag < np.max(np.abs(err_mod_foh)) < 1.2 * lag
    # roughness: both references ask the same peak acceleration (within 10 %), several times
    # that of N q, i.e. the direct method is not the rougher one in the linear model
    acc = [np.max(np.abs(np.diff(x, 2))) / DT ** 2 for x in (M.N * q, mod.theta_dm_star, direct)]
    assert acc[2] == pytest.approx(acc[1], rel=0.1)
    assert acc[1] > 3 * acc[0]


def test_derivatives_of_the_modified_reference():
    _, q, dq, ddq = min_jerk_step()
    mod = modify_reference(M, q, DT, dq, ddq)
    fd_v = (mod.theta_dm_star[2:] - mod.theta_dm_star[:-2]) / (2 * DT)
    assert np.allclose(mod.dtheta_dm_star[1:-1], fd_v, atol=1e-2 * np.max(np.abs(fd_v)))
    assert np.allclose(mod.q_star, mod.theta_dm_star / M.N)
    # on a polynomial the central differences are exact: x = t^2 -> 2 t, 2
    t = np.arange(100) * DT
    v, a = derivatives(t ** 2, DT)
    assert np.allclose(v, 2 * t, atol=1e-10) and np.allclose(a, 2.0, atol=1e-6)


def _load_with_torque(m, theta_m, tau, dt):
    """Eq 5.8 with the load torque of the rest of the robot: J theta_l'' + d theta_l' + k
    theta_l = (d/N) theta_m' + (k/N) theta_m - tau, the motor held between samples (ZOH, as
    load_response) and the torque linear between them (FOH), from equilibrium."""
    b, a, _ = cont2discrete(([1.0], [m.Jl, m.dj, m.kj]), dt, method='foh')
    b, a = np.ravel(b), np.ravel(a)
    t_part, _ = lfilter(b, a, tau, zi=lfilter_zi(b, a) * tau[0])
    return load_response(m, theta_m, dt) - t_part


def test_deflection_carries_a_load_torque_the_single_mass_model_cannot():
    # gravity-like load torque on the joint: a slow swing around 400 N m; eqs 5.7-5.10 alone
    # leave the load sagging by tau / k (G has DC gain 1/N), with the deflection term the
    # extended model follows the desired trajectory
    t, q, dq, ddq = min_jerk_step()
    tau = 400.0 + 150.0 * np.sin(2 * np.pi * 0.5 * t)
    plain = modify_reference(M, q, DT, dq, ddq)
    mod = modify_reference(M, q, DT, dq, ddq, load_torque=tau)
    assert np.allclose(mod.theta_dm_star - plain.theta_dm_star, mod.deflection)
    assert np.allclose(mod.delta_theta_dm, plain.delta_theta_dm)      # eq 5.8's part unchanged
    sag = q - _load_with_torque(M, plain.theta_dm_star, tau, DT)
    err = q - _load_with_torque(M, mod.theta_dm_star, tau, DT)
    # (up to the lightly damped ringing the torque's start excites: a few %)
    assert np.max(np.abs(sag - tau / M.kj)) < 0.05 * np.max(tau / M.kj)
    assert np.max(np.abs(err)) < 0.01 * np.max(np.abs(sag))
    # steady state: N tau / k exactly for a constant torque (starts in equilibrium)
    assert np.allclose(deflection_reference(M, np.full(100, 400.0), DT), M.N * 400.0 / M.kj)
    # the velocity carries the deflection's derivative
    fd = np.gradient(mod.theta_dm_star, DT)
    assert np.allclose(mod.dtheta_dm_star[5:-5], fd[5:-5], atol=1e-2 * np.max(np.abs(fd)))
    # direct: the same torque on the right-hand side (continuous) or the same term (discrete)
    d_disc = direct_reference(M, q, DT, inverse='discrete', load_torque=tau)
    assert np.max(np.abs(d_disc[:-1] - mod.theta_dm_star[:-1])) < 1e-9
    d_cont = direct_reference(M, q, DT, dq, ddq, load_torque=tau)
    err_c = q - _load_with_torque(M, d_cont, tau, DT)
    lag = 0.5 * DT * np.max(np.abs(dq))       # the ZOH model's half sample (test above)
    assert np.max(np.abs(err_c)) < 1.2 * lag < 0.1 * np.max(np.abs(sag))
    with pytest.raises(ValueError, match='load_torque has 9 samples'):
        modify_reference(M, q, DT, load_torque=np.zeros(9))


def test_limits_report_the_excess():
    th = M.N * np.array([0.0, 0.5, 1.2, 0.3])
    dth = M.N * np.array([0.0, 2.0, 3.5, 0.0])
    rep = check_reference_limits(th, dth, M.N, -1.0, 1.0, 3.0, dt=DT)
    assert not rep.ok
    assert rep.position_excess == pytest.approx(0.2) and rep.position_sample == 2
    assert rep.velocity_excess == pytest.approx(0.5) and rep.velocity_sample == 2
    assert 'by 0.200000 rad' in rep.message
    assert check_reference_limits(th, dth, M.N, -2.0, 2.0, 4.0).ok


@pytest.mark.parametrize('kwargs, match', [
    (dict(Jl=0.0, kj=1.0, dj=1.0, N=1.0), 'Jl'),
    (dict(Jl=1.0, kj=float('nan'), dj=1.0, N=1.0), 'kj'),
    (dict(Jl=1.0, kj=1.0, dj=-1.0, N=1.0), 'dj'),
    (dict(Jl=1.0, kj=1.0, dj=float('inf'), N=1.0), 'dj'),
])
def test_bad_parameters(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SingleMass(**kwargs)


def test_bad_signals():
    q = np.zeros(10)
    with pytest.raises(ValueError, match='non-finite value at sample 3'):
        load_response(M, np.where(np.arange(10) == 3, np.nan, 0.0), DT)
    with pytest.raises(ValueError, match='1-D'):
        modify_reference(M, np.zeros((10, 2)), DT)
    with pytest.raises(ValueError, match='dq has 9 samples, expected 10'):
        modify_reference(M, q, DT, dq=np.zeros(9))
    with pytest.raises(ValueError, match='dt'):
        modify_reference(M, q, 0.0)
    with pytest.raises(ValueError, match='needs the reference velocity'):
        direct_reference(M, q, DT)
    with pytest.raises(ValueError, match='hold'):
        discrete_model(M, DT, hold='tustin')
    with pytest.raises(ValueError, match='lower < upper'):
        check_reference_limits(q, q, M.N, 1.0, -1.0, 1.0)
