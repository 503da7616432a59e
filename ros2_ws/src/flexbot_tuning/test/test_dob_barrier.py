"""The DOB-mode barrier (flexbot_tuning.dob_barrier): eq 4.7's margin against the slow reference
(dob_analysis, python-control), its gradient against finite differences, the domain checks
the step-size tree uses, and bad input."""
import numpy as np
import pytest
from flexbot_description.linearize import two_mass_parameters, two_mass_tf
from flexbot_description.params import load_robot_params

from flexbot_tuning import dob_analysis as D
from flexbot_tuning.dob_barrier import DobBarrier, cue_denominator, ct_inverse_reason
from flexbot_tuning.stepsize import StepSizeRule

P = load_robot_params()
TM4 = two_mass_parameters(P, 'joint_4', P.posture('home'))
G4 = two_mass_tf(TM4, 'dtheta_m/u')
C4 = (20.0, 0.056, 0.2)               # Table 3.1's initial J4 gains as C


@pytest.mark.parametrize('ct', [C4, (20.0, 0.03, 0.2), (30.0, 0.08, 0.3), (5.0, 0.056, 0.2),
                                (200.0, 0.5, 3.0), (0.5, 0.056, 0.01)])
def test_eq_4_7_margin_matches_the_reference_analysis(ct):
    ref = D.analyze_dob(G4, C4, ct)
    m = DobBarrier([TM4], C4).margin(0, ct)
    assert m.continuous == pytest.approx(ref.continuous.margins['eq 4.7'].norm, rel=1e-6)
    assert m.sampled == pytest.approx(ref.sampled.margins['eq 4.7'].norm, rel=1e-6)
    assert m.peak_hz == pytest.approx(ref.sampled.margins['eq 4.7'].peak_hz, rel=1e-3)


def test_eq_4_6_is_checked_once_and_matches_the_reference():
    b = DobBarrier([TM4], C4)
    ref = D.analyze_dob(G4, C4, C4)
    assert b.eq_4_6[0][0] == pytest.approx(ref.continuous.margins['eq 4.6'].norm, rel=1e-6)
    assert b.eq_4_6[0][1] == pytest.approx(ref.sampled.margins['eq 4.6'].norm, rel=1e-6)


def test_value_is_gamma_over_the_squared_margin_and_gradient_matches_fd():
    b = DobBarrier([TM4], C4, gamma=2.0)
    for x in (np.array([20.0, 0.04, 0.2]), np.array([25.0, 0.07, 0.15])):
        m = b.margin(0, x).norm
        assert b.value(x) == pytest.approx(2.0 / (1 - m) ** 2, rel=1e-12)
        g = b.gradient(x)
        for i in range(3):
            h = 1e-5 * x[i]
            xp, xm = x.copy(), x.copy()
            xp[i] += h
            xm[i] -= h
            fd = (b.value(xp) - b.value(xm)) / (2 * h)
            assert g[i] == pytest.approx(fd, rel=1e-4, abs=1e-9 * abs(g).max())
    # a larger Kv_t lowers the margin (eq 4.8: a lower bound on C_t): the barrier flattens
    assert b.value([20.0, 0.5, 0.2]) < b.value([20.0, 0.056, 0.2]) < b.value([20.0, 0.03, 0.2])
    assert b.value([20.0, 5.0, 0.2]) == pytest.approx(2.0, rel=0.01)


def test_the_domain_is_eq_4_7_not_the_pid_poles():
    b = DobBarrier([TM4], C4)
    # far outside the plain PID's stable range (Kv < 0.36 on the truth, README) and far above
    # any two-mass PID pole bound: inside the DOB barrier region
    big = [2000.0, 5.0, 50.0]
    assert b.continuous_ok(big)[0] and b.sampled_ok(big)[0] and np.isfinite(b.value(big))
    # below eq 4.8's lower bound on Kv_t (0.0213 at these Kp, Ki): out, +inf, gradient nan
    low = [20.0, 0.02, 0.2]
    ok, why = b.sampled_ok(low)
    assert not ok and 'eq 4.7' in why
    assert b.value(low) == np.inf and np.all(np.isnan(b.gradient(low)))
    # limitation 1: C_t^-1 improper / unstable
    for bad, words in (([20.0, 0.0, 0.2], 'improper'), ([-1.0, 0.05, 0.2], 'right-half')):
        ok, why = b.continuous_ok(bad)
        assert not ok and words in why
        assert b.value(bad) == np.inf


def test_the_servo_refusal_rule_cue_stable():
    # C_t = C: the denominator of C_ue* is Nc Dq (C's zeros and Q's poles): Hurwitz
    wn = 40 * np.pi
    d = cue_denominator(C4, C4, wn)
    assert np.all(np.roots(d).real < 0)
    nc = np.array([C4[1], C4[1] * C4[0] + C4[2], C4[0] * C4[2]])
    np.testing.assert_allclose(d, np.polymul(nc, [1.0, 2 * wn, wn * wn]))
    # the servo's realisation agrees on a C_t far away
    from flexbot_control.dob import DOBController
    for ct in ([20.0, 0.03, 0.2], [300.0, 1.0, 10.0]):
        stable = bool(np.all(np.roots(cue_denominator(C4, ct, wn)).real < 0))
        cc = [np.full(6, v) for v in C4]
        tt = [np.full(6, v) for v in ct]
        if stable:
            DOBController(cc, tt, 5e-4, np.full(6, 100.0), omega_n=wn)
        else:
            with pytest.raises(ValueError, match='unstable poles'):
                DOBController(cc, tt, 5e-4, np.full(6, 100.0), omega_n=wn)
    assert ct_inverse_reason((1.0, 1.0, 1.0)) is None


def test_the_step_tree_with_the_dob_barrier_never_leaves_eq_4_7():
    b = DobBarrier([TM4], C4)
    rule = StepSizeRule(b, n_max=12)
    rng = np.random.default_rng(1)
    for _ in range(15):
        x = np.array(C4) * np.exp(rng.normal(0, 0.3, 3))
        if not b.sampled_ok(x)[0]:
            continue
        d = rng.normal(0, 1, 3) * x * 3.0          # big steps, some towards small Kv_t
        dec = rule(x, d, 0.5, 0.5)
        assert b.continuous_ok(dec.x)[0] and b.sampled_ok(dec.x)[0]
        assert len(dec.cuts) == (dec.n if dec.accepted else dec.n + 1)
        assert all(c in ('[1]', '[3]', '[4]') for c in dec.cuts)


def test_choose_gamma_puts_the_initial_barrier_at_a_tenth_of_the_cost():
    b = DobBarrier([TM4], C4)
    gam = b.choose_gamma(C4, [250.0])
    assert DobBarrier([TM4], C4, gam).value(C4) == pytest.approx(25.0, rel=1e-9)
    with pytest.raises(ValueError, match='eq 4.7'):
        b.choose_gamma([20.0, 0.02, 0.2], [250.0])


@pytest.mark.parametrize('kw, words', [
    (dict(c_gains=(20.0, 0.0, 0.2)), 'Kp, Kv, Ki > 0'),
    (dict(c_gains=(20.0, 0.056)), 'expected 3'),
    (dict(gamma=0.0), 'gamma'),
    (dict(gamma=float('nan')), 'gamma'),
    (dict(dt=0.0), 'dt'),
    (dict(q_bandwidth_hz=-1.0), 'q_bandwidth_hz'),
    (dict(q_bandwidth_hz=600.0), 'quarter'),
    (dict(delay_samples=-1), 'delay_samples'),
    (dict(c_gains=(20.0, 50.0, 0.2)), 'stabilise'),
])
def test_bad_input_is_refused(kw, words):
    args = dict(models=[TM4], c_gains=C4)
    args.update(kw)
    with pytest.raises(ValueError, match=None) as e:
        DobBarrier(**args)
    assert words in str(e.value), str(e.value)
