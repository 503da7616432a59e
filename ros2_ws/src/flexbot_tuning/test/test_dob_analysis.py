"""DOB-framework analysis (flexbot_tuning.dob_analysis, dissertation sec 4.3, eqs 4.3-4.8).

Closed-form H-infinity norms, Fig 4.3 / Fig 4.4 built block by block with python-control's
interconnect against eq 4.3 and G_EU, the sampled evaluation against the continuous one, the
servo's realisation against flexbot_control.dob, the gain-axis ranges, and input validation.
"""
import control
import numpy as np
import pytest

from flexbot_description.linearize import TwoMass, two_mass_tf
from flexbot_tuning import dob_analysis as da

DT = 0.5e-3
# a wrist-like joint (the nominal J4 class: 190 Hz rotor, ~27/30 Hz antiresonance/resonance),
# numbers fixed here so the tests do not depend on a parameter file
J4_LIKE = TwoMass(Jm=0.00019, Jl=0.177, N=68.0, kj=5280.0, dj=3.84, dm=0.00027)
C_J4 = (20.0, 0.056, 0.2)            # Table 3.1, J4 initial gains (eq 4.9's C)


def g_j4():
    return two_mass_tf(J4_LIKE, 'dtheta_m/u')


def lowpass(wq):
    return control.tf([wq], [1.0, wq])


# ---- closed-form norms ---------------------------------------------------------------------------
@pytest.mark.parametrize('b, k, wq', [(2.0, 5.0, 3.0), (1.0, 100.0, 40.0), (0.5, 1.0, 30.0)])
def test_condition_4_6_first_order_closed_form(b, k, wq):
    """G = b/s, C = k, Q = wq/(s + wq):  Q/(1 + G C) = wq s / ((s + wq)(s + b k)), so
    |.|^2 = wq^2 w^2 / ((w^2 + wq^2)(w^2 + (b k)^2)).  d/dw of the log is zero at
    w^2 = wq b k, where |.| = wq sqrt(wq b k) / (sqrt(wq (b k + wq)) sqrt(b k (wq + b k)))
    = wq / (wq + b k).  With 2 Q the norm doubles: 2 wq/(wq + b k) >= 1 iff wq >= b k."""
    g, c, q = control.tf([b], [1.0, 0.0]), control.tf([k], [1.0]), lowpass(wq)
    m = da.condition_4_6(g, c, q)
    assert m.norm == pytest.approx(wq / (wq + b * k), rel=1e-7)
    assert m.peak_hz == pytest.approx(np.sqrt(wq * b * k) / (2 * np.pi), rel=1e-3)
    assert m.ok and m.margin == pytest.approx(1 - m.norm)
    m2 = da.condition_4_6(g, c, 2 * q)
    assert m2.norm == pytest.approx(2 * wq / (wq + b * k), rel=1e-7)
    assert m2.ok == (wq < b * k)


@pytest.mark.parametrize('b, k, kt, wq', [(2.0, 5.0, 1.0, 3.0), (1.0, 50.0, 10.0, 40.0),
                                          (1.0, 50.0, 80.0, 40.0)])
def test_condition_4_7_and_4_8_first_order_closed_form(b, k, kt, wq):
    """G = b/s, C = k, C_t = kt, Q = wq/(s + wq):  1 - Q = s/(s + wq), so
    1 - Q + C G = (s^2 + k b s + k b wq) / (s (s + wq)) and C Q = k wq/(s + wq), hence
    C_t^-1 C Q/(1 - Q + C G) = (k/kt) wq s / (s^2 + k b s + k b wq): a band-pass whose peak is
    at w = sqrt(k b wq), where |.| = (k/kt) wq / (k b) = wq / (b kt) -- independent of C.
    Eq 4.8's reading: 1/|C_t G| = w/(b kt), whose sup over the -3 dB pass band of Q
    (w <= wq) is the same wq/(b kt): the lower bound kt > wq/b."""
    g, c, ct, q = (control.tf([b], [1.0, 0.0]), control.tf([k], [1.0]), control.tf([kt], [1.0]),
                   lowpass(wq))
    m = da.condition_4_7(g, c, ct, q)
    assert m.norm == pytest.approx(wq / (b * kt), rel=1e-7)
    assert m.peak_hz == pytest.approx(np.sqrt(k * b * wq) / (2 * np.pi), rel=1e-3)
    assert m.ok == (b * kt > wq)
    m8 = da.condition_4_8(g, ct, q)
    # the pass band edge is the last grid point with |Q| >= -3 dB (grid step 0.5 %)
    assert m8.norm == pytest.approx(wq / (b * kt), rel=1e-2) and m8.norm <= wq / (b * kt)
    assert not m8.required


@pytest.mark.parametrize('bk_dt, q0', [(0.1, 0.5), (0.5, 0.9), (0.9, 0.6)])
def test_condition_4_6_sampled_peaks_at_nyquist(bk_dt, q0):
    """Continuous: G = b/s, C = k, Q = q0:  |Q S| = q0 w / sqrt(w^2 + (b k)^2) rises to q0 as
    w -> inf (the grid's top, 1e6 rad/s, gives q0 w/sqrt(w^2 + (b k)^2) there).  Sampled: the
    ZOH of b/s is exactly b dt/(z - 1); Q S = q0 (z - 1)/(z - r),
    r = 1 - b k dt.  |.|^2 = q0^2 (2 - 2 cos t)/(1 + r^2 - 2 r cos t), whose derivative in
    cos t is -2 q0^2 (1 - r)^2/(..)^2 < 0: it grows with t up to Nyquist, t = pi, where
    |.| = 2 q0/(1 + r) = 2 q0/(2 - b k dt) > q0.  The sampled norm exceeds the continuous one and
    may break eq 4.6 (q0 = 0.9, b k dt = 0.5: 1.2)."""
    b = 1.0
    k = bk_dt / (b * DT)
    mc = da.condition_4_6(control.tf([b], [1.0, 0.0]), control.tf([k], [1.0]),
                          control.tf([q0], [1.0]))
    # the continuous sup is approached as w -> inf: on the grid, at its top W_MAX
    top = da.W_MAX
    assert mc.norm == pytest.approx(q0 * top / np.hypot(top, b * k), rel=1e-12)
    gd = da.sampled_plant(control.tf([b], [1.0]), DT)       # ZOH of (b)/s, the position form
    md = da.condition_4_6(gd, control.tf([k], [1.0], DT), control.tf([q0], [1.0], DT))
    assert md.norm == pytest.approx(2 * q0 / (2 - bk_dt), rel=1e-9)
    assert md.peak_hz == pytest.approx(0.5 / DT, rel=1e-9)
    assert md.ok == (2 * q0 / (2 - bk_dt) < 1)


def test_hinf_norm_of_a_sharp_resonance():
    """|wn^2/(s^2 + 2 z wn s + wn^2)| peaks at wn sqrt(1 - 2 z^2) with 1/(2 z sqrt(1 - z^2))."""
    zeta, wn = 0.002, 1000.0
    sys = control.tf([wn ** 2], [1.0, 2 * zeta * wn, wn ** 2])
    norm, wp = da.hinf_norm(da._freqfun(sys))
    assert norm == pytest.approx(1 / (2 * zeta * np.sqrt(1 - zeta ** 2)), rel=1e-7)
    assert wp == pytest.approx(wn * np.sqrt(1 - 2 * zeta ** 2), rel=1e-6)


# ---- eq 4.3 and Figs 4.3 / 4.4 -----------------------------------------------------------------
def _fig_4_3(c, ct, q, g=None, cut_ct=False):
    """Fig 4.3 block by block: v = e* - dhat, u = C v, w = C_t^-1 u, dhat = Q (w - v); with g,
    the plant y = G u and e* = r - y.  cut_ct: C_t^-1 removed, w an external input (Fig 4.4)."""
    blocks = [control.ss(c, inputs='v', outputs='u', name='C'),
              control.ss(q, inputs='qin', outputs='dhat', name='Q'),
              control.summing_junction(['e', '-dhat'], 'v', name='s1'),
              control.summing_junction(['w', '-v'], 'qin', name='s2')]
    if not cut_ct:
        blocks.append(control.ss(1 / ct, inputs='u', outputs='w', name='Cti'))
    if g is None:
        return control.interconnect(blocks, inplist=['e'], outlist=['u'])
    blocks += [control.ss(g, inputs='u', outputs='y', name='G'),
               control.summing_junction(['-y'] if cut_ct else ['r', '-y'], 'e', name='s0')]
    return control.interconnect(blocks, inplist=['w' if cut_ct else 'r'],
                                outlist=['u' if cut_ct else 'y'])


def test_eq_4_3_is_the_block_diagram_of_fig_4_3():
    c, ct, q = da.pid_tf(*C_J4), da.pid_tf(60.0, 0.2, 2.0), da.q_filter_tf(20.0)
    w = 2 * np.pi * np.geomspace(0.01, 500, 200)
    cue = da.equivalent_controller(c, ct, q)
    diagram = _fig_4_3(c, ct, q)
    np.testing.assert_allclose(np.squeeze(diagram(1j * w)), cue(1j * w), rtol=1e-8)
    # the closed loop with the plant, r -> y, against feedback(C_ue* G, 1)
    g = g_j4()
    loop = _fig_4_3(c, ct, q, g)
    np.testing.assert_allclose(np.squeeze(loop(1j * w)),
                               control.feedback(cue * g, 1)(1j * w), rtol=1e-6)
    # Fig 4.4: cut at C_t^-1, the rest from its output w to its input u is G_EU
    cut = _fig_4_3(c, ct, q, g, cut_ct=True)
    np.testing.assert_allclose(np.squeeze(cut(1j * w)), da.g_eu(g, c, q)(1j * w), rtol=1e-6)
    # Q = 0 and Q = 1 give C and C_t (sec 4.3)
    np.testing.assert_allclose(da.equivalent_controller(c, ct, control.tf([0.0], [1.0]))(1j * w),
                               c(1j * w), rtol=1e-12)
    np.testing.assert_allclose(da.equivalent_controller(c, ct, control.tf([1.0], [1.0]))(1j * w),
                               ct(1j * w), rtol=1e-12)


def test_eq_4_4_is_the_loop_of_fig_4_5():
    """Ghat_EU (eq 4.4) = G_unc C / (1 + G_unc C) with G_unc = G (1 + W_u), W_u = -Q/(G C)."""
    g, c, q = g_j4(), da.pid_tf(*C_J4), da.q_filter_tf(20.0)
    w = 2 * np.pi * np.geomspace(0.01, 500, 100)
    gunc_c = g * c * (1 - q / (g * c))
    np.testing.assert_allclose(da.g_eu_hat(g, c, q)(1j * w),
                               control.feedback(gunc_c, 1)(1j * w), rtol=1e-6)


def test_characteristic_polynomial_of_fig_4_3():
    """The module docstring's chi = phi Nt + Nc Nq Dg Dt, phi = Dq (Dc Dg + Nc Ng) - Nq Dc Dg,
    is the characteristic polynomial of Fig 4.3: its roots are the eigenvalues of the block
    diagram built by interconnect, and the analysis' nominal-loop worst pole is the rightmost."""
    g = control.tf([1.0], [0.01, 0.01])                         # 1/(J s + D), eq 3.17
    c, ct, q = da.pid_tf(5.0, 0.1, 0.3), da.pid_tf(20.0, 0.3, 4.0), da.q_filter_tf(5.0)
    (ng, dg), (nc, dc), (nt, dt_), (nq, dq) = (da._polys(x) for x in (g, c, ct, q))
    pm = np.polymul
    phi = np.polysub(pm(dq, np.polyadd(pm(dc, dg), pm(nc, ng))), pm(nq, pm(dc, dg)))
    chi = np.polyadd(pm(phi, nt), pm(pm(nc, nq), pm(dg, dt_)))
    eig = np.linalg.eigvals(_fig_4_3(c, ct, q, g).A)
    np.testing.assert_allclose(np.sort_complex(np.roots(chi)), np.sort_complex(eig), rtol=1e-6)
    res = da.analyze_dob(g, (5.0, 0.1, 0.3), (20.0, 0.3, 4.0), q_bandwidth_hz=5.0)
    assert res.continuous.worst_pole.real == pytest.approx(eig.real.max(), rel=1e-6)
    assert res.continuous.closed_loop_stable == bool(eig.real.max() < 0)


# ---- the analysis on a two-mass joint ----------------------------------------------------------
def test_eq_4_7_scales_as_one_over_k_in_both_time_bases():
    """C_t = k C (Kvt = k Kv, Kit = k Ki, Kpt = Kp): eq 4.10's numerator and the sampled PID
    (Kv D + (Kv Kp + Ki) + Kp Ki T) are both linear in (Kv, Ki) at fixed Kp, so C_t^-1 and the
    norm of eq 4.7 scale exactly by 1/k; eq 4.6 does not involve C_t."""
    g = g_j4()
    base = da.analyze_dob(g, C_J4, C_J4)
    for k in (0.25, 3.0, 40.0):
        res = da.analyze_dob(g, C_J4, (C_J4[0], k * C_J4[1], k * C_J4[2]))
        for ev, ev0 in ((res.continuous, base.continuous), (res.sampled, base.sampled)):
            assert ev.margins['eq 4.7'].norm == pytest.approx(ev0.margins['eq 4.7'].norm / k,
                                                              rel=1e-7)
            assert ev.margins['eq 4.6'].norm == pytest.approx(ev0.margins['eq 4.6'].norm,
                                                              rel=1e-12)
    low = da.analyze_dob(g, C_J4, (C_J4[0], 0.25 * C_J4[1], 0.25 * C_J4[2]))
    assert not low.guaranteed and 'eq 4.7' in low.failed       # eq 4.8: a lower bound on C_t


def test_sampled_evaluation_agrees_at_low_frequency():
    """The sampled integrands of eqs 4.6-4.7 differ from the continuous ones by the loop's
    discretisation: the ZOH (half a sample of lag), the backward-difference velocity on the Kv
    term (another half sample at most) and Tustin's O((w dt)^2): so |H_d/H_c - 1| <= 2 w dt at
    low frequency."""
    res = da.analyze_dob(g_j4(), C_J4, (40.0, 0.1, 1.0))
    w = 2 * np.pi * np.geomspace(0.01, 2.0, 60)
    for key in ('eq 4.6', 'eq 4.7'):
        hc = res.continuous.integrands[key](w)
        hd = res.sampled.integrands[key](w)
        assert np.all(np.abs(hd / hc - 1) <= 2 * w * DT), key


def test_sampled_evaluation_follows_the_delay():
    """With d samples of torque delay the sampled loop gain is L z^-d, so the eq 4.6 integrand
    Q S_d changes by (1 + L)/(1 + L z^-2) = z^2 + (1 - z^2)/(1 + L z^-2) from d = 0 to d = 2:
    z^2 within 2 w dt/|L| where |L| >> 1 (low frequency)."""
    g = g_j4()
    r0 = da.analyze_dob(g, C_J4, C_J4, delay_samples=0)
    r2 = da.analyze_dob(g, C_J4, C_J4, delay_samples=2)
    w = 2 * np.pi * np.array([0.2, 0.5, 1.0])
    z = np.exp(1j * w * DT)
    loop = da._freqfun(da.sampled_pid_tf(*C_J4, DT))(w) * da._freqfun(da.sampled_plant(g, DT))(w)
    assert np.all(np.abs(loop) > 50)
    ratio = r2.sampled.integrands['eq 4.6'](w) / r0.sampled.integrands['eq 4.6'](w)
    assert np.all(np.abs(ratio - z ** 2) <= 1.5 * 2 * w * DT / np.abs(loop))
    assert np.all(np.abs(ratio - 1) > 1.9 * w * DT)      # the delay is really there


def test_q_beyond_the_loop_bandwidth_breaks_eq_4_6_only_when_sampled():
    """A very wide Q: continuous eq 4.6 still holds, the sampled one (peaks near Nyquist like
    the closed form above) does not; the result says where they differ."""
    res = da.analyze_dob(g_j4(), C_J4, C_J4, q_bandwidth_hz=500.0)
    assert res.continuous.margins['eq 4.6'].ok and not res.sampled.margins['eq 4.6'].ok
    assert 'eq 4.6' in res.sampled.failed and not res.guaranteed
    assert any(d.startswith('eq 4.6') and 'HOLDS ONLY continuous' in d for d in res.differences)


def test_servo_controller_is_what_flexbot_control_dob_runs():
    """DOBController's implemented response is u/e_v = a + (c T + F1_d)/(j w) with a = Kv;
    servo_controller gives u/e_p = a D + c T + F1_d.  Equal for any C_t."""
    from flexbot_control.dob import DOBController, dob_frequency_response
    f = np.geomspace(0.05, 990.0, 40)
    w = 2 * np.pi * f
    z = np.exp(1j * w * DT)
    d = (z - 1) / (DT * z)
    for ct in ((20.0, 0.0622, 0.201), (300.0, 1.0, 10.0), (0.0, 0.03, 0.0)):
        kd = da._freqfun(da.servo_controller(C_J4, ct, 20.0, DT))(w)
        ctrl = DOBController(C_J4, ct, DT, np.inf, n_joints=1)
        h = dob_frequency_response(ctrl, f)[:, 0]
        np.testing.assert_allclose(kd, (h - C_J4[1]) * 1j * w + C_J4[1] * d, rtol=1e-8)


def test_unstabilising_c_is_the_reported_failure():
    g = control.tf([1.0], [1.0, -50.0])                           # unstable first-order plant
    res = da.analyze_dob(g, (1.0, 0.01, 0.01), (1.0, 0.01, 0.01), q_bandwidth_hz=1.0)
    assert not res.guaranteed and 'C stabilises G' in res.failed
    assert not res.continuous.closed_loop_stable


# ---- gain axes (Table 4.1) -----------------------------------------------------------------------
@pytest.mark.parametrize('axis', ['kp', 'kv', 'ki'])
def test_gain_axis_range(axis):
    """Continuous: |C_t(j w)| = |Kvt j w + Kit| |j w + Kpt| / w^2 grows with every gain, and eq
    4.7 is sup |G_EU| / |C_t|: the guaranteed set along an axis is one ray [lo, inf), cut only
    by the scan.  The small-gain theorem is sufficient: guaranteed => the nominal loop is stable
    (both time bases).  At a refined lower end the eq 4.7 norm is 1."""
    g = g_j4()
    r = da.gain_axis_range(g, C_J4, axis, decades=2.0, points=7, refine_steps=14)
    for dom in ('continuous', 'sampled'):
        assert np.all(r.stable[dom][r.guaranteed[dom]]), dom
    (iv,) = r.intervals[('guaranteed', 'continuous')]
    assert iv.hi_at_scan_edge and iv.hi == r.values[-1]
    if axis == 'kv':                  # Kv is the only axis with a finite lower bound here
        assert not iv.lo_at_scan_edge
        ct = list(C_J4)
        ct[1] = iv.lo
        m = da.analyze_dob(g, C_J4, tuple(ct)).continuous.margins['eq 4.7']
        assert m.norm == pytest.approx(1.0, abs=1e-3)
    else:                             # |C_t| >= Kvt = Kv beats sup |G_EU| for this C
        assert iv.lo == 0.0 and iv.lo_at_scan_edge


# ---- input validation ----------------------------------------------------------------------------
@pytest.mark.parametrize('kwargs, match', [
    (dict(ct_gains=(20.0, -0.1, 0.2)), 'kv > 0'),
    (dict(ct_gains=(-1.0, 0.1, 0.2)), 'kp, ki >= 0'),
    (dict(ct_gains=(20.0, 0.0, 0.2)), 'kv > 0'),
    (dict(ct_gains=(np.nan, 0.1, 0.2)), 'finite'),
    (dict(ct_gains=(20.0, np.inf, 0.2)), 'finite'),
    (dict(ct_gains=(20.0, 0.1)), 'three gains'),
    (dict(ct_gains='20 0.1 0.2'), 'three gains'),
    (dict(ct_gains=(20.0, '0.1', 0.2)), 'real number'),
    (dict(ct_gains=(20.0, True, 0.2)), 'real number'),
    (dict(c_gains=(20.0, 0.056, 0.0)), 'kp, kv, ki > 0'),
    (dict(c_gains={'kp': 1.0, 'kv': 0.1}), 'keys'),
    (dict(q_bandwidth_hz=0.0), 'q_bandwidth_hz'),
    (dict(q_bandwidth_hz=-20.0), 'q_bandwidth_hz'),
    (dict(q_bandwidth_hz=500.1), 'quarter'),
    (dict(q_bandwidth_hz=np.nan), 'finite'),
    (dict(dt=0.0), 'dt'),
    (dict(dt=-1e-3), 'dt'),
    (dict(delay_samples=-1), 'delay_samples'),
    (dict(delay_samples=1.5), 'delay_samples'),
    (dict(g=np.array([1.0, 2.0])), 'TransferFunction'),
    (dict(g=control.tf([1.0, 0.0, 0.0], [1.0, 1.0])), 'proper'),
    (dict(g=control.tf([1.0], [1.0, 1.0], DT)), 'continuous'),
    (dict(g=control.tf([[[1.0], [1.0]]], [[[1.0, 1.0], [1.0, 2.0]]])), 'SISO'),
    (dict(g=control.tf([np.nan], [1.0, 1.0])), 'non-finite'),
])
def test_analyze_dob_rejects_bad_input(kwargs, match):
    args = dict(g=g_j4(), c_gains=C_J4, ct_gains=C_J4, q_bandwidth_hz=20.0, dt=DT,
                delay_samples=0)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        da.analyze_dob(**args)


def test_valid_edges_are_accepted():
    g = g_j4()
    da.analyze_dob(g, C_J4, (0.0, 0.03, 0.0), q_bandwidth_hz=500.0)    # f_Q = fs/4, Kpt=Kit=0
    da.analyze_dob(g, {'kp': 20.0, 'kv': 0.056, 'ki': 0.2}, np.array(C_J4), delay_samples=1)


@pytest.mark.parametrize('kwargs, match', [
    (dict(axis='kd'), 'axis'),
    (dict(axis='kv', values=[0.0, 0.1]), 'kv > 0'),
    (dict(axis='kp', values=[1.0, 0.5]), 'increasing'),
    (dict(axis='kp', values=[1.0, np.nan]), 'finite'),
    (dict(axis='kp', values='abc'), 'numbers'),
    (dict(axis='ki', q_bandwidth_hz=1000.0), 'quarter'),
])
def test_gain_axis_range_rejects_bad_input(kwargs, match):
    with pytest.raises(ValueError, match=match):
        da.gain_axis_range(g_j4(), C_J4, **kwargs)


def test_condition_functions_reject_mixed_time_bases():
    g = control.tf([1.0], [1.0, 0.0])
    with pytest.raises(ValueError, match='time base'):
        da.condition_4_6(g, control.tf([1.0], [1.0], DT), lowpass(1.0))
    with pytest.raises(ValueError, match='TransferFunction or StateSpace'):
        da.condition_4_7(g, 1.0, g, lowpass(1.0))
