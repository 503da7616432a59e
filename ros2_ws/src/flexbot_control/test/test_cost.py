"""Cost of eq 3.27 and the iteration metrics, on signals whose sums are known by hand."""

import numpy as np
import pytest

from flexbot_control.cost import iteration_cost, iteration_metrics


def test_cost_of_known_signals_equals_hand_sum():
    # 4 samples, 2 joints: e and de chosen so the sums are easy
    theta_ref = np.array([[1.0, 0.0], [2.0, 0.0], [0.0, 0.0], [0.0, 3.0]])
    theta = np.zeros((4, 2))
    dtheta_ref = np.array([[0.0, 1.0], [0.0, 1.0], [2.0, 0.0], [0.0, 0.0]])
    dtheta = np.zeros((4, 2))
    m = iteration_metrics(theta_ref, dtheta_ref, theta, dtheta)
    # joint 1: e^2 = 1 + 4 = 5, de^2 = 4 -> 5 + 0.3*4 = 6.2 ; joint 2: e^2 = 9, de^2 = 2 -> 9.6
    np.testing.assert_allclose(m['cost_per_joint'], [6.2, 9.6])
    assert m['cost'] == pytest.approx(15.8)
    np.testing.assert_allclose(m['motor_rms'], [np.sqrt(5 / 4), np.sqrt(9 / 4)])
    np.testing.assert_allclose(m['motor_max'], [2.0, 3.0])
    np.testing.assert_allclose(m['motor_vel_max'], [2.0, 1.0])
    assert np.all(np.isnan(m['load_rms']))
    # per-joint weights
    m2 = iteration_metrics(theta_ref, dtheta_ref, theta, dtheta, w1=[2.0, 0.0], w2=[0.0, 1.0])
    np.testing.assert_allclose(m2['cost_per_joint'], [10.0, 2.0])


def test_cost_of_a_sine_error_over_whole_periods():
    # e = a sin(w t), de = a w cos(w t) over whole periods:
    # sum e^2 = T a^2 / 2, sum de^2 = T (a w)^2 / 2
    n = 2000
    t = np.arange(n) * 0.5e-3                    # 1 s, 5 periods of 5 Hz
    a, w = 0.01, 2 * np.pi * 5
    e = a * np.sin(w * t)[:, None] * np.ones(6)
    de = a * w * np.cos(w * t)[:, None] * np.ones(6)
    j, per = iteration_cost(e, de, 1.0, 0.3)
    np.testing.assert_allclose(per, n * a ** 2 / 2 + 0.3 * n * (a * w) ** 2 / 2, rtol=1e-9)
    assert j == pytest.approx(6 * per[0])


def test_load_side_torque_and_saturation():
    n = 10
    z = np.zeros((n, 6))
    q_ref = np.zeros((n, 6))
    q = np.zeros((n, 6))
    q[3, 2] = -0.004
    q[4, 2] = 0.002
    tau = np.zeros((n, 6))
    tau[:, 0] = np.linspace(-5, 5, n)           # reaches +-5 at both ends
    tau[2:5, 1] = 20.0                          # three samples at the limit of joint 2
    lim = np.array([5.0, 20.0, 30.0, 30.0, 30.0, 30.0])
    m = iteration_metrics(z, z, z, z, q_ref, q, tau, lim)
    np.testing.assert_allclose(m['load_max'], [0, 0, 0.004, 0, 0, 0])
    assert m['load_rms'][2] == pytest.approx(np.sqrt((0.004 ** 2 + 0.002 ** 2) / n))
    np.testing.assert_allclose(m['peak_torque'], [5, 20, 0, 0, 0, 0])
    np.testing.assert_array_equal(m['saturation_count'], [2, 3, 0, 0, 0, 0])
    assert m['cost'] == 0.0


def test_bad_input():
    z = np.zeros((5, 6))
    with pytest.raises(ValueError, match='shape'):
        iteration_metrics(z, z, z[:, :5], z)
    bad = z.copy()
    bad[1, 1] = np.inf
    with pytest.raises(ValueError, match='non-finite'):
        iteration_metrics(z, z, bad, z)
    with pytest.raises(ValueError, match='w2'):
        iteration_metrics(z, z, z, z, w2=-1)
    with pytest.raises(ValueError, match='both'):
        iteration_metrics(z, z, z, z, q_ref=z)
    with pytest.raises(ValueError, match='T >= 1'):
        iteration_metrics(np.zeros((0, 6)), z, z, z)


def test_load_side_cost_in_motor_units():
    """J_l = sum W1 (N e_l)^2 + W2 (N de_l)^2: for e_l = a sin(w t) sampled finely, the sums
    approach their integrals: N^2 a^2 T/(2 dt) (W1 + W2 w^2) over whole periods."""
    dt, w, a = 1e-4, 2 * np.pi * 2.0, 1e-3
    t = np.arange(0, 1.0, dt)
    n = len(t)
    q_ref = np.zeros((n, 2))
    q = np.zeros((n, 2))
    q[:, 1] = -a * np.sin(w * t)           # e_l = a sin(w t) on joint 2, 0 on joint 1
    z = np.zeros((n, 2))
    m = iteration_metrics(z, z, z, z, q_ref, q, w1=1.0, w2=0.3, gear_ratio=[50.0, 100.0],
                          dt=dt)
    expect = 100.0 ** 2 * a ** 2 * (n / 2) * (1.0 + 0.3 * w ** 2)
    assert m['load_cost_per_joint'][0] == 0.0
    assert m['load_cost_per_joint'][1] == pytest.approx(expect, rel=2e-3)
    assert m['load_cost'] == pytest.approx(expect, rel=2e-3)
    # without the gear ratio and dt it is not computed
    assert np.isnan(iteration_metrics(z, z, z, z, q_ref, q)['load_cost'])
    with pytest.raises(ValueError, match='gear_ratio'):
        iteration_metrics(z, z, z, z, q_ref, q, gear_ratio=[1.0], dt=dt)
