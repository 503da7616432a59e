"""The servo's DOB admission check (flexbot_control.dob_check) and ServoCore's refusals of
set_mode dob / set_gains in DOB mode: C_t^-1 unstable or improper, Q violating eq 4.6, bad
input; nothing changes on a refusal."""
import control
import numpy as np
import pytest

from flexbot_control.cascade import TABLE_3_1_INITIAL
from flexbot_control.dob_check import (check_dob_admissible, ct_zeros, q_bandwidth_hz,
                                       q_condition)
from flexbot_control.servo_core import ServoCore
from flexbot_description.linearize import TwoMass, two_mass_parameters, two_mass_tf
from flexbot_description.model import build_model
from flexbot_description.params import load_robot_params

DT = 5e-4


@pytest.fixture(scope='module')
def nominal():
    p = load_robot_params()
    return p, build_model(p)


def gains(**override):
    g = {k: v.copy() for k, v in TABLE_3_1_INITIAL.items()}
    for key, (j, v) in override.items():
        g[key][j] = v
    return g


def test_ct_zeros_are_minus_kp_and_minus_ki_over_kv():
    np.testing.assert_allclose(sorted(ct_zeros(20.0, 0.056, 0.2)), sorted([-20.0, -0.2 / 0.056]))
    assert ct_zeros(0.0, 0.056, 0.0).size == 0          # both integrators cancelled
    # the same zeros as the numerator of eq 4.10
    num = [0.3, 0.3 * 7.0 + 2.0, 7.0 * 2.0]
    np.testing.assert_allclose(sorted(np.roots(num)), sorted(ct_zeros(7.0, 0.3, 2.0)))


def test_sampled_ct_is_minimum_phase_for_every_admissible_gain():
    """The Jury argument of the module docstring, checked on the servo's position-form PID."""
    rng = np.random.default_rng(1)
    for _ in range(500):
        kp, kv, ki = 10.0 ** rng.uniform(-3, 5), 10.0 ** rng.uniform(-4, 1), 10.0 ** rng.uniform(
            -3, 4)
        b, c = kv * kp + ki, kp * ki
        num = (2 * kv * np.array([1.0, -2.0, 1.0]) + 2 * b * DT * np.array([1.0, -1.0, 0.0])
               + c * DT * DT * np.array([1.0, 1.0, 0.0]))
        assert np.max(np.abs(np.roots(num))) < 1.0, (kp, kv, ki)


def test_q_bandwidth_limits():
    assert q_bandwidth_hz(0.0, DT) == 20.0
    assert q_bandwidth_hz(500.0, DT) == 500.0
    for bad in (-1.0, 500.1, float('nan'), float('inf'), 'x', None):
        with pytest.raises(ValueError, match='q_bandwidth'):
            q_bandwidth_hz(bad, DT)


def test_eq_4_6_continuous_matches_python_control(nominal):
    p, model = nominal
    tm = two_mass_parameters(p, 3, None, model=model)
    g = two_mass_tf(tm, 'dtheta_m/u')
    c = control.tf([0.056, 0.056 * 20 + 0.2, 20 * 0.2], [1, 0, 0])
    w = 2 * np.pi * 20.0
    q = control.tf([w * w], [1, 2 * w, w * w])
    h = q / (1 + g * c)
    ww = np.geomspace(1e-3, 1e6, 200000)
    ref = np.max(np.abs(h(1j * ww)))
    res = q_condition(tm, 20.0, 0.056, 0.2, 20.0, DT)
    assert res.c_stabilises_g
    assert res.norm_continuous == pytest.approx(ref, rel=1e-4)
    # sampling adds phase lag: the sampled norm is at least the continuous one here
    assert res.norm_sampled >= res.norm_continuous


def test_eq_4_6_fails_sampled_at_a_quarter_of_the_sample_rate(nominal):
    p, model = nominal
    c = gains()
    ok = check_dob_admissible(p, model, c, c, 20.0, DT, p.posture('identification'))
    assert ok.ok, ok.message()
    bad = check_dob_admissible(p, model, c, c, 500.0, DT, p.posture('identification'))
    assert not bad.ok
    assert 'eq 4.6' in bad.message() and 'joint_4' in bad.message()


def test_c_that_does_not_stabilise_g_is_reported():
    tm = TwoMass(Jm=2.4e-4, Jl=0.17, N=68.0, kj=6e3, dj=0.0, dm=0.0)
    res = q_condition(tm, 20.0, 50.0, 0.2, 20.0, DT)      # Kv far beyond the sampled limit
    assert not res.c_stabilises_g and not res.ok


# ---- ServoCore --------------------------------------------------------------------------------
@pytest.fixture()
def core(nominal):
    p, model = nominal
    return ServoCore(p, model, DT)


def _snapshot(core):
    return (core.mode, core.controller, core.dob_omega,
            None if core.dob_tuned is None else {k: v.copy() for k, v in core.dob_tuned.items()})


def _same(a, b):
    assert a[0] == b[0] and a[1] is b[1] and a[2] == b[2]
    if a[3] is None:
        assert b[3] is None
    else:
        for k in a[3]:
            np.testing.assert_array_equal(a[3][k], b[3][k])


@pytest.mark.parametrize('ct, bw, match', [
    (gains(kv=(3, 0.0)), 20.0, 'improper'),
    (gains(kv=(3, -0.1)), 20.0, '>= 0'),
    (gains(kp=(3, float('nan'))), 20.0, 'finite'),
    (gains(ki=(3, float('inf'))), 20.0, 'finite'),
    (gains(), 500.0, 'eq 4.6'),
    (gains(), 501.0, 'quarter'),
    (gains(), -5.0, 'quarter'),
    (gains(), float('nan'), 'q_bandwidth'),
])
def test_set_mode_dob_refuses_with_the_reason_and_changes_nothing(core, ct, bw, match):
    before = _snapshot(core)
    with pytest.raises(ValueError, match=match):
        core.set_mode('dob', tuned_gains=ct, q_bandwidth=bw)
    _same(before, _snapshot(core))
    # and from DOB mode, too
    core.set_mode('dob', tuned_gains=gains(kp=(3, 200.0)), q_bandwidth=20.0)
    before = _snapshot(core)
    with pytest.raises(ValueError, match=match):
        core.set_mode('dob', tuned_gains=ct, q_bandwidth=bw)
    _same(before, _snapshot(core))


def test_set_gains_in_dob_mode_refuses_an_improper_ct_inverse(core):
    core.set_mode('dob', tuned_gains=gains(kp=(3, 200.0)))
    before = _snapshot(core)
    g = gains(kv=(3, 0.0))
    for force in (False, True):                          # force never skips sec 4.3
        with pytest.raises(ValueError, match='improper'):
            core.set_gains(g['kp'], g['kv'], g['ki'], force=force)
        _same(before, _snapshot(core))
    g = gains(kp=(3, 2000.0))                            # far outside the PID's range: fine
    core.set_gains(g['kp'], g['kv'], g['ki'])
    assert core.dob_tuned['kp'][3] == 2000.0 and core.mode == 'dob'


def test_set_mode_dob_accepts_the_defaults_and_q_0_means_20_hz(core):
    core.set_mode('dob', q_bandwidth=0.0)
    assert core.mode == 'dob' and core.dob_omega == pytest.approx(40 * np.pi)


def test_large_ct_integral_gain_runs_stable_on_the_simulated_joint(nominal):
    """Regression (dob_range, Table 4.1): J4 with Kp_t = 6e4 (Kp_t*Ki_t = 1.2e4) is guaranteed by
    the analysis and runs the arc ok; the DOB's internal integral (a partial fraction that F1
    nearly cancels) exceeds the torque limit there, and clipping it made the loop diverge."""
    from flexbot_sim.dynamics import FlexibleJointRobot
    from flexbot_sim.sensors import MotorEncoders
    from flexbot_sim.truth import load_truth_params
    from flexbot_control.tasks import make_task
    p, model = nominal
    truth = load_truth_params()
    traj = make_task('arc:joint_4', model=model, start_q=p.posture('home'), dt=DT,
                     position_lower=p.position_lower, position_upper=p.position_upper,
                     velocity_limit=p.velocity_limit)
    core = ServoCore(p, model, DT)
    core.load_trajectory(traj, 'arc:joint_4')
    core.set_mode('dob', tuned_gains=gains(kp=(3, 6e4)))
    robot = FlexibleJointRobot(truth, dt=DT, q0=core.start_posture())
    enc = MotorEncoders(truth)
    enc.reset(robot.theta)
    core.arm()
    n, peak_int = 0, 0.0
    while n == 0 or core.state != 'idle':
        u = core.update(*enc.read(robot.theta, DT), robot.q)
        peak_int = max(peak_int, abs(core.controller.integral[3]))
        robot.step(u, DT)
        n += 1
    r = core.result()
    assert r['status'] == 'ok', r.get('message')
    assert peak_int > core.torque_limit[3]          # the state is no torque: it may exceed it
