"""ZV, ZVD and EI shapers against the closed-form step response of a second-order mode."""
import numpy as np
import pytest
from scipy.signal import cont2discrete, lfilter

from flexbot_tuning.shapers import (apply_shaper, ei, from_log_decrement, residual_vibration,
                                    shaper_taps, zv, zvd)

W = 2 * np.pi * 8.3          # joint_1's antiresonance of the nominal model, rad/s


def step2(t, w, z):
    """Unit step response of w^2 / (s^2 + 2 z w s + w^2) (closed form), 0 before t = 0."""
    s, wd = z * w, w * np.sqrt(1 - z * z)
    y = 1 - np.exp(-s * t) * (np.cos(wd * t) + s / wd * np.sin(wd * t))
    return np.where(t >= 0, y, 0.0)


def shaped_residual(shaper, w, z, t_after=3.0):
    """max |y - 1| after the last impulse of the shaped unit step on the mode (w, z)."""
    t = shaper.times[-1] + np.linspace(0, t_after, 20001)
    y = sum(a * step2(t - ti, w, z) for a, ti in zip(shaper.amplitudes, shaper.times))
    return np.max(np.abs(y - 1.0))


def envelope_residual(w, z, t0, t_after=3.0):
    """The same for the unshaped step, on the same window."""
    t = t0 + np.linspace(0, t_after, 20001)
    return np.max(np.abs(step2(t, w, z) - 1.0))


@pytest.mark.parametrize('zeta', [0.0, 0.03, 0.2])
@pytest.mark.parametrize('design', [zv, zvd])
def test_zv_zvd_sum_to_one_and_cancel_the_vibration(design, zeta):
    s = design(W, zeta)
    assert s.amplitudes.sum() == pytest.approx(1.0, abs=1e-15)
    assert np.all(s.amplitudes > 0)
    assert shaped_residual(s, W, zeta) < 1e-12
    assert envelope_residual(W, zeta, s.times[-1]) > 1e-3     # there was something to cancel
    assert residual_vibration(s, W) < 1e-12


def test_zv_zvd_times_are_half_and_one_damped_period():
    z = 0.05
    td = 2 * np.pi / (W * np.sqrt(1 - z * z))
    assert zv(W, z).duration == pytest.approx(td / 2)
    assert zvd(W, z).duration == pytest.approx(td)
    assert zvd(W, z).times[1] == pytest.approx(td / 2)
    K = np.exp(-z * np.pi / np.sqrt(1 - z * z))
    assert zv(W, z).centroid == pytest.approx(K / (1 + K) * td / 2)


def test_zvd_is_more_robust_to_a_20_percent_frequency_error():
    # undamped closed forms: V_ZV(1.2 w) = |cos(0.6 pi)|, V_ZVD(1.2 w) = cos(0.6 pi)^2
    r_zv = shaped_residual(zv(W, 0.0), 1.2 * W, 0.0)
    r_zvd = shaped_residual(zvd(W, 0.0), 1.2 * W, 0.0)
    assert r_zv == pytest.approx(abs(np.cos(0.6 * np.pi)), rel=1e-4)
    assert r_zvd == pytest.approx(np.cos(0.6 * np.pi) ** 2, rel=1e-4)
    for z in (0.03, 0.1):
        for err in (0.8, 1.2):
            assert shaped_residual(zvd(W, z), err * W, z) < 0.4 * shaped_residual(zv(W, z),
                                                                                  err * W, z)


def test_ei_undamped_closed_form_and_damped_conditions():
    v = 0.05
    s0 = ei(W, 0.0, v)
    T = 2 * np.pi / W
    assert np.allclose(s0.amplitudes, [(1 + v) / 4, (1 - v) / 2, (1 + v) / 4], atol=1e-9)
    assert np.allclose(s0.times, [0, T / 2, T], atol=1e-9 * T)
    z = 0.03
    s = ei(W, z, v)
    assert s.amplitudes.sum() == pytest.approx(1.0)
    # the residual of the shaped step on the design mode (closed form) is exactly
    # e^{-zeta w (t - t_n)} (c cos w_d t + d sin w_d t) with sqrt(c^2 + d^2) = v / sqrt(1 - zeta^2)
    # (the unshaped step's: 1 / sqrt(1 - zeta^2) at t = 0): fit c, d
    t = s.times[-1] + np.linspace(0, 2 * T, 4001)
    y = sum(a * step2(t - ti, W, z) for a, ti in zip(s.amplitudes, s.times))
    wd, env = W * np.sqrt(1 - z * z), np.exp(-z * W * (t - s.times[-1]))
    basis = np.stack([env * np.cos(wd * t), env * np.sin(wd * t)], axis=1)
    (c, d), res, *_ = np.linalg.lstsq(basis, y - 1, rcond=None)
    assert np.max(np.abs(basis @ [c, d] - (y - 1))) < 1e-12
    assert np.hypot(c, d) == pytest.approx(v / np.sqrt(1 - z * z), rel=1e-6)
    # Singhose et al.'s curve fits for damped EI (valid zeta <= 0.3, V <= 0.15)
    a1 = 0.24968 + 0.24961 * v + 0.80008 * z + 1.23328 * v * z + 0.49599 * z ** 2 \
        + 3.17316 * v * z ** 2
    a3 = 0.25149 + 0.21474 * v - 0.83249 * z + 1.41498 * v * z + 0.85181 * z ** 2 \
        - 4.90094 * v * z ** 2
    assert s.amplitudes[0] == pytest.approx(a1, abs=2e-3)
    assert s.amplitudes[2] == pytest.approx(a3, abs=2e-3)
    # insensitivity: the band with V <= v is wider than ZVD's
    w = np.linspace(0.5, 1.5, 4001) * W
    band = [np.ptp(w[residual_vibration(sh, w) <= v]) for sh in (zvd(W, z), s)]
    assert band[1] > 1.2 * band[0]


def test_sampled_application_fractional_beats_rounding():
    dt = 0.5e-3
    # a mode whose ZV half period falls half-way between two samples (worst rounding)
    w = np.pi / (60.5 * dt)
    s = zv(w, 0.0)
    b, a, _ = cont2discrete(([w * w], [1, 0, w * w]), dt, method='zoh')
    x = np.ones(3000)
    x[0] = 0.0
    res = {}
    for frac in (True, False):
        y = lfilter(np.ravel(b), a, apply_shaper(s, x, dt, fractional=frac))
        res[frac] = np.max(np.abs(y[200:] - 1.0))
    # rounding moves the second impulse by dt/2: V = |sin(w dt / 4)| (undamped closed form)
    assert res[False] == pytest.approx(abs(np.sin(w * dt / 4)), rel=0.02)
    assert res[True] < 0.05 * res[False]


def test_apply_shaper_delay_and_final_value():
    dt = 1e-3
    s = zvd(W, 0.03)
    x = np.concatenate([np.zeros(10), np.ones(200)]) * 0.2 + 1.0
    y = apply_shaper(s, x, dt)
    taps = shaper_taps(s, dt)
    assert taps.sum() == pytest.approx(1.0)
    assert y.size == x.size + taps.size - 1
    assert np.allclose(y[:10], 1.0) and np.allclose(y[-1], 1.2)
    # the shaped step is complete one shaper length after the step
    k_end = 10 + int(np.ceil(s.duration / dt)) + 1
    assert np.allclose(y[k_end:], 1.2)
    assert not np.allclose(y[k_end - 3], 1.2)


def test_from_log_decrement():
    z = 0.04
    wd = W * np.sqrt(1 - z * z)
    w, zz = from_log_decrement(wd, 2 * np.pi * z / np.sqrt(1 - z * z))
    assert w == pytest.approx(W) and zz == pytest.approx(z)


@pytest.mark.parametrize('call, match', [
    (lambda: zv(-1.0, 0.1), 'omega_n'),
    (lambda: zvd(W, 1.0), 'zeta'),
    (lambda: zv(W, float('nan')), 'zeta'),
    (lambda: ei(W, 0.03, 0.0), 'v_tol'),
    (lambda: apply_shaper(zv(W, 0.0), [0.0, np.inf], 1e-3), 'non-finite'),
    (lambda: apply_shaper(zv(W, 0.0), np.zeros((3, 2)), 1e-3), '1-D'),
    (lambda: shaper_taps(zv(W, 0.0), 0.0), 'dt'),
])
def test_bad_input(call, match):
    with pytest.raises(ValueError, match=match):
        call()
