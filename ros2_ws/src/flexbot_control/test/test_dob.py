"""DOB framework (eqs 4.3, 4.6-4.11): discrete controller vs python-control, limits, small gain."""

import control
import numpy as np
import pytest

from flexbot_control.cascade import TABLE_3_1_FINAL, TABLE_3_1_INITIAL, cascade_frequency_response
from flexbot_control.dob import (OMEGA_N, DOBController, dob_equivalent_controller,
                                 dob_frequency_response, hinf_norm_grid,
                                 pid_velocity_form, q_filter,
                                 small_gain_ct_condition, small_gain_q_condition)
from flexbot_description.linearize import TwoMass, two_mass_tf

DT = 0.5e-3
FREQS = np.logspace(-2, 2, 150)
C_GAINS = (TABLE_3_1_INITIAL['kp'], TABLE_3_1_INITIAL['kv'], TABLE_3_1_INITIAL['ki'])
JOINT = TwoMass(Jm=0.003, Jl=60.0, N=150.0, kj=1.5e5, dj=100.0, dm=0.01)


def eq_4_3_continuous(c, ct, q):
    """C_ue* = C C_t / (C_t + Q (C - C_t)) by python-control's own transfer-function algebra."""
    return c * ct / (ct + q * (c - ct))


@pytest.mark.parametrize('scale', [0.5, 1.0, 2.0, 10.0])
def test_discrete_dob_matches_continuous_eq_4_3(scale):
    ct_gains = tuple(g * scale for g in (TABLE_3_1_FINAL['kp'], TABLE_3_1_FINAL['kv'],
                                         TABLE_3_1_FINAL['ki']))
    ctrl = DOBController(C_GAINS, ct_gains, DT, np.inf)
    disc = dob_frequency_response(ctrl, FREQS)
    for j in range(6):
        c = pid_velocity_form(*(g[j] for g in C_GAINS))
        ct = pid_velocity_form(*(g[j] for g in ct_gains))
        cont = eq_4_3_continuous(c, ct, q_filter())(2j * np.pi * FREQS)
        rel = np.abs(disc[:, j] - cont) / np.abs(cont)
        assert rel.max() < 0.01, f'joint {j + 1}: {rel.max():.3%} at {FREQS[rel.argmax()]:.3g} Hz'


def test_update_reproduces_the_discrete_response():
    # gains whose PID zeros are fast (-10, -20 1/s); the slowest pole of C_ue* is then -4.25 1/s,
    # so the start transient has died out (e^-17) after the 4 s warm-up
    c_gains = (10.0, 0.2, 2.0)
    ct_gains = (20.0, 0.4, 8.0)
    amp = 1e-3
    for f in (2.0, 15.0, 60.0):
        ctrl = DOBController(c_gains, ct_gains, DT, np.inf)
        w = 2 * np.pi * f
        n = int(round(np.ceil(1.0 * f) / (f * DT)))         # >= 1 s of whole periods
        warm = int(round(np.ceil(4.0 * f) / (f * DT)))
        t = np.arange(warm + n) * DT
        z = np.zeros(6)
        out = np.zeros(6)
        u = np.empty((len(t), 6))
        for k, tk in enumerate(t):
            # e_v = amp cos(w t) exactly, e_p = its integral amp/w sin(w t)
            ctrl.update(np.full(6, amp / w * np.sin(w * tk)), np.full(6, amp * np.cos(w * tk)),
                        z, z, z, out)
            u[k] = out
        tt = t[warm:]
        basis = np.column_stack([np.cos(w * tt), -np.sin(w * tt), np.ones(n)])
        coef, *_ = np.linalg.lstsq(basis, u[warm:], rcond=None)
        h_meas = (coef[0] + 1j * coef[1]) / amp
        h_disc = dob_frequency_response(ctrl, [f])[0]
        np.testing.assert_allclose(h_meas, h_disc, rtol=1e-6)


def test_q_limits_reduce_eq_4_3_to_c_and_ct():
    c = pid_velocity_form(10.0, 0.23, 0.1)
    ct = pid_velocity_form(20.0, 0.5, 0.4)
    s = 2j * np.pi * FREQS
    q0 = dob_equivalent_controller(c, ct, control.tf([0.0], [1.0]))
    q1 = dob_equivalent_controller(c, ct, control.tf([1.0], [1.0]))
    np.testing.assert_allclose(q0(s), c(s), rtol=1e-8)
    np.testing.assert_allclose(q1(s), ct(s), rtol=1e-8)
    # minimal realisation: Q = 1 leaves C_t's order (2), not the 4 of the raw formula
    assert len(q1.poles()) == 2 and len(q0.poles()) == 2
    # and in between it follows Q: like C_t at low frequency, like C at high frequency.  At low
    # frequency C_ue*/C_t = 1/(1 + (1 - Q)(C_t/C - 1)), 1 - Q ~ 2 s/wn, C_t/C -> Nt(0)/Nc(0) = 8
    mid = dob_equivalent_controller(c, ct, q_filter())
    f_lo = 1e-4
    dev = abs(mid(2j * np.pi * f_lo) / ct(2j * np.pi * f_lo) - 1)
    assert dev == pytest.approx((8 - 1) * 2 * 2 * np.pi * f_lo / OMEGA_N, rel=0.01)
    assert abs(mid(2j * np.pi * 2000) / c(2j * np.pi * 2000) - 1) < 1e-2


def test_ct_equal_c_gives_the_cascade():
    """With C_t = C, eq 4.3 is C for any Q: the DOB mode is the cascade (eq 4.9 = eq 2.12 / s)."""
    ctrl = DOBController(C_GAINS, C_GAINS, DT, np.inf)
    disc = dob_frequency_response(ctrl, FREQS)
    w = 2 * np.pi * FREQS
    casc = cascade_frequency_response(*C_GAINS, DT, FREQS) / (1j * w[:, None])   # per unit e_v
    for j in range(6):
        c49 = pid_velocity_form(*(g[j] for g in C_GAINS))(1j * w)
        np.testing.assert_allclose(disc[:, j], c49, rtol=0.01)
        np.testing.assert_allclose(disc[:, j], casc[:, j], rtol=0.01)


def test_torque_limit_and_bounded_integrator():
    ctrl = DOBController(C_GAINS, C_GAINS, DT, 1.0)
    z = np.zeros(6)
    out = np.zeros(6)
    for _ in range(4000):
        ctrl.update(np.full(6, 100.0), z, z, z, z, out)
        assert np.all(np.abs(out) <= 1.0)
        assert np.all(np.abs(ctrl.integral) <= 1.0)
    assert np.all(ctrl.saturated)
    ctrl.reset()
    assert np.all(ctrl.update(z, z, z, z, z) == 0)


def test_gain_validation_changes_nothing():
    ctrl = DOBController(C_GAINS, C_GAINS, DT, 10.0)
    before = ctrl.gains
    for bad in [(10.0, 0.0, 0.1), (np.nan, 0.2, 0.1), (10.0, 0.2, [0.1] * 3), (10.0, -0.1, 0.1)]:
        with pytest.raises(ValueError):
            ctrl.set_gains(*bad)
        for k in before:
            np.testing.assert_array_equal(ctrl.gains[k], before[k])
    with pytest.raises(ValueError, match='Kp, Kv, Ki > 0'):
        DOBController((0.0, 0.2, 0.1), C_GAINS, DT, 10.0)
    ctrl.set_gains(20.0, 0.5, 0.4)
    assert np.all(ctrl.gains['kv'] == 0.5)


def test_hinf_norm_grid_finds_a_sharp_resonance():
    zeta, wn = 0.01, 300.0
    sys = control.tf([wn ** 2], [1, 2 * zeta * wn, wn ** 2])
    norm, wp = hinf_norm_grid(lambda w: sys(1j * w), n=500)
    assert norm == pytest.approx(1 / (2 * zeta * np.sqrt(1 - zeta ** 2)), rel=1e-6)
    assert wp == pytest.approx(wn * np.sqrt(1 - 2 * zeta ** 2), rel=1e-5)


def test_small_gain_conditions():
    g = two_mass_tf(JOINT, 'dtheta_m/u')             # u -> dtheta_m, eq 2.7
    c = pid_velocity_form(10.0, 0.23, 0.1)
    ok, norm, wp, reason = small_gain_q_condition(g, c)
    assert ok and norm < 1, reason
    # the same norm from python-control's own algebra (Q S, S = feedback(1, G C)), dense grid
    w = np.logspace(-2, 5, 200001)
    dense = np.abs((q_filter() * control.feedback(1, g * c))(1j * w)).max()
    assert norm == pytest.approx(dense, rel=1e-6)
    # twice the Q filter doubles the norm (linear in Q) and breaks the condition here
    ok2, norm2, _, _ = small_gain_q_condition(g, c, 2 * q_filter())
    assert norm2 == pytest.approx(2 * norm, rel=1e-9) and not ok2
    # eq 4.7 scales exactly as 1/k with C_t -> k C_t (C_t^-1 is the only factor that changes)
    ct = pid_velocity_form(10.0, 0.23, 0.1)
    _, n1, _, _ = small_gain_ct_condition(g, c, ct)
    ok5, n5, _, _ = small_gain_ct_condition(g, c, 5 * ct)
    ok50, n50, _, _ = small_gain_ct_condition(g, c, 50 * ct)
    assert n5 == pytest.approx(n1 / 5, rel=1e-6) and n50 == pytest.approx(n1 / 50, rel=1e-6)
    assert n1 > 1 and ok50                           # eq 4.8: a lower bound on the tuned gains
    # a C that does not stabilise G is reported
    ok_bad, _, _, reason = small_gain_q_condition(g, pid_velocity_form(10.0, -0.23, 0.1))
    assert not ok_bad and 'stabilise' in reason
    assert OMEGA_N == pytest.approx(40 * np.pi)
