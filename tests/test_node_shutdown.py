"""A supervision node stopped while a goal waits for its neighbour ends at once.

The identifier's goal below waits up to service_timeout (60 s here) for a servo that is not
there; SIGTERM must end the process in seconds with exit code 0, not when the wait times out.
(Here the goal's wait notices the shutdown by itself; a callback that does not is cut off 3 s
after it by flexbot_runtime.orphans.end_despite_stuck_callbacks, as in the composed stack.)"""
import signal
import time

from flexbot_msgs.action import Identify
from rclpy.action import ActionClient

from harness import wait_for


def test_sigterm_ends_the_identifier_while_its_goal_waits_for_the_servo(processes, graph):
    proc = processes.start(['ros2', 'run', 'flexbot_tuning', 'identifier', '--ros-args', '-p',
                            'service_timeout:=60.0'])
    node = graph.create_node('shutdown_probe')
    client = ActionClient(node, Identify, '/flexbot/identification/identify')
    wait_for(lambda: client.server_is_ready(), 60.0, what='the identifier action server',
             period=0.2)
    sent = client.send_goal_async(Identify.Goal(joint='joint_1', method='sweep', duration=4.0))
    wait_for(lambda: sent.done() and sent.result() is not None, 30.0, what='the goal accepted')
    assert sent.result().accepted
    time.sleep(1.0)                              # the goal now waits for the servo's services
    proc.send_signal(signal.SIGTERM)
    t0 = time.monotonic()
    wait_for(lambda: proc.poll() is not None, 30.0, what='the identifier to end after SIGTERM')
    took = time.monotonic() - t0
    out = processes.output(proc)
    assert took < 8.0, f'{took:.1f} s after SIGTERM:\n{out[-2000:]}'
    assert proc.returncode == 0, out[-2000:]
