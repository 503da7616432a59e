"""Two-mass linearisation: eqs. 2.3-2.8 against an independent state-space form of eq. 2.2,
the closed loop of eq. 2.12 against the rigid-joint characteristic polynomial, the FRF fit."""
import control
import numpy as np
import pinocchio as pin
import pytest

from flexbot_description import linearize as lin
from flexbot_description.model import build_model

TM = lin.TwoMass(Jm=0.004, Jl=48.0, N=145.0, kj=1.3e5, dj=150.0, dm=0.0014)


def _state_space(tm):
    """Eq. 2.2 written directly as x = [theta_m, theta_l, dtheta_m, dtheta_l]."""
    N = tm.N
    A = np.array([
        [0, 0, 1, 0],
        [0, 0, 0, 1],
        [-tm.kj / N ** 2 / tm.Jm, tm.kj / N / tm.Jm, -(tm.dm + tm.dj / N ** 2) / tm.Jm,
         tm.dj / N / tm.Jm],
        [tm.kj / N / tm.Jl, -tm.kj / tm.Jl, tm.dj / N / tm.Jl, -tm.dj / tm.Jl],
    ])
    B = np.array([[0], [0], [1 / tm.Jm], [0]])
    return A, B


@pytest.mark.parametrize('kind, row, deriv', [
    ('theta_m/u', 0, 0), ('theta_l/u', 1, 0), ('dtheta_m/u', 2, 0), ('ddtheta_l/u', 3, 1)])
def test_transfer_functions_match_equations_of_motion(kind, row, deriv):
    A, B = _state_space(TM)
    f = np.geomspace(0.3, 200, 300)
    s = 2j * np.pi * f
    tf = lin.two_mass_tf(TM, kind)
    for sk, fk in zip(s, tf(s)):
        x = np.linalg.solve(sk * np.eye(4) - A, B)[:, 0]
        ref = x[row] * sk ** deriv
        assert abs(fk / ref - 1) < 1e-9


def test_antiresonance_resonance_formulas():
    f_ar, f_r = lin.antiresonance_resonance(TM)
    assert np.isclose(f_ar, np.sqrt(TM.kj / TM.Jl) / (2 * np.pi))
    # undamped: the zeros and poles of eq. 2.7 sit exactly there
    und = lin.TwoMass(TM.Jm, TM.Jl, TM.N, TM.kj, 0.0, 0.0)
    tf = lin.two_mass_tf(und, 'dtheta_m/u')
    z = np.abs(tf.zeros())
    p = np.sort(np.abs(tf.poles()))
    assert np.allclose(z, 2 * np.pi * f_ar)
    assert np.isclose(p[-1], 2 * np.pi * f_r)
    assert np.allclose(lin.tf_antiresonance_resonance(tf), (f_ar, f_r))


def test_damped_inertia_is_low_frequency_limit():
    tf = lin.two_mass_tf(TM, 'dtheta_m/u')
    di = lin.two_mass_tf(TM, 'damped_inertia')
    assert abs(tf(2j * np.pi * 0.05) / di(2j * np.pi * 0.05) - 1) < 1e-3
    assert np.isclose(TM.reduced_inertia, TM.Jm + TM.Jl / TM.N ** 2)


def test_two_mass_parameters_uses_crba(params):
    q = params.posture('identification')
    model = build_model(params)
    M = pin.crba(model, model.createData(), q)
    for i in range(6):
        tm = lin.two_mass_parameters(params, i, q)
        assert tm.Jl == pytest.approx(M[i, i])
        assert tm.kj == params.joint_stiffness[i] and tm.N == params.gear_ratio[i]
    by_name = lin.two_mass_parameters(params, 'joint_3', 'identification')
    assert by_name == lin.two_mass_parameters(params, 2, q)
    heavy = lin.two_mass_parameters(params, 0, q, payload_mass=20.0, payload_com=[0, 0, 0.1])
    assert heavy.Jl > lin.two_mass_parameters(params, 0, q).Jl + 20.0


def test_closed_loop_against_rigid_characteristic_polynomial():
    """With a very stiff joint the slow closed-loop poles are the roots of
    J s^3 + (D + Kv) s^2 + (Kp Kv + Ki) s + Kp Ki (eq. 2.12 on eq. 3.17)."""
    stiff = lin.TwoMass(TM.Jm, TM.Jl, TM.N, 1e11, 0.0, TM.dm)
    kp, kv, ki = 10.0, 0.23, 0.1
    J, D = stiff.reduced_inertia, stiff.dm
    ref = np.sort_complex(np.roots([J, D + kv, kp * kv + ki, kp * ki]))
    poles = lin.closed_loop_poles(stiff, kp, kv, ki)
    slow = np.sort_complex(poles[np.abs(poles) < 1e3])
    assert slow.size == 3
    assert np.allclose(slow, ref, rtol=1e-6)
    # sampled fast: z = exp(s dt) for the slow poles
    dt = 1e-5
    zp = lin.closed_loop_poles(stiff, kp, kv, ki, dt=dt)
    zslow = zp[np.abs(zp - 1) < 0.01]
    assert np.allclose(np.sort_complex(np.log(zslow) / dt), ref, rtol=2e-3, atol=1e-3)


def test_discrete_controller_matches_eq_2_12_at_low_frequency():
    kp, kv, ki, dt = 10.0, 0.23, 0.1, 5e-4
    c = lin.pid_tf(kp, kv, ki)
    cd = lin.discrete_pid_tf(kp, kv, ki, dt)
    for f in (0.1, 1.0, 10.0):
        w = 2 * np.pi * f
        assert abs(cd(np.exp(1j * w * dt)) / c(1j * w) - 1) < 0.02 * f + 1e-3


def test_fit_recovers_a_known_two_mass_response():
    tf = lin.two_mass_tf(TM, 'dtheta_m/u')
    f = np.arange(4.0, 21.0, 0.5)
    fit = lin.fit_dtheta_m_u(f, tf(2j * np.pi * f))
    assert np.allclose(lin.tf_antiresonance_resonance(fit), lin.tf_antiresonance_resonance(tf),
                       rtol=1e-6)
    with pytest.raises(ValueError):
        lin.fit_dtheta_m_u(f[:4], tf(2j * np.pi * f[:4]))


def test_bad_input():
    with pytest.raises(ValueError, match='kind'):
        lin.two_mass_tf(TM, 'theta_x/u')
    for bad in (6, -1, 'joint_7', 1.5, True):
        with pytest.raises(ValueError):
            lin.joint_index(bad)
    for gains in ((np.nan, 1, 0), (1, -1, 0), (1, 1, np.inf)):
        with pytest.raises(ValueError, match='gains'):
            lin.closed_loop_poles(TM, *gains)
    with pytest.raises(ValueError, match='dt'):
        lin.closed_loop_poles(TM, 1, 1, 0, dt=-1.0)
    with pytest.raises(ValueError, match='delay'):
        lin.closed_loop_poles(TM, 1, 1, 0, delay_samples=1)
    assert isinstance(lin.pid_tf(1, 1, 1), control.TransferFunction)


def test_bad_posture(params):
    with pytest.raises(ValueError):
        lin.two_mass_parameters(params, 0, [0.0] * 5)
    with pytest.raises(ValueError, match='unknown posture'):
        lin.two_mass_parameters(params, 0, 'nowhere')
