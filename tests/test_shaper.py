"""The shaper node on the composed stack (in process): a short step shaped through the action
/flexbot/shaping/shape lowers the load-side error; bad goals and bad servo inputs are refused
with the reason and leave the servo's task as it was."""
import threading

import numpy as np
from flexbot_msgs.srv import SetTrajectory

from harness import wait_for
from test_stack import Stack

K1, D1 = 1.31e5, 380.0          # J1 at home as the shaper identifies it (scripts/shaping_table.py)


def _shaper(stack):
    from rclpy.action import ActionClient
    from rclpy.executors import MultiThreadedExecutor

    from flexbot_msgs.action import Shape
    from flexbot_tuning.shaper_node import ACTION, ShaperNode
    node = ShaperNode(context=stack.graph.context)
    ex = MultiThreadedExecutor(num_threads=4, context=stack.graph.context)
    ex.add_node(node)
    threading.Thread(target=ex.spin, daemon=True).start()
    stack.graph.nodes.insert(0, node)
    client = ActionClient(stack.client, Shape, ACTION)
    assert client.wait_for_server(timeout_sec=20.0)
    return ex, client, Shape


def _send(client, goal, timeout=240.0):
    feedback = []
    fut = client.send_goal_async(goal, feedback_callback=lambda m: feedback.append(m.feedback))
    wait_for(fut.done, 20.0, what='goal accepted')
    handle = fut.result()
    assert handle.accepted
    res = handle.get_result_async()
    wait_for(res.done, timeout, what='shaping result')
    return res.result().result, feedback


def test_a_step_shaped_through_the_action_has_less_load_side_error(ros_env, tmp_path):
    stack = Stack('direct')
    ex = None
    try:
        ex, client, Shape = _shaper(stack)
        goal = Shape.Goal(joints=['joint_1'], task='step:joint_1', k_j=[K1], d_j=[D1],
                          method='modification', plot_dir=str(tmp_path))
        r, fb = _send(client, goal)
        assert r.success, r.message
        assert [f.phase for f in fb] == ['evaluate', 'evaluate']
        assert r.load_error_after[0] < 0.75 * r.load_error_before[0], r.message
        assert r.reduction[0] > 25.0
        assert len(r.window_change) == 2 and max(r.window_change) < 0
        # what the tool IMU shows (/flexbot/imu, above 0.5 Hz): finite, and the vibration
        # suppression is seen there too
        print('IMU', list(r.imu_error_before), list(r.imu_error_after), 'truth',
              list(r.load_error_before), list(r.load_error_after))
        assert np.all(np.isfinite(r.imu_error_before)) and np.all(np.isfinite(r.imu_error_after))
        assert 0 < r.imu_error_after[0] < r.imu_error_before[0], r.message
        assert r.plot_paths and all((tmp_path / p.split('/')[-1]).exists() for p in r.plot_paths)
        # not applied: the servo has the unshaped task again
        assert stack.loop.core.task.name == 'step:joint_1'
        assert np.allclose(stack.loop.core.task.theta_ref[:, 0],
                           stack.loop.core.task.traj.q[:, 0] * 145.0)
        # bad goals: the reason, nothing run, the servo's task untouched
        task = stack.loop.core.task
        for bad, why in ((Shape.Goal(joints=['joint_1'], task='step:joint_1', k_j=[-1.0],
                                     d_j=[D1]), 'k_j of joint_1'),
                         (Shape.Goal(joints=['joint_7'], task='step:joint_1'), 'unknown joint'),
                         (Shape.Goal(joints=['joint_1'], task='step:joint_1', k_j=[K1],
                                     d_j=[float('inf')]), 'd_j')):
            r, fb = _send(client, bad, 30.0)
            assert not r.success and why in r.message, r.message
            assert fb == [] and stack.loop.core.task is task
    finally:
        if ex is not None:
            ex.shutdown(timeout_sec=2.0)
        stack.close()


def test_servo_inputs_are_refused_with_the_reason_and_change_nothing(ros_env):
    stack = Stack('direct')
    try:
        name = '/flexbot/servo/set_trajectory'
        r = stack.call(SetTrajectory, name, SetTrajectory.Request(task='step:joint_1'))
        assert r.success, r.message
        n, task = r.samples, stack.loop.core.task
        ok_ref = (task.traj.q[:, 0] * 145.0).tolist()
        bad = [(dict(motor_reference_joints=['joint_1'], motor_reference=ok_ref[:-1]),
                f'expected {n} samples x 1'),
               (dict(motor_reference_joints=['joint_8'], motor_reference=ok_ref), 'unknown'),
               (dict(motor_reference_joints=['joint_1'],
                     motor_reference=[x + 145.0 * 3.0 for x in ok_ref]), 'leaves'),
               (dict(feedforward_joints=['joint_1'], feedforward_torque=[float('nan')] * n),
                'not finite'),
               (dict(feedforward_joints=['joint_1'], feedforward_torque=[1e5] * n),
                'torque limit')]
        for fields, why in bad:
            r = stack.call(SetTrajectory, name, SetTrajectory.Request(task='step:joint_1',
                                                                      **fields))
            assert not r.success and why in r.message, r.message
            assert stack.loop.core.task is task
        r = stack.call(SetTrajectory, name, SetTrajectory.Request(
            task='step:joint_1', motor_reference_joints=['joint_1'], motor_reference=ok_ref,
            feedforward_joints=['joint_2'], feedforward_torque=[0.5] * n))
        assert r.success and 'motor reference and added feedforward' in r.message, r.message
        assert stack.loop.core.task is not task
    finally:
        stack.close()
