"""Initial gains (sec 3.6) against the closed forms of eqs 3.19-3.26."""
import numpy as np
import pytest

from flexbot_tuning import initial_gains as IG

J, D = 0.0066, 0.0014         # J1-like reduced inertia and damping


@pytest.mark.parametrize('kv,ki', [(0.23, 0.1), (0.05, 0.8), (0.5, 3.0)])
def test_eq_3_23_is_the_numeric_bandwidth_of_eq_3_18(kv, ki):
    assert IG.inner_bandwidth_313(J, D, kv, ki) == pytest.approx(
        IG.bandwidth(IG.inner_loop_tf(J, D, kv, ki)), rel=1e-4)


@pytest.mark.parametrize('w', [20.0, 60.0, 150.0])
def test_eq_3_25_root_gives_the_bandwidth_with_zeta_1(w):
    kv, ki = IG.kv_for_bandwidth(J, D, w)
    assert (kv + D) / (2 * np.sqrt(ki * J)) == pytest.approx(1.0)       # eq 3.24: zeta = 1
    poles = np.roots([J, kv + D, ki])
    assert abs(poles[0] - poles[1]) < 1e-6 * abs(poles[0])             # a double real pole
    assert IG.bandwidth(IG.inner_loop_tf(J, D, kv, ki)) == pytest.approx(w, rel=1e-4)


def test_standard_method_closed_forms():
    kp, kv, ki = IG.standard_gains(J, D, 40.0, 10.0)
    assert kv == pytest.approx(J * 40.0) and ki == pytest.approx(D * 40.0)
    inner = IG.inner_loop_tf(J, D, kv, ki)
    w = np.array([1.0, 10.0, 100.0])
    np.testing.assert_allclose(abs(inner(1j * w)), abs(1 / (1j * w / 40.0 + 1)), rtol=1e-9)
    assert IG.bandwidth(IG.outer_loop_tf(J, D, kp, kv, ki)) == pytest.approx(10.0, rel=1e-4)


def test_alternate_method_and_kv_lowering():
    r0 = IG.initial_gains(J=J, D=D, omega_inner=40.0, omega_outer=10.0, lower_kv=False)
    assert r0.Kp == 10.0 and r0.inner_bandwidth == pytest.approx(40.0, rel=1e-4)
    r = IG.initial_gains(J=J, D=D, omega_inner=40.0, omega_outer=10.0, tolerance=0.05)
    assert r.Kv < r0.Kv and r.Ki == pytest.approx((r.Kv + D) ** 2 / (4 * J))
    assert abs(r.outer_bandwidth / r0.outer_bandwidth - 1) <= 0.05


def test_two_mass_model_bandwidths_and_stability():
    from flexbot_description.linearize import TwoMass
    tm = TwoMass(Jm=0.004, Jl=47.8, N=145.0, kj=1.3e5, dj=150.0, dm=0.0014)
    r = IG.initial_gains(tm, 35.0, 10.0, method='standard')
    assert r.stable_continuous and r.stable_sampled
    assert r.inner_bandwidth_two_mass > 0 and r.outer_bandwidth_two_mass > 0


def test_bad_input():
    with pytest.raises(ValueError, match='outer bandwidth'):
        IG.initial_gains(J=J, D=D, omega_inner=10.0, omega_outer=20.0)
    with pytest.raises(ValueError, match='J'):
        IG.kv_for_bandwidth(-1.0, D, 10.0)
    with pytest.raises(ValueError, match='method'):
        IG.initial_gains(J=J, D=D, omega_inner=40.0, omega_outer=10.0, method='x')
