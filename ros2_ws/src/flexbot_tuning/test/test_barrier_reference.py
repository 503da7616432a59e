"""The barrier of eq 3.13 (value, maximiser, gradient, pole checks) against a verbatim copy of
its implementation before the speed-up of issue 12 item 7 (flexbot_tuning/barrier.py at commit
cb097ce, functions renamed ref_*): the polynomials computed once per evaluation, the plant's
once per model, the closed-loop poles shared by the pole check and the evaluation, a few points
cached, and np.polyval's Horner steps inlined must give the same bits, since the tuner's whole
history (gains, costs, step sizes) follows from them."""
import numpy as np
import pytest
from flexbot_description.linearize import two_mass_parameters
from flexbot_description.params import load_robot_params
from scipy import optimize

from flexbot_tuning.barrier import (BarrierResult, Barrier, _characteristic, _gains, _polyval,
                                    _positive, as_two_mass, barrier_313,
                                    characteristic_polynomial, closed_loop_poles,
                                    controller_numerator, open_loop, open_loop_gain_derivative,
                                    plant_polynomials)

P = load_robot_params()
MODELS = [two_mass_parameters(P, f'joint_{j}', P.posture('home')) for j in range(1, 7)]


# ---------------------------------------------------------------- the reference, verbatim

def ref_characteristic_polynomial(tm, gains) -> np.ndarray:
    """s^2 alpha(s) + beta(s) C_num(s): its roots are the closed-loop poles (eq 3.10)."""
    beta, alpha = plant_polynomials(tm)
    return np.polyadd(np.polymul(alpha, [1.0, 0.0, 0.0]),
                      np.polymul(beta, controller_numerator(gains)))


def ref_closed_loop_poles(tm, gains) -> np.ndarray:
    """Closed-loop poles of the continuous loop (roots of :func:`characteristic_polynomial`)."""
    return np.roots(ref_characteristic_polynomial(tm, gains))


def ref_open_loop(tm, gains, s) -> np.ndarray:
    """L(s) = G_dmu(s) C_num(s) / s^2 at complex ``s`` (vectorised)."""
    beta, alpha = plant_polynomials(tm)
    s = np.asarray(s, dtype=complex)
    return np.polyval(beta, s) / np.polyval(alpha, s) * np.polyval(
        controller_numerator(gains), s) / s ** 2


def ref_search_grid(tm, gains, sigma0, points):
    beta, alpha = plant_polynomials(tm)
    roots = np.concatenate([np.roots(alpha), np.roots(beta), ref_closed_loop_poles(tm, gains),
                            np.roots(controller_numerator(gains)) if gains[1] > 0 else []])
    scale = max(np.max(np.abs(roots)) if roots.size else 1.0, sigma0, 1.0)
    lo = min(1e-3, 1e-3 * sigma0)
    return np.concatenate([[0.0], np.geomspace(lo, 10.0 * scale, int(points))])


def ref_barrier_313(tm, gains, sigma0: float, gamma: float = 1.0,
                points: int = 4000) -> BarrierResult:
    """Eq 3.13 for one joint, with its maximiser and analytic gradient (see module docstring).

    Returns value +inf (gradient nan) when a closed-loop pole has Re >= -sigma_0."""
    tm = as_two_mass(tm)
    g = _gains(gains)
    sigma0 = _positive(sigma0, 'sigma0')
    gamma = _positive(gamma, 'gamma')
    if int(points) != points or points < 10:
        raise ValueError(f'points must be an integer >= 10, got {points!r}')
    worst = float(np.max(ref_closed_loop_poles(tm, g).real))
    if worst >= -sigma0:
        return BarrierResult(np.inf, np.nan, np.full(3, np.nan), worst)

    def f(om):        # -(1 / |1 + L|^2), to minimise
        return -1.0 / np.abs(1.0 + ref_open_loop(tm, g, -sigma0 + 1j * om)) ** 2

    om = ref_search_grid(tm, g, sigma0, points)
    vals = f(om)
    # interior local maxima of 1/|1+L|^2 (and omega = 0, a maximum by symmetry when it beats its
    # neighbour); L is strictly proper, so 1/|1+L|^2 -> 1 as omega -> inf: that limit is the
    # floor gamma of eq 3.13, independent of the gains (gradient 0)
    peaks = [0] if vals[0] <= vals[1] else []
    peaks += list(np.flatnonzero((vals[1:-1] <= vals[:-2]) & (vals[1:-1] <= vals[2:])) + 1)
    best_om, best_v = np.inf, -1.0
    for k in peaks:
        lo, hi = om[max(k - 1, 0)], om[k + 1]
        res = optimize.minimize_scalar(f, bounds=(lo, hi), method='bounded',
                                       options={'xatol': 1e-12 * max(hi, 1.0)})
        cand = (float(res.x), float(res.fun)) if res.fun < vals[k] else (om[k], vals[k])
        if k == 0 and vals[0] <= res.fun:
            cand = (0.0, float(vals[0]))
        if cand[1] < best_v:
            best_om, best_v = cand
    if best_v >= -1.0:          # no finite peak above the asymptote
        return BarrierResult(gamma, np.inf, np.zeros(3), worst)
    s = -sigma0 + 1j * best_om
    w1 = 1.0 + ref_open_loop(tm, g, s)
    w = np.array([w1.real, w1.imag])
    dL = open_loop_gain_derivative(tm, g, s)
    dw = np.stack([dL.real, dL.imag], axis=1)       # (3, 2): rows Kp, Kv, Ki
    grad = gamma * dw @ (-2.0 * w) / (w @ w) ** 2    # eq 3.15
    return BarrierResult(float(gamma * -best_v), float(best_om), grad, worst)


# ---------------------------------------------------------------- the comparison

def same(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def same_result(r, ref):
    assert isinstance(r, BarrierResult)
    for f in ('value', 'omega', 'gradient', 'max_real_part'):
        assert same(getattr(r, f), getattr(ref, f)), (f, getattr(r, f), getattr(ref, f))


def random_gains(rng, n):
    """Around Table 3.1's gains and far from them (stable and not, Kv = 0 too)."""
    g = np.exp(rng.uniform(np.log([1.0, 1e-3, 1e-3]), np.log([300.0, 5.0, 10.0]), (n, 3)))
    g[::7, 1] = 0.0
    return g


def test_polyval_is_numpys_bit_for_bit():
    rng = np.random.default_rng(1)
    for _ in range(200):
        p = rng.standard_normal(rng.integers(1, 7)) * 10.0 ** rng.uniform(-6, 6)
        s = np.asarray(complex(*rng.standard_normal(2) * 10.0 ** rng.uniform(-3, 4)))
        assert same(_polyval(p, s), np.polyval(p, s))
        grid = -rng.uniform(0, 5) + 1j * np.geomspace(1e-3, 1e4, 50)
        assert same(_polyval(p, grid), np.polyval(p, grid))


@pytest.mark.parametrize('j', range(6))
def test_polynomials_poles_and_open_loop_are_the_same_bits(j):
    tm = MODELS[j]
    rng = np.random.default_rng(10 + j)
    beta, alpha = plant_polynomials(tm)
    for g in random_gains(rng, 40):
        assert same(characteristic_polynomial(tm, g), ref_characteristic_polynomial(tm, g))
        cnum = controller_numerator(g)
        fast = _characteristic(beta, alpha, cnum, np.polymul(alpha, [1.0, 0.0, 0.0]))
        assert same(fast, ref_characteristic_polynomial(tm, g))
        assert same(closed_loop_poles(tm, g), ref_closed_loop_poles(tm, g))
        s = -0.7 + 1j * np.geomspace(1e-2, 1e4, 30)
        assert same(open_loop(tm, g, s), ref_open_loop(tm, g, s))
        assert same(open_loop(tm, g, s[3]), ref_open_loop(tm, g, s[3]))


@pytest.mark.parametrize('j', range(6))
def test_barrier_313_is_the_same_bits(j):
    tm = MODELS[j]
    rng = np.random.default_rng(20 + j)
    for g in random_gains(rng, 12):
        worst = float(np.max(ref_closed_loop_poles(tm, g).real))
        for sigma0 in (0.5 * -worst if worst < 0 else 0.3, 1e-9, 2.0):
            for points in (600, 50):
                same_result(barrier_313(tm, g, sigma0, 3.7, points),
                            ref_barrier_313(tm, g, sigma0, 3.7, points))


def test_barrier_object_caches_give_the_same_bits_in_any_order():
    """Points revisited after others (the tuner's centre, its perturbed points, the step's
    candidates), more points than the caches hold, two joints."""
    models = [MODELS[0], MODELS[3]]
    sigma0, gamma = np.array([0.4, 0.9]), np.array([12.5, 0.3])
    bar = Barrier(models, sigma0, gamma, points=600)
    rng = np.random.default_rng(5)
    x0 = np.array([10.0, 0.23, 0.1, 8.0, 0.1, 0.2])
    pts = [x0 * (1.0 + 0.1 * rng.standard_normal(6)) for _ in range(12)]
    order = [0, 1, 0, 2, 3, 0, 4, 5, 6, 1, 7, 8, 9, 10, 2, 11, 0, 11, 11, 3] * 3
    for k in order:
        x = pts[k]
        ok = bar.continuous_ok(x)
        refs = [ref_barrier_313(m, g, s, c, points=600) for m, g, s, c in
                zip(models, x.reshape(-1, 3), sigma0, gamma)]
        worst = [float(np.max(ref_closed_loop_poles(m, g).real))
                 for m, g in zip(models, x.reshape(-1, 3))]
        assert ok[0] == all(w < -s for w, s in zip(worst, sigma0))
        for r, ref in zip(bar.results(x), refs):
            same_result(r, ref)
        assert same(bar.value(x), float(sum(r.value for r in refs)))
        assert same(bar.gradient(x), np.concatenate([r.gradient for r in refs]))


def test_pole_check_messages_and_errors_as_before():
    bar = Barrier([MODELS[0]], 5.0, 1.0, points=100)
    ok, why = bar.continuous_ok(np.array([10.0, 0.23, 0.1]))
    worst = float(np.max(ref_closed_loop_poles(MODELS[0], [10.0, 0.23, 0.1]).real))
    assert not ok and why == (f'joint 0: closed-loop pole real part {worst:.4g} 1/s is not '
                              f'left of -sigma_0 = {-5.0:.4g}')
    for bad in ([10.0, -0.23, 0.1], [np.nan, 0.23, 0.1]):
        ok, why = bar.continuous_ok(np.array(bad))
        with pytest.raises(ValueError) as info:
            ref_closed_loop_poles(MODELS[0], bad)
        assert not ok and why == str(info.value)
        with pytest.raises(ValueError, match='gains must be finite and >= 0'):
            bar.results(np.array(bad))
