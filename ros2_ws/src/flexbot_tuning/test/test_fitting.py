"""Fits against synthetic FRFs of known models: eq 2.7 from two_mass_tf (the nominal joints),
eq 3.17, and a known fifth-order system."""
import control
import numpy as np
import pytest
from scipy import optimize

from flexbot_description.linearize import (antiresonance_resonance, two_mass_parameters,
                                           two_mass_tf)
from flexbot_description.params import load_robot_params
from flexbot_tuning.fitting import (fit_damped_inertia, fit_rational, fit_two_mass, modes,
                                    two_mass_frf, two_mass_transmissibility)

F = np.geomspace(0.5, 100.0, 300)
S = 2j * np.pi * F


@pytest.fixture(scope='module')
def nominal():
    p = load_robot_params()
    return [two_mass_parameters(p, j) for j in range(6)]


def _noisy(H, rel, seed):
    rng = np.random.default_rng(seed)
    return H * (1 + rel * (rng.standard_normal(H.size) + 1j * rng.standard_normal(H.size)))


def _params(x):
    return np.array([x.Jm, x.Jl, x.kj, x.dj, x.dm])


def test_two_mass_frf_is_eq_2_7(nominal):
    tm = nominal[0]
    assert np.allclose(two_mass_frf(F, tm.Jm, tm.Jl, tm.N, tm.kj, tm.dj, tm.dm),
                       two_mass_tf(tm, 'dtheta_m/u')(S), rtol=1e-12)


@pytest.mark.parametrize('j', [0, 1, 2])
def test_two_mass_fit_recovers_the_parameters(nominal, j):
    tm = nominal[j]
    H = two_mass_tf(tm, 'dtheta_m/u')(S)
    fit = fit_two_mass(F, H, tm.N)
    assert np.allclose(_params(fit), _params(tm), rtol=1e-8)
    assert fit.reduced_inertia == pytest.approx(tm.reduced_inertia, rel=1e-8)
    assert (fit.f_antiresonance, fit.f_resonance) == pytest.approx(antiresonance_resonance(tm),
                                                                   rel=1e-8)
    assert fit.band == (1.0, 40.0) and fit.rms_db < 1e-8 and fit.max_deg < 1e-6
    assert fit.n_points == np.count_nonzero((F >= 1.0) & (F <= 40.0))
    # the fitted TwoMass gives back the same transfer function
    assert np.allclose(two_mass_tf(fit.two_mass(), 'dtheta_m/u')(S), H, rtol=1e-7)
    assert np.allclose(fit.tf()(S), H, rtol=1e-7)
    # from a start far from the truth (a catalogue that is off by tens of percent and damping
    # by a factor) to the same answer
    x0 = _params(tm) * np.array([1.3, 0.7, 1.4, 3.0, 0.4])
    assert np.allclose(_params(fit_two_mass(F, H, tm.N, x0=x0)), _params(tm), rtol=1e-7)


@pytest.mark.parametrize('j', [0, 1, 2])
def test_two_mass_fit_with_one_percent_noise(nominal, j):
    tm = nominal[j]
    H = _noisy(two_mass_tf(tm, 'dtheta_m/u')(S), 0.01, seed=j)
    fit = fit_two_mass(F, H, tm.N)
    err = _params(fit) / _params(tm) - 1
    assert np.all(np.abs(err[:3]) < 5e-3), err           # J_m, J_l, k_j within 0.5 %
    assert abs(err[3]) < 0.02 and abs(err[4]) < 0.05, err  # d_j 2 %, d_m 5 %
    fa, fr = antiresonance_resonance(tm)
    assert abs(fit.f_antiresonance / fa - 1) < 2e-3 and abs(fit.f_resonance / fr - 1) < 2e-3
    # the residual is the noise: 1 % per component ~ 0.12 dB RMS
    assert 0.05 < fit.rms_db < 0.2


def test_extended_model_reduces_to_eq_2_7(nominal):
    tm = nominal[1]
    H = two_mass_tf(tm, 'dtheta_m/u')(S)
    assert np.allclose(two_mass_frf(F, tm.Jm, tm.Jl, tm.N, tm.kj, tm.dj, tm.dm, 0.0, tm.N), H,
                       rtol=1e-10)
    # the general branch (a D_l too small to matter) is the same formula
    assert np.allclose(two_mass_frf(F, tm.Jm, tm.Jl, tm.N, tm.kj, tm.dj, tm.dm, 1e-12), H,
                       rtol=1e-9)
    T = two_mass_transmissibility(F, tm.Jl, tm.kj, tm.dj, 0.0, tm.N)
    assert np.allclose(T, two_mass_tf(tm, 'theta_l/u')(S) / two_mass_tf(tm, 'theta_m/u')(S),
                       rtol=1e-9)


@pytest.mark.parametrize('j', [0, 1, 2])
def test_load_damping_and_ratio_from_motor_and_load(nominal, j):
    """J2's case on the stack (README): a load-side damping to ground and an effective ratio
    N_e = 1.07 N (the transmission error's slope at the posture).  The motor side alone, with
    the nominal N, cannot tell N_e from k_j; with the transmissibility below the antiresonance
    the fit gets every parameter back."""
    tm = nominal[j]
    Dl, Ne = 0.8 * tm.dj, 1.07 * tm.N
    p = (tm.Jm, tm.Jl, tm.N, tm.kj, tm.dj, tm.dm, Dl, Ne)
    H = two_mass_frf(F, *p)
    T = two_mass_transmissibility(F, tm.Jl, tm.kj, tm.dj, Dl, Ne)
    fa = np.sqrt(tm.kj / tm.Jl) / (2 * np.pi)
    tw = (F <= 0.8 * fa).astype(float)
    fit = fit_two_mass(F, H, tm.N, band=(1.0, 40.0), load_damping=True, T=T, T_weights=tw)
    assert fit.sources == 'motor+load'
    got = [fit.Jm, fit.Jl, fit.kj, fit.dj, fit.dm, fit.Dl, fit.Ne]
    np.testing.assert_allclose(got, [tm.Jm, tm.Jl, tm.kj, tm.dj, tm.dm, Dl, Ne], rtol=1e-6)
    assert fit.rms_db < 1e-6
    assert np.allclose(fit.frf(F), H, rtol=1e-6)
    # the motor side alone fits the curve exactly too, with k_j / (N N_e) in place of
    # k_j / N^2: k_j and J_l off by N / N_e
    motor = fit_two_mass(F, H, tm.N, band=(1.0, 40.0), load_damping=True)
    assert motor.rms_db < 1e-4 and motor.Ne == tm.N and motor.sources == 'motor'
    assert motor.kj == pytest.approx(tm.kj * tm.N / Ne, rel=1e-4)
    with pytest.raises(ValueError, match='one value per frequency'):
        fit_two_mass(F, H, tm.N, T=T[:-1])


def test_two_mass_fit_ignores_points_outside_its_band(nominal):
    tm = nominal[0]
    H = two_mass_tf(tm, 'dtheta_m/u')(S)
    bad = H.copy()
    out = (F < 2.0) | (F > 30.0)
    bad[out] *= 10.0 * np.exp(1j)                        # e.g. a wrist mode, friction
    fit = fit_two_mass(F, bad, tm.N, band=(2.0, 30.0))
    assert fit.band == (2.0, 30.0)
    assert np.allclose(_params(fit), _params(tm), rtol=1e-8)
    assert fit_two_mass(F, bad, tm.N).rms_db > 1.0       # the default band sees the corruption


def test_damped_inertia_exact_and_its_validity():
    J, D = 2.3e-4, 2.7e-4
    H = 1.0 / (J * S + D)
    fit = fit_damped_inertia(F, H)
    assert fit.J == pytest.approx(J, rel=1e-10) and fit.D == pytest.approx(D, rel=1e-8)
    assert fit.valid_up_to_hz == F[-1] and np.isnan(fit.departs_at_hz)
    # a first-order lag at 200 Hz on top: the phase error atan(f / 200) passes 10 deg at
    # 200 tan(10 deg) = 35.3 Hz, well before the magnitude reaches 1 dB
    lag = 1.0 / (1.0 + S / (2 * np.pi * 200.0))
    fit = fit_damped_inertia(F, H * lag, band=(0.5, 3.0))
    assert fit.J == pytest.approx(J, rel=1e-3) and fit.D == pytest.approx(D, rel=0.05)

    def phase_err(f):
        s = 2j * np.pi * f
        return np.degrees(np.angle(H_at(s) * (fit.J * s + fit.D))) + 10.0

    def H_at(s):
        return 1.0 / (J * s + D) / (1.0 + s / (2 * np.pi * 200.0))

    f_cross = optimize.brentq(phase_err, 1.0, 100.0)
    assert f_cross == pytest.approx(200.0 * np.tan(np.radians(10.0)), rel=0.02)
    assert fit.valid_up_to_hz <= f_cross <= fit.departs_at_hz
    assert fit.departs_at_hz / fit.valid_up_to_hz < F[1] / F[0] + 1e-12   # adjacent points


def test_damped_inertia_of_the_wrist_and_where_it_fails(nominal):
    for j in (3, 4, 5):
        tm = nominal[j]
        H = two_mass_tf(tm, 'dtheta_m/u')(S)
        fit = fit_damped_inertia(F, H)
        assert fit.J == pytest.approx(tm.reduced_inertia, rel=0.01)
        assert fit.D == pytest.approx(tm.dm, rel=0.01)
        fa, _ = antiresonance_resonance(tm)
        assert 0.4 * fa < fit.valid_up_to_hz < fa     # it breaks below the reducer's notch
    # J1 has its notch at 9 Hz: the inertia line is already off in the default band
    fit = fit_damped_inertia(F, two_mass_tf(nominal[0], 'dtheta_m/u')(S))
    assert fit.departs_at_hz < 8.0


def _known_fifth_order():
    def pair(fn, z):
        w = 2 * np.pi * fn
        return [1 / w ** 2, 2 * z / w, 1.0]
    num = np.polymul(pair(6.0, 0.04), pair(14.0, 0.03)) / (0.0066 * 0.5)
    den = np.polymul(np.polymul([1 / 0.5, 1.0], pair(8.0, 0.05)), pair(17.0, 0.04))
    return control.tf(num, den)


def test_fifth_order_fit_matches_a_known_system():
    G = _known_fifth_order()
    fit = fit_rational(F, G(S))
    assert isinstance(fit.tf, control.TransferFunction) and fit.tf.dt == 0
    assert fit.band == (1.0, 20.0) and fit.stable
    assert len(fit.tf.den[0][0]) == 6 and len(fit.tf.num[0][0]) == 5
    assert np.allclose(np.sort_complex(fit.tf.poles()), np.sort_complex(G.poles()), rtol=1e-7)
    assert np.allclose(np.sort_complex(fit.tf.zeros()), np.sort_complex(G.zeros()), rtol=1e-7)
    assert [f for f, _ in fit.modes['zeros']] == pytest.approx([6.0, 14.0], rel=1e-8)
    assert [f for f, _ in fit.modes['poles']] == pytest.approx([8.0, 17.0], rel=1e-8)
    assert [z for _, z in fit.modes['poles']] == pytest.approx([0.05, 0.04], rel=1e-6)


def test_fifth_order_fit_with_noise():
    G = _known_fifth_order()
    fit = fit_rational(F, _noisy(G(S), 0.01, seed=7))
    band = (F >= 1.0) & (F <= 20.0)
    assert np.max(np.abs(fit.tf(S[band]) / G(S[band]) - 1)) < 0.01
    got = [f for f, _ in fit.modes['zeros'] + fit.modes['poles']]
    assert got == pytest.approx([6.0, 14.0, 8.0, 17.0], rel=1e-3)
    assert fit.stable


def test_rational_fit_mirrors_right_half_plane_roots_when_asked():
    a = 2 * np.pi * 3.0
    H = (S - a) / (S + 2 * a) / (S - 0.5 * a)          # a zero and a pole in the RHP
    free = fit_rational(F, H, order=2, num_order=1, stable=False)
    assert not free.stable
    assert np.allclose(np.sort(free.tf.poles().real), [-2 * a, 0.5 * a], rtol=1e-8)
    fit = fit_rational(F, H, order=2, num_order=1, minimum_phase=True)
    assert fit.stable
    assert np.allclose(np.sort(fit.tf.poles().real), [-2 * a, -0.5 * a], rtol=1e-6)
    assert np.allclose(fit.tf.zeros().real, [-a], rtol=1e-6)
    # mirroring keeps the magnitude: the cost is phase only
    assert fit.rms_db < 1e-6 and fit.max_deg > 10.0


def test_modes_of_a_known_pair():
    wn, z = 2 * np.pi * 12.0, 0.1
    m = modes(control.tf([1.0, 0.0], [1.0, 2 * z * wn, wn ** 2]))
    assert m['zeros'] == [] and m['poles'] == [pytest.approx((12.0, 0.1))]


def test_bad_input_is_rejected(nominal):
    H = two_mass_tf(nominal[0], 'dtheta_m/u')(S)
    with pytest.raises(ValueError, match='same length'):
        fit_two_mass(F, H[:-1], 145.0)
    with pytest.raises(ValueError, match='finite'):
        fit_two_mass(F, np.where(F > 5, np.nan, H), 145.0)
    with pytest.raises(ValueError, match='N'):
        fit_two_mass(F, H, -1.0)
    with pytest.raises(ValueError, match='points in the band'):
        fit_two_mass(F, H, 145.0, band=(1.0, 1.05))
    with pytest.raises(ValueError, match='band'):
        fit_two_mass(F, H, 145.0, band=(30.0, 10.0))
    with pytest.raises(ValueError, match='x0'):
        fit_two_mass(F, H, 145.0, x0=[1.0, 2.0])
    with pytest.raises(ValueError, match='weights'):
        fit_damped_inertia(F, H, weights=np.ones(3))
    with pytest.raises(ValueError, match='threshold_db'):
        fit_damped_inertia(F, H, threshold_db=0.0)
    with pytest.raises(ValueError, match='order'):
        fit_rational(F, H, order=0)
    with pytest.raises(ValueError, match='improper'):
        fit_rational(F, H, order=3, num_order=4)
