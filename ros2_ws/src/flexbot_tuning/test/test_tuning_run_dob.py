"""The tuner's dob mode (flexbot_tuning.tuning_run with mode 'dob') against a fake servo that
keeps C (its cascade) and C_t apart as the real one does: the order of the configuring calls,
the barrier of eq 4.7, restoring, and the step tree's cuts."""
import math

import numpy as np
import pytest
from flexbot_description.linearize import two_mass_parameters
from flexbot_description.params import load_robot_params

from flexbot_tuning import tuning_run as T
from flexbot_tuning.dob_barrier import DobBarrier

P = load_robot_params()
TM4 = two_mass_parameters(P, 'joint_4', P.posture('home'))
C4 = (20.0, 0.056, 0.2)


class FakeDobServo:
    """servo/get_gains returns C_t in dob mode, the cascade otherwise; set_mode dob makes
    C_t = C; set_gains changes C_t in dob mode and the cascade otherwise.  joint_4's cost is a
    bowl in C_t (dob) or the cascade (pid) around ``opt``."""

    def __init__(self, opt=(24.0, 0.07, 0.24), mode='pid', cascade=(15.0, 0.05, 0.1),
                 ct=None, restart_at=None):
        self.restart_at = restart_at
        self.cascade = {f'joint_{i}': (10.0, 0.2, 0.1) for i in range(1, 7)}
        self.cascade['joint_4'] = cascade
        self.ct = None
        self.mode = mode
        if mode == 'dob':
            self.ct = dict(self.cascade)
            self.ct['joint_4'] = ct or cascade
        self.task = None
        self.opt = np.array(opt)
        self.calls = []
        self.runs = []

    def get_gains(self):
        return dict(self.ct if self.mode == 'dob' else self.cascade), self.mode

    def set_gains(self, gains):
        self.calls.append(('set_gains', self.mode, dict(gains)))
        if self.mode == 'dob':
            for g in gains.values():
                if not g[1] > 0:
                    return False, 'DOB refused: C_t^-1 improper'
            self.ct.update(gains)
        else:
            self.cascade.update(gains)
        return True, 'ok'

    def set_trajectory(self, task):
        self.task = task
        return True, 'loaded'

    def set_mode(self, mode):
        self.calls.append(('set_mode', mode))
        self.mode = mode
        self.ct = dict(self.cascade) if mode == 'dob' else None
        return True, f'mode {mode}'

    def run_iteration(self, return_signals=False):
        if self.restart_at is not None and len(self.runs) == self.restart_at:
            self.restart_at = None          # a restarted servo: preset gains, pid, no task
            self.cascade['joint_4'] = (15.0, 0.05, 0.1)
            self.mode, self.ct, self.task = 'pid', None, None
        if self.task is None:
            return T.IterationData('', 'no task loaded', not_run=True)
        g = np.array((self.ct if self.mode == 'dob' else self.cascade)['joint_4'])
        self.runs.append((self.mode, self.cascade['joint_4'], tuple(g)))
        c = 200.0 * (1.0 + 2.0 * np.sum(((g - self.opt) / np.array(C4)) ** 2))
        return T.IterationData('ok', '', len(self.runs), T.JOINT_NAMES,
                               (1, 1, 1, c, 1, 1), (1, 1, 1, c, 1, 1), 1.0, 0.3)


def cfg(**kw):
    kw.setdefault('joints', ['joint_4'])
    kw.setdefault('mode', 'dob')
    kw.setdefault('initial_gains', [('joint_4',) + C4])
    kw.setdefault('window', 6)
    return T.make_config(**kw)


def run_all(c, servo):
    run = T.EscTuning(c, servo, [TM4])
    run.start()
    while not run.done:
        run.step()
    return run, run.finish()


def test_dob_mode_sets_c_then_switches_then_tunes_c_t_only():
    servo = FakeDobServo()
    run, s = run_all(cfg(iterations=30), servo)
    assert s.success and s.non_ok_iterations == 0
    # C = x_1 sent in pid mode, then dob (C_t = C), then C_t
    assert servo.calls[:4] == [('set_mode', 'pid'), ('set_gains', 'pid', {'joint_4': C4}),
                               ('set_mode', 'dob'), ('set_gains', 'dob', {'joint_4': C4})]
    assert all(c[1] == 'dob' for c in servo.calls[4:] if c[0] == 'set_gains')
    # every iteration ran in dob mode with C fixed at x_1, C_t = the gains the tuner reports
    assert all(m == 'dob' and casc == C4 for m, casc, _ in servo.runs)
    np.testing.assert_allclose([r[2] for r in servo.runs], [h.gains for h in s.history])
    # the barrier is eq 4.7's, at a tenth of J(x_1) at the start
    assert isinstance(run.barrier, DobBarrier) and s.sigma0 is None
    h0 = s.history[0]
    assert h0.barrier == pytest.approx(0.1 * h0.performance, rel=1e-6)
    assert all(0 < h.small_gain < 1 for h in s.history)
    assert s.history[-1].performance < s.history[0].performance
    assert servo.mode == 'dob' and servo.ct['joint_4'] == pytest.approx(tuple(s.final))
    assert servo.cascade['joint_4'] == C4


def test_the_default_initial_c_t_is_the_servos_cascade():
    servo = FakeDobServo(cascade=C4)
    run = T.EscTuning(cfg(initial_gains=None, iterations=10), servo, [TM4])
    run.start()
    np.testing.assert_allclose(run.x1, C4)


def test_apply_final_false_restores_cascade_and_mode():
    servo = FakeDobServo(cascade=(15.0, 0.05, 0.1))
    run_all(cfg(iterations=12, apply_final=False), servo)
    assert servo.mode == 'pid' and servo.cascade['joint_4'] == (15.0, 0.05, 0.1)


def test_a_servo_in_dob_mode_gets_its_c_and_c_t_back():
    servo = FakeDobServo(mode='dob', cascade=(15.0, 0.05, 0.1), ct=(30.0, 0.09, 0.3))
    run_all(cfg(iterations=12, apply_final=False), servo)
    assert servo.mode == 'dob'
    assert servo.cascade['joint_4'] == (15.0, 0.05, 0.1)
    assert servo.ct['joint_4'] == (30.0, 0.09, 0.3)


def test_sigma_0_is_refused_in_dob_mode():
    with pytest.raises(T.TuneError, match='eq 4.7'):
        cfg(sigma_0=1.0)
    assert cfg(sigma_0=1.0, mode='pid').sigma0 == 1.0


def test_a_c_that_does_not_stabilise_or_an_improper_c_t_changes_nothing():
    servo = FakeDobServo()
    before = (dict(servo.cascade), servo.mode)
    with pytest.raises(T.TuneError, match='DOB framework does not apply'):
        T.EscTuning(cfg(initial_gains=[('joint_4', 20.0, 50.0, 0.2)]), servo, [TM4]).start()
    assert (servo.cascade, servo.mode) == before and servo.calls == [] and servo.runs == []


def test_where_eq_4_7_fails_at_c_t_equal_c_the_run_has_no_barrier_and_says_so():
    """J1 at home with Table 3.1's gains: m = 2.32 (2.45 sampled) at C_t = C (eq 4.7 is only
    sufficient); the same for J4 with Kv 0.02.  The run goes on with B = 0 and the servo's
    admission rule."""
    tm1 = two_mass_parameters(P, 'joint_1', P.posture('home'))
    b = DobBarrier([tm1], (10.0, 0.23, 0.1))
    m = b.margin(0, (10.0, 0.23, 0.1))
    assert (m.continuous, m.sampled) == pytest.approx((2.32, 2.45), abs=0.01)
    servo = FakeDobServo(opt=(20.0, 0.03, 0.2))
    run, s = run_all(cfg(iterations=14, initial_gains=[('joint_4', 20.0, 0.02, 0.2)]), servo)
    assert run.dob_barrier == 'admission' and not run.barrier.guarantee
    assert all(h.barrier == 0.0 and h.small_gain >= 1.0 for h in s.history[:1])
    assert all(h.barrier == 0.0 for h in s.history)
    assert "dob barrier: none, the servo's admission only" in s.message
    assert s.non_ok_iterations == 0 and all(m == 'dob' for m, _, _ in servo.runs)
    run2, s2 = run_all(cfg(iterations=14), FakeDobServo())
    assert run2.dob_barrier == 'eq 4.7' and 'dob barrier: eq 4.7' in s2.message


def test_a_cost_that_pulls_kv_t_below_eq_4_8s_bound_is_held_off_by_the_barrier():
    """The optimum at Kv_t = 0.005 lies outside eq 4.7 (the bound is ~0.0213 at Kp 20, Ki 0.2):
    Kv_t goes down until the barrier's gradient balances the cost's; no C_t with m >= 1 is
    ever run, and the cumulative refused-step count is the tree's reductions plus the
    perturbed points not run."""
    servo = FakeDobServo(opt=(20.0, 0.005, 0.2))
    run, s = run_all(cfg(iterations=60, alpha_0=2.0), servo)
    assert s.non_ok_iterations == 0
    m = [max(run.barrier.margins(r[2])) for r in servo.runs]
    assert max(m) < 1
    kv = np.array([h.centre[1] for h in s.history])
    assert kv[-1] < 0.8 * C4[1] and kv.min() > 0.0213
    assert s.history[-1].barrier > 1.5 * s.history[0].barrier
    refused_runs = [h for h in s.history if h.status == 'refused']
    assert s.refused_steps == sum(max(h.step_exponent, 0) for h in s.history) + len(refused_runs)


def test_a_servo_that_restarts_gets_c_dob_and_c_t_again():
    servo = FakeDobServo(restart_at=7)
    run, s = run_all(cfg(iterations=14), servo)
    assert s.success and len(servo.runs) == 14 and s.non_ok_iterations == 0
    assert all(m == 'dob' and casc == C4 for m, casc, _ in servo.runs)
    np.testing.assert_allclose([r[2] for r in servo.runs], [h.gains for h in s.history])
