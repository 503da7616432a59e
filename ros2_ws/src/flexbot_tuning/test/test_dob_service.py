"""The check_dob service logic (flexbot_tuning.dob_service): verdicts and margins as
dob_analysis computes them, where C and G come from, and bad input -> a clear error."""
import math

import numpy as np
import pytest

from flexbot_msgs.msg import JointGains
from flexbot_msgs.srv import CheckDob
from flexbot_tuning import dob_analysis as da
from flexbot_tuning.dob_service import check_dob, fill_response

C4 = (20.0, 0.056, 0.2)               # Table 3.1 initial, joint_4


def test_table_3_1_gains_are_guaranteed_on_j4_with_the_analysis_margins():
    r = check_dob('joint_4', C4, C4, 20.0)
    a = da.analyze_dob(da.nominal_joint_plant('joint_4'), C4, C4, 20.0)
    assert r.guaranteed and r.guaranteed_continuous and r.guaranteed_sampled
    assert r.failed_condition == ''
    assert r.condition_4_6 == a.continuous.margins['eq 4.6'].norm
    assert r.condition_4_7 == a.continuous.margins['eq 4.7'].norm
    assert r.sampled_condition_4_7 == a.sampled.margins['eq 4.7'].norm
    assert r.ct_minimum_phase and r.c_stabilises_g and r.q_stable
    assert 'identification posture' in r.message and 'GUARANTEED' in r.message


@pytest.mark.parametrize('ct, guaranteed', [((2e5, 0.056, 0.2), True), ((20.0, 0.056, 2000.0), True),
                                            ((20.0, 0.01, 0.2), False)])
def test_the_ranges_along_the_gain_axes(ct, guaranteed):
    r = check_dob('joint_4', ct, C4)
    assert r.guaranteed is guaranteed
    if not guaranteed:
        assert 'eq 4.7' in r.failed_condition and r.sampled_condition_4_7 >= 1.0


def test_kv_t_zero_is_a_verdict_not_an_error():
    r = check_dob('joint_4', (20.0, 0.0, 0.2), C4)
    assert not r.guaranteed and not r.ct_minimum_phase
    assert 'improper' in r.failed_condition


def test_baseline_zero_means_the_servo_gains_else_table_3_1():
    servo = [JointGains(name=f'joint_{i}', kp=10.0, kv=0.1, ki=0.1) for i in range(1, 7)]
    r = check_dob('joint_4', C4, (0.0, 0.0, 0.0), servo_gains=servo)
    assert r.c_gains == (10.0, 0.1, 0.1) and "servo's gains" in r.message
    r = check_dob('joint_4', C4, (0.0, 0.0, 0.0))
    assert r.c_gains == C4 and 'Table 3.1' in r.message
    r = check_dob('joint_4', C4, None, 0.0)
    assert r.q_bandwidth_hz == 20.0


def test_an_identified_plant_is_used_when_given():
    g = 1.2 * da.nominal_joint_plant('joint_4')
    r = check_dob('joint_4', C4, C4, plant=g)
    a = da.analyze_dob(g, C4, C4)
    assert 'identified' in r.message
    assert r.condition_4_7 == a.continuous.margins['eq 4.7'].norm


@pytest.mark.parametrize('kwargs, match', [
    (dict(joint='joint_7'), 'unknown joint'),
    (dict(joint=''), 'unknown joint'),
    (dict(tuned_gains=(-1.0, 0.056, 0.2)), '>= 0'),
    (dict(tuned_gains=(20.0, float('nan'), 0.2)), 'finite'),
    (dict(tuned_gains=(20.0, 0.056, float('inf'))), 'finite'),
    (dict(baseline_gains=(20.0, -0.056, 0.2)), '>= 0'),
    (dict(baseline_gains=(20.0, 0.0, 0.2)), 'C \\(eq 4.9\\) needs'),
    (dict(q_bandwidth=-1.0), 'q_bandwidth'),
    (dict(q_bandwidth=501.0), 'quarter'),
    (dict(q_bandwidth=float('nan')), 'q_bandwidth'),
    (dict(plant='not a plant'), 'plant'),
])
def test_bad_input_is_a_clear_error(kwargs, match):
    args = dict(joint='joint_4', tuned_gains=C4, baseline_gains=C4, q_bandwidth=20.0)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        check_dob(**args)


def test_fill_response_answers_a_check_dob_request():
    req = CheckDob.Request(joint='joint_4', tuned_gains=JointGains(kp=300.0, kv=0.056, ki=0.2),
                           q_bandwidth=0.0)
    resp = fill_response(req, CheckDob.Response())
    assert resp.success and resp.guaranteed, resp.message
    assert 0.0 < resp.sampled_condition_4_7 < 1.0 and math.isfinite(resp.condition_4_8)
    bad = fill_response(CheckDob.Request(joint='joint_9'), CheckDob.Response())
    assert not bad.success and 'unknown joint' in bad.message and not bad.guaranteed
    neg = fill_response(CheckDob.Request(joint='joint_4', tuned_gains=JointGains(kp=-1.0,
                                                                                  kv=0.05)),
                        CheckDob.Response())
    assert not neg.success and '>= 0' in neg.message


def test_the_servo_check_and_the_analysis_agree_on_eq_4_6():
    """flexbot_control.dob_check (the servo's refusal) and dob_analysis compute the same eq 4.6
    on the nominal joint (the servo may not import this package, so both exist)."""
    from flexbot_control.dob_check import q_condition
    from flexbot_description.linearize import two_mass_parameters
    from flexbot_description.params import load_robot_params
    p = load_robot_params()
    for j, f in ((3, 20.0), (3, 500.0), (0, 250.0), (5, 500.0)):
        tm = two_mass_parameters(p, j, None)
        c = tuple(float(x) for x in (np.array([10, 10, 10, 20, 15, 20])[j],
                                     np.array([0.23, 0.2, 0.0507, 0.056, 0.002, 0.004])[j],
                                     np.array([0.1, 0.1, 0.01, 0.2, 0.002, 0.004])[j]))
        a = da.analyze_dob(da.nominal_joint_plant(f'joint_{j + 1}'), c, c, f)
        s = q_condition(tm, *c, f, da.SAMPLE_TIME)
        assert s.norm_continuous == pytest.approx(a.continuous.margins['eq 4.6'].norm, rel=1e-4)
        assert s.norm_sampled == pytest.approx(a.sampled.margins['eq 4.6'].norm, rel=1e-4)
        assert (s.norm_sampled < 1) == a.sampled.margins['eq 4.6'].ok
