"""ILC on a known discrete LTI loop: the convergence number predicts convergence and divergence."""
import control
import numpy as np
import pytest
from scipy.signal import lfilter

from flexbot_tuning.ilc import (ILC, LearningOperator, MeasuredFRF, QFilter, convergence_number,
                                nominal_plant)

DT = 0.5e-3
N = 3000
T = np.arange(N) * DT
R = 0.01 * np.exp(-((T - 0.5) / 0.08) ** 2)     # the error without learning, e_0 [rad]
# a closed position loop: 20 Hz, zeta 0.3, unit DC gain, ZOH (one sample of delay)
PLANT = control.c2d(control.tf([(2 * np.pi * 20) ** 2],
                               [1, 2 * 0.3 * 2 * np.pi * 20, (2 * np.pi * 20) ** 2]), DT, 'zoh')
B = np.concatenate([[0.0], np.ravel(PLANT.num[0][0])])
A = np.ravel(PLANT.den[0][0])
Q = QFilter(40.0, DT, 2)


def run(ilc, iterations):
    us = []
    for _ in range(iterations):
        us.append(ilc.u.copy())
        step = ilc.update(R - lfilter(B, A, ilc.u))          # e_j = e_0 - P u_j
        if step.status == 'diverged':
            break
    return us


def test_rho_below_one_converges_at_the_predicted_rate():
    L = LearningOperator(gain=0.5, lead=20)
    cn = convergence_number(PLANT, Q, L)
    assert cn.converges and cn.rho < 0.7
    assert convergence_number((B, A), Q, L).rho == pytest.approx(cn.rho, rel=1e-9)
    ilc = ILC(Q, L, n=N)
    us = run(ilc, 30)
    assert ilc.status == 'learning'
    norms = ilc.error_norms
    assert norms[-1] < 2e-3 * norms[0]
    # contraction of u_{j+1} - u_j = Q(1 - LP)(u_j - u_{j-1}) is bounded by rho
    d = [np.linalg.norm(us[i + 1] - us[i]) for i in range(len(us) - 1)]
    ratios = [d[i + 1] / d[i] for i in range(len(d) - 1) if d[i] > 1e-6 * d[0]]
    assert len(ratios) > 5 and max(ratios) <= cn.rho * 1.02
    # the best tested feedforward is the last one of a converging run
    assert np.array_equal(ilc.best_u, us[int(np.argmin(norms))])


def test_rho_above_one_diverges_and_is_detected():
    L = LearningOperator(gain=2.5, lead=10)       # |1 - 2.5 P| ~ 1.5 at low frequency
    cn = convergence_number(PLANT, Q, L)
    assert not cn.converges and cn.rho > 1.4
    u0 = 0.001 * np.sin(2 * np.pi * T)
    ilc = ILC(Q, L, u0=u0, divergence_factor=2.0)
    run(ilc, 20)
    assert ilc.status == 'diverged'
    assert ilc.iteration < 10
    assert np.array_equal(ilc.u, u0)
    assert 'original feedforward restored' in ilc.message
    with pytest.raises(RuntimeError, match='diverged'):
        ilc.update(np.zeros(N))


def test_growth_for_k_iterations_is_divergence():
    ilc = ILC(Q, LearningOperator(0.1), n=N, growth_iterations=3, divergence_factor=100.0)
    for k, scale in enumerate((1.0, 1.2, 1.44, 1.728)):
        step = ilc.update(scale * R)
    assert step.status == 'diverged' and step.iteration == 3
    assert np.array_equal(step.u_next, np.zeros(N))


def test_convergence_number_closed_form_for_a_static_plant():
    # P = p (static), L = gain: rho = max_w |Q(w)| |1 - gain p| = |1 - gain p| (|Q| -> 1 at w -> 0)
    p, g = 0.8, 0.5
    cn = convergence_number(([p], [1.0]), Q, LearningOperator(g))
    assert cn.rho == pytest.approx(abs(1 - g * p), rel=1e-3)
    # a measured FRF of the same plant gives the same number over its band
    f = np.linspace(0.1, 999.0, 500)
    cn2 = convergence_number(MeasuredFRF(f, np.full(f.size, p + 0j)), Q, LearningOperator(g))
    assert cn2.rho == pytest.approx(cn.rho, rel=1e-3)


def test_nominal_plant_poles_are_the_servo_loop_poles():
    from flexbot_description.linearize import TwoMass, closed_loop_poles
    tm = TwoMass(Jm=0.0038, Jl=48.0, N=145.0, kj=1.56e5, dj=300.0, dm=0.0021)
    P = nominal_plant(tm, 10.0, 0.23, 0.1, DT)
    ref = closed_loop_poles(tm, 10.0, 0.23, 0.1, DT)
    got = np.sort_complex(P.poles())
    assert got.size == ref.size
    assert np.allclose(got, ref, atol=1e-9)


def test_lead_shifts_the_error_forward():
    e = np.arange(10.0)
    assert np.array_equal(LearningOperator(2.0, lead=3).apply(e),
                          2.0 * np.concatenate([e[3:], np.zeros(3)]))


@pytest.mark.parametrize('make, match', [
    (lambda: QFilter(1500.0, DT), 'Nyquist'),
    (lambda: QFilter(float('nan'), DT), 'cutoff'),
    (lambda: LearningOperator(float('inf')), 'gain'),
    (lambda: LearningOperator(1.0, lead=-1), 'lead'),
    (lambda: LearningOperator(1.0, a=(1.0, -1.5)), 'stable'),
    (lambda: ILC(Q, LearningOperator(1.0)), 'u0 or the number of samples'),
    (lambda: ILC(Q, LearningOperator(1.0), u0=np.array([0.0, np.nan] * 20)), 'non-finite'),
    (lambda: ILC(Q, LearningOperator(1.0), n=N).update(np.zeros(N - 1)), 'expected 3000'),
    (lambda: convergence_number(control.tf([1], [1, 1]), Q, LearningOperator(1.0)), 'discrete'),
])
def test_bad_input(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_memory_of_an_ilc_does_not_grow_with_its_iterations():
    """Issue 15 item 5: the shaper's ILC on the square (24,000 samples, three joints) kept a
    copy of every tested feedforward for best_u; only the best is needed.  The memory an ILC
    holds after 30 updates is that after 3 (within two feedforwards), and best_u is still the
    tested u with the smallest error (the first of equal ones)."""
    import gc
    import tracemalloc
    L = LearningOperator(gain=0.5, lead=20)
    tracemalloc.start()
    try:
        held = []
        for iterations in (3, 30):
            gc.collect()
            before = tracemalloc.get_traced_memory()[0]
            ilc = ILC(Q, L, n=N)
            us = run(ilc, iterations)
            del us
            gc.collect()
            held.append(tracemalloc.get_traced_memory()[0] - before)
            del ilc
    finally:
        tracemalloc.stop()
    assert held[1] - held[0] < 2 * N * 8, f'an ILC holds {held} bytes after 3 / 30 updates'
    ilc = ILC(Q, L, n=N)
    tested, norms = [], []
    for e in (R, 0.5 * R, 0.5 * R, 2.0 * R):
        tested.append(ilc.u.copy())
        norms.append(ilc.update(e).error_norm)
    assert np.array_equal(ilc.best_u, tested[1])
