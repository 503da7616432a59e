"""The DOB framework on the composed stack (issue 13 items 2, 6, 7).

* A C_t the analysis guarantees (J4 Kp_t = 300, far above Table 4.1's PID range) runs an
  arc:joint_4 iteration stable in DOB mode (status ok, no chatter: flexbot_tuning.dob_range.judge).
* A gain far outside the PID's stable range (J4 Kv = 1.2, about 5x where the plain cascade starts
  to chatter on this truth) runs stable in DOB mode and unstable in PID mode (forced): the servo
  ends it early as unstable, the brakes are on, the node answers and the next iteration runs ok.
* set_mode dob refuses bad C_t and Q with the reason and changes nothing; the tuner node's
  /flexbot/tuning/check_dob answers (flexbot_tuning.dob_service) and refuses bad input.
"""
import math

import numpy as np
from flexbot_msgs.msg import JointGains
from flexbot_msgs.srv import CheckDob, GetGains, RunIteration, SetGains, SetMode, SetTrajectory

from test_stack import Stack

C = {'kp': [10.0, 10.0, 10.0, 20.0, 15.0, 20.0], 'kv': [0.23, 0.2, 0.0507, 0.056, 0.002, 0.004],
     'ki': [0.1, 0.1, 0.01, 0.2, 0.002, 0.004]}         # Table 3.1 initial


def _msgs(g):
    return [JointGains(name=f'joint_{i + 1}', kp=g['kp'][i], kv=g['kv'][i], ki=g['ki'][i])
            for i in range(6)]


def _with(axis, value, j=3):
    g = {k: list(v) for k, v in C.items()}
    g[axis][j] = value
    return g


def _run(stack):
    from flexbot_tuning.dob_range import judge
    r = stack.call(RunIteration, '/flexbot/servo/run_iteration',
                   RunIteration.Request(return_signals=True), timeout=120.0)
    res, sig = r.result, r.signals
    tau = np.asarray(sig.torque, float).reshape(-1, 6)
    err = (np.asarray(sig.motor_position_ref, float).reshape(-1, 6)[:, 3]
           - np.asarray(sig.motor_position, float).reshape(-1, 6)[:, 3])
    core = stack.loop.core
    return res, judge(res.status, res.message, tau, err, 3, core.dt, core.torque_limit, res.cost)


def _dob(stack, axis, value):
    r = stack.call(SetMode, '/flexbot/servo/set_mode', SetMode.Request(mode='pid'))
    assert r.success, r.message
    r = stack.call(SetGains, '/flexbot/servo/set_gains', SetGains.Request(gains=_msgs(C)))
    assert r.success, r.message
    g = _with(axis, value)
    r = stack.call(SetMode, '/flexbot/servo/set_mode', SetMode.Request(
        mode='dob', tuned_gains=[_msgs(g)[3]], q_bandwidth=20.0))
    assert r.success, r.message


def _pid(stack, axis, value):
    r = stack.call(SetMode, '/flexbot/servo/set_mode', SetMode.Request(mode='pid'))
    assert r.success, r.message
    r = stack.call(SetGains, '/flexbot/servo/set_gains',
                   SetGains.Request(gains=_msgs(_with(axis, value)), force=True))
    assert r.success, r.message


def test_guaranteed_and_far_outside_the_pid_range_run_stable_in_dob_and_not_in_pid(ros_env):
    from flexbot_tuning.dob_service import check_dob
    assert check_dob('joint_4', (300.0, 0.056, 0.2), (20.0, 0.056, 0.2)).guaranteed
    assert check_dob('joint_4', (20.0, 1.2, 0.2), (20.0, 0.056, 0.2)).guaranteed
    stack = Stack('direct')
    try:
        r = stack.call(SetTrajectory, '/flexbot/servo/set_trajectory',
                       SetTrajectory.Request(task='arc:joint_4'))
        assert r.success, r.message
        _dob(stack, 'kp', 300.0)
        res, v = _run(stack)
        assert res.mode == 'dob' and v.stable, (res.status, v.verdict, v.detail)
        _dob(stack, 'kv', 1.2)
        res, v = _run(stack)
        assert res.mode == 'dob' and v.stable, (res.status, v.verdict, v.detail)
        assert res.samples == 5001
        # the same C_t as a plain PID
        _pid(stack, 'kv', 1.2)
        res, v = _run(stack)
        assert res.mode == 'pid' and not v.stable
        assert res.status == 'unstable', (res.status, res.message)   # the servo's own abort
        assert res.samples < 5001                                     # ended early
        assert stack.sim.robot.brakes.all()
        r = stack.call(GetGains, '/flexbot/servo/get_gains', GetGains.Request())
        assert r.success and math.isclose(r.gains[3].kv, 1.2)        # the node answers
        _pid(stack, 'kv', 0.056)
        res, v = _run(stack)
        assert res.status == 'ok' and v.stable, (res.status, v.detail)
    finally:
        stack.close()


def test_bad_dob_requests_change_nothing_and_check_dob_answers_from_the_tuner(ros_env):
    from flexbot_tuning.tuner_node import TunerNode
    stack = Stack('direct')
    try:
        tuner = stack.graph.add(TunerNode(context=stack.graph.context))
        _dob(stack, 'kp', 300.0)
        before = stack.call(GetGains, '/flexbot/servo/get_gains', GetGains.Request())
        bad = [
            (dict(tuned_gains=[JointGains(name='joint_4', kp=20.0, kv=0.0, ki=0.2)]), 'improper'),
            (dict(tuned_gains=[JointGains(name='joint_4', kp=-1.0, kv=0.05, ki=0.2)]), '>= 0'),
            (dict(tuned_gains=[JointGains(name='joint_4', kp=math.nan, kv=0.05, ki=0.2)]),
             'not finite'),
            (dict(tuned_gains=[JointGains(name='joint_4', kp=20.0, kv=math.inf, ki=0.2)]),
             'not finite'),
            (dict(tuned_gains=[JointGains(name='joint_9', kp=20.0, kv=0.05, ki=0.2)]),
             'unknown joint'),
            (dict(q_bandwidth=-1.0), 'q_bandwidth'),
            (dict(q_bandwidth=600.0), 'quarter'),
            (dict(q_bandwidth=500.0), 'eq 4.6'),
        ]
        for kwargs, match in bad:
            r = stack.call(SetMode, '/flexbot/servo/set_mode', SetMode.Request(mode='dob',
                                                                                 **kwargs))
            assert not r.success and match in r.message, (kwargs, r.message)
            after = stack.call(GetGains, '/flexbot/servo/get_gains', GetGains.Request())
            assert after.message == before.message and after.gains == before.gains
        r = stack.call(SetGains, '/flexbot/servo/set_gains', SetGains.Request(
            gains=[JointGains(name='joint_4', kp=20.0, kv=0.0, ki=0.2)], force=True))
        assert not r.success and 'improper' in r.message
        assert stack.call(GetGains, '/flexbot/servo/get_gains',
                          GetGains.Request()).gains == before.gains
        assert stack.loop.core.mode == 'dob'
        # check_dob from the tuner node (C given: in dob mode get_gains returns C_t)
        req = CheckDob.Request(joint='joint_4', tuned_gains=JointGains(kp=300.0, kv=0.056,
                                                                      ki=0.2),
                               baseline_gains=JointGains(kp=20.0, kv=0.056, ki=0.2))
        r = stack.call(CheckDob, '/flexbot/tuning/check_dob', req, timeout=30.0)
        assert r.success and r.guaranteed and r.sampled_condition_4_7 < 1.0, r.message
        assert 'identification posture' in r.message
        r = stack.call(CheckDob, '/flexbot/tuning/check_dob',
                       CheckDob.Request(joint='joint_4', tuned_gains=JointGains(kp=20.0,
                                                                               kv=0.01, ki=0.2),
                                        baseline_gains=req.baseline_gains), timeout=30.0)
        assert r.success and not r.guaranteed and 'eq 4.7' in r.failed_condition
        for bad_req in (CheckDob.Request(joint='joint_0', tuned_gains=req.tuned_gains),
                        CheckDob.Request(joint='joint_4', tuned_gains=req.tuned_gains,
                                         q_bandwidth=-3.0),
                        CheckDob.Request(joint='joint_4',
                                         tuned_gains=JointGains(kp=math.nan, kv=0.05))):
            r = stack.call(CheckDob, '/flexbot/tuning/check_dob', bad_req, timeout=30.0)
            assert not r.success and 'refused' in r.message, r.message
        assert tuner.context.ok()
    finally:
        stack.close()
