"""The tuner's functional core (flexbot_tuning.tuning_run) against a fake servo: goal
validation, the run's phases, safety (never leave gains that did not run ok), restarts."""
import math

import numpy as np
import pytest
from flexbot_description.linearize import two_mass_parameters
from flexbot_description.params import load_robot_params

from flexbot_tuning import tuning_run as T

P = load_robot_params()
TM1 = two_mass_parameters(P, 'joint_1', P.posture('home'))
X1 = (10.0, 0.23, 0.1)
OPT = np.array([10.3, 0.35, 0.125])


class FakeServo:
    """A servo whose joint_1 cost is a quadratic bowl in relative gains; Kv above `kv_bad`
    comes back unstable; `restart_at` iteration: the servo forgets its task once."""

    def __init__(self, kv_bad=math.inf, refuse_kv=math.inf, restart_at=None, w=(1.0, 0.3),
                 spike_at=()):
        self.spike_at = set(spike_at)
        self.gains = {f'joint_{i}': (10.0, 0.2, 0.1) for i in range(1, 7)}
        self.gains['joint_1'] = X1
        self.mode = 'pid'
        self.task = None
        self.kv_bad, self.refuse_kv = kv_bad, refuse_kv
        self.restart_at = restart_at
        self.runs = []
        self.w = w
        self.log = []

    def get_gains(self):
        return dict(self.gains), self.mode

    def set_gains(self, gains):
        self.log.append(('set_gains', dict(gains)))
        for j, g in gains.items():
            if g[1] > self.refuse_kv:
                return False, f'{j} unstable per the two-mass model'
        self.gains.update(gains)
        return True, 'ok'

    def set_trajectory(self, task):
        if not task.startswith('arc:'):
            return False, f'unknown task {task!r}'
        self.task = task
        return True, 'loaded'

    def set_mode(self, mode):
        self.mode = mode
        return True, f'mode {mode}'

    def run_iteration(self, return_signals=False):
        if self.restart_at is not None and len(self.runs) == self.restart_at:
            self.restart_at = None
            self.task = None
            self.gains['joint_1'] = X1
        if self.task is None:
            return T.IterationData('', 'no task loaded', not_run=True)
        g = np.array(self.gains['joint_1'])
        self.runs.append(g.copy())
        if g[1] > self.kv_bad:
            return T.IterationData('unstable', 'diverged', len(self.runs))
        c1 = 300.0 * (1.0 + 2.0 * np.sum(((g - OPT) / np.array(X1)) ** 2))
        if len(self.runs) in self.spike_at:
            c1 *= 1000.0
        return T.IterationData('ok', '', len(self.runs), T.JOINT_NAMES,
                               (c1, 50, 40, 5, 1, 1), (c1 * 1.1, 60, 50, 6, 1, 1),
                               self.w[0], self.w[1])


def run_all(cfg, servo, cancel_at=None):
    run = T.EscTuning(cfg, servo, [TM1])
    run.start()
    while not run.done:
        if cancel_at is not None and len(run.history) >= cancel_at:
            return run, run.finish(cancelled=True)
        run.step()
    return run, run.finish()


def cfg(**kw):
    kw.setdefault('joints', ['joint_1'])
    return T.make_config(**kw)


def test_defaults_are_sec_3_7():
    c = cfg()
    assert c.task == 'arc:joint_1' and c.iterations == 65
    np.testing.assert_allclose(c.amplitudes, 0.1)
    np.testing.assert_allclose(c.frequencies / np.pi, [0.293, 0.467, 0.313])
    c2 = cfg(joints=['joint_1', 'joint_2'])
    assert c2.frequencies.size == 6 and len(set(np.round(c2.frequencies, 9))) == 6


@pytest.mark.parametrize('kw, words', [
    (dict(iterations=10), 'shorter than the gradient filter'),
    (dict(amplitudes=[0.0]), '(0, 1)'),
    (dict(amplitudes=[1.0]), '(0, 1)'),
    (dict(amplitudes=[0.1, 0.1]), '3 per joint'),
    (dict(frequencies=[0.3 * np.pi, 0.4 * np.pi, np.pi]), '(0, pi)'),
    (dict(frequencies=[0.3 * np.pi, 0.4 * np.pi, 0.0]), '(0, pi)'),
    (dict(frequencies=[0.3 * np.pi, 0.3 * np.pi, 0.47 * np.pi]), 'independent'),
    (dict(frequencies=[0.2 * np.pi, 0.4 * np.pi, 0.6 * np.pi]), 'independent'),
    (dict(joints=['joint_7']), 'unknown joint'),
    (dict(joints=['joint_1', 'joint_1']), 'twice'),
    (dict(joints=[]), 'no joints'),
    (dict(sigma_0=-0.1), 'sigma_0'),
    (dict(gamma=-1.0), 'gamma'),
    (dict(alpha_r=1.0), 'alpha_r'),
    (dict(b=0.0), 'b must'),
    (dict(w1=0.0, w2=0.0), 'both 0'),
    (dict(cost_side='tool'), 'cost_side'),
    (dict(mode='lqr'), 'mode'),
    (dict(on_unstable='panic'), 'on_unstable'),
    (dict(initial_gains=[('joint_2', 10, 0.2, 0.1)]), 'not a tuned joint'),
    (dict(initial_gains=[('joint_1', 10, float('nan'), 0.1)]), 'finite'),
])
def test_bad_goals(kw, words):
    with pytest.raises(T.TuneError, match=None) as e:
        cfg(**kw)
    assert words in str(e.value), str(e.value)


def test_a_run_lowers_the_cost_and_leaves_the_verified_final_gains():
    servo = FakeServo()
    run, s = run_all(cfg(iterations=40), servo)
    assert s.success and s.non_ok_iterations == 0
    perf = [h.performance for h in s.history]
    assert perf[-1] < 0.9 * perf[0]
    assert s.history[-1].kind == 'final'
    np.testing.assert_allclose(s.history[-1].gains, s.final)
    assert servo.gains['joint_1'] == pytest.approx(tuple(s.final))
    assert servo.runs[-1] == pytest.approx(s.final)
    # cost = performance + barrier, barrier from the automatic gamma = J(x_1)/10
    h0 = s.history[0]
    assert h0.barrier == pytest.approx(0.1 * h0.performance, rel=1e-6)
    assert all(h.cost == pytest.approx(h.performance + h.barrier) for h in s.history)
    assert all(h.tuner_time >= 0 for h in s.history)


def test_apply_final_false_restores_the_original_gains():
    servo = FakeServo()
    _, s = run_all(cfg(iterations=25, apply_final=False), servo)
    assert servo.gains['joint_1'] == X1 and 'original' in s.left_on_servo


def test_unstable_iterations_restore_the_last_good_gains_and_shrink_the_step():
    servo = FakeServo(kv_bad=0.245)          # the 10 % Kv perturbation crosses it
    run, s = run_all(cfg(iterations=30), servo)
    assert s.non_ok_iterations > 0
    bad = [i for i, h in enumerate(s.history) if h.status == 'unstable']
    # right after every unstable iteration the servo was given gains that had run ok
    for i in bad:
        sets = [x for x in servo.log if x[0] == 'set_gains']
        assert any(v[1]['joint_1'][1] <= 0.245 for v in sets)
    assert run.seeker.alpha0 < 0.5
    assert servo.gains['joint_1'][1] <= 0.245          # what it holds ran ok


def test_on_unstable_stop_ends_the_run_on_the_best_gains():
    servo = FakeServo(kv_bad=0.245)
    run, s = run_all(cfg(iterations=30, on_unstable='stop'), servo)
    assert s.success and 'stopped' in s.message
    assert s.history[-1].status == 'unstable'
    assert servo.gains['joint_1'] == pytest.approx(tuple(s.best))


def test_gains_the_servo_refuses_are_not_run():
    servo = FakeServo(refuse_kv=0.245)
    _, s = run_all(cfg(iterations=30), servo)
    assert any(h.status == 'refused' for h in s.history)
    assert s.non_ok_iterations == 0 and s.refused_steps > 0
    assert all(r[1] <= 0.245 for r in servo.runs)


def test_cancel_leaves_the_best_gains_that_ran_ok():
    servo = FakeServo()
    _, s = run_all(cfg(iterations=40), servo, cancel_at=7)
    assert not s.success and 'cancelled' in s.message and len(s.history) == 7
    k = int(np.nanargmin([h.cost for h in s.history]))
    np.testing.assert_allclose(s.best, s.history[k].gains)
    assert servo.gains['joint_1'] == pytest.approx(tuple(s.best))


def test_a_servo_that_restarts_gets_task_mode_and_gains_again():
    servo = FakeServo(restart_at=5)
    _, s = run_all(cfg(iterations=25), servo)
    assert s.success and len(s.history) == 25 and s.non_ok_iterations == 0
    assert len(servo.runs) == 25


def test_bad_task_and_unstable_initial_gains_change_nothing():
    servo = FakeServo()
    with pytest.raises(T.TuneError, match='refused the task'):
        T.EscTuning(cfg(task='circle'), servo, [TM1]).start()
    assert servo.gains['joint_1'] == X1 and servo.runs == []
    with pytest.raises(T.TuneError, match='barrier region|sampled'):
        T.EscTuning(cfg(initial_gains=[('joint_1', 10.0, 50.0, 0.1)]), servo, [TM1]).start()
    with pytest.raises(T.TuneError, match='barrier region'):
        T.EscTuning(cfg(sigma_0=100.0), servo, [TM1]).start()
    assert servo.gains['joint_1'] == X1 and servo.runs == []


def test_other_weights_recompute_the_cost_from_the_signals():
    n = 100
    rng = np.random.default_rng(0)
    s = {k: rng.normal(size=(n, 6)) for k in ('motor_position_ref', 'motor_position',
                                              'motor_velocity_ref', 'motor_velocity',
                                              'load_position_ref', 'load_position')}
    d = T.IterationData('ok', joint_cost=(1.0,) * 6, load_joint_cost=(1.0,) * 6, w1=1.0,
                        w2=0.3, signals=s)
    e = s['motor_position_ref'][:, 0] - s['motor_position'][:, 0]
    de = s['motor_velocity_ref'][:, 0] - s['motor_velocity'][:, 0]
    assert T.performance_cost(d, ['joint_1'], 'motor', 2.0, 0.5) == pytest.approx(
        2.0 * e @ e + 0.5 * de @ de)
    assert T.performance_cost(d, ['joint_1', 'joint_2'], 'motor', 1.0, 0.3) == 2.0
    el = (s['load_position_ref'][:, 0] - s['load_position'][:, 0]) * 145.0
    dl = np.gradient(el, d.sample_time)
    assert T.performance_cost(d, ['joint_1'], 'load', 1.0, 0.1, [145.0]) == pytest.approx(
        el @ el + 0.1 * dl @ dl)


def test_iterations_to_fraction():
    assert T.iterations_to_fraction([10, 9, 5, 6, 1, 2]) == 5
    assert T.iterations_to_fraction([10, 1, 9, 9]) == 2
    assert T.iterations_to_fraction([10, 11]) is None


def test_a_cost_spike_is_kept_out_of_the_gradient_and_steps_stay_small():
    servo = FakeServo(spike_at={12})
    run, s = run_all(cfg(iterations=45), servo)
    assert s.history[11].status == 'outlier' and s.non_ok_iterations == 1
    c = np.array([h.centre for h in s.history])
    steps = np.abs(np.diff(c, axis=0)) / c[:-1]
    assert steps.max() <= 0.1 + 1e-12
    assert s.history[-1].performance < s.history[0].performance


def test_the_scaling_reaches_the_seeker_and_is_reported():
    run, s = run_all(cfg(iterations=30), FakeServo())
    assert run.seeker.scaling == 'adaptive'
    assert all(math.isnan(h.scale) for h in s.history[:19])      # no update before the window
    assert all(1 / 64 <= h.scale <= 16 for h in s.history[19:-1])   # c_k of each update
    assert math.isnan(s.history[-1].scale)                       # the final iteration: none
    fixed = T.EscTuning(cfg(iterations=30), FakeServo(), [TM1], scaling='amplitude')
    fixed.start()
    fixed.step()
    assert fixed.seeker.scaling == 'amplitude' and fixed.seeker.scale is None
    servo = FakeServo()
    with pytest.raises(T.TuneError, match='scaling'):
        T.EscTuning(cfg(), servo, [TM1], scaling='newton')
    assert servo.log == []                                       # nothing sent


def test_perturbation_margin_reaches_the_step_rule():
    run = T.EscTuning(cfg(iterations=30), FakeServo(), [TM1])
    run.start()
    run.step()
    assert run.seeker.step_rule.margin is None                   # the default: off
    boxed = T.EscTuning(cfg(iterations=30), FakeServo(), [TM1], perturbation_margin=True)
    boxed.start()
    boxed.step()
    np.testing.assert_allclose(boxed.seeker.step_rule.margin,
                               boxed.x1 * boxed.cfg.amplitudes)
