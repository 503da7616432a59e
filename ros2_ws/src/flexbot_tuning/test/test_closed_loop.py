"""CL -> OL (eqs 2.13-2.20): a known two-mass plant (ZOH-sampled) in a loop with the servo's own
PPICascade (Table 2.1 gains, backward-difference encoder velocity) simulated sample by sample;
the plant recovered from the closed-loop records must be the plant."""
import control
import numpy as np
import pytest

from flexbot_control.cascade import PPICascade, identification_gains
from flexbot_description.linearize import TwoMass, two_mass_tf
from flexbot_tuning.closed_loop import (closed_loop, controller_frf,
                                        identification_controller_frf, open_loop,
                                        open_loop_indirect, open_loop_real_imag)
from flexbot_tuning.frf import h1_frf, sampled_to_continuous

DT = 0.5e-3
PERIOD = 2000                       # multisine period [samples]: lines every 1 Hz
# a joint-3-like plant; its slowest closed-loop poles under the Table 2.1 gains have
# Re s = -3.4 1/s, so 8 s of settling leave e^-27 of the transient
TM = TwoMass(Jm=0.00114, Jl=9.2, N=137.0, kj=4.0e4, dj=120.0, dm=0.00108)


def _multisine(n_periods, lines, amp, seed=0):
    rng = np.random.default_rng(seed)
    n = np.arange(n_periods * PERIOD)
    ph = rng.uniform(0, 2 * np.pi, lines.size)
    return amp * np.sum(np.sin(2 * np.pi * np.outer(n, lines) / PERIOD + ph), axis=1) / \
        np.sqrt(lines.size)


def _simulate(tm, kp, kv, u_ref, counts=None):
    """The identification loop: ZOH plant eq 2.2, encoders (optionally quantised to ``counts``
    per motor revolution) with the backward-difference velocity, the servo's cascade."""
    plant = control.c2d(control.ss(two_mass_tf(tm, 'theta_m/u')), DT, 'zoh')
    A, B, Cm = plant.A, plant.B[:, 0], plant.C[0]
    cas = PPICascade([kp], [kv], [0.0], DT, [np.inf], n_joints=1)
    x = np.zeros(A.shape[0])
    prev = 0.0
    zero = np.zeros(1)
    th = np.empty(u_ref.size)
    u = np.empty(u_ref.size)
    q = None if counts is None else 2 * np.pi / counts
    meas = np.zeros(1)
    vel = np.zeros(1)
    for k in range(u_ref.size):
        theta = Cm @ x
        if q is not None:
            theta = np.floor(theta / q) * q
        meas[0] = theta
        vel[0] = (theta - prev) / DT
        prev = theta
        uk = u_ref[k] + cas.update(zero, zero, meas, vel, zero)[0]
        th[k], u[k] = theta, uk
        x = A @ x + B * uk
    return th, u


@pytest.fixture(scope='module')
def loop_record():
    j = 2                                                # joint 3: Table 2.1 Kp = 2, Kv = 0.01
    g = identification_gains(j)
    kp, kv = g['kp'][j], g['kv'][j]
    lines = np.arange(1, 101)                           # 1..100 Hz
    u_ref = _multisine(10, lines, amp=0.5)
    th, u = _simulate(TM, kp, kv, u_ref)
    keep = slice(8 * PERIOD, None)                      # steady state: the last 2 periods
    kw = dict(nperseg=PERIOD, window='boxcar', overlap=0.0, detrend=False, band=(0.5, 100.5))
    cl = h1_frf(u_ref[keep], np.column_stack([th[keep], u[keep]]), DT, **kw)
    return dict(kp=kp, kv=kv, f=cl.f, G_cl=cl.H[:, 0], G_ru=cl.H[:, 1], u_ref=u_ref, th=th,
                u=u, kw=kw, keep=keep)


def test_controller_frf_is_the_cascade_the_servo_runs(loop_record):
    # drive the cascade with a sampled sinusoidal error e_k and compare its steady output phasor
    kp, kv, ki = 10.0, 0.1533, 0.05
    f0 = 37.0
    n = np.arange(4000)
    e = np.sin(2 * np.pi * f0 * n * DT)
    cas = PPICascade([kp], [kv], [ki], DT, [np.inf], n_joints=1)
    out = np.empty(n.size)
    prev = 0.0
    zero = np.zeros(1)
    for k in n:
        theta = -e[k]                                   # e = theta_ref - theta, theta_ref = 0
        out[k] = cas.update(zero, zero, np.array([theta]), np.array([(theta - prev) / DT]),
                            zero)[0]
        prev = theta
    tail = slice(2000, 4000)                            # 74 whole periods
    z = np.exp(2j * np.pi * f0 * n[tail] * DT)
    U = 2 * np.mean(out[tail] * np.conj(z))
    E = 2 * np.mean(e[tail] * np.conj(z))
    # the integrator's free offset is a constant: removed by the whole-period mean above
    assert abs(U / E / controller_frf([f0], kp, kv, ki, DT)[0] - 1) < 1e-6


def test_open_loop_recovers_the_sampled_plant(loop_record):
    r = loop_record
    f = r['f']
    z = np.exp(2j * np.pi * f * DT)
    P_true = control.c2d(two_mass_tf(TM, 'theta_m/u'), DT, 'zoh')(z)
    C = controller_frf(f, r['kp'], r['kv'], 0.0, DT)
    assert np.allclose(C, identification_controller_frf(f, 'joint_3', DT))
    P = open_loop(f, r['G_cl'], C, DT)
    # exact but for the transient left (e^-27) times |1 + P C| (~100 at 1 Hz), which the
    # division by 1 - G_cl C = 1 / (1 + P C) amplifies
    assert np.max(np.abs(P / P_true - 1)) < 1e-7
    # the feedback matters at low frequency: the closed loop itself is far from the plant there
    assert np.max(np.abs(r['G_cl'] / P_true - 1)) > 0.5
    # and the sampled controller matters: the continuous C(j w) of eq 2.12 leaves an error of
    # 0.35 % with these low gains (the backward difference's half-sample lag), 10^4 x the above
    C_cont = control.tf([r['kv'], r['kp'] * r['kv']], [1.0])(2j * np.pi * f)
    assert np.max(np.abs(open_loop(f, r['G_cl'], C_cont, DT) / P_true - 1)) > 2e-3
    # continuous u -> dtheta_m of eq 2.7 after removing the hold and differentiating
    Gv = sampled_to_continuous(f, P, DT) * 2j * np.pi * f
    assert np.max(np.abs(Gv / two_mass_tf(TM, 'dtheta_m/u')(2j * np.pi * f) - 1)) < 1e-3
    # eq 2.13 forward gives back the measurement
    assert np.allclose(closed_loop(P, C), r['G_cl'], rtol=1e-10)


def test_open_loop_from_the_velocity_record(loop_record):
    r = loop_record
    f = r['f']
    v = np.diff(np.concatenate([[0.0], r['th']])) / DT         # the encoders' velocity
    cl_v = h1_frf(r['u_ref'][r['keep']], v[r['keep']], DT, **r['kw'])
    C = controller_frf(f, r['kp'], r['kv'], 0.0, DT)
    Pv = open_loop(f, cl_v.H, C, DT, output='velocity_bd')
    Gv = sampled_to_continuous(f, Pv, DT, 'velocity_bd')
    assert np.max(np.abs(Gv / two_mass_tf(TM, 'dtheta_m/u')(2j * np.pi * f) - 1)) < 1e-3


def test_indirect_estimate_agrees_without_the_controller_model(loop_record):
    r = loop_record
    C = controller_frf(r['f'], r['kp'], r['kv'], 0.0, DT)
    P = open_loop(r['f'], r['G_cl'], C, DT)
    assert np.allclose(open_loop_indirect(r['G_cl'], r['G_ru']), P, rtol=1e-7)


def test_eqs_2_19_2_20_real_form_equals_complex_division_and_the_tan_trap(loop_record):
    r = loop_record
    G_cl = r['G_cl']
    C = controller_frf(r['f'], r['kp'], r['kv'], 0.0, DT)
    x, y = open_loop_real_imag(G_cl.real, G_cl.imag, C.real, C.imag)
    assert np.allclose(x + 1j * y, open_loop(r['f'], G_cl, C, DT), rtol=1e-12)
    # eqs 2.17-2.18 taken literally: alpha = +sqrt(|G|^2 / (1 + tan^2)), beta = alpha tan(phase)
    mag, ph = np.abs(G_cl), np.angle(G_cl)
    alpha = np.sqrt(mag ** 2 / (1 + np.tan(ph) ** 2))
    beta = alpha * np.tan(ph)
    wrong = np.abs(ph) > np.pi / 2                       # the quadrants the tan loses
    assert np.any(wrong)
    assert np.allclose(alpha + 1j * beta, np.where(wrong, -G_cl, G_cl))
    # the polar form with cos/sin keeps the quadrant
    assert np.allclose(mag * np.exp(1j * ph), G_cl)


def test_quantised_encoders_leave_a_small_error():
    j = 1                                                # joint 2: Table 2.1 Kp = 5, Kv = 0.1
    g = identification_gains(j)
    tm = TwoMass(Jm=0.0038, Jl=63.6, N=145.0, kj=5.2e5, dj=700.0, dm=0.0021)
    lines = np.arange(2, 61, 2)
    u_ref = _multisine(6, lines, amp=1.0, seed=1)
    th, _ = _simulate(tm, g['kp'][j], g['kv'][j], u_ref, counts=2 ** 20)
    keep = slice(3 * PERIOD, None)
    cl = h1_frf(u_ref[keep], th[keep], DT, nperseg=PERIOD, window='boxcar', overlap=0.0,
                detrend='constant', band=(1.5, 60.5))
    mask = np.isin(np.round(cl.f).astype(int), lines)
    f, G_cl = cl.f[mask], cl.H[mask]
    P = open_loop(f, G_cl, controller_frf(f, g['kp'][j], g['kv'][j], 0.0, DT), DT)
    P_true = control.c2d(two_mass_tf(tm, 'theta_m/u'), DT, 'zoh')(np.exp(2j * np.pi * f * DT))
    # 2^20 counts: 6 urad steps against motor amplitudes of 1e-4..1e-2 rad (3e-4 measured)
    assert np.max(np.abs(P / P_true - 1)) < 2e-3


def test_bad_input_is_rejected():
    f = np.array([1.0, 2.0])
    with pytest.raises(ValueError, match='Nyquist'):
        controller_frf([1500.0], 1.0, 1.0, 0.0, DT)
    with pytest.raises(ValueError, match='gains'):
        controller_frf(f, -1.0, 1.0, 0.0, DT)
    with pytest.raises(ValueError, match='G_cl'):
        open_loop(f, [1.0], [1.0, 1.0], DT)
    with pytest.raises(ValueError, match='non-finite'):
        open_loop(f, [np.nan, 1.0], [1.0, 1.0], DT)
    with pytest.raises(ValueError, match='vanishes'):
        open_loop(f, [1.0, 0.5], [1.0, 1.0], DT)
    with pytest.raises(ValueError, match='output'):
        open_loop(f, [1.0, 0.5], [0.0, 0.0], DT, output='torque')
    with pytest.raises(ValueError, match='delay'):
        open_loop(f, [1.0, 0.5], [0.0, 0.0], DT, delay_samples=-1)
    with pytest.raises(ValueError, match='joint'):
        identification_controller_frf(f, 'joint_9', DT)
    with pytest.raises(ValueError, match='finite'):
        open_loop_real_imag(np.nan, 0.0, 0.0, 0.0)


def test_delay_is_removed():
    f = np.array([5.0, 50.0])
    z = np.exp(2j * np.pi * f * DT)
    P = 0.01 / (z - 0.9)                                # some sampled plant
    C = controller_frf(f, 3.0, 0.2, 0.0, DT)
    G_cl = closed_loop(P / z ** 2, C)                   # two samples of torque delay in the loop
    assert np.allclose(open_loop(f, G_cl, C, DT, delay_samples=2), P, rtol=1e-12)
