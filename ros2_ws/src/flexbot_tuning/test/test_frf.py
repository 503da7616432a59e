"""FRF estimators against known discrete LTI systems (their freqz) and the conversions against
the analytic transfer functions of the two-mass model (eqs 2.3, 2.7, 2.8)."""
import time

import control
import numpy as np
import pytest
from scipy import signal

from flexbot_control.excitation import sine_by_sine, sine_sweep
from flexbot_description.linearize import TwoMass, two_mass_tf
from flexbot_tuning.frf import (backward_difference_factor, convert_frf, h1_frf,
                                sampled_to_continuous, sine_by_sine_frf, transmissibility,
                                zoh_factor)

DT = 0.5e-3
TM = TwoMass(Jm=0.0038, Jl=48.8, N=145.0, kj=1.56e5, dj=300.0, dm=0.0021)


def _resonator(f0, zeta, dt=DT):
    """A discrete 2nd-order resonance (bilinear transform of w0^2 / (s^2 + 2 zeta w0 s + w0^2))
    plus a zero, so the FRF has magnitude and phase that both vary."""
    w0 = 2 * np.pi * f0
    b, a = signal.bilinear([1.0 / w0, 1.0], [1.0 / w0 ** 2, 2 * zeta / w0, 1.0], fs=1 / dt)
    return b, a


def _freqz(b, a, f, dt=DT):
    return signal.freqz(b, a, worN=np.asarray(f), fs=1 / dt)[1]


def test_h1_exact_for_periodic_input_and_boxcar():
    # a random-phase multisine of period P = nperseg samples: after the transient, every
    # boxcar segment holds whole periods of input and output, so S_uy/S_uu = H exactly
    b, a = _resonator(15.0, 0.1)
    P = 2000
    k = np.arange(1, 400)
    rng = np.random.default_rng(1)
    n = np.arange(12 * P)
    u = np.sum(np.sin(2 * np.pi * np.outer(n, k) / P + rng.uniform(0, 2 * np.pi, k.size)),
               axis=1)
    y = signal.lfilter(b, a, u)
    est = h1_frf(u[2 * P:], y[2 * P:], DT, nperseg=P, window='boxcar', overlap=0.0,
                 detrend=False, band=(1.0, 199.0))
    ref = _freqz(b, a, est.f)
    assert np.allclose(est.f, k[:est.f.size] / (P * DT))
    assert np.max(np.abs(est.H / ref - 1)) < 1e-9
    assert np.min(est.coherence) > 1 - 1e-9


def test_h1_with_output_noise_within_its_standard_error():
    b, a = _resonator(20.0, 0.2)
    rng = np.random.default_rng(2)
    u = rng.standard_normal(200_000)
    y0 = signal.lfilter(b, a, u)
    y = y0 + 0.3 * np.std(y0) * rng.standard_normal(u.size)
    est = h1_frf(u, y, DT, resolution_hz=1.0, band=(1.0, 200.0))
    ref = _freqz(b, a, est.f)
    ratio = np.abs(est.H - ref) / est.std
    # H1 is unbiased for output noise; |error| / std is Rayleigh-like (RMS 1): P(> 2.5) ~ e^-6,
    # so bound the RMS near 1 (1.12 here), most bins by 2.5 and every bin by 4
    assert 0.8 < np.sqrt(np.mean(ratio ** 2)) < 1.25
    assert np.mean(ratio < 2.5) > 0.95
    assert np.max(ratio) < 4.0
    good = est.coherence > 0.9                 # where the output noise is small
    assert np.count_nonzero(good) > 20
    assert np.max(np.abs(est.H[good] / ref[good] - 1)) < 0.05
    assert 0.3 < np.median(est.coherence) < 1.0


def test_h1_of_the_servo_sweep_noise_free():
    # the dissertation's sweep (1..100 Hz over 180 s) through a damped resonance: the error
    # left is the sweep's non-stationarity near the resonance (0.6 % here, 2.6 % for 60 s)
    b, a = _resonator(12.0, 0.3)
    ex = sine_sweep(1.0, 100.0, amplitude=1.0, duration=180.0, dt=DT)
    y = signal.lfilter(b, a, ex.u)
    est = h1_frf(ex.u, y, DT, resolution_hz=0.5, band=(2.0, 90.0))
    ref = _freqz(b, a, est.f)
    err = np.abs(est.H / ref - 1)
    assert np.max(err) < 0.01
    assert np.median(err) < 0.003
    assert np.min(est.coherence) > 0.98


def test_sine_by_sine_exact_in_steady_state_with_drift():
    b, a = _resonator(20.0, 0.2)
    freqs = np.array([1.0, 3.3, 7.7, 13.0, 19.9, 31.0, 57.5, 99.0])
    ex = sine_by_sine(freqs, amplitude=2.0, dt=DT, dwell=0.5, settle=1.0, gap=0.1)
    t = ex.t
    y = signal.lfilter(b, a, ex.u)
    drift = 0.3 + 0.05 * t                                  # offset and a slow drift
    est = sine_by_sine_frf(ex.u, np.column_stack([y, y + drift]), DT, ex.segments)
    ref = _freqz(b, a, freqs)
    assert est.H.shape == (freqs.size, 2)
    assert np.max(np.abs(est.H[:, 0] / ref - 1)) < 1e-9
    assert np.max(np.abs(est.H[:, 1] / ref - 1)) < 1e-9
    assert np.min(est.snr_db) > 150
    # without the drift term the drifting channel is wrong: the detrend is what makes it exact
    est0 = sine_by_sine_frf(ex.u, y + drift, DT, ex.segments, detrend_order=0)
    assert np.max(np.abs(est0.H / ref - 1)) > 1e-4


def test_sine_by_sine_with_noise_within_its_standard_error():
    b, a = _resonator(20.0, 0.2)
    freqs = np.geomspace(1.0, 100.0, 25)
    ex = sine_by_sine(freqs, amplitude=1.0, dt=DT, dwell=0.5, settle=1.0, gap=0.0)
    rng = np.random.default_rng(3)
    y0 = signal.lfilter(b, a, ex.u)
    sigma = 0.05
    y = y0 + sigma * rng.standard_normal(y0.size)
    est = sine_by_sine_frf(ex.u, y, DT, ex.segments)
    ref = _freqz(b, a, freqs)
    ratio = np.abs(est.H - ref) / est.std
    assert np.max(ratio) < 4.0
    # the SNR of a sine of amplitude |H| in white noise: |H|^2 / (2 sigma^2)
    snr_theory = 10 * np.log10(np.abs(ref) ** 2 / (2 * sigma ** 2))
    assert np.max(np.abs(est.snr_db - snr_theory)) < 1.0


def test_360000_samples_well_under_two_seconds():
    rng = np.random.default_rng(4)
    freqs = np.geomspace(1.0, 100.0, 40)
    ex = sine_by_sine(freqs, amplitude=1.0, dt=DT, dwell=2.0, settle=1.0, gap=0.5)
    n = 360_000
    u = np.resize(ex.u, n)
    seg = ex.segments[ex.segments['stop'] <= n]
    y = np.column_stack([u, rng.standard_normal(n), rng.standard_normal(n)])
    t0 = time.perf_counter()
    h1_frf(u, y, DT)
    t1 = time.perf_counter()
    sine_by_sine_frf(u, y, DT, seg)
    t2 = time.perf_counter()
    assert t1 - t0 < 1.0, f'H1 of 360000 x 3 samples took {t1 - t0:.3f} s'
    assert t2 - t1 < 1.0, f'sine by sine of 360000 x 3 samples took {t2 - t1:.3f} s'


def test_conversions_match_the_two_mass_transfer_functions():
    f = np.geomspace(1.0, 200.0, 60)
    s = 2j * np.pi * f
    g_pos = two_mass_tf(TM, 'theta_m/u')(s)
    g_vel = two_mass_tf(TM, 'dtheta_m/u')(s)
    g_acc_l = two_mass_tf(TM, 'ddtheta_l/u')(s)
    g_pos_l = two_mass_tf(TM, 'theta_l/u')(s)
    assert np.allclose(convert_frf(f, g_pos, 'position', 'velocity'), g_vel, rtol=1e-12)
    assert np.allclose(convert_frf(f, g_vel, 'velocity', 'position'), g_pos, rtol=1e-12)
    assert np.allclose(convert_frf(f, g_acc_l, 'acceleration', 'position'), g_pos_l,
                       rtol=1e-12)
    # eq 2.8 / eq 2.7
    assert np.allclose(g_vel * transmissibility(f, TM.N, TM.Jl, TM.kj, TM.dj), g_acc_l,
                       rtol=1e-10)
    # backward difference: the encoder velocity of a sampled position, and back
    H = np.column_stack([g_pos, 2 * g_pos])
    bd = convert_frf(f, H, 'position', 'velocity_bd', dt=DT)
    z = np.exp(2j * np.pi * f * DT)
    assert np.allclose(bd[:, 0], g_pos * (1 - 1 / z) / DT, rtol=1e-12)
    assert np.allclose(convert_frf(f, bd, 'velocity_bd', 'position', dt=DT), H, rtol=1e-12)


def test_sampled_to_continuous_undoes_the_zero_order_hold():
    f = np.geomspace(1.0, 100.0, 50)
    s = 2j * np.pi * f
    z = np.exp(s * DT)
    plant = two_mass_tf(TM, 'theta_m/u')
    sampled = control.c2d(plant, DT, 'zoh')(z)            # u_k -> theta_m(k dt), exactly
    g = sampled_to_continuous(f, sampled, DT, 'position')
    assert np.max(np.abs(g / plant(s) - 1)) < 1e-3         # aliasing only
    # the half-sample delay is what matters: without it the phase is off by w dt / 2
    assert np.max(np.abs(sampled / plant(s) - 1)) > 0.1
    vel_bd = sampled * backward_difference_factor(f, DT)
    gv = sampled_to_continuous(f, vel_bd, DT, 'velocity_bd')
    assert np.max(np.abs(gv / two_mass_tf(TM, 'dtheta_m/u')(s) - 1)) < 1e-3
    assert np.allclose(np.abs(zoh_factor(f, DT)), np.sinc(f * DT))


@pytest.mark.parametrize('bad', [
    dict(u=np.full(100, np.nan), y=np.zeros(100)),
    dict(u=np.zeros(100), y=np.zeros(99)),
    dict(u=np.zeros((100, 2)), y=np.zeros(100)),
])
def test_bad_signals_are_rejected(bad):
    with pytest.raises(ValueError):
        h1_frf(bad['u'], bad['y'], DT, nperseg=16)


def test_bad_arguments_are_rejected():
    u = np.random.default_rng(0).standard_normal(1000)
    with pytest.raises(ValueError, match='dt'):
        h1_frf(u, u, -1.0)
    with pytest.raises(ValueError, match='nperseg'):
        h1_frf(u, u, DT, nperseg=5000)
    with pytest.raises(ValueError, match='band'):
        h1_frf(u, u, DT, nperseg=100, band=(50.0, 10.0))
    seg = np.array([(5.0, 1.0, 0, 0, 2000, 5)], dtype=[('freq_hz', 'f8'), ('amplitude', 'f8'),
                                                       ('settle_start', 'i8'), ('start', 'i8'),
                                                       ('stop', 'i8'), ('periods', 'i8')])
    with pytest.raises(ValueError, match='start'):
        sine_by_sine_frf(u, u, DT, seg)                     # stop beyond the record
    with pytest.raises(ValueError, match='fields'):
        sine_by_sine_frf(u, u, DT, {'freq_hz': [1.0]})
    with pytest.raises(ValueError, match='kind'):
        convert_frf([1.0], [1.0], 'position', 'jerk')
    with pytest.raises(ValueError, match='dt'):
        convert_frf([1.0], [1.0], 'position', 'velocity_bd')
    with pytest.raises(ValueError, match='finite'):
        convert_frf([1.0], [np.nan], 'position', 'velocity')
