"""The ESC tuner node (flexbot_tuning tuner) on the composed stack, through its action.

The stack runs in process (tests/test_stack.py's Stack: sim + servo loop on the graph's
EventsExecutor, the supervisor on its own executor); the tuner and an action client share a
MultiThreadedExecutor in the same context, as `ros2 run flexbot_tuning tuner` spins it.  Short
runs: a 1 s joint-1 arc (an explicit trajectory loaded with servo/set_trajectory, goal task
'loaded'), window 6 (node parameter), 12 iterations."""
import math
import threading
import time

import numpy as np
import pytest
from flexbot_msgs.action import Tune
from flexbot_msgs.msg import JointGains
from flexbot_msgs.srv import CheckDob, GetGains, InitialGains, SetGains, SetTrajectory
from rclpy.action import ActionClient
from rclpy.executors import MultiThreadedExecutor
from rclpy.parameter import Parameter
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from harness import wait_for
from test_stack import Stack

NAMES = [f'joint_{i}' for i in range(1, 7)]
HOME = [0.0, 0.0, 0.0, 0.0, -1.5708, 0.0]
T31_J1 = (10.0, 0.23, 0.1)


def short_arc(amplitude=0.25, duration=0.5):
    """joint_1 from home out by `amplitude` rad in `duration` s and back (quintic between
    sparse points), held 0.2 s at the end."""
    t = JointTrajectory(joint_names=NAMES)
    for sec, a in ((0.0, 0.0), (duration, amplitude), (2 * duration, 0.0),
                   (2 * duration + 0.2, 0.0)):
        q = list(HOME)
        q[0] = a
        p = JointTrajectoryPoint(positions=q)
        p.time_from_start.sec = int(sec)
        p.time_from_start.nanosec = int(round((sec - int(sec)) * 1e9))
        t.points.append(p)
    return t


class TunerGraph:
    """Stack + tuner node + action client; closed by close()."""

    def __init__(self, **params):
        from flexbot_tuning.tuner_node import TunerNode
        self.stack = Stack('direct')
        self.executor = None
        try:
            ctx = self.stack.graph.context
            overrides = [Parameter(k, value=v) for k, v in
                         dict({'window': 6, 'output_dir': '', 'call_timeout': 10.0},
                              **params).items()]
            self.tuner = TunerNode(context=ctx, parameter_overrides=overrides)
            self.client_node = __import__('rclpy').create_node('tune_test_client', context=ctx)
            self.action = ActionClient(self.client_node, Tune, '/flexbot/tuning/tune')
            self.executor = MultiThreadedExecutor(num_threads=4, context=ctx)
            self.executor.add_node(self.tuner)
            self.executor.add_node(self.client_node)
            self.thread = threading.Thread(target=self._spin, daemon=True)
            self.thread.start()
            assert self.action.wait_for_server(timeout_sec=30.0)
        except Exception:
            self.close()
            raise

    def _spin(self):
        try:
            self.executor.spin()
        except Exception:  # noqa: BLE001 - shutdown
            pass

    def call(self, srv, name, request, timeout=60.0):
        return self.stack.call(srv, name, request, timeout)

    def gains(self, joint='joint_1'):
        r = self.call(GetGains, '/flexbot/servo/get_gains', GetGains.Request())
        g = next(x for x in r.gains if x.name == joint)
        return (g.kp, g.kv, g.ki)

    def set_gains(self, joint, g):
        r = self.call(SetGains, '/flexbot/servo/set_gains', SetGains.Request(
            gains=[JointGains(name=joint, kp=g[0], kv=g[1], ki=g[2])]))
        assert r.success, r.message

    @staticmethod
    def _wait(future, timeout):
        wait_for(future.done, timeout, what='the action future')
        return future.result()

    def send(self, goal, feedback=None, timeout=180.0, cancel_after=None):
        fut = self.action.send_goal_async(goal, feedback_callback=feedback)
        handle = self._wait(fut, 30.0)
        if not handle.accepted:
            return None, handle
        res_fut = handle.get_result_async()
        if cancel_after is not None:
            wait_for(cancel_after, timeout, what='the point to cancel')
            self._wait(handle.cancel_goal_async(), 30.0)
        return self._wait(res_fut, timeout), handle

    def close(self):
        if self.executor is not None:
            self.executor.shutdown(timeout_sec=2.0)
            for n in (self.tuner, self.client_node):
                try:
                    n.destroy_node()
                except Exception:  # noqa: BLE001
                    pass
        self.stack.close()


@pytest.fixture
def tg(ros_env):
    g = TunerGraph()
    yield g
    g.close()


def load_short_arc(tg):
    r = tg.call(SetTrajectory, '/flexbot/servo/set_trajectory',
                SetTrajectory.Request(trajectory=short_arc()))
    assert r.success, r.message


def goal(iterations=12, **kw):
    g = Tune.Goal(joints=['joint_1'], task='loaded', iterations=iterations, apply_final=True)
    g.initial_gains = [JointGains(name='joint_1', kp=T31_J1[0], kv=T31_J1[1], ki=T31_J1[2])]
    for k, v in kw.items():
        setattr(g, k, v)
    return g


def test_a_short_tune_lowers_the_cost_and_leaves_the_final_gains(tg):
    load_short_arc(tg)
    feedback = []
    res, handle = tg.send(goal(12), feedback=lambda m: feedback.append(m.feedback))
    r = res.result
    assert r.success, r.message
    assert [f.iteration for f in feedback] == list(range(1, 13))
    assert all(s == 'ok' for s in r.status), (r.status, r.performance_cost)
    assert r.non_ok_iterations == 0
    assert len(r.cost) == len(r.performance_cost) == len(r.barrier) == 12
    assert len(r.gains) == 12 * 3 and r.gain_joint_names == ['joint_1']
    perf = np.array(r.performance_cost)
    assert np.all(np.isfinite(perf)) and np.all(np.array(r.barrier) > 0)
    np.testing.assert_allclose(r.cost, perf + np.array(r.barrier))
    assert perf[-1] < perf[0], (perf, r.gains)   # the final gains beat Table 3.1's
    fin = r.final_gains[0]
    assert tg.gains() == pytest.approx((fin.kp, fin.kv, fin.ki), rel=1e-12)
    # the final iteration ran exactly the final gains
    assert r.gains[-3:] == pytest.approx([fin.kp, fin.kv, fin.ki], rel=1e-12)
    assert r.best_cost == pytest.approx(np.nanmin(r.cost))
    timing = tg.tuner.last_timing
    assert timing['iterations'] == 12 and timing['tuner_time_mean'] < 0.5


def test_cancel_restores_the_best_gains_that_ran_ok(tg):
    load_short_arc(tg)
    feedback = []
    res, handle = tg.send(goal(30), feedback=lambda m: feedback.append(m.feedback),
                          cancel_after=lambda: len(feedback) >= 4)
    r = res.result
    assert not r.success and 'cancel' in r.message, r.message
    assert 4 <= len(r.status) < 30
    best = r.best_gains[0]
    k = int(np.nanargmin(r.cost))
    assert r.gains[3 * k:3 * k + 3] == pytest.approx([best.kp, best.kv, best.ki])
    assert r.status[k] == 'ok'
    assert tg.gains() == pytest.approx((best.kp, best.kv, best.ki), rel=1e-12)


def test_bad_goals_are_refused_and_change_nothing(tg):
    tg.set_gains('joint_1', (9.0, 0.25, 0.11))
    before = tg.gains()
    cases = [
        (goal(5), 'shorter than the gradient filter'),
        (goal(amplitudes=[0.0]), 'amplitudes'),
        (goal(amplitudes=[1.0]), 'amplitudes'),
        (goal(frequencies=[0.3 * math.pi, 0.5 * math.pi, 3.5]), '(0, pi)'),
        (goal(frequencies=[0.3 * math.pi, 0.3 * math.pi, 0.45 * math.pi]), 'independent'),
        (goal(joints=['joint_7']), 'unknown joint'),
        (goal(joints=['joint_1', 'joint_1']), 'twice'),
        (goal(task='circle:joint_1'), 'refused the task'),
        (goal(sigma_0=-1.0), 'sigma_0'),
        (goal(gamma=-1.0), 'gamma'),
        (goal(cost_side='tool'), 'cost_side'),
        (goal(initial_gains=[JointGains(name='joint_1', kp=10.0, kv=50.0, ki=0.1)]),
         'initial gains'),
    ]
    for g, words in cases:
        res, handle = tg.send(g, timeout=60.0)
        r = res.result
        assert not r.success and words in r.message, (words, r.message)
        assert r.message.startswith('goal refused, nothing changed')
        assert tg.gains() == pytest.approx(before, rel=1e-12), words
    # the node is alive: a second goal while one runs is rejected
    load_short_arc(tg)
    fb = []
    fut = tg.action.send_goal_async(goal(12), feedback_callback=lambda m: fb.append(m))
    h1 = tg._wait(fut, 30.0)
    assert h1.accepted
    wait_for(lambda: fb, 60.0, what='the first feedback')
    _, h2 = tg.send(goal(12))
    assert not h2.accepted
    tg._wait(h1.cancel_goal_async(), 30.0)
    tg._wait(h1.get_result_async(), 120.0)


def test_initial_gains_and_check_dob_services(tg):
    r = tg.call(InitialGains, '/flexbot/tuning/initial_gains',
                InitialGains.Request(joint='joint_1'))
    assert r.success and r.stable, r.message
    assert r.gains.kp > 0 and r.gains.kv > 0 and r.gains.ki > 0
    assert r.model_source == 'nominal' and r.reduced_inertia > 0
    assert r.inner_bandwidth_achieved == pytest.approx(50.0, rel=0.05)
    r = tg.call(InitialGains, '/flexbot/tuning/initial_gains',
                InitialGains.Request(joint='joint_9'))
    assert not r.success and 'unknown joint' in r.message
    r = tg.call(InitialGains, '/flexbot/tuning/initial_gains',
                InitialGains.Request(joint='joint_1', inner_bandwidth=5.0, outer_bandwidth=20.0))
    assert not r.success and 'outer bandwidth' in r.message
    r = tg.call(CheckDob, '/flexbot/tuning/check_dob', CheckDob.Request(
        joint='joint_1', tuned_gains=JointGains(kp=10.293, kv=0.3493, ki=0.1257)), timeout=120)
    assert r.success, r.message
    assert math.isfinite(r.condition_4_6) and math.isfinite(r.sampled_condition_4_7)
    assert r.guaranteed == (r.guaranteed_continuous and r.guaranteed_sampled)


def test_a_servo_that_does_not_answer_is_a_clear_error(ros_env):
    """No servo at all: the goal ends within the call timeout with a clear message."""
    import rclpy
    from flexbot_tuning.tuner_node import TunerNode
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(ros_env['ROS_DOMAIN_ID']))
    tuner = TunerNode(context=ctx, parameter_overrides=[Parameter('call_timeout', value=2.0),
                                                        Parameter('window', value=6)])
    cnode = rclpy.create_node('tune_client_alone', context=ctx)
    ex = MultiThreadedExecutor(num_threads=3, context=ctx)
    ex.add_node(tuner)
    ex.add_node(cnode)
    th = threading.Thread(target=ex.spin, daemon=True)
    th.start()
    try:
        ac = ActionClient(cnode, Tune, '/flexbot/tuning/tune')
        assert ac.wait_for_server(timeout_sec=20.0)
        t0 = time.monotonic()
        fut = ac.send_goal_async(goal(12))
        wait_for(fut.done, 20.0, what='goal response')
        rf = fut.result().get_result_async()
        wait_for(rf.done, 20.0, what='result')
        r = rf.result().result
        assert not r.success and 'not available' in r.message, r.message
        assert time.monotonic() - t0 < 10.0
    finally:
        ex.shutdown(timeout_sec=2.0)
        tuner.destroy_node()
        cnode.destroy_node()
        ctx.try_shutdown()
