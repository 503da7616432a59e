"""A stand-in identifier for the fallback ros2 command's tests (tests/test_ros2_cli_actions.py).

Node `action_test`:
* action server /flexbot/identification/identify (flexbot_msgs/action/Identify): one feedback
  per frequency of the goal (block i of n, that frequency, progress i/n) every `period` seconds,
  then a result that echoes the goal (frequencies, and `joint` and `method` in the message) with
  magnitude = -20 log10(f) dB. A goal naming no joint or a joint other than joint_1 ... joint_6
  is rejected; method `fail` aborts after the first block; cancel is accepted and ends the goal
  CANCELED at the next block with message 'canceled after block k'.
* action server /flexbot/tuning/tune (flexbot_msgs/action/Tune): `iterations` feedbacks every
  0.05 s with the goal's initial gains as the gains tried and cost 100/k; result: initial gains
  as given, final gains with kp scaled by 1.1, the cost history, status 'ok' per iteration.
* publishes std_msgs/Float64 on /test/ticks at `tick_rate` Hz (a wall timer) and subscribes
  /test/in, for topic hz and topic info.
* parameters `gain` (double), `label` (string), `limits` (double array), `enabled` (bool);
  setting `gain` negative is refused with a reason.
"""
import math
import time

import rclpy
from rcl_interfaces.msg import SetParametersResult
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node
from std_msgs.msg import Float64

from flexbot_msgs.action import Identify, Tune
from flexbot_msgs.msg import JointGains

JOINTS = tuple(f'joint_{i}' for i in range(1, 7))


class ActionTestNode(Node):
    def __init__(self):
        super().__init__('action_test')
        self.declare_parameter('gain', 1.5)
        self.declare_parameter('label', 'first')
        self.declare_parameter('limits', [0.5, 2.0])
        self.declare_parameter('enabled', True)
        self.declare_parameter('tick_rate', 20.0)
        self.declare_parameter('period', 0.3)
        self.add_on_set_parameters_callback(self._check)
        self.pub = self.create_publisher(Float64, '/test/ticks', 10)
        self.create_subscription(Float64, '/test/in', lambda _m: None, 10)
        self.ticks = 0
        self.create_timer(1.0 / float(self.get_parameter('tick_rate').value), self._tick)
        self._server = ActionServer(
            self, Identify, '/flexbot/identification/identify', self._execute,
            goal_callback=self._goal, cancel_callback=lambda _g: CancelResponse.ACCEPT,
            callback_group=ReentrantCallbackGroup())

        self._tune_server = ActionServer(
            self, Tune, '/flexbot/tuning/tune', self._tune,
            cancel_callback=lambda _g: CancelResponse.ACCEPT,
            callback_group=ReentrantCallbackGroup())

    def _tune(self, handle):
        goal = handle.request
        result = Tune.Result()
        for k in range(1, goal.iterations + 1):
            time.sleep(0.05)
            if handle.is_cancel_requested:
                handle.canceled()
                return result
            handle.publish_feedback(Tune.Feedback(iteration=k, gains=goal.initial_gains,
                                                  cost=100.0 / k, status='ok'))
            result.cost.append(100.0 / k)
            result.status.append('ok')
        handle.succeed()
        result.success = True
        result.initial_gains = goal.initial_gains
        result.final_gains = [JointGains(name=g.name, kp=1.1 * g.kp, kv=g.kv, ki=g.ki)
                              for g in goal.initial_gains]
        return result

    def _check(self, params):
        for p in params:
            if p.name == 'gain' and p.value < 0:
                return SetParametersResult(successful=False, reason='gain must be >= 0')
        return SetParametersResult(successful=True)

    def _tick(self):
        self.ticks += 1
        self.pub.publish(Float64(data=float(self.ticks)))

    def _goal(self, goal):
        return GoalResponse.ACCEPT if goal.joint in JOINTS else GoalResponse.REJECT

    def _execute(self, handle):
        goal = handle.request
        freqs = list(goal.frequencies) or [1.0]
        period = float(self.get_parameter('period').value)
        result = Identify.Result()
        for i, f in enumerate(freqs, start=1):
            end = time.monotonic() + period
            while time.monotonic() < end and not handle.is_cancel_requested:
                time.sleep(0.01)
            if handle.is_cancel_requested:
                handle.canceled()
                result.message = f'canceled after block {i - 1}'
                return result
            fb = Identify.Feedback(block=i, block_count=len(freqs), frequency=float(f),
                                   progress=i / len(freqs), status='ok',
                                   message=f'{goal.joint}: {f:g} Hz done')
            handle.publish_feedback(fb)
            if goal.method == 'fail':
                handle.abort()
                result.message = 'method fail: aborted after the first block'
                return result
        handle.succeed()
        result.success = True
        result.message = f'identified {goal.joint} by {goal.method}'
        result.frequencies = [float(f) for f in freqs]
        result.closed_loop_magnitude = [-20.0 * math.log10(f) for f in freqs]
        return result


def main():
    rclpy.init()
    node = ActionTestNode()
    executor = MultiThreadedExecutor(num_threads=3)
    executor.add_node(node)
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
