"""The black-box baselines (flexbot_tuning.baselines) against a fake servo with a known cost:
budget, first point x_1, penalties for refused / not-ok iterations, the summary's figures."""
import math

import numpy as np
import pytest

from flexbot_tuning import baselines as B
from flexbot_tuning.tuning_run import IterationData

X1 = np.array([10.0, 0.23, 0.1])
OPT = np.array([14.0, 0.35, 0.12])          # inside the box [x1/2, 2 x1]


class FakeServo:
    """A servo whose joint_1 cost is a quadratic in log-gains (minimum 50 at OPT); gains with
    Kv above ``refuse_kv`` are refused by set_gains, Kp above ``unstable_kp`` run 'unstable'."""

    def __init__(self, refuse_kv=math.inf, unstable_kp=math.inf):
        self.g = tuple(X1)
        self.refuse_kv, self.unstable_kp = refuse_kv, unstable_kp
        self.runs = 0

    def set_gains(self, gains):
        g = gains['joint_1']
        if g[1] > self.refuse_kv:
            return False, 'refused'
        self.g = tuple(g)
        return True, ''

    def run_iteration(self, return_signals=False):
        self.runs += 1
        if self.g[0] > self.unstable_kp:
            return IterationData('unstable', 'diverged')
        d = np.log(np.asarray(self.g) / OPT)
        c = 50.0 + 400.0 * float(d @ d)
        return IterationData('ok', '', self.runs, ('joint_1',), (c,), (c,), 1.0, 0.3)


def objective(servo, budget=40):
    return B.GainObjective(servo, ['joint_1'], X1, box=2.0, penalty=2.0, budget=budget)


@pytest.mark.parametrize('run', [lambda o: B.run_optuna_tpe(o, 0), lambda o: B.run_cmaes(o, 0),
                                 B.run_nelder_mead, lambda o: B.run_spsa(o, seed=0)])
def test_each_method_keeps_the_budget_starts_at_x1_and_improves(run):
    servo = FakeServo()
    res = run(objective(servo))
    s = res.summary()
    assert 1 <= s['iterations'] <= 40 and servo.runs == s['iterations']
    assert np.allclose(res.evaluations[0].gains, X1)
    j1 = 50.0 + 400.0 * float(np.log(X1 / OPT) @ np.log(X1 / OPT))
    assert s['first'] == pytest.approx(j1)
    assert s['best'] < s['first'] and s['final'] == s['best']     # the recommendation is run
    assert s['to_90'] is not None and 1 < s['to_90'] <= s['iterations']
    assert s['non_ok'] == s['refused'] == 0


def test_refused_and_unstable_iterations_cost_the_penalty_and_are_counted():
    servo = FakeServo(refuse_kv=0.3, unstable_kp=13.0)
    obj = objective(servo, budget=30)
    res = B.run_cmaes(obj, seed=1)
    s = res.summary()
    j1 = res.evaluations[0].performance
    bad = [e for e in res.evaluations if e.status != 'ok']
    assert bad, 'the box reaches the refused and unstable regions'
    assert all(e.cost == pytest.approx(2.0 * j1) and math.isnan(e.performance) for e in bad)
    assert s['refused'] == sum(e.status == 'refused' for e in bad)
    assert s['non_ok'] == sum(e.status == 'unstable' for e in bad)
    rec = np.asarray(s['recommended'])
    assert rec[1] <= 0.3 and rec[0] <= 13.0       # only gains that ran ok are recommended


def test_initial_gains_that_fail_are_an_error():
    with pytest.raises(RuntimeError, match='initial gains'):
        B.run_spsa(objective(FakeServo(unstable_kp=5.0)))
