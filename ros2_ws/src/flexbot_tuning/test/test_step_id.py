"""Log decrement (eqs 5.1-5.6) on analytic responses: eq 5.1 and its second derivative in closed
form, a single mass driven by a motor ramp (scipy.signal.lsim), with noise and quantisation."""
import numpy as np
import pytest
from scipy import signal

from flexbot_tuning.step_id import (fit_damped_sinusoid, identify_from_step, joint_parameters,
                                    log_decrement, overshoot_peaks)

# a joint-1-like single mass (Fig 5.2): J_l, k_j, d_j -> zeta 0.054, f_d 9.0 Hz
JL, KJ, DJ = 48.8, 1.56e5, 300.0
WN = np.sqrt(KJ / JL)
ZETA = DJ / (2 * np.sqrt(KJ * JL))
WD = WN * np.sqrt(1 - ZETA ** 2)
SIG = ZETA * WN
DT = 0.5e-3
T = np.arange(0.0, 1.5, DT)
A = 0.2 / 145.0                                   # a 0.2 rad motor step seen on the load side


def eq_5_1(t):
    """Eq 5.1 with the amplitude A in place of 1/(N k_j): the load position."""
    return A * (1 - np.exp(-SIG * t) * (np.cos(WD * t) + SIG / WD * np.sin(WD * t)))


def eq_5_1_acc(t):
    """Its second derivative, in closed form."""
    return A * WN ** 2 / WD * np.exp(-SIG * t) * (WD * np.cos(WD * t) - SIG * np.sin(WD * t))


def test_eq_5_1_overshoots_give_zeta_and_omega_d_exactly():
    t1, t2 = np.pi / WD, 3 * np.pi / WD           # the first two overshoot maxima of eq 5.1
    x1, x2 = eq_5_1(t1) - A, eq_5_1(t2) - A
    ld = log_decrement(x1, x2, t1, t2)
    assert ld['zeta'] == pytest.approx(ZETA, rel=1e-12)
    assert ld['omega_d'] == pytest.approx(WD, rel=1e-12)
    assert ld['omega_n'] == pytest.approx(WN, rel=1e-12)
    assert ld['delta'] == pytest.approx(2 * np.pi * ZETA / np.sqrt(1 - ZETA ** 2), rel=1e-12)


def test_joint_parameters_and_the_printed_eq_5_5():
    delta = 2 * np.pi * ZETA / np.sqrt(1 - ZETA ** 2)
    kj, dj = joint_parameters(delta, WD, JL)
    assert kj == pytest.approx(KJ, rel=1e-12) and dj == pytest.approx(DJ, rel=1e-12)
    printed = WD ** 2 * JL * np.sqrt((2 * np.pi) ** 2 + delta ** 2) / (2 * np.pi)
    assert printed == pytest.approx(JL * WD * WN, rel=1e-12)
    assert kj / printed == pytest.approx(1 / np.sqrt(1 - ZETA ** 2), rel=1e-12)
    assert abs(printed / KJ - 1) > 1e-3          # measurably low at zeta = 0.054


@pytest.mark.parametrize('source', ['position', 'acceleration'])
def test_noise_free_eq_5_1_both_methods(source):
    y = eq_5_1(T) if source == 'position' else eq_5_1_acc(T)
    fit = identify_from_step(T, y, JL, source=source, method='fit')
    assert fit.zeta == pytest.approx(ZETA, rel=1e-9)
    assert fit.omega_d == pytest.approx(WD, rel=1e-9)
    assert fit.kj == pytest.approx(KJ, rel=1e-9) and fit.dj == pytest.approx(DJ, rel=1e-9)
    assert fit.offset == pytest.approx(A if source == 'position' else 0.0, abs=1e-12 * A * WN ** 2)
    assert fit.t2 - fit.t1 == pytest.approx(2 * np.pi / WD, rel=1e-9)
    assert fit.x1 / fit.x2 == pytest.approx(np.exp(fit.delta), rel=1e-12)
    if source == 'position':                     # the fitted overshoot is eq 5.1's at pi / w_d
        assert fit.t1 == pytest.approx(np.pi / WD, rel=1e-9)
        assert fit.x1 == pytest.approx(eq_5_1(np.pi / WD) - A, rel=1e-8)
    peaks = identify_from_step(T, y, JL, source=source, method='peaks',
                               final_value=A if source == 'position' else None)
    # three-sample parabolas at 2 kHz on a 9 Hz oscillation
    assert peaks.zeta == pytest.approx(ZETA, rel=1e-5)
    assert peaks.omega_d == pytest.approx(WD, rel=1e-5)
    assert peaks.kj == pytest.approx(KJ, rel=1e-5) and peaks.dj == pytest.approx(DJ, rel=1e-5)


def test_acceleration_peaks_are_one_period_apart_with_the_same_decrement():
    x1, x2, t1, t2 = overshoot_peaks(T, eq_5_1_acc(T))
    assert t2 - t1 == pytest.approx(2 * np.pi / WD, rel=1e-5)
    assert np.log(x1 / x2) == pytest.approx(SIG * 2 * np.pi / WD, rel=1e-5)
    # shifted in phase against the position's overshoots
    assert abs(t1 - np.pi / WD) > 1e-3


def test_noise_and_quantisation():
    rng = np.random.default_rng(0)
    q = 1e-6                                      # 1 urad load-side resolution
    pos = np.floor((eq_5_1(T) + 2e-6 * rng.standard_normal(T.size)) / q) * q
    acc = eq_5_1_acc(T)
    acc = acc + 9.81 + 0.02 * np.max(np.abs(acc)) * rng.standard_normal(T.size)  # gravity, noise
    for source, y in (('position', pos), ('acceleration', acc)):
        r = identify_from_step(T, y, JL, source=source)
        assert r.zeta == pytest.approx(ZETA, rel=0.01), source
        assert r.omega_d == pytest.approx(WD, rel=1e-3), source
        assert r.kj == pytest.approx(KJ, rel=2e-3) and r.dj == pytest.approx(DJ, rel=0.01)
    assert identify_from_step(T, acc, JL, source='acceleration').offset == \
        pytest.approx(9.81, abs=0.01)
    # the peaks of the quantised position: still within a few percent
    r = identify_from_step(T, pos, JL, method='peaks', final_value=A)
    assert r.zeta == pytest.approx(ZETA, rel=0.03) and r.omega_d == pytest.approx(WD, rel=0.02)


def test_free_decay_after_a_motor_ramp():
    # the single mass of Fig 5.2 driven by a 40 ms motor ramp: after the ramp the load decays
    # freely about the new motor position with any phase
    sys = signal.lti([DJ, KJ], [JL, DJ, KJ])
    t_ramp = 0.04
    theta_m = A * np.clip(T / t_ramp, 0.0, 1.0)
    _, y, _ = signal.lsim(sys, theta_m, T)
    r = identify_from_step(T, y, JL, t_start=t_ramp)
    assert r.zeta == pytest.approx(ZETA, rel=1e-6) and r.omega_d == pytest.approx(WD, rel=1e-6)
    assert r.offset == pytest.approx(A, rel=1e-6)
    fit = fit_damped_sinusoid(T, y, t_start=t_ramp, t_end=1.0)
    assert fit['t_start'] == pytest.approx(t_ramp) and fit['t_end'] <= 1.0
    # before the ramp ends the response is forced: fitting from t = 0 is wrong
    r0 = identify_from_step(T, y, JL)
    assert abs(r0.zeta / ZETA - 1) > 1e-3


def test_bad_input_is_rejected():
    with pytest.raises(ValueError, match='same sign'):
        log_decrement(1.0, -0.5, 0.0, 0.1)
    with pytest.raises(ValueError, match='decaying'):
        log_decrement(0.5, 1.0, 0.0, 0.1)
    with pytest.raises(ValueError, match='t2'):
        log_decrement(1.0, 0.5, 0.2, 0.1)
    with pytest.raises(ValueError, match='finite'):
        log_decrement(np.nan, 0.5, 0.0, 0.1)
    with pytest.raises(ValueError, match='Jl'):
        joint_parameters(0.3, 50.0, -1.0)
    with pytest.raises(ValueError, match='same length'):
        identify_from_step(T, T[:-1], JL)
    with pytest.raises(ValueError, match='finite'):
        identify_from_step(T, np.where(T > 1, np.nan, T), JL)
    with pytest.raises(ValueError, match='uniformly'):
        identify_from_step(T ** 2, T, JL)
    with pytest.raises(ValueError, match='source'):
        identify_from_step(T, eq_5_1(T), JL, source='velocity')
    with pytest.raises(ValueError, match='method'):
        identify_from_step(T, eq_5_1(T), JL, method='guess')
    with pytest.raises(ValueError, match='t_start'):
        identify_from_step(T, eq_5_1(T), JL, t_start=2.0, t_end=1.0)
    with pytest.raises(ValueError, match='overshoot'):
        overshoot_peaks(T, np.exp(-T))               # no oscillation


def _coulomb_decay(fc, x0=0.014, t_end=1.0):
    """A single mass on the reducer spring with viscous d_j and a Coulomb friction F_c
    (tanh-smoothed at 0.5 mrad/s, as the sim smooths it) released from x0: the free decay."""
    from scipy.integrate import solve_ivp

    def rhs(_t, z):
        x, v = z
        return [v, (-KJ * x - DJ * v - fc * np.tanh(v / 5e-4)) / JL]
    t = np.arange(0.0, t_end, DT)
    sol = solve_ivp(rhs, (0.0, t_end), [x0, 0.0], t_eval=t, rtol=1e-10, atol=1e-13,
                    method='LSODA')
    return t, sol.y[0]


def test_coulomb_envelope_separates_friction_from_damping():
    """J1's case on the stack (README): 14 mrad ringing with 15 N m of Coulomb friction, which
    the plain damped sinusoid reads as viscous damping; the Coulomb envelope gives d_j and F_c
    back (the averaged envelope: within a few percent)."""
    t, x = _coulomb_decay(15.0)
    plain = identify_from_step(t, x, JL, 'position', 'fit')
    res = identify_from_step(t, x, JL, 'position', 'fit_coulomb')
    assert plain.dj > 1.2 * DJ                          # the friction counted as damping
    assert res.dj == pytest.approx(DJ, rel=0.05)
    assert res.coulomb == pytest.approx(15.0, rel=0.1)
    assert res.kj == pytest.approx(KJ, rel=0.005)
    assert res.rms_residual < 0.3 * plain.rms_residual
    # without friction it is the plain fit
    t, x = _coulomb_decay(0.0)
    res = identify_from_step(t, x, JL, 'position', 'fit_coulomb')
    assert res.dj == pytest.approx(DJ, rel=1e-3) and abs(res.coulomb) < 0.05
    # the acceleration (IMU) source: same decay, same damping
    acc = np.gradient(np.gradient(_coulomb_decay(15.0)[1], DT), DT)
    ra = identify_from_step(t[5:-5], acc[5:-5], JL, 'acceleration', 'fit_coulomb',
                            f_range=(5.0, 20.0))
    assert ra.dj == pytest.approx(DJ, rel=0.08) and ra.kj == pytest.approx(KJ, rel=0.01)
