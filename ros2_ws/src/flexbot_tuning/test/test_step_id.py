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


# ---- the motor as it moved, and the load side's own damping (step_id module docstring) ------
# A J1-like two-mass joint (eq 2.2 with eq 2.9's load-side viscous friction D_l and optionally
# its Coulomb friction) in the servo's sampled P-PI cascade (eq 2.12: trapezoidal integrator,
# backward-difference encoder velocity, torque held over the sample), stepped by the
# identification's motor-side profile (shaping.identification_step) without feedforward.
TM_JM, TM_JL, TM_N, TM_K, TM_D, TM_DM, TM_DL = 0.004, 47.8, 145.0, 1.3e5, 150.0, 0.0014, 14.7
TABLE_3_1_J1 = (10.0, 0.23, 0.1)        # Kp [1/s], Kv [N m s/rad], Ki [N m/rad]
STIFF = (60.0, 3.0, 30.0)                # a servo that nearly holds the motor after the move
ID_T0 = 0.1 + 0.16 + 0.01                # the end of the move (+10 ms), as shaping.identify
ID_WINDOW = (ID_T0, ID_T0 + 0.98)


def _two_mass_step(gains, fc=0.0, amplitude=0.1, substeps=4):
    """(t, theta_m / N, theta_l, theta_l'') of the sampled loop (RK4 within each 0.5 ms)."""
    from flexbot_tuning.shaping import identification_step
    kp, kv, ki = gains
    q, dq, _ = identification_step(0, np.zeros(6), DT, amplitude=amplitude, rest=0.1)
    ref, dref = q[:, 0] * TM_N, dq[:, 0] * TM_N

    def f(x, u):
        tm, wm, tl, wl = x
        tau = TM_K * (tm / TM_N - tl) + TM_D * (wm / TM_N - wl)
        return np.array([wm, (u - TM_DM * wm - tau / TM_N) / TM_JM, wl,
                         (tau - TM_DL * wl - fc * np.tanh(wl / 0.005)) / TM_JL])
    n = ref.size
    x = np.zeros(4)
    out = np.zeros((n, 3))
    integ = ev_prev = tm_prev = 0.0
    h = DT / substeps
    for i in range(n):
        v = (x[0] - tm_prev) / DT
        tm_prev = x[0]
        ev = kp * (ref[i] - x[0]) + dref[i] - v
        integ += 0.5 * DT * ki * (ev + ev_prev)
        ev_prev = ev
        u = kv * ev + integ
        out[i] = x[0] / TM_N, x[2], f(x, u)[3]
        for _ in range(substeps):
            k1 = f(x, u)
            k2 = f(x + 0.5 * h * k1, u)
            k3 = f(x + 0.5 * h * k2, u)
            k4 = f(x + h * k3, u)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return np.arange(n) * DT, out[:, 0], out[:, 1], out[:, 2]


@pytest.mark.parametrize('gains', [TABLE_3_1_J1, STIFF], ids=['table_3_1', 'stiff'])
def test_the_motor_driven_fit_recovers_d_j_where_eq_5_6_reads_the_loop(gains):
    """Eq 5.6 on the decay reads d_j + D_l plus whatever the motor's motion adds (Table 3.1's
    loop: the motor swings with the load, the record is the closed loop's; a stiff servo: +28 %
    as J1 on the stack, README); with the motor's measured motion and D_l the fit gives k_j and
    d_j back, from the position and from the acceleration."""
    t, um, ql, al = _two_mass_step(gains)
    old = identify_from_step(t, ql, TM_JL, 'position', 'fit', *ID_WINDOW)
    assert abs(old.dj / TM_D - 1) > 0.25
    for source, y in (('position', ql), ('acceleration', 2.0 * al + 0.3)):
        new = identify_from_step(t, y, TM_JL, source, 'fit', *ID_WINDOW, f_range=(4.0, 16.0),
                                 motor=um, load_damping=TM_DL,
                                 scale=2.0 if source == 'acceleration' else 1.0)
        assert new.driven and new.drive_rms > 0
        assert new.kj == pytest.approx(TM_K, rel=2e-3), source
        assert new.dj == pytest.approx(TM_D, rel=0.01), source
        assert new.d_decay == pytest.approx(TM_D + TM_DL, rel=0.01)
        assert new.load_damping == TM_DL
    # the motor's share alone, D_l not given: about d_j + D_l (G's zero then takes D_l for
    # reducer damping, which counts where the motor moves a lot: Table 3.1's loop -3.6 %)
    nod = identify_from_step(t, ql, TM_JL, 'position', 'fit', *ID_WINDOW, motor=um)
    assert nod.dj == pytest.approx(TM_D + TM_DL, rel=0.01 if gains == STIFF else 0.05)


def test_the_motor_driven_fit_with_coulomb_friction():
    """The same with the load's Coulomb friction (15 N m, tanh-smoothed as the sim does) and a
    0.2 rad step under the stiff servo: the Coulomb envelope's averaging, which the response to
    the motor (linear, without the friction) does not share, is what is left (+5.6 %; +13 % at
    0.1 rad), against +29 % from the Coulomb fit alone.  (Its residual is not below the Coulomb
    fit's here: the motor's residual is 3 % of the load's ringing, 0.4 % on J1 on the stack.)"""
    t, um, ql, _ = _two_mass_step(STIFF, fc=15.0, amplitude=0.2)
    old = identify_from_step(t, ql, TM_JL, 'position', 'fit_coulomb', *ID_WINDOW)
    new = identify_from_step(t, ql, TM_JL, 'position', 'fit_coulomb', *ID_WINDOW, motor=um,
                             load_damping=TM_DL)
    assert old.dj / TM_D - 1 > 0.2
    assert new.dj == pytest.approx(TM_D, rel=0.1)
    assert abs(new.dj / TM_D - 1) < 0.5 * abs(old.dj / TM_D - 1)
    assert new.kj == pytest.approx(TM_K, rel=0.01)


def test_motor_drive_bad_input():
    y = eq_5_1(T)
    with pytest.raises(ValueError, match='samples of t'):
        identify_from_step(T, y, JL, motor=np.zeros(T.size - 1))
    with pytest.raises(ValueError, match='finite'):
        identify_from_step(T, y, JL, motor=np.full(T.size, np.nan))
    with pytest.raises(ValueError, match="'peaks'"):
        identify_from_step(T, y, JL, method='peaks', motor=np.zeros(T.size))
    with pytest.raises(ValueError, match='load_damping'):
        identify_from_step(T, y, JL, load_damping=-1.0)
    with pytest.raises(ValueError, match='scale'):
        identify_from_step(T, y, JL, motor=np.zeros(T.size), scale=0.0)
    # a motor at rest is no motion at all: the plain fit's numbers, d_j less D_l
    plain = identify_from_step(T, y, JL)
    held = identify_from_step(T, y, JL, motor=np.full(T.size, 0.3), load_damping=20.0)
    assert held.kj == pytest.approx(plain.kj, rel=1e-9)
    assert held.dj == pytest.approx(plain.dj - 20.0, rel=1e-9)
    assert held.d_decay == pytest.approx(plain.dj, rel=1e-9)


@pytest.mark.parametrize('source', ['position', 'acceleration'])
def test_the_ode_fit_models_the_friction_exactly(source):
    """Method 'ode' (the load's ODE with the tanh Coulomb friction, driven by the motor's
    measured motion): on the stiff servo with 15 N m of friction and a 0.1 rad step, where the
    Coulomb envelope with the motor's motion is off by +13 % (+16 % from the acceleration), it
    gives k_j, d_j and F_c back."""
    t, um, ql, al = _two_mass_step(STIFF, fc=15.0)
    y = ql if source == 'position' else 1.5 * al - 0.2
    kw = dict(f_range=(4.0, 16.0), motor=um, load_damping=TM_DL,
              scale=1.0 if source == 'position' else 1.5)
    env = identify_from_step(t, y, TM_JL, source, 'fit_coulomb', *ID_WINDOW, **kw)
    ode = identify_from_step(t, y, TM_JL, source, 'ode', *ID_WINDOW, coulomb_velocity=0.005,
                             **kw)
    assert env.dj / TM_D - 1 > 0.1
    assert ode.dj == pytest.approx(TM_D, rel=0.01)
    assert ode.kj == pytest.approx(TM_K, rel=1e-3)
    assert ode.coulomb == pytest.approx(15.0, rel=0.02)
    assert ode.rms_residual < 0.2 * env.rms_residual


def test_the_ode_fit_on_a_friction_dominated_decay():
    """J2's case (README): a stiff joint ringing at 0.6 mrad with 15 N m of friction, about 5 %
    of its spring torque, decays mostly by friction; the envelope reads it as +29 % of d_j even
    with the motor held, the ODE not."""
    from scipy.integrate import solve_ivp
    jl, kj, dj, dl, fc = 30.0, 4.5e5, 320.0, 14.7, 15.0

    def rhs(_t, z):
        x, v = z
        return [v, (-kj * x - (dj + dl) * v - fc * np.tanh(v / 0.005)) / jl]
    t = np.arange(0.0, 0.98, DT)
    x = solve_ivp(rhs, (0.0, t[-1]), [6e-4, 0.0], t_eval=t, rtol=1e-10, atol=1e-14,
                  method='LSODA').y[0] + 0.0123
    env = identify_from_step(t, x, jl, 'position', 'fit_coulomb', load_damping=dl)
    ode = identify_from_step(t, x, jl, 'position', 'ode', load_damping=dl,
                             coulomb_velocity=0.005)
    assert env.dj / dj - 1 > 0.2
    assert ode.dj == pytest.approx(dj, rel=0.02) and ode.kj == pytest.approx(kj, rel=2e-3)
    assert ode.coulomb == pytest.approx(fc, rel=0.03)
    assert ode.offset == pytest.approx(0.0123, abs=1e-6)
    with pytest.raises(ValueError, match='coulomb_velocity'):
        identify_from_step(t, x, jl, 'position', 'ode')
