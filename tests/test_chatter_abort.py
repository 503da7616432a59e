"""The servo's safety sees chatter (sec 3.7): with J6's Kv forced far above its chatter limit
(flexbot_sim.drive: ~0.015) the arc:joint_6 iteration ends `unstable`, the brakes are on, the
node lives, and the next iteration with Table 3.1's gains runs `ok`.  Without the hook an
iteration that chatters at the torque limit ends `ok` (an oscillating torque crosses zero, so
the saturation abort never fires): the servo must call flexbot_control.chatter."""
import numpy as np
import pytest
from flexbot_msgs.msg import JointGains
from flexbot_msgs.srv import RunIteration, SetGains, SetTrajectory

from test_stack import Stack


def _gains(stack, kv6, force=True):
    from flexbot_control.cascade import TABLE_3_1_INITIAL as g
    req = SetGains.Request(force=force, gains=[
        JointGains(name=f'joint_{i + 1}', kp=float(g['kp'][i]),
                   kv=float(kv6 if i == 5 else g['kv'][i]), ki=float(g['ki'][i]))
        for i in range(6)])
    r = stack.call(SetGains, '/flexbot/servo/set_gains', req)
    assert r.success, r.message


def test_chatter_aborts_as_unstable_then_the_next_iteration_runs(ros_env):
    stack = Stack('direct')
    try:
        r = stack.call(SetTrajectory, '/flexbot/servo/set_trajectory',
                       SetTrajectory.Request(task='arc:joint_6'))
        assert r.success, r.message
        _gains(stack, 0.05)                               # > 3x the chatter limit
        r = stack.call(RunIteration, '/flexbot/servo/run_iteration', RunIteration.Request())
        res = r.result
        assert res.status == 'unstable', (res.status, res.message)
        assert 'chatter' in res.message and 'joint_6' in res.message, res.message
        assert res.samples < 5000                         # ended early, not after the arc
        assert stack.sim.robot.brakes.all()
        # the node lives and the next iteration runs normally
        _gains(stack, 0.0069, force=False)                # Table 3.1 final, passes the check
        r = stack.call(RunIteration, '/flexbot/servo/run_iteration', RunIteration.Request())
        assert r.success, r.message
        assert r.result.status == 'ok', r.result.message
        assert np.isfinite(r.result.cost)
    finally:
        stack.close()
