"""Stepsize tree (eq 3.16, Fig 3.4's role): never returns destabilising gains."""
import numpy as np
import pytest
from flexbot_description.linearize import stability_report, two_mass_parameters
from flexbot_description.params import load_robot_params
from flexbot_sim.truth import load_truth_params      # tests may read the truth (DESIGN sec 7)

from flexbot_tuning import stepsize as S
from flexbot_tuning.barrier import Barrier, as_two_mass, closed_loop_poles

TABLE_3_1 = np.array([[10, 0.23, 0.1], [10, 0.2, 0.1], [10, 0.0507, 0.01],
                      [20, 0.056, 0.2], [15, 0.002, 0.002], [20, 0.004, 0.004]])


@pytest.fixture(scope='module')
def models():
    """Two-mass joints at the identification posture: flexbot_sim's truth file
    (config/m16ib20_truth.yaml, formerly m16ib20.yaml) and the nominal one, 12 models."""
    return [as_two_mass(two_mass_parameters(p, j))
            for p in (load_truth_params(), load_robot_params()) for j in range(6)]


def test_eq_3_16():
    assert S.step_size(0.5, 0.5, 3) == 0.0625
    with pytest.raises(ValueError, match='alpha_r'):
        S.step_size(0.5, 1.5, 1)


def test_random_steps_never_destabilise(models):
    rng = np.random.default_rng(7)
    accepted = refused = 0
    reduced = 0
    for case in range(72):
        j = case % 6
        tm = models[case % 12]
        x = TABLE_3_1[j] * np.exp(rng.uniform(-0.3, 0.3, 3))
        worst = closed_loop_poles(tm, x).real.max()
        if worst >= 0 or not stability_report(tm, *x, dt=5e-4)[0]:
            continue
        s0 = 0.5 * -worst
        rule = S.StepSizeRule(Barrier([tm], s0, 1.0), n_max=4)
        # scaled directions: steps of about x, or of tens of x
        d = x * rng.normal(0, 3.0, 3) * rng.choice([1.0, 100.0])
        dec = rule(x, d, 0.5, 0.5)
        if dec.accepted:
            accepted += 1
            reduced += dec.n > 0
            assert np.all(dec.x > 0)
            assert closed_loop_poles(tm, dec.x).real.max() < -s0
            assert stability_report(tm, *dec.x, dt=5e-4, velocity='difference')[0]
            np.testing.assert_allclose(dec.x, x - 0.5 * 0.5 ** dec.n * d)
        else:
            refused += 1
            assert np.array_equal(dec.x, x) and dec.alpha == 0.0
    assert accepted > 20 and reduced > 5 and refused > 5      # every branch of the tree ran


def test_decrease_check_and_max_step(models):
    tm = models[0]
    x = TABLE_3_1[0].astype(float)
    rule = S.StepSizeRule(Barrier([tm], 0.2, 1.0), require_decrease=True,
                          max_relative_step=0.05)
    d = x * np.array([1.0, -1.0, 0.5])
    dec = rule(x, d, 0.5, 0.5, predict=lambda xn: float(np.sum((xn / x - 1) ** 2)))
    # predicted objective rises for any step from its minimum at x: refused
    assert not dec.accepted and 'refused' in dec.reason
    dec = rule(x, d, 0.5, 0.5, predict=lambda xn: float(np.sum(xn / x)))
    assert dec.accepted and np.max(np.abs(dec.x / x - 1)) <= 0.05


def test_margin_keeps_the_perturbation_box_inside():
    """J1 (nominal model, home) with sigma_0 from Table 3.1's gains: Kv doubled and Ki not puts
    the slow pole (~ -Ki/Kv) just inside -sigma_0 at the centre but outside at the perturbation's
    corner (Kv + 10 %, Ki - 10 % of x_1); seen on the sim with the faster adaptive D_k."""
    from flexbot_tuning.barrier import choose_barrier_parameters
    p = load_robot_params()
    tm = two_mass_parameters(p, 'joint_1', p.posture('home'))
    x1 = TABLE_3_1[0].astype(float)
    s0, gam = choose_barrier_parameters(tm, x1, 270.665)
    bar = Barrier([tm], s0, gam)
    x = np.array([15.0, 0.40, 0.11])
    target = np.array([16.7, 0.5028, 0.1146])           # the sim run's final centre
    assert closed_loop_poles(tm, target).real.max() < -s0
    corner = target + np.array([0.0, 1.0, -1.0]) * 0.1 * x1
    assert closed_loop_poles(tm, corner).real.max() > -s0
    d = (x - target) / 0.5                               # alpha_0 0.5 lands on target
    plain = S.StepSizeRule(bar)(x, d, 0.5, 0.5)
    assert plain.accepted and plain.n == 0               # the centre alone passes
    boxed = S.StepSizeRule(bar, margin=0.1 * x1)
    dec = boxed(x, d, 0.5, 0.5)
    assert dec.accepted and dec.n > 0 and '[3]' in dec.cuts
    for c in boxed._corners(dec.x):
        assert closed_loop_poles(tm, c).real.max() < -s0
    with pytest.raises(ValueError, match='margin'):
        S.StepSizeRule(bar, margin=[0.1, 0.2])
    with pytest.raises(ValueError, match='margin'):
        S.StepSizeRule(bar, margin=-1.0)
