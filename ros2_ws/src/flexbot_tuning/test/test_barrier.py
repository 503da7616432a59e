"""Barrier functions (eqs 3.12-3.15) vs closed-loop poles and finite differences."""
import numpy as np
import pytest
from flexbot_description.linearize import TwoMass
from flexbot_description.linearize import closed_loop_poles as cl_poles

from flexbot_tuning import barrier as B

# joint 2 of ros2_ws/src/flexbot_sim/config/m16ib20.yaml with J_l ~ 63 kg m^2
TM = TwoMass(Jm=0.004, Jl=63.2, N=145.0, kj=4.5e5, dj=320.0, dm=0.0014)
GAINS = np.array([10.0, 0.2, 0.1])


def test_poles_match_the_state_space_loop():
    np.testing.assert_allclose(np.sort_complex(B.closed_loop_poles(TM, GAINS)),
                               cl_poles(TM, *GAINS), rtol=1e-9)


def test_gradient_matches_finite_differences():
    g = np.array([30.0, 0.2, 2.0])         # a peak above the asymptote (value > gamma)
    worst = B.closed_loop_poles(TM, g).real.max()
    s0 = 0.8 * -worst
    r = B.barrier_313(TM, g, s0, 2.0)
    assert r.value > 2.0 * 1.001 and np.isfinite(r.omega)
    fd = np.empty(3)
    for k in range(3):
        h = 1e-6 * g[k]
        e = np.zeros(3)
        e[k] = h
        fd[k] = (B.barrier_313(TM, g + e, s0, 2.0).value
                 - B.barrier_313(TM, g - e, s0, 2.0).value) / (2 * h)
    np.testing.assert_allclose(r.gradient, fd, rtol=1e-4, atol=1e-9 * abs(fd).max())


def test_maximiser_is_the_max_on_the_line():
    g = np.array([30.0, 0.2, 2.0])
    s0 = 0.8 * -B.closed_loop_poles(TM, g).real.max()
    r = B.barrier_313(TM, g, s0)
    om = np.linspace(0, 5 * r.omega, 200001)
    dense = np.max(1 / np.abs(1 + B.open_loop(TM, g, -s0 + 1j * om)) ** 2)
    assert r.value >= dense * (1 - 1e-9)


@pytest.mark.parametrize('kv', [0.05, 0.2, 1.0, 3.0])
def test_finite_iff_poles_left_of_sigma0(kv):
    g = np.array([10.0, kv, 0.1])
    worst = B.closed_loop_poles(TM, g).real.max()
    for s0 in (0.5 * abs(worst), 2.0 * abs(worst)):
        r = B.barrier_313(TM, g, s0)
        assert np.isfinite(r.value) == (worst < -s0)


def test_barrier_grows_as_a_pole_nears_the_line():
    g = np.array([30.0, 0.2, 2.0])
    worst = B.closed_loop_poles(TM, g).real.max()
    vals = [B.barrier_313(TM, g, f * -worst).value for f in (0.9, 0.99, 0.999)]
    assert vals[0] < vals[1] < vals[2]


@pytest.mark.parametrize('form', ['log', 'inverse'])
def test_eq_3_12_forms_and_gradients(form):
    g = np.array([10.0, 0.2, 0.1])
    v, grad = B.barrier_312(TM, g, zeta=0.5, form=form)
    c = B.closed_loop_poles(TM, g).real
    expect = -np.sum(np.log(0.5 * -c)) if form == 'log' else np.sum(0.5 / -c)
    assert abs(v - expect) < 1e-9 * abs(expect)
    fd = np.empty(3)
    for k in range(3):
        e = np.zeros(3)
        e[k] = 1e-6 * g[k]
        fd[k] = (B.barrier_312(TM, g + e, 0.5, form)[0] - B.barrier_312(TM, g - e, 0.5, form)[0]) \
            / (2e-6 * g[k])
    np.testing.assert_allclose(grad, fd, rtol=1e-4)


def test_choose_parameters_puts_initial_barrier_at_ratio():
    s0, gamma = B.choose_barrier_parameters(TM, GAINS, cost=300.0, ratio=0.1)
    assert abs(B.barrier_313(TM, GAINS, s0, gamma).value - 30.0) < 1e-9
    assert s0 < -B.closed_loop_poles(TM, GAINS).real.max()
    assert B.choose_barrier_parameters(TM, GAINS, 300.0, sigma0=0.1, gamma=2.0) == (0.1, 2.0)
    with pytest.raises(ValueError, match='sigma0'):
        B.choose_barrier_parameters(TM, GAINS, 300.0, sigma0=100.0)


def test_combined_objective_and_checks():
    bar = B.Barrier([TM, TM], sigma0=0.1, gamma=1.0)
    x = np.concatenate([GAINS, GAINS])
    J, grad = B.combined_objective(5.0, np.ones(6), bar.value(x), bar.gradient(x))
    assert J == pytest.approx(5.0 + bar.value(x)) and grad.shape == (6,)
    assert bar.continuous_ok(x)[0] and bar.sampled_ok(x)[0]
    bad = x.copy()
    bad[4] = 50.0                           # Kv of joint 2 far beyond the sampled limit
    assert not bar.sampled_ok(bad)[0]


def test_bad_input():
    with pytest.raises(ValueError, match='gains'):
        B.barrier_313(TM, [1.0, np.nan, 1.0], 0.1)
    with pytest.raises(ValueError, match='sigma0'):
        B.barrier_313(TM, GAINS, -1.0)
    with pytest.raises(ValueError, match='expected 6'):
        B.Barrier([TM, TM], 0.1, 1.0).value([1.0, 2.0, 3.0])
