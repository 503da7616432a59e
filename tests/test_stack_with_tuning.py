"""`ros2 run flexbot_control stack --with-tuning` (DESIGN.md section 3): the tuner, identifier
and shaper compose with sim, servo and recorder in one process, loaded by their registered
component names, and serve their actions and services; initial_gains answers through it."""
from flexbot_msgs.srv import InitialGains
from rclpy.action import get_action_names_and_types

from harness import wait_for

ACTIONS = {'/flexbot/tuning/tune': 'flexbot_msgs/action/Tune',
           '/flexbot/identification/identify': 'flexbot_msgs/action/Identify',
           '/flexbot/shaping/shape': 'flexbot_msgs/action/Shape'}


def test_the_stack_composes_the_tuning_nodes(processes, graph):
    proc = processes.start(['ros2', 'run', 'flexbot_control', 'stack', '--no-recorder',
                            '--with-tuning'])
    node = graph.create_node('with_tuning_probe')

    def actions():
        return {n: t for n, t in get_action_names_and_types(node) if n in ACTIONS}
    wait_for(lambda: len(actions()) == 3 or proc.poll() is not None, 90.0,
             what='the three action servers')
    assert proc.poll() is None, processes.output(proc)
    assert {n: t[0] for n, t in actions().items()} == ACTIONS
    r = graph.call(node.create_client(InitialGains, '/flexbot/tuning/initial_gains'),
                   InitialGains.Request(joint='joint_1'), timeout=30.0)
    assert r.success, r.message
    assert r.gains.kp > 0 and r.gains.kv > 0
    out = processes.output(proc)
    assert 'tuner' in out and 'identifier' in out and 'shaper' in out, out
    assert processes.stop(proc) == 0
