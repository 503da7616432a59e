"""ESC core (eqs 3.4-3.9) against closed forms and known quadratic costs."""
import numpy as np
import pytest
from scipy import signal

from flexbot_tuning import esc

X1 = np.array([10.0, 0.23, 0.1])          # Table 3.1 J1 initial gains
G = np.array([-1.0, -0.5, 0.3])           # gradient of J/J1 w.r.t. x/x1 - 1
H = np.array([[2.0, 0.3, 0.0], [0.3, 3.0, 0.2], [0.0, 0.2, 1.0]])


def cost(x, noise=0.0, rng=None):
    th = x / X1 - 1.0
    j = 100.0 * (1.0 + G @ th + 0.5 * th @ H @ th)
    return j + (noise * rng.standard_normal() if rng is not None else 0.0)


def test_perturbation_is_eq_3_4():
    n = np.arange(5)
    e = esc.perturbation(n, [0.1, 0.2], [0.3, 1.1])
    assert e.shape == (5, 2)
    np.testing.assert_allclose(e[:, 1], 0.2 * np.sin(1.1 * n))
    with pytest.raises(ValueError, match='frequencies'):
        esc.perturbation(1, [0.1, 0.2], [0.3])


def test_independence_passes_paper_and_flags_dependent_sets():
    assert esc.check_independence(esc.PAPER_FREQUENCIES) is None
    assert esc.check_independence(esc.PAPER_FREQUENCIES, max_order=3) is None
    r = esc.check_independence(np.array([0.3, 0.5, 0.8]) * np.pi)      # 0.3 = 0.8 - 0.5
    assert r is not None and r.value < 1e-12
    r = esc.check_independence(np.array([0.2, 0.4, 0.7]) * np.pi)      # 0.4 = 2 * 0.2
    assert r is not None and r.value < 1e-12
    r = esc.check_independence(np.array([0.7, 0.6, 0.45]) * np.pi)     # 2*0.7 = 1.4 -> 0.6
    assert r is not None and 'aliased' in r.text
    assert esc.check_independence(np.array([0.3, 0.5, 0.98]) * np.pi) is not None   # near pi
    assert esc.check_independence(np.array([0.01, 0.5, 0.7]) * np.pi) is not None   # near 0


def test_proposed_sets_are_distinct_and_independent():
    f = esc.propose_frequencies(2)
    assert f.size == 6 and np.allclose(f[:3], esc.PAPER_FREQUENCIES)
    assert len(set(np.round(f, 9))) == 6
    assert esc.check_independence(f) is None
    with pytest.raises(ValueError, match='independent frequencies fit'):
        esc.propose_frequencies(6)


@pytest.mark.parametrize('w', esc.PAPER_FREQUENCIES)
def test_bandpass_unit_gain_and_lag_at_centre(w):
    num, den = esc.bandpass_coefficients(w)
    _, h = signal.freqz(num, den, worN=[w])
    assert abs(abs(h[0]) - 1.0) < 1e-12
    # eq 3.5 as printed: phase -omega/2 at omega (analytic for the resonator's poles)
    # (to first order in b; measured deviation <= 0.022 rad at 0.467 pi)
    assert abs(esc.bandpass_phase(w) + w / 2) < 0.03


def _steady_estimate(delay, w=0.293 * np.pi, a=0.1, g=0.7, n=400, window=60):
    est = esc.GradientEstimator([a], [w], window=window, delay=delay)
    out = None
    for k in range(n):
        out = est.update(k, g * a * np.sin(w * k))
    return out[0]


def test_demodulation_recovers_single_gradient_and_one_step_factor():
    w = 0.293 * np.pi
    # residual: the N-sample moving average at 2 omega, |sin(N w)| / (N sin w) <= 1/(N sin w)
    ripple = 1.0 / (60 * abs(np.sin(w)))
    assert abs(_steady_estimate('phase') - 0.7) < 0.7 * ripple
    # the text's literal eps_{n-1}: off in phase by omega + arg p (~ omega/2) -> that cosine
    factor = np.cos(w + esc.bandpass_phase(w))
    assert 0.85 < factor < 0.95
    assert abs(_steady_estimate('one_step') - 0.7 * factor) < 0.7 * ripple


def test_regression_recovers_quadratic_gradient_with_noise_in_window():
    rng = np.random.default_rng(3)
    a = np.full(3, 0.1)
    sigma = 0.05                        # cost noise, 0.05 % of J
    est = esc.GradientEstimator(a, esc.PAPER_FREQUENCIES, window=20, method='regression')
    out = None
    for n in range(20):
        x = X1 * (1 + esc.perturbation(n, a, esc.PAPER_FREQUENCIES))
        out = est.update(n, cost(x, sigma, rng) / 100.0 - 1.0)
    assert out is not None
    # bound: Hessian leakage a * |H| ~ 0.1 * 3 through the band-passes, plus noise
    assert np.max(np.abs(out - G)) < 0.1


def test_demodulation_quadratic_error_is_the_texts_leakage():
    """Paper's method on the same cost: Kp and Ki channels leak (0.293 pi vs 0.313 pi)."""
    num, den = esc.bandpass_coefficients(esc.PAPER_FREQUENCIES[0])
    leak = abs(signal.freqz(num, den, worN=[esc.PAPER_FREQUENCIES[2]])[1][0])
    assert 0.5 < leak < 0.7
    a = np.full(3, 0.1)
    est = esc.GradientEstimator(a, esc.PAPER_FREQUENCIES, window=40)
    for n in range(120):
        out = est.update(n, cost(X1 * (1 + esc.perturbation(n, a, esc.PAPER_FREQUENCIES)))
                         / 100.0 - 1.0)
    assert abs(out[1] - G[1]) < 0.1                    # the isolated Kv channel
    assert abs(out[0] - G[0]) < leak * abs(G[2]) + 0.1  # Kp: within the Ki leakage


@pytest.mark.parametrize('method', esc.METHODS)
def test_esc_loop_converges_on_quadratic(method):
    s = esc.ExtremumSeeker(X1, method=method)
    for _ in range(500):
        s.tell(cost(s.next_parameters()))
    th_opt = -np.linalg.solve(H, G)
    j_opt = cost(X1 * (1 + th_opt))
    assert cost(s.x) - j_opt < 0.05 * (100.0 - j_opt)
    assert np.max(np.abs(s.x / X1 - 1 - th_opt)) < 0.05
    assert len(s.history) == 500 and s.history[-1].updated
    assert s.history[18].gradient is None and s.history[19].gradient is not None


def test_unstable_restores_last_good_and_shrinks_step():
    s = esc.ExtremumSeeker(X1, method='regression')
    for _ in range(25):
        s.tell(cost(s.next_parameters()))
    good = s.last_good.copy()            # the centre the last (stable) iteration ran at
    s.x = s.x * 1.5                      # pretend an update went too far
    rec = s.tell_unstable()
    assert not rec.stable and np.allclose(s.x, good) and s.alpha0 == 0.25
    assert np.allclose(s.next_parameters(), good)      # restart: unperturbed reference first


def test_bad_input():
    with pytest.raises(ValueError, match='multiple of 3'):
        esc.ExtremumSeeker([1.0, 2.0])
    with pytest.raises(ValueError, match='finite'):
        esc.ExtremumSeeker([1.0, np.nan, 1.0])
    s = esc.ExtremumSeeker(X1)
    with pytest.raises(ValueError, match='cost'):
        s.tell(np.nan)
    with pytest.raises(ValueError, match='window'):
        esc.GradientEstimator([0.1], [1.0], window=1)


# ---- D_k: the adaptive scale (flexbot_tuning.esc.AdaptiveScale)
OPT_T31 = np.array([10.3, 0.35, 0.125])          # Table 3.1's final J1 gains


def bowl(x):
    """A bowl with its minimum at Table 3.1's final gains (the tuner tests' fake servo)."""
    return 300.0 * (1.0 + 2.0 * np.sum(((x - OPT_T31) / X1) ** 2))


def falling(x):
    """A cost that keeps falling by a steady factor, J ~ prod x_i^-p_i (how the sim's arc costs
    behave around Table 3.1's gains, README)."""
    return 270.0 * np.prod((x / X1) ** -np.array([1.0, 1.6, 0.04]))


def run_seeker(f, iterations, **kw):
    s = esc.ExtremumSeeker(X1, **kw)
    for _ in range(iterations - 1):
        s.tell(f(s.next_parameters()))
    return s


def test_adaptive_scale_follows_a_steadily_falling_cost_farther():
    fixed = run_seeker(falling, 65, scaling='amplitude')
    adapt = run_seeker(falling, 65)                              # the default
    assert adapt.scaling == 'adaptive' and adapt.scale.c == adapt.scale.c_max
    # 19.2 vs 161 measured (the rule of one doubling per 20 updates on s_k: 114)
    assert falling(adapt.x) < 0.2 * falling(fixed.x)
    long = run_seeker(falling, 300)
    assert falling(long.x) < 0.3 * falling(run_seeker(falling, 300, scaling='amplitude').x)
    grew = [r for r in adapt.history if 'consistent over 5 updates' in r.note]
    assert len(grew) >= 4 and all(r.scale is not None for r in adapt.history[19:])
    # at most one doubling per span of 5 updates
    ups = [r.n for r in grew]
    assert min(np.diff(ups)) >= 5


def test_adaptive_scale_still_converges_in_a_bowl():
    j_opt = bowl(OPT_T31)
    for iterations, tol in ((65, None), (1000, 1e-3)):
        adapt = run_seeker(bowl, iterations)
        fixed = run_seeker(bowl, iterations, scaling='amplitude')
        assert bowl(adapt.x) <= bowl(fixed.x) + 1e-6 * j_opt or tol is not None
        if tol is not None:
            assert bowl(adapt.x) - j_opt < tol * j_opt
            np.testing.assert_allclose(adapt.x, OPT_T31, rtol=0.02)
            assert adapt.scale.c < 1.0                          # shrunk near the minimum
    # the same minimum, 5x as steep: the growth overshoots (787.8 after 65 iterations, c = 1:
    # 371.8; known, AdaptiveScale) but the measured rate brings c back and the run converges
    steep = run_seeker(lambda x: 300.0 * (1.0 + 10.0 * np.sum(((x - OPT_T31) / X1) ** 2)), 300)
    assert 300.0 * (1.0 + 10.0 * np.sum(((steep.x - OPT_T31) / X1) ** 2)) < 1.02 * 300.0
    assert steep.scale.c <= 1.0


def test_measured_descent_rate():
    """r_k of AdaptiveScale from the seeker's own iterations: on J ~ prod x^-p the ln-cost falls
    by p . u per unit ln-gain distance along the path's direction u; past a bowl's minimum the
    measured cost rises (r_k < 0) while the lagging gradient still points the old way."""
    p = np.array([1.0, 1.6, 0.04])
    s = run_seeker(falling, 40)
    P, M = s.scale.level, s.scale.span
    lnx = np.array([np.log(r.centre) for r in s.history[-(P + M):]])
    u = lnx[-P:].mean(axis=0) - lnx[:P].mean(axis=0)
    u /= np.linalg.norm(u)
    assert abs(s._descent_rate() - p @ u) < 0.1 * (p @ u)
    # a bowl crossed at a pinned large step (c = 8): the rate turns negative within 10 updates
    # of the centre's cost starting to rise, while the lagging gradient (20-30 iterations)
    # keeps the centre moving the old way for 10 more (measured: min at update 11, rate < 0 at
    # 19, the cost rising until 36)
    sc = esc.AdaptiveScale()
    sc.c = sc.c_min = 8.0                              # pinned: every change clamps to 8
    s = esc.ExtremumSeeker(X1, adaptive=sc)
    rates, costs = [], []
    for _ in range(60):
        s.tell(bowl(s.next_parameters()))
        if s.gradient is not None:
            rates.append(s._descent_rate())
            costs.append(bowl(s.x))
    rise = int(np.argmin(costs))                       # the centre's cost rises after this
    neg = next(k for k, r in enumerate(rates) if k > 2 and r < 0)
    assert min(rates[2:rise]) > 0.5 and 0 < neg - rise <= 10
    assert np.all(np.diff(costs[rise + 1:neg + 11]) > 0)
    # nothing to measure before level + span iterations since a restart
    s.tell_unstable()
    assert np.isnan(s._descent_rate())


def test_adaptive_scale_rule():
    d = np.array([1.0, 0.5, 0.0])
    sc = esc.AdaptiveScale(period=4, reversal_lag=2, span=2)
    assert [sc.update(d, 1.0, 1.0) for _ in range(3)] == [1.0, 1.0, 2.0]   # k >= span
    assert 'consistent over 2 updates' in sc.last_change
    assert sc.update(d, 1.0, 1.0) == 2.0                  # at most one doubling per span
    assert sc.update(d, 1.0, 1.0) == 4.0
    assert sc.update(d, 1.0, 0.6) == 2.0 and 'measured descent rate' in sc.last_change
    assert sc.update(d, 1.0, -0.1) == 1.0                 # the cost rose: halves again
    assert sc.update(d, 1.0, -0.1) == 1.0                 # but not below 1 on the rate
    assert sc.update(-d, 1.0, 1.0) == 0.5 and 'reversal' in sc.last_change
    sc.cut()
    assert sc.c == 0.25
    sc.reset()
    assert sc.c == 0.25 and sc.last_change == 'reset'
    # without a measured rate (nan) c never grows, however consistent the direction
    s0 = esc.AdaptiveScale(period=4, span=2)
    assert all(s0.update(d, 1.0) == 1.0 for _ in range(12))
    # a negative rate 'span' updates ago is no evidence of a steady descent
    s1 = esc.AdaptiveScale(period=4, span=2)
    assert [s1.update(d, 1.0, r) for r in (-5.0, -5.0, 1.0)] == [1.0, 1.0, 1.0]
    # the gradient's log-slope of N updates ago still holds growth back and halves c
    s2 = esc.AdaptiveScale(period=4)
    for k in range(5):
        s2.update(d, 1.0 if k < 4 else 0.4, 1.0)              # the log-slope fell to 0.4
    assert s2.c == 0.5 and 'log-slope' in s2.last_change
    s3 = esc.AdaptiveScale(period=2, c_max=4.0)
    for _ in range(20):
        s3.update(d, 1.0, 1.0)
    assert s3.c == 4.0
    for _ in range(20):
        s3.cut()
    assert s3.c == s3.c_min
    assert sc.update([np.nan, 0, 0], 1.0) == sc.c and sc.update([0, 0, 0], 1.0) == sc.c


def test_adaptive_scale_bad_input_and_unstable_reset():
    for kw, word in ((dict(period=1), 'period'), (dict(reversal_lag=0), 'reversal_lag'),
                     (dict(grow=1.0), 'grow'), (dict(c_min=2.0), 'c_min'),
                     (dict(level=0), 'level'), (dict(consistent=2.0), 'consistent'),
                     (dict(span=21), 'span'), (dict(span=0), 'span'),
                     (dict(rate_keep=-1.0), 'rate_keep'), (dict(rate_fall=np.nan), 'rate_fall')):
        with pytest.raises(ValueError, match=word):
            esc.AdaptiveScale(**kw)
    with pytest.raises(ValueError, match='scaling'):
        esc.ExtremumSeeker(X1, scaling='newton')
    with pytest.raises(ValueError, match='AdaptiveScale'):
        esc.ExtremumSeeker(X1, adaptive=object())
    s = run_seeker(falling, 65)
    assert s.scale.c > 1.0
    s.tell_unstable()
    assert s.scale.c == 1.0 and s.alpha0 == 0.25
