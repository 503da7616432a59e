"""The closed loop of eq. 2.12 on the two-mass joint (eqs. 2.2-2.7), continuous and sampled as the
servo runs it: poles against the hand-expanded characteristic polynomial, the sampled loop
against a per-sample recursion written out here, and the limits it must find."""
import control
import numpy as np
import pytest

from flexbot_description import linearize as lin

JM, JL, N, KJ, DJ, DM = 0.003, 60.0, 150.0, 1.5e5, 100.0, 0.01
JOINT = lin.TwoMass(JM, JL, N, KJ, DJ, DM)
DT = 0.5e-3
# Table 3.1 (sec. 3.7) initial and final gains, (Kp, Kv, Ki) per joint
TABLE_3_1 = [(10, 0.2300, 0.1000), (10, 0.2000, 0.1000), (10, 0.0507, 0.0100),
             (20, 0.0560, 0.2000), (15, 0.0020, 0.0020), (20, 0.0040, 0.0040),
             (10.293, 0.3493, 0.1257), (10.030, 0.2250, 0.1310), (9.991, 0.1010, 0.0954),
             (19.998, 0.0622, 0.2010), (15.000, 0.0025, 0.0024), (19.999, 0.0069, 0.0035)]


def hand_characteristic_polynomial(kp, kv, ki):
    """s * den(eq. 2.3) + num(eq. 2.12) * num(eq. 2.3), expanded by hand (descending powers)."""
    jd = JM * DJ + JL * (DJ / N ** 2 + DM)          # eq. 2.5
    jk = JM * KJ + JL * KJ / N ** 2 + DJ * DM       # eq. 2.6
    c1 = kp * kv + ki
    c0 = kp * ki
    return np.array([JM * JL, jd + kv * JL, jk + kv * DJ + c1 * JL,
                     KJ * DM + kv * KJ + c1 * DJ + c0 * JL, c1 * KJ + c0 * DJ, c0 * KJ])


def match_roots(a, b):
    """Max relative distance from each root in a to its nearest root in b."""
    return max(np.min(np.abs(b - r)) / max(abs(r), 1.0) for r in a)


@pytest.mark.parametrize('gains', TABLE_3_1)
def test_poles_are_the_roots_of_the_hand_expanded_polynomial(gains):
    poles = lin.closed_loop_poles(JOINT, *gains)
    roots = np.roots(hand_characteristic_polynomial(*gains))
    assert len(poles) == 5
    assert match_roots(poles, roots) < 1e-6 and match_roots(roots, poles) < 1e-6


def test_minimal_controller_has_no_spurious_pole_at_the_origin():
    # Ki = 0 (Table 2.1): four poles, all stable
    poles = lin.closed_loop_poles(JOINT, 10.0, 0.1533, 0.0)
    assert len(poles) == 4 and np.all(poles.real < 0)
    np.testing.assert_allclose(lin.pid_tf(10.0, 0.1533, 0.0)(3j), 0.1533 * (3j + 10.0))
    # Kp = 0, Ki > 0: C = Kv s + Ki acts as a PD on the position: the roots of
    # s den3 + (Kv s + Ki) num (degree 4), no pole at s = 0
    kv, ki = 0.2, 0.1
    num = np.array([JL, DJ, KJ])
    den3 = np.array([JM * JL, JM * DJ + JL * (DJ / N ** 2 + DM),
                     JM * KJ + JL * KJ / N ** 2 + DJ * DM, KJ * DM])
    ref = np.roots(np.polyadd(np.polymul(den3, [1.0, 0.0]), np.polymul([kv, ki], num)))
    poles = lin.closed_loop_poles(JOINT, 0.0, kv, ki)
    assert len(poles) == 4 and match_roots(poles, ref) < 1e-6
    assert np.all(poles.real < 0)
    # Kp = Ki = 0 (the joint under test in Table 2.1): the position integrator stays, s = 0
    poles = lin.closed_loop_poles(JOINT, 0.0, 0.05, 0.0)
    assert np.min(np.abs(poles)) < 1e-9
    ok, worst, reason = lin.stability_report(JOINT, 0.0, 0.05, 0.0)
    assert not ok and 'marginally stable' in reason


def test_zero_gains_are_marginal_continuous_and_sampled():
    for dt in (None, DT):
        ok, worst, reason = lin.stability_report(JOINT, 0.0, 0.0, 0.0, dt=dt)
        assert not ok and 'marginally stable' in reason, reason


def test_tustin_integrator_and_the_telescoped_kp_zero_form():
    kp, kv, ki = 10.0, 0.23, 0.1
    w = 2 * np.pi * np.array([0.5, 5.0, 50.0, 500.0])
    z = np.exp(1j * w * DT)
    # the discrete PI's integrator is 1/(jw) times the real factor (w dt/2)/tan(w dt/2)
    pi = lin.discrete_pid_tf(kp, kv, ki, DT)(z) / (kp + (z - 1) / (DT * z))
    integ = (pi - kv) / ki
    np.testing.assert_allclose(integ, (0.5 * w * DT / np.tan(0.5 * w * DT)) / (1j * w),
                               rtol=1e-9)
    # Kp = 0: Kv (z-1)/(dt z) + Ki (z+1)/(2z) equals the general form with Kp = 0 exactly
    general = (kv + ki * 0.5 * DT * (z + 1) / (z - 1)) * ((z - 1) / (DT * z))
    np.testing.assert_allclose(lin.discrete_pid_tf(0.0, kv, ki, DT)(z), general, rtol=1e-9)


@pytest.mark.parametrize('velocity', lin.VELOCITY_MODELS)
def test_sampled_loop_tends_to_the_continuous_one(velocity):
    kp, kv, ki = TABLE_3_1[6]
    dt = 1e-5
    zp = lin.closed_loop_poles(JOINT, kp, kv, ki, dt=dt, velocity=velocity)
    cp = lin.closed_loop_poles(JOINT, kp, kv, ki)
    assert match_roots(cp, np.log(zp.astype(complex)) / dt) < 1e-2


def hand_loop_growth(kp, kv, ki, dt, delay, velocity, steps=4000):
    """Run the sampled loop sample by sample (ZOH plant from scipy's matrix exponential, the
    servo's cascade written out: trapezoidal integral of the velocity error, backward-difference
    or sampled velocity, torque delayed by ``delay`` samples); return the per-sample growth
    factor of the loop's whole state over the last half (the state is renormalised every sample,
    as in a power iteration, the loop being linear)."""
    from scipy.linalg import expm
    a, b = lin.motor_state_space(JOINT).A, lin.motor_state_space(JOINT).B
    m = expm(np.block([[a, b], [np.zeros((1, 5))]]) * dt)
    ad, bd = m[:4, :4], m[:4, 4]
    # loop state: x (4), previous encoder position, previous e_v, integral torque, torque queue
    st = np.zeros(7 + delay)
    st[0] = 1e-3
    logs = []
    for _ in range(steps):
        x, theta_prev, ev_prev, integ = st[:4], st[4], st[5], st[6]
        vel = (x[0] - theta_prev) / dt if velocity == 'difference' else x[1]
        ev = -(kp * x[0] + vel)
        integ = integ + ki * 0.5 * dt * (ev + ev_prev)
        u = kv * ev + integ
        queue = list(st[7:]) + [u]
        nxt = np.concatenate([ad @ x + bd * queue[0], [x[0], ev, integ], queue[1:]])
        norm = np.linalg.norm(nxt)
        logs.append(np.log(norm))
        st = nxt / norm
    return float(np.exp(np.mean(logs[steps // 2:])))


@pytest.mark.parametrize('velocity', lin.VELOCITY_MODELS)
@pytest.mark.parametrize('delay', [0, 1])
def test_largest_sampled_pole_predicts_a_hand_written_loop(velocity, delay):
    """The largest |z| is the growth per sample of the loop run sample by sample: below the Kv
    limit (the slow pole just inside the unit circle), just beyond it and far beyond it."""
    kp, ki = 10.0, 0.1
    for kv in ((3.0, 5.0, 12.0) if delay else (10.0, 14.0, 20.0)):
        zmax = np.max(np.abs(lin.closed_loop_poles(JOINT, kp, kv, ki, dt=DT,
                                                   delay_samples=delay, velocity=velocity)))
        growth = hand_loop_growth(kp, kv, ki, DT, delay, velocity)
        assert growth == pytest.approx(zmax, abs=2e-3), (kv, growth, zmax)
        assert (growth > 1.0) == (zmax > 1.0), (kv, growth, zmax)


@pytest.mark.parametrize('velocity', lin.VELOCITY_MODELS)
def test_kv_limit_is_near_two_jm_over_dt(velocity):
    """The sampled velocity loop on the motor inertia breaks at Kv dt / J_m ~ 2; a sample of
    torque delay lowers the limit (to about 1 there)."""
    kvs = np.linspace(1.0, 30.0, 59)
    limits = []
    for delay in (0, 1):
        stable = [lin.closed_loop_stable(JOINT, 10.0, kv, 0.1, dt=DT, delay_samples=delay,
                                         velocity=velocity) for kv in kvs]
        limits.append(kvs[np.flatnonzero(stable)[-1]])
    assert 0.8 * 2 * JM / DT < limits[0] < 1.2 * 2 * JM / DT
    assert limits[1] < 0.6 * limits[0]


@pytest.mark.parametrize('gains', TABLE_3_1)
def test_table_3_1_gains_are_stable_in_every_loop_model(gains):
    ok, worst, reason = lin.stability_report(JOINT, *gains)
    assert ok and worst < 0, reason
    for velocity in lin.VELOCITY_MODELS:
        for delay in (0, 1):
            ok, worst, reason = lin.stability_report(JOINT, *gains, dt=DT, delay_samples=delay,
                                                     velocity=velocity)
            assert ok and worst < 1.0, reason


def test_state_space_is_eq_2_3():
    w = np.logspace(-1, 3, 50)
    np.testing.assert_allclose(lin.motor_state_space(JOINT)[0, 0](1j * w),
                               lin.two_mass_tf(JOINT, 'theta_m/u')(1j * w), rtol=1e-8)


def test_bad_input_is_refused():
    for bad in (dict(Jm=-1.0), dict(Jl=np.nan), dict(N=0.0), dict(dj=-0.1), dict(kj='stiff')):
        kw = dict(Jm=JM, Jl=JL, N=N, kj=KJ, dj=DJ, dm=DM)
        kw.update(bad)
        with pytest.raises(ValueError, match=next(iter(bad))):
            lin.TwoMass(**kw)
    with pytest.raises(ValueError, match='velocity'):
        lin.closed_loop_poles(JOINT, 1, 1, 1, dt=DT, velocity='guess')
    with pytest.raises(ValueError, match='gains'):
        lin.stability_report(JOINT, 10.0, -0.2, 0.1)
    with pytest.raises(ValueError, match='margin'):
        lin.stability_report(JOINT, 10.0, 0.2, 0.1, margin=-1.0)
    with pytest.raises(ValueError, match='dt'):
        lin.discrete_pid_tf(1, 1, 1, 0.0)
    assert isinstance(lin.discrete_pid_tf(1, 1, 1, DT), control.TransferFunction)
