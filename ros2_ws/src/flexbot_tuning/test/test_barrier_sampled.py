"""The barrier's fast sampled check (one 6x6 eigenvalue problem on a cached ZOH plant) against
the python-control route of flexbot_description.linearize, and the Barrier's result cache."""
import numpy as np
import pytest
from flexbot_description.linearize import closed_loop_poles, stability_report, two_mass_parameters
from flexbot_description.params import load_robot_params

from flexbot_tuning.barrier import Barrier, sampled_pole_modulus

P = load_robot_params()


@pytest.mark.parametrize('joint', [f'joint_{j}' for j in range(1, 7)])
def test_fast_sampled_modulus_equals_the_linearize_poles(joint):
    tm = two_mass_parameters(P, joint, P.posture('home'))
    rng = np.random.default_rng(7)
    for _ in range(25):
        g = np.exp(rng.uniform(np.log([1.0, 1e-3, 1e-3]), np.log([100.0, 2.0, 5.0])))
        ref = np.max(np.abs(closed_loop_poles(tm, *g, dt=5e-4)))
        assert sampled_pole_modulus(tm, g) == pytest.approx(ref, abs=1e-9)


def test_barrier_sampled_ok_agrees_with_stability_report():
    tm = two_mass_parameters(P, 'joint_1', P.posture('home'))
    bar = Barrier([tm], 0.2, 1.0)
    for g in ([10.0, 0.23, 0.1], [10.0, 5.0, 0.1], [300.0, 0.23, 0.1], [10.0, 0.0, 0.1]):
        ok = stability_report(tm, *g, dt=5e-4, velocity='difference')[0]
        assert bar.sampled_ok(np.array(g))[0] == ok, g


def test_results_are_cached_for_the_same_point_only():
    tm = two_mass_parameters(P, 'joint_1', P.posture('home'))
    bar = Barrier([tm], 0.2, 1.0, points=500)
    x = np.array([10.0, 0.23, 0.1])
    a = bar.results(x)
    assert bar.results(x.copy())[0] is a[0]
    assert bar.results(x * 1.01)[0] is not a[0]
    with pytest.raises(ValueError, match='points'):
        Barrier([tm], 0.2, 1.0, points=3)
