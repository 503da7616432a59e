"""flexbot_tuning.identification: goal validation, the plan, the estimate on records of the
sampled closed loop of eq 2.7 (nominal J1 in a stable Table 2.1-like loop), the step analysis."""
import math

import control
import numpy as np
import pytest
from scipy import signal as sps

from flexbot_control.cascade import identification_gains
from flexbot_control.excitation import sine_by_sine, sine_sweep
from flexbot_description.linearize import (antiresonance_resonance, discrete_pid_tf,
                                           two_mass_parameters, two_mass_tf)
from flexbot_description.params import load_robot_params
from flexbot_tuning import identification as idf

DT = 0.5e-3


@pytest.fixture(scope='module')
def params():
    return load_robot_params()


def loop(params):
    tm = two_mass_parameters(params, 0)
    g = identification_gains(0)
    g = {'kp': g['kp'].copy(), 'kv': g['kv'].copy(), 'ki': g['ki']}
    g['kp'][0], g['kv'][0] = 1.0, 0.05
    P = control.c2d(two_mass_tf(tm, 'theta_m/u'), DT, 'zoh')
    cl = control.feedback(P, discrete_pid_tf(1.0, 0.05, 0.0, DT))
    num, den = np.asarray(cl.num[0][0]), np.asarray(cl.den[0][0])
    num = np.concatenate([np.zeros(den.size - num.size), num])
    return tm, g, num, den


def record(u, g, num, den):
    th = sps.lfilter(num, den, u)
    v = np.concatenate([[0.0], np.diff(th)]) / DT
    z = np.zeros((u.size, 6))
    sig = {'time': np.arange(u.size) * DT}
    for k, col in (('excitation', u), ('motor_position', th), ('motor_velocity', v)):
        a = z.copy()
        a[:, 0] = col
        sig[k] = a
    sig['load_position'] = z.copy()
    sig['load_position_ref'] = z.copy()
    return idf.Record('identification:joint_1', 'ok', DT, g, sig)


@pytest.mark.parametrize('goal, why', [
    ({'joint': 'joint_7'}, 'unknown joint'),
    ({'joint': 'joint_1', 'method': 'x'}, 'unknown method'),
    ({'joint': 'joint_1', 'f_start': 5.0, 'f_end': 5.0}, 'below f_end'),
    ({'joint': 'joint_1', 'f_end': 501.0}, 'quarter of the sample rate'),
    ({'joint': 'joint_3', 'amplitude': 20.5}, 'torque limit'),
    ({'joint': 'joint_1', 'duration': -3.0}, 'duration'),
    ({'joint': 'joint_1', 'method': 'sine_by_sine', 'frequencies': [2.0], 'dwell': -1},
     'dwell'),
    ({'joint': 'joint_1', 'method': 'sine_by_sine', 'frequencies': []}, 'empty'),
    ({'joint': 'joint_1', 'method': 'sine_by_sine', 'frequencies': [700.0]}, 'quarter'),
    ({'joint': 'joint_1', 'posture': 'nowhere'}, 'unknown posture'),
    ({'joint': 'joint_1', 'method': 'step', 'ilc_iterations': -1}, 'ilc_iterations'),
    ({'joint': 'joint_1', 'method': 'step', 'ilc_iterations': 2.5}, 'ilc_iterations'),
    ({'joint': 'joint_1', 'posture_positions': [4.0, 0, 0, 0, 0, 0]}, 'joint limits'),
])
def test_bad_goals(params, goal, why):
    with pytest.raises(ValueError, match=why):
        idf.make_spec(goal, params, DT)


def test_step_spec_with_and_without_ilc(params):
    s = idf.make_spec({'joint': 'joint_1', 'method': 'step', 'ilc_iterations': 20}, params, DT)
    assert s.ilc_iterations == 20 and s.amplitude == idf.ILC_STEP_AMPLITUDE
    s = idf.make_spec({'joint': 'joint_1', 'method': 'step'}, params, DT)
    assert s.ilc_iterations == 0 and s.amplitude == idf.STEP_AMPLITUDE
    s = idf.make_spec({'joint': 'joint_1', 'method': 'sweep', 'ilc_iterations': 20}, params, DT)
    assert s.ilc_iterations == 0                  # the frequency methods have no ILC


def test_defaults_and_posture(params):
    s = idf.make_spec({'joint': 'joint_2'}, params, DT)
    assert (s.method, s.f_start, s.f_end, s.duration) == ('sweep', 1.0, 100.0, 180.0)
    assert s.amplitude == idf.DEFAULT_AMPLITUDE[1]
    q = params.posture('identification').copy()
    q[2] = idf.DECOUPLED_Q3
    np.testing.assert_allclose(s.posture, q)
    np.testing.assert_allclose(idf.make_spec({'joint': 'joint_1'}, params, DT).posture,
                               params.posture('identification'))


def test_j2_j3_posture_decouples_them_in_the_nominal_model(params):
    """The reason for the J2/J3 posture (identification.py, Postures): the nominal J2-J3
    inertia coupling is strong at the 'identification' posture and small at theirs."""
    import pinocchio as pin
    from flexbot_description.model import build_model
    model = build_model(params)
    data = model.createData()

    def coupling(q):
        M = pin.crba(model, data, np.asarray(q, float))
        M = np.triu(M) + np.triu(M, 1).T
        return abs(M[1, 2]) / math.sqrt(M[1, 1] * M[2, 2]), \
            abs(M[0, 1]) / math.sqrt(M[0, 0] * M[1, 1])
    assert coupling(params.posture('identification'))[0] > 0.5
    c23, c12 = coupling(idf.default_posture(params, 1)[0])
    assert c23 < 0.03 and c12 < 0.03


def free_inertia_tone(A, f, T, J, D, Fc, vs=0.005, dt=2e-5):
    """Direct simulation of J dv/dt = A sin(w t) - D v - Fc tanh(v / vs) from rest: max |x|."""
    w = 2 * math.pi * f
    n = int(round(T / dt))
    v = x = 0.0
    xmax = 0.0
    for k in range(n):
        a = (A * math.sin(w * k * dt) - D * v - Fc * math.tanh(v / vs)) / J
        v += a * dt
        x += v * dt
        xmax = max(xmax, abs(x))
    return xmax


@pytest.mark.parametrize('A, f, D, Fc', [(1.5, 2.0, 0.0, 0.0), (1.5, 2.0, 0.0021, 0.147),
                                         (4.0, 3.0, 0.0021, 0.147), (1.0, 2.0, 0.02, 0.1)])
def test_tone_excursion_bounds_a_direct_simulation(A, f, D, Fc):
    """The averaged drift of :func:`tone_excursion` against the free inertia integrated
    sample by sample (J1's nominal motor-side inertia): within 15 % and never far below."""
    J, N, T = 0.0061, 145.0, 5.5
    pred = float(idf.tone_excursion(A, f, T, J, N, D, Fc))
    sim = free_inertia_tone(A, f, T, J, D, Fc) / N
    assert pred == pytest.approx(sim, rel=0.15), (pred, sim)


def test_sine_by_sine_tones_are_capped_per_frequency(params):
    s = idf.make_spec({'joint': 'joint_1', 'method': 'sine_by_sine',
                       'frequencies': [2.0, 3.0, 10.0], 'dwell': 1.0, 'settle': 0.5}, params, DT)
    tm = two_mass_parameters(params, 0, s.posture)
    blocks = idf.plan_blocks(s, DT, tm.reduced_inertia, tm.N, damping=0.0021, friction=0.147)
    amps = [b.excitation['amplitude'] for b in blocks]
    assert [b.excitation['amplitudes'] for b in blocks] == [[a] for a in amps]
    assert amps[0] < amps[1] < amps[2] == s.amplitude
    for b in blocks[:2]:
        e = idf.tone_excursion(b.excitation['amplitude'], b.f_report, b.duration - 0.5,
                               tm.reduced_inertia, tm.N, 0.0021, 0.147)
        assert float(e) == pytest.approx(idf.TONE_EXCURSION, rel=1e-3)
    # without the model the goal's amplitude goes through unchanged
    assert all(b.excitation['amplitude'] == s.amplitude for b in idf.plan_blocks(s, DT))


def test_sweep_blocks_cover_the_band_at_the_rate(params):
    s = idf.make_spec({'joint': 'joint_1'}, params, DT)
    blocks = idf.plan_blocks(s, DT)
    assert len(blocks) == 12
    rate = math.log(100.0) / 180.0
    for b in blocks:
        ex = b.excitation
        assert math.log(ex['f_end'] / ex['f_start']) / ex['duration'] == pytest.approx(rate)
        assert ex['posture'] == [float(x) for x in s.posture]
    # the analysed part of each block abuts the next
    u = [sine_sweep(b.excitation['f_start'], b.excitation['f_end'], 1.0,
                    b.excitation['duration'], DT, 'logarithmic', fade=b.excitation['fade']).u
         for b in blocks[:3]]
    bands = [idf._excited_band(x, DT) for x in u]
    for (lo, hi), b in zip(bands, blocks):
        assert hi == pytest.approx(b.f_report, rel=0.02)
    assert bands[0][0] == pytest.approx(1.0, rel=0.02)


def test_sweep_cap_counts_the_joint_loop(params):
    """J1 (no loop in Table 2.1): the free-inertia bound A / (J w^2) on the first block; J2
    (Kp 5, Kv 0.1): its loop holds it, the first block keeps the goal's torque."""
    from flexbot_control.cascade import identification_gains
    for j, capped in ((0, True), (1, False)):
        s = idf.make_spec({'joint': f'joint_{j + 1}', 'duration': 60.0}, params, DT)
        tm = two_mass_parameters(params, j, s.posture)
        g = identification_gains(j)
        b = idf.plan_blocks(s, DT, tm.reduced_inertia, tm.N, kp=g['kp'][j], kv=g['kv'][j])[0]
        ex = b.excitation
        free = 0.05 * tm.N * tm.reduced_inertia * (2 * math.pi * ex['f_start']) ** 2
        if capped:
            assert ex['amplitude'] == pytest.approx(free)
        else:
            assert free < s.amplitude and ex['amplitude'] == s.amplitude


def _losses(params, j):
    """The node's nominal motor-side damping and Coulomb friction of joint j (identifier_node
    _free_losses) and the friction's smoothing speed, motor side."""
    N = float(params.gear_ratio[j])
    kv = float(identification_gains(j)['kv'][j])
    D = float(params.motor_damping[j]) + float(params.load_damping[j]) / N ** 2 + kv
    Fc = float(params.motor_coulomb[j]) + float(params.load_coulomb[j]) / N
    return D, Fc, N * float(params.coulomb_velocity[j])


def free_inertia_block(ex, J, N, D, Fc, vs):
    """Max load-side excursion [rad] of J dv/dt = u - D v - Fc tanh(v / vs) from rest under a
    planned sweep block's torque u (the servo's period)."""
    u = sine_sweep(ex['f_start'], ex['f_end'], ex['amplitude'], ex['duration'], DT,
                   'logarithmic', fade=ex['fade']).u
    v = x = xmax = 0.0
    for uk in u.tolist():
        v += (uk - D * v - Fc * math.tanh(v / vs)) / J * DT
        x += v * DT
        xmax = max(xmax, abs(x))
    return xmax / N


def test_wrist_sweep_clears_friction_in_the_fit_band(params):
    """J5, J6 (60 s sweep): the standard blocks cap 2.7-11.6 Hz to 0.077 / 0.015 N m, below
    FRICTION_MARGIN x the nominal friction, so no point of the 1-8 Hz fit band is clear of it.
    The wrist's plan starts a block inside the band with WRIST_HEADROOM x that torque, whose
    predicted excursion (the nominal free inertia with its damping and friction, sample by
    sample) stays near WRIST_EXCURSION, half the servo's 0.2 rad abort; the sweep keeps its
    band and block count."""
    for j in (4, 5):
        s = idf.make_spec({'joint': f'joint_{j + 1}', 'duration': 60.0}, params, DT)
        tm = two_mass_parameters(params, j, s.posture)
        D, Fc, vs = _losses(params, j)
        blocks = idf.plan_blocks(s, DT, tm.reduced_inertia, tm.N, damping=D, friction=Fc,
                                 band=idf.INERTIA_BAND)
        assert len(blocks) == len(idf.plan_blocks(s, DT)) == 4
        assert blocks[-1].f_report == pytest.approx(s.f_end)
        starts = [s.f_start] + [b.f_report for b in blocks[:-1]]     # analysed part's start
        clear = [i for i, b in enumerate(blocks)
                 if b.excitation['amplitude'] >= idf.FRICTION_MARGIN * Fc]
        assert clear, j
        i = clear[0]
        assert starts[i] < idf.INERTIA_BAND[1] - 1.0, (j, starts[i])
        ex = blocks[i].excitation
        assert ex['amplitude'] >= idf.WRIST_HEADROOM * idf.FRICTION_MARGIN * Fc * (1 - 1e-9)
        assert ex['amplitude'] <= idf.sweep_cap(ex['f_start'], idf.WRIST_EXCURSION,
                                                tm.reduced_inertia, tm.N) * (1 + 1e-9)
        for b in blocks:
            e = free_inertia_block(b.excitation, tm.reduced_inertia, tm.N, D, Fc, vs)
            assert e < 1.1 * idf.WRIST_EXCURSION, (j, b.index, e)


@pytest.mark.parametrize('band', [(8.0,), (8.0, 1.0), (1.0, float('nan')), ('a', 8.0)])
def test_wrist_plan_refuses_a_bad_fit_band(params, band):
    s = idf.make_spec({'joint': 'joint_5', 'duration': 60.0}, params, DT)
    tm = two_mass_parameters(params, 4, s.posture)
    with pytest.raises(ValueError, match='fit band'):
        idf.plan_blocks(s, DT, tm.reduced_inertia, tm.N, friction=0.019, band=band)


def test_wrist_rule_leaves_j1_to_j4_alone(params):
    """J1-J3 (eq 2.7) and J4 (whose standard second block clears the friction from 3.2 Hz):
    the same blocks with and without the friction and the fit band."""
    for j in range(4):
        s = idf.make_spec({'joint': f'joint_{j + 1}', 'duration': 60.0}, params, DT)
        tm = two_mass_parameters(params, j, s.posture)
        g = identification_gains(j)
        D, Fc, _ = _losses(params, j)
        plain = idf.plan_blocks(s, DT, tm.reduced_inertia, tm.N, kp=g['kp'][j], kv=g['kv'][j])
        wrist = idf.plan_blocks(s, DT, tm.reduced_inertia, tm.N, damping=D, friction=Fc,
                                kp=g['kp'][j], kv=g['kv'][j], band=idf.INERTIA_BAND)
        assert [b.excitation for b in wrist] == [b.excitation for b in plain], j
        assert [b.f_report for b in wrist] == [b.f_report for b in plain], j


def test_sweep_estimate_recovers_eq_2_7(params):
    tm, g, num, den = loop(params)
    s = idf.make_spec({'joint': 'joint_1', 'f_start': 2.0, 'f_end': 40.0, 'duration': 90.0},
                      params, DT)
    recs = []
    for b in idf.plan_blocks(s, DT):
        ex = b.excitation
        u = sine_sweep(ex['f_start'], ex['f_end'], 1.0, ex['duration'], DT, 'logarithmic',
                       fade=ex['fade']).u
        recs.append(record(u, g, num, den))
    res = idf.identify(recs, 'joint_1', 'sweep', tm.N)
    f_ar, f_r = antiresonance_resonance(tm)
    assert res.antiresonance[0] == pytest.approx(f_ar, rel=0.01)
    assert res.resonance[0] == pytest.approx(f_r, rel=0.01)
    assert res.k_j == pytest.approx(tm.kj, rel=0.03)
    T = np.asarray(two_mass_tf(tm)(2j * np.pi * res.frequencies)).reshape(-1)
    e = np.abs(idf.db(res.open_loop / T))
    assert np.percentile(e, 90) < 0.5


_D = np.array([0.6, 0.0, 0.8])
IMU = idf.ImuLoad((1.3 * _D)[:, None], (-4.0 * _D)[:, None], (0,))   # r 1.3 m, g_p -4 m/s^2


def imu_of(ql, rng):
    """The tool IMU's specific force of a load-side motion ql (module docstring of
    identification: d.f = r ql'' + g_p ql), with a constant offset (gravity, bias) and noise on
    every axis."""
    a = np.zeros_like(ql)
    a[1:-1] = (ql[2:] - 2 * ql[1:-1] + ql[:-2]) / DT ** 2
    acc = np.outer(a, IMU.V[:, 0]) + np.outer(ql, IMU.G[:, 0]) + np.array([0.3, -1.0, 9.8])
    return acc + 1e-3 * rng.standard_normal(acc.shape)


def test_sweep_with_the_imu_fits_both(params):
    """The load side (eq 2.4 through the same loop) seen by the IMU only: the transmissibility
    is estimated beside u -> dtheta_m (the IMU's H1 over that of the same operator on the
    motor position) and fitted with it; on this
    linear plant N_e comes out as N and the parameters as the model's.  The record's
    load_position (the sim's ground truth) is garbage here: the estimate never reads it."""
    tm, g, num, den = loop(params)
    Pm = control.c2d(two_mass_tf(tm, 'theta_m/u'), DT, 'zoh')
    Pl = control.c2d(two_mass_tf(tm, 'theta_l/u'), DT, 'zoh')
    S = control.feedback(1, discrete_pid_tf(1.0, 0.05, 0.0, DT) * Pm)       # u_ref -> u
    s = idf.make_spec({'joint': 'joint_1', 'f_start': 2.0, 'f_end': 40.0, 'duration': 90.0},
                      params, DT)
    rng = np.random.default_rng(0)
    recs = []
    for b in idf.plan_blocks(s, DT):
        ex = b.excitation
        u = sine_sweep(ex['f_start'], ex['f_end'], 1.0, ex['duration'], DT, 'logarithmic',
                       fade=ex['fade']).u
        rec = record(u, g, num, den)
        _, ua = control.forced_response(S, T=np.arange(u.size) * DT, U=u)
        _, ql = control.forced_response(Pl, T=np.arange(u.size) * DT, U=ua)
        rec.signals['load_position'][:, 0] = np.nan       # not to be read
        rec.imu_acc = imu_of(ql, rng)
        recs.append(rec)
    est = idf.estimate_frf(recs, 0, 'sweep', imu=IMU)
    assert est.T is not None and est.T.shape == est.f.shape
    T = np.asarray((two_mass_tf(tm, 'theta_l/u') / two_mass_tf(tm, 'theta_m/u'))(
        2j * np.pi * est.f)).reshape(-1)
    lo = est.f < 6.0
    e = np.abs(idf.db(est.T[lo] / T[lo]))
    assert np.median(e) < 0.03 and e.max() < 0.5         # (a block's edge bins)
    assert np.median(np.abs(idf.deg(est.T[lo] / T[lo]))) < 0.5
    res = idf.identify(recs, 'joint_1', 'sweep', tm.N, imu=IMU)
    assert res.fit.sources == 'motor+load'
    assert res.parameter('N_e') == pytest.approx(tm.N, rel=0.01)
    assert res.k_j == pytest.approx(tm.kj, rel=0.03)
    assert res.parameter('J_l') == pytest.approx(tm.Jl, rel=0.03)
    # without the IMU map, or with an IMU sample missing: the motor side's fit alone (N_e = N
    # by construction), whatever the ground truth holds
    for r in recs:
        r.signals['load_position'][:, 0] = 0.1
    assert idf.estimate_frf(recs, 0, 'sweep').T is None
    recs[0].imu_acc = recs[0].imu_acc.copy()
    recs[0].imu_acc[100] = np.nan
    assert idf.estimate_frf(recs, 0, 'sweep', imu=IMU).T is None
    res = idf.identify(recs, 'joint_1', 'sweep', tm.N, imu=IMU)
    assert res.fit.sources != 'motor+load' and res.parameter('N_e') == tm.N


def test_sine_by_sine_with_the_imu(params):
    """The lock-in of a_p per tone, stamped IMU samples (imu_t on the record's clock, out of
    order) put on the grid: T within 0.05 dB / 0.3 deg of eq 2.4's below the antiresonance."""
    tm, g, num, den = loop(params)
    Pm = control.c2d(two_mass_tf(tm, 'theta_m/u'), DT, 'zoh')
    Pl = control.c2d(two_mass_tf(tm, 'theta_l/u'), DT, 'zoh')
    S = control.feedback(1, discrete_pid_tf(1.0, 0.05, 0.0, DT) * Pm)
    freqs = [2.0, 3.0, 5.0]
    ex = sine_by_sine(freqs, 1.0, DT, dwell=1.0, settle=1.0)
    rec = record(ex.u, g, num, den)
    t = np.arange(ex.u.size) * DT
    _, ua = control.forced_response(S, T=t, U=ex.u)
    _, ql = control.forced_response(Pl, T=t, U=ua)
    rec.start_time = 100.0
    o = np.random.default_rng(1).permutation(t.size)
    rec.imu_t, rec.imu_acc = 100.0 + t[o], imu_of(ql, np.random.default_rng(2))[o]
    est = idf.estimate_frf([rec], 0, 'sine_by_sine', settle=1.0, imu=IMU)
    T = np.asarray((two_mass_tf(tm, 'theta_l/u') / two_mass_tf(tm, 'theta_m/u'))(
        2j * np.pi * est.f)).reshape(-1)
    assert np.max(np.abs(idf.db(est.T / T))) < 0.05
    assert np.max(np.abs(idf.deg(est.T / T))) < 0.3


def _plant_with_ne(tm, Ne, Dl):
    """theta_m/u and theta_l/u of fitting.two_mass_frf's model (eq 2.7 with the load side's
    damping to ground D_l and effective ratio N_e): u = theta_m (J_m s^2 + d_m s + (d_j s +
    k_j)(J_l s + D_l) s / (N N_e Q)), theta_l = (d_j s + k_j) theta_m / (N_e Q), Q = J_l s^2 +
    (d_j + D_l) s + k_j."""
    Q = np.array([tm.Jl, tm.dj + Dl, tm.kj])
    c = np.polymul([tm.dj, tm.kj], [tm.Jl, Dl]) / (tm.N * Ne)
    den = np.polymul([1.0, 0.0], np.polyadd(np.polymul([tm.Jm, tm.dm], Q), c))
    return control.tf(Q, den), control.tf(np.array([tm.dj, tm.kj]) / Ne, den)


def test_sine_by_sine_load_side_under_broadband_imu_noise(params):
    """J2's regime (tool0 0.037 m from its axis): the IMU's broadband snr is about 0 dB on every
    tone below the antiresonance, its lock-in still good to a fraction of a dB.  T's quality is
    the lock-in's (identification._lockin_quality), so the tones below T_BELOW x the
    antiresonance are fitted and N_e != N is found (k_j within 1 %; the motor side alone: -4.8 %
    here).  With the broadband measure (1 - 10^(-snr/10) < 0.8 on every such tone, checked
    below) all were left out and the fit fell back to the motor side: the README's J2 sine by
    sine.  Then the message says so and why."""
    from flexbot_tuning import frf
    tm, g, _, _ = loop(params)
    Ne, Dl = 1.05 * tm.N, 0.3 * tm.dj
    Gm, Gl = _plant_with_ne(tm, Ne, Dl)
    Pm, Pl = (control.c2d(x, DT, 'zoh') for x in (Gm, Gl))
    C = discrete_pid_tf(1.0, 0.05, 0.0, DT)
    freqs = [float(f'{f:.3g}') for f in np.geomspace(2.0, 20.0, 12)]
    ex = sine_by_sine(freqs, 1.0, DT, dwell=1.0, settle=0.5)
    t = np.arange(ex.u.size) * DT
    _, th = control.forced_response(control.feedback(Pm, C), T=t, U=ex.u)
    _, ua = control.forced_response(control.feedback(1, C * Pm), T=t, U=ex.u)
    _, ql = control.forced_response(Pl, T=t, U=ua)
    rec = record(ex.u, g, [0.0], [1.0])
    rec.signals['motor_position'][:, 0] = th
    rec.signals['motor_velocity'][:, 0] = np.concatenate([[0.0], np.diff(th)]) / DT
    rec.signals['load_position'][:, 0] = np.nan                   # not to be read
    rng = np.random.default_rng(3)
    rec.imu_acc = imu_of(ql, rng) + 1.0 * rng.standard_normal((t.size, 3))
    f_t = idf.T_BELOW * antiresonance_resonance(tm)[0]
    below = np.asarray(freqs) <= f_t
    assert np.count_nonzero(below) == 7
    for k in np.flatnonzero(below):                  # what the broadband measure made of them
        seg = {'freq_hz': [freqs[k]], 'start': ex.segments['start'][k:k + 1],
               'stop': ex.segments['stop'][k:k + 1]}
        F = frf.sine_by_sine_frf(ex.u, rec.imu_acc @ IMU.projection([freqs[k]])[0], DT, seg)
        assert 1 - 10 ** (-float(F.snr_db[0]) / 10) < idf.MIN_COHERENCE
    est = idf.estimate_frf([rec], 0, 'sine_by_sine', settle=0.5, imu=IMU)
    np.testing.assert_allclose(est.f, freqs, rtol=1e-3)
    assert np.all(est.T_coherence[below] >= idf.MIN_COHERENCE), est.T_coherence
    T = np.asarray((Gl / Gm)(2j * np.pi * est.f)).reshape(-1)
    assert np.max(np.abs(idf.db(est.T[below] / T[below]))) < 0.2
    assert np.max(np.abs(idf.deg(est.T[below] / T[below]))) < 2.0
    res = idf.identify([rec], 'joint_1', 'sine_by_sine', tm.N, settle=0.5, imu=IMU)
    assert res.fit.sources == 'motor+load', res.message
    assert "the IMU's transmissibility at 7 tones" in res.message, res.message
    assert res.parameter('N_e') == pytest.approx(Ne, rel=0.005)
    assert res.k_j == pytest.approx(tm.kj, rel=0.01)
    assert abs(res.parameter('k_j_motor') / tm.kj - 1) > 0.03     # what the load side fixes
    # no tone good enough: the motor side alone, and the message says why
    est.T_coherence[:] = 0.0
    fit = idf.fit_response(est, 0, tm.N)[-1]
    assert fit.sources == 'motor' and fit.Ne == tm.N
    assert fit.load_note.startswith('the motor side alone, the load side not used: 0 of the '
                                    '7 tones'), fit.load_note


def test_sine_by_sine_estimate(params):
    tm, g, num, den = loop(params)
    freqs = [3.0, 7.0, 12.0, 25.0]
    ex = sine_by_sine(freqs, 1.0, DT, dwell=1.0, settle=1.0)
    rec = record(ex.u, g, num, den)
    est = idf.estimate_frf([rec], 0, 'sine_by_sine', settle=1.0)
    np.testing.assert_allclose(est.f, freqs, rtol=1e-3)
    T = np.asarray(two_mass_tf(tm)(2j * np.pi * est.f)).reshape(-1)
    assert np.max(np.abs(idf.db(est.G / T))) < 0.1


def test_record_with_a_gap_is_refused(params):
    tm, g, num, den = loop(params)
    rec = record(np.sin(np.arange(4000) * DT * 20), g, num, den)
    rec.signals['time'][2000:] += 0.01
    with pytest.raises(ValueError, match='gap'):
        idf.identify([rec], 'joint_1', 'sweep', tm.N)


def test_step_analysis_on_eq_5_1(params):
    t = np.arange(6000) * DT
    wn, z, Jl = 2 * np.pi * 8.3, 0.02, 47.8
    qref = np.where(t < 0.3, 0.2 * (t / 0.3), 0.2)
    qref = np.where(t > 1.3, 0.2 - 0.2 * np.clip((t - 1.3) / 0.3, 0, 1), qref)
    tau = np.clip(t - 0.3, 0, None)
    wd = wn * np.sqrt(1 - z * z)
    q = qref + np.where((t > 0.3) & (t < 1.3), 0.01 * np.exp(-z * wn * tau) *
                        np.cos(wd * tau), 0.0)
    z6 = np.zeros((t.size, 6))
    sig = {'time': t, 'excitation': z6, 'motor_position': z6, 'motor_velocity': z6}
    lp, lr = z6.copy(), z6.copy()
    lp[:, 0], lr[:, 0] = q, qref
    sig['load_position'], sig['load_position_ref'] = lp, lr
    rec = idf.Record('trajectory', 'ok', DT, {}, sig)
    with pytest.raises(ValueError, match='no estimate from the tool IMU'):
        idf.identify([rec], 'joint_1', 'step', 145.0, Jl=Jl)      # the default source: IMU
    res = idf.identify([rec], 'joint_1', 'step', 145.0, Jl=Jl, step_source='load_position')
    assert res.k_j == pytest.approx(Jl * wn ** 2, rel=0.01)
    assert res.zeta == pytest.approx(z, rel=0.05)
