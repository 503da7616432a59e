"""ESC inside the DOB framework through the tuner's action (issue 13 item 5): a short dob-mode
tune on the composed stack (tests/test_tuner.py's graph, window 6, 12 iterations, alpha_0 2)
of joint_4 on a 1.2 s joint-4 arc loaded as the task, from Table 3.1's J4 gains (where eq 4.7 holds at
C_t = C, m = 0.38).  The cost falls, no iteration is anything but ok, every C_t run is inside
eq 4.7, and the servo ends in dob mode with C = the initial gains and C_t = the final gains."""
import numpy as np
import pytest
from flexbot_msgs.action import Tune
from flexbot_msgs.msg import JointGains
from flexbot_msgs.srv import GetGains, SetMode, SetTrajectory
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from test_tuner import HOME, NAMES, TunerGraph

T31_J4 = (20.0, 0.056, 0.2)


def short_arc_j4(amplitude=0.4, duration=0.5):
    """joint_4 from home out by `amplitude` rad in `duration` s and back, held 0.2 s."""
    t = JointTrajectory(joint_names=NAMES)
    for sec, a in ((0.0, 0.0), (duration, amplitude), (2 * duration, 0.0),
                   (2 * duration + 0.2, 0.0)):
        q = list(HOME)
        q[3] = a
        p = JointTrajectoryPoint(positions=q)
        p.time_from_start.sec = int(sec)
        p.time_from_start.nanosec = int(round((sec - int(sec)) * 1e9))
        t.points.append(p)
    return t


def load_short_arc(tg):
    r = tg.call(SetTrajectory, '/flexbot/servo/set_trajectory',
                SetTrajectory.Request(trajectory=short_arc_j4()))
    assert r.success, r.message


def goal(iterations=12, **kw):
    g = Tune.Goal(joints=['joint_4'], task='loaded', iterations=iterations, apply_final=True,
                  mode='dob')
    g.initial_gains = [JointGains(name='joint_4', kp=T31_J4[0], kv=T31_J4[1], ki=T31_J4[2])]
    for k, v in kw.items():
        setattr(g, k, v)
    return g


@pytest.fixture
def tg(ros_env):
    g = TunerGraph()
    yield g
    g.close()


def servo_gains(tg, joint='joint_4'):
    r = tg.call(GetGains, '/flexbot/servo/get_gains', GetGains.Request())
    g = next(x for x in r.gains if x.name == joint)
    return (g.kp, g.kv, g.ki), r.message


def test_a_short_dob_tune_lowers_the_cost_with_every_iteration_ok(tg):
    # the servo starts from other cascade gains: the run must make C = the initial gains
    tg.set_gains('joint_4', (18.0, 0.06, 0.15))
    load_short_arc(tg)
    feedback = []
    res, _ = tg.send(goal(12, alpha_0=2.0), feedback=lambda m: feedback.append(m.feedback))
    r = res.result
    assert r.success, r.message
    assert [f.iteration for f in feedback] == list(range(1, 13))
    assert all(s == 'ok' for s in r.status), (r.status, r.performance_cost)
    assert r.non_ok_iterations == 0
    perf = np.array(r.performance_cost)
    assert np.all(np.isfinite(perf))
    assert perf[-1] < perf[0], (perf, r.gains)
    # the barrier of eq 4.7 (a tenth of J(x_1) at the start; every C_t inside the guarantee)
    s = tg.tuner.last_summary
    assert s.sigma0 is None and s.gamma is not None
    assert r.barrier[0] == pytest.approx(0.1 * perf[0], rel=1e-6)
    assert all(0.0 < h.small_gain < 1.0 for h in s.history)
    assert 'dob barrier: eq 4.7' in r.message
    # the servo is in dob mode with the final C_t ...
    fin = r.final_gains[0]
    g, msg = servo_gains(tg)
    assert msg.startswith('dob') and g == pytest.approx((fin.kp, fin.kv, fin.ki), rel=1e-12)
    assert r.gains[-3:] == pytest.approx([fin.kp, fin.kv, fin.ki], rel=1e-12)
    # ... and its fixed C (the cascade, readable in pid mode) is the initial gains
    rm = tg.call(SetMode, '/flexbot/servo/set_mode', SetMode.Request(mode='pid'))
    assert rm.success, rm.message
    g, msg = servo_gains(tg)
    assert msg.startswith('pid') and g == pytest.approx(T31_J4, rel=1e-12)


def test_a_dob_goal_with_sigma_0_or_a_c_outside_the_framework_changes_nothing(tg):
    tg.set_gains('joint_4', (18.0, 0.06, 0.15))
    before = servo_gains(tg)
    for g, words in ((goal(12, sigma_0=1.0), 'eq 4.7'),
                     (goal(12, initial_gains=[
                         JointGains(name='joint_4', kp=20.0, kv=5.0, ki=0.2)]),
                      'DOB framework does not apply')):
        res, _ = tg.send(g, timeout=60.0)
        r = res.result
        assert not r.success and words in r.message, r.message
        assert r.message.startswith('goal refused, nothing changed')
        assert servo_gains(tg) == before
