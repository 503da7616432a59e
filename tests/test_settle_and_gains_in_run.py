"""Issue 12 item 7 (the tuner's own time per iteration): the settle stepped inside the sim's
reset, the reset run in process in the composed stack, the gains sent with run_iteration.

Each must leave the iterations exactly as they were: the settle of settle_samples under the
start's feedforward stepped by the sim inside its reset (flexbot_sim.rest) is the settle the
lockstep loop stepped sample by sample, so an iteration's cost is the same to the last bit
whichever way it ran: in process (the composed stack's default), over DDS with a lockstep
margin, over DDS with every settle sample in lockstep (the way it was before)."""
import numpy as np
from flexbot_msgs.srv import GetGains, RunIteration
from rclpy.parameter import Parameter

from harness import ComposedStack, allocate_domain_id


def _gains(stack):
    r = stack.call(GetGains, '/flexbot/servo/get_gains', GetGains.Request())
    return {g.name: (g.kp, g.kv, g.ki) for g in r.gains}


def test_iteration_is_the_same_however_the_settle_is_stepped(ros_env):
    from flexbot_control.servo_core import GAIN_PRESETS
    stack = ComposedStack(allocate_domain_id())
    try:
        sup = stack.supervisor
        assert sup.loop.direct_robot is stack.sim      # the composed default: in process
        gains = {k: np.array(v, float) for k, v in GAIN_PRESETS['table_3_1_initial'].items()}
        costs, messages = {}, []

        def run(label):
            reply = stack.iterate('arc:joint_3', gains, return_signals=False)
            assert reply.result.status == 'ok', (label, reply.message)
            costs.setdefault(label, []).append(reply.result.cost)
            messages.append(stack.sim.message)
        for _ in range(3):      # the first from the braked start: the cache's key differs
            run('in process')
        sup.loop.direct_robot = None                   # over DDS: 150 lockstep samples
        run('dds, margin 150')
        sup.set_parameters([Parameter('settle_margin_samples', value=400)])
        run('dds, all 400 in lockstep')
        assert 'after 400 samples at rest' in messages[0], messages[0]
        assert '(cached)' not in messages[0] and '(cached)' in messages[2], messages
        assert 'after 250 samples at rest' in messages[3], messages[3]
        assert 'at rest' not in messages[4], messages[4]
        values = {c for v in costs.values() for c in v}
        assert len(values) == 1, costs                 # bit for bit, not approximately
    finally:
        stack.close()


def test_run_iteration_sets_its_gains_or_refuses_them_and_runs_nothing(ros_env):
    from flexbot_msgs.msg import JointGains
    stack = ComposedStack(allocate_domain_id())
    try:
        stack.set_trajectory('arc:joint_1')
        before = _gains(stack)
        req = RunIteration.Request(gains=[JointGains(name='joint_1', kp=11.0, kv=0.25, ki=0.1)])
        r = stack.call(RunIteration, '/flexbot/servo/run_iteration', req)
        assert r.success and r.result.status == 'ok', r.message
        after = _gains(stack)
        assert after['joint_1'] == (11.0, 0.25, 0.1)
        assert {j: g for j, g in after.items() if j != 'joint_1'} == {
            j: g for j, g in before.items() if j != 'joint_1'}
        g1 = next(g for g in r.result.gains if g.name == 'joint_1')
        assert (g1.kp, g1.kv, g1.ki) == (11.0, 0.25, 0.1)     # the iteration ran with them
        iteration = r.result.iteration
        # refused: destabilising, an unknown joint, NaN: nothing set, nothing run
        for bad in (JointGains(name='joint_1', kp=10.0, kv=40.0, ki=0.1),
                    JointGains(name='joint_9', kp=10.0, kv=0.2, ki=0.1),
                    JointGains(name='joint_1', kp=float('nan'), kv=0.2, ki=0.1)):
            r = stack.call(RunIteration, '/flexbot/servo/run_iteration',
                           RunIteration.Request(gains=[bad]))
            assert not r.success and r.result.status == 'refused', r.message
            assert r.message.startswith('gains refused'), r.message
            assert _gains(stack) == after
        r = stack.call(RunIteration, '/flexbot/servo/run_iteration', RunIteration.Request())
        assert r.success and r.result.iteration == iteration + 1, (iteration, r.result.iteration)
    finally:
        stack.close()
