"""The fallback `ros2` command (tools/ros2) against real nodes, run as processes.

The verbs under test: action list|info|send_goal (with feedback, nested goal messages, Ctrl-C
cancel, and the errors), node list, param list|get|set, topic hz|info|list, bag
record|info|play and interface show of an action; and each flexbot_msgs action type through
rclpy's ActionServer/ActionClient (goal, feedback, result, cancel). The graph is
tests/nodes/action_test_node.py (a stand-in identifier serving flexbot_msgs/action/Identify,
a ticking topic and a few parameters) and tests/nodes/tiny_node.py.
"""
import os
import re
import signal
import subprocess
import sys
import time

import pytest
import yaml

from harness import wait_for

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
ROS2 = [sys.executable, os.path.join(ROOT, 'tools', 'ros2')]
ACTION_NODE = os.path.join(HERE, 'nodes', 'action_test_node.py')
TINY_NODE = os.path.join(HERE, 'nodes', 'tiny_node.py')
IDENTIFY = '/flexbot/identification/identify'
IDENTIFY_TYPE = 'flexbot_msgs/action/Identify'


def ros2(env, *argv, timeout=60):
    """Run the fallback ros2 command to its end: (exit code, stdout, stderr)."""
    p = subprocess.run(ROS2 + list(argv), env=env, capture_output=True, text=True,
                       timeout=timeout, stdin=subprocess.DEVNULL)
    return p.returncode, p.stdout, p.stderr


def one_error_line(err):
    """The single line a user error prints (stderr without rclpy's log noise)."""
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, f'expected one error line, got: {err!r}'
    assert 'Traceback' not in err
    return lines[0]


def sections(out):
    """[(title, data)] of the 'Sending goal:', 'Feedback:' and 'Result:' blocks of send_goal's
    output, each block's indented lines parsed as YAML."""
    found, title, body = [], None, []
    for line in out.splitlines() + ['']:
        if title is not None and line.startswith('    '):
            body.append(line[4:])
            continue
        if title is not None:
            found.append((title, yaml.safe_load('\n'.join(body))))
            title, body = None, []
        if line in ('Sending goal:', 'Feedback:', 'Result:'):
            title = line[:-1]
    return found


def wait_visible(graph, *names, timeout=30):
    """Wait until the test's own graph sees these nodes: the CLI's list verbs show what the
    graph holds when they ask, so a node must be up (and discoverable) first."""
    probe = graph.nodes[0] if graph.nodes else graph.create_node('visibility_probe')

    def seen():
        have = {(ns.rstrip('/') + '/' + n) for n, ns in probe.get_node_names_and_namespaces()}
        return all(name in have for name in names)
    wait_for(seen, timeout, f'nodes {names} in the graph')


def start_action_node(processes, graph, *params):
    argv = [sys.executable, ACTION_NODE, '--ros-args']
    for p in params:
        argv += ['-p', p]
    proc = processes.start(argv, name='action_test_node')
    wait_visible(graph, '/action_test')
    return proc


@pytest.fixture
def action_node(processes, graph):
    return start_action_node(processes, graph, 'period:=0.25')


def test_action_list_info_and_send_goal_with_feedback(ros_env, action_node):
    code, out, err = ros2(ros_env, 'action', 'list', '-t', '--spin-time', '3.5')
    assert code == 0, err
    assert f'{IDENTIFY} [{IDENTIFY_TYPE}]' in out.splitlines()

    code, out, err = ros2(ros_env, 'action', 'info', IDENTIFY, '-t')
    assert code == 0, err
    lines = out.splitlines()
    assert lines[0] == f'Action: {IDENTIFY}'
    assert 'Action clients: 0' in lines
    i = lines.index('Action servers: 1')
    assert lines[i + 1] == f'    /action_test [{IDENTIFY_TYPE}]'

    freqs = [2.0, 5.0, 20.0]
    goal = f'{{joint: joint_2, method: sine_by_sine, frequencies: {freqs}, dwell: 1.5}}'
    code, out, err = ros2(ros_env, 'action', 'send_goal', '--feedback', IDENTIFY, IDENTIFY_TYPE,
                          goal)
    assert code == 0, out + err
    assert re.search(r'^Goal accepted with ID: [0-9a-f]{32}$', out, re.M), out
    blocks = sections(out)
    titles = [t for t, _ in blocks]
    assert titles == ['Sending goal'] + ['Feedback'] * len(freqs) + ['Result'], titles
    sent = blocks[0][1]
    assert sent['joint'] == 'joint_2' and sent['frequencies'] == freqs and sent['dwell'] == 1.5
    for k, (_, fb) in enumerate(blocks[1:-1], start=1):
        assert fb['block'] == k and fb['block_count'] == len(freqs)
        assert fb['frequency'] == freqs[k - 1]
        assert fb['progress'] == pytest.approx(k / len(freqs))
    result = blocks[-1][1]
    assert result['success'] is True
    assert result['message'] == 'identified joint_2 by sine_by_sine'
    assert result['frequencies'] == freqs
    assert len(result['closed_loop_magnitude']) == len(freqs)
    assert out.rstrip().splitlines()[-1] == 'Goal finished with status: SUCCEEDED'

    # Without --feedback the feedback is not printed; an aborted goal exits non-zero.
    code, out, err = ros2(ros_env, 'action', 'send_goal', IDENTIFY, IDENTIFY_TYPE,
                          '{joint: joint_1, method: fail, frequencies: [1.0, 2.0]}')
    assert code == 1, out + err
    assert 'Feedback:' not in out
    assert out.rstrip().splitlines()[-1] == 'Goal finished with status: ABORTED'


def test_send_goal_with_nested_messages(ros_env, action_node):
    """A Tune goal: its defaults, JointGains[] from YAML, nested results printed as YAML."""
    goal = ('{joints: [joint_1], iterations: 3, '
            'initial_gains: [{name: joint_1, kp: 10.0, kv: 0.23, ki: 0.1}]}')
    code, out, err = ros2(ros_env, 'action', 'send_goal', '-f', '/flexbot/tuning/tune',
                          'flexbot_msgs/action/Tune', goal)
    assert code == 0, out + err
    blocks = sections(out)
    assert blocks[0][0] == 'Sending goal'
    sent = blocks[0][1]
    # Fields the goal leaves out keep the definition's defaults (sec 3.7).
    assert (sent['b'], sent['alpha_0'], sent['alpha_r'], sent['amplitudes']) == \
        (0.1, 0.5, 0.5, [0.1])
    assert (sent['w1'], sent['w2'], sent['cost_side'], sent['mode']) == (1.0, 0.3, 'motor', 'pid')
    feedback = [d for t, d in blocks if t == 'Feedback']
    assert [f['iteration'] for f in feedback] == [1, 2, 3]
    assert feedback[0]['gains'] == [{'name': 'joint_1', 'kp': 10.0, 'kv': 0.23, 'ki': 0.1}]
    result = blocks[-1][1]
    assert result['final_gains'][0]['kp'] == pytest.approx(11.0)
    assert result['cost'] == pytest.approx([100.0, 50.0, 100.0 / 3])
    code, _, err = ros2(ros_env, 'action', 'send_goal', '/flexbot/tuning/tune',
                        'flexbot_msgs/action/Tune', '{initial_gains: [{name: joint_1, kq: 1}]}')
    assert code == 1 and "'initial_gains[0].kq' is not a field" in one_error_line(err)


def test_every_action_type_round_trips(ros_env):
    """Identify, Tune and Shape as built: goal, feedback, result and cancel with rclpy."""
    import threading
    import rclpy
    from rclpy.action import ActionClient, ActionServer, CancelResponse
    from rclpy.executors import MultiThreadedExecutor
    from flexbot_msgs.action import Identify, Shape, Tune

    def execute(cls):
        def run(handle):
            for _ in range(20):
                if handle.is_cancel_requested:
                    handle.canceled()
                    return cls.Result(message='canceled')
                handle.publish_feedback(cls.Feedback())
                time.sleep(0.05)
            handle.succeed()
            return cls.Result(success=True, message='done')
        return run

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(ros_env['ROS_DOMAIN_ID']))
    executor = MultiThreadedExecutor(context=ctx)
    node = rclpy.create_node('round_trip', context=ctx)
    executor.add_node(node)
    types = (Identify, Tune, Shape)
    servers = [ActionServer(node, cls, f'/rt/{cls.__name__}', execute(cls),
                            cancel_callback=lambda _g: CancelResponse.ACCEPT) for cls in types]
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()

    def done(future):
        wait_for(future.done, 10, 'an action future')
        return future.result()
    try:
        for cls in types:
            client = ActionClient(node, cls, f'/rt/{cls.__name__}')
            assert client.wait_for_server(timeout_sec=10)
            feedback = []
            handle = done(client.send_goal_async(cls.Goal(), feedback_callback=feedback.append))
            res = done(handle.get_result_async())
            assert (res.status, res.result.success, len(feedback)) == (4, True, 20), cls
            handle = done(client.send_goal_async(cls.Goal()))
            time.sleep(0.2)
            assert done(handle.cancel_goal_async()).goals_canceling
            res = done(handle.get_result_async())
            assert (res.status, res.result.message) == (5, 'canceled'), cls   # CANCELED
    finally:
        executor.shutdown(timeout_sec=2)
        for s in servers:
            s.destroy()
        node.destroy_node()
        ctx.try_shutdown()


def test_interface_show_action(ros_env):
    code, out, err = ros2(ros_env, 'interface', 'show', 'flexbot_msgs/action/Shape')
    assert code == 0, err
    top = [ln for ln in out.splitlines() if not ln.startswith(('#', '\t'))]
    assert top.count('---') == 2                                # goal --- result --- feedback
    goal, result, feedback = '\n'.join(top).split('---')
    assert 'trajectory_msgs/JointTrajectory trajectory' in goal
    assert 'float64 payload_mass -1.0' in goal
    assert 'float64[] load_error_after' in result
    assert 'string phase' in feedback
    assert '\tstring[] joint_names' in out                      # the nested type expanded


def test_send_goal_ctrl_c_cancels_the_goal(ros_env, processes, action_node):
    goal = '{joint: joint_1, method: sine_by_sine, frequencies: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10]}'
    cli = processes.start(ROS2 + ['action', 'send_goal', '-f', IDENTIFY, IDENTIFY_TYPE, goal],
                          name='send_goal')
    wait_for(lambda: processes.output(cli).count('Feedback:') >= 2, 30,
             'two feedback blocks from send_goal')
    os.killpg(cli.pid, signal.SIGINT)
    code = cli.wait(timeout=30)
    out = processes.output(cli)
    assert 'Canceling goal...' in out and 'Goal canceled.' in out, out
    assert out.rstrip().splitlines()[-1] == 'Goal finished with status: CANCELED', out
    result = sections(out)[-1]
    assert result[0] == 'Result'
    # The server saw the cancel (its message) before the ten blocks were through.
    done = int(re.fullmatch(r'canceled after block (\d+)', result[1]['message']).group(1))
    assert 2 <= done < 10
    assert code == 130


def test_send_goal_errors_are_one_line_and_non_zero(ros_env, action_node):
    # Goal rejected by the server (joint_9 is no joint).
    code, out, err = ros2(ros_env, 'action', 'send_goal', IDENTIFY, IDENTIFY_TYPE,
                          '{joint: joint_9}')
    assert code == 1 and 'rejected' in one_error_line(err), err
    assert 'Result:' not in out
    # The action exists with another type.
    code, _, err = ros2(ros_env, 'action', 'send_goal', IDENTIFY, 'flexbot_msgs/action/Tune',
                        '{}')
    assert code == 1
    line = one_error_line(err)
    assert IDENTIFY_TYPE in line and 'flexbot_msgs/action/Tune' in line
    # No such action server.
    code, _, err = ros2(ros_env, 'action', 'send_goal', '--timeout', '1', '/flexbot/nothing',
                        IDENTIFY_TYPE, '{}')
    assert code == 1 and '/flexbot/nothing' in one_error_line(err)
    code, _, err = ros2(ros_env, 'action', 'info', '/flexbot/nothing', '--timeout', '1')
    assert code == 1 and "unknown action '/flexbot/nothing'" in one_error_line(err)
    # Errors found before the graph is asked: malformed YAML, unknown field, unknown type.
    code, _, err = ros2(ros_env, 'action', 'send_goal', IDENTIFY, IDENTIFY_TYPE, '{joint: [a')
    assert code == 1 and 'not valid YAML' in one_error_line(err)
    code, _, err = ros2(ros_env, 'action', 'send_goal', IDENTIFY, IDENTIFY_TYPE, '{jont: a}')
    assert code == 1 and "'jont' is not a field" in one_error_line(err)
    code, _, err = ros2(ros_env, 'action', 'send_goal', IDENTIFY, IDENTIFY_TYPE,
                        '{frequencies: fast}')
    assert code == 1 and "bad value for 'frequencies'" in one_error_line(err)
    code, _, err = ros2(ros_env, 'action', 'send_goal', IDENTIFY, 'flexbot_msgs/action/Nope', '{}')
    assert code == 1 and 'flexbot_msgs/action/Nope' in one_error_line(err)
    code, _, err = ros2(ros_env, 'action', 'send_goal', IDENTIFY, 'flexbot_msgs/msg/JointGains',
                        '{}')
    assert code == 1, err


def in_parallel(*groups):
    """Run independent groups of CLI checks at once (each CLI call waits for discovery)."""
    from concurrent.futures import ThreadPoolExecutor
    with ThreadPoolExecutor(max_workers=len(groups)) as pool:
        for future in [pool.submit(g) for g in groups]:
            future.result()


def test_node_list_and_params(ros_env, processes, graph, action_node):
    processes.start([sys.executable, TINY_NODE], name='tiny_node')
    wait_visible(graph, '/doubler')

    def get(name):
        code, out, err = ros2(ros_env, 'param', 'get', '/action_test', name)
        assert code == 0, err
        return out.strip()

    def set_ok(node, name, value):
        code, out, err = ros2(ros_env, 'param', 'set', node, name, value)
        assert (code, out.strip()) == (0, 'Set parameter successful'), out + err

    def listing():
        code, out, err = ros2(ros_env, 'node', 'list', '--spin-time', '3.5')
        assert code == 0, err
        names = out.splitlines()
        assert '/action_test' in names and '/doubler' in names, names
        assert not any('_ros2cli_fallback' in n for n in names), names
        code, out, err = ros2(ros_env, 'param', 'list', '/action_test')
        assert code == 0, err
        assert all(ln.startswith('  ') for ln in out.splitlines())
        listed = {ln.strip() for ln in out.splitlines()}
        assert {'gain', 'label', 'limits', 'enabled', 'use_sim_time'} <= listed, listed

    def gain():
        assert get('gain') == 'Double value is: 1.5'
        # An integer for a double parameter is taken as the double (the node's type); a
        # relative node name works too.
        set_ok('action_test', 'gain', '2')
        assert get('gain') == 'Double value is: 2.0'
        # The node refuses a negative gain: its reason, exit 1, and the value stays.
        code, out, err = ros2(ros_env, 'param', 'set', '/action_test', 'gain', '-1.0')
        assert code == 1 and 'gain must be >= 0' in one_error_line(err), out + err
        assert get('gain') == 'Double value is: 2.0'

    def other_types():
        set_ok('/action_test', 'label', 'second')
        assert get('label') == 'String value is: second'
        set_ok('/action_test', 'enabled', 'false')
        assert get('enabled') == 'Boolean value is: False'

    def arrays():
        set_ok('/action_test', 'limits', '[1, 3.5]')
        assert get('limits') == 'Double values are: [1.0, 3.5]'

    def errors():
        # A wrong type is the node's refusal, one line.
        code, _, err = ros2(ros_env, 'param', 'set', '/action_test', 'enabled', 'high')
        assert code == 1 and 'Set parameter failed' in one_error_line(err)
        code, _, err = ros2(ros_env, 'param', 'get', '/action_test', 'nope')
        assert code == 1 and "'nope' not set" in one_error_line(err)
        code, _, err = ros2(ros_env, 'param', 'list', '/nobody', '--timeout', '1')
        assert code == 1 and "node '/nobody' not found" in one_error_line(err)

    in_parallel(listing, gain, other_types, arrays, errors)


def test_topic_info_and_hz(ros_env, processes, graph):
    start_action_node(processes, graph, 'tick_rate:=25.0')
    from std_msgs.msg import Float64
    probe = graph.create_node('probe')
    probe.create_subscription(Float64, '/test/ticks', lambda _m: None, 10)

    # Counts need every participant discovered: without a daemon a fresh process can take up
    # to a DDS announcement period (3 s) for one, hence --spin-time (as ros2cli's no-daemon
    # mode has it).
    def info_ticks():
        code, out, err = ros2(ros_env, 'topic', 'info', '/test/ticks', '--spin-time', '3.5')
        assert code == 0, err
        assert out.splitlines() == ['Type: std_msgs/msg/Float64', 'Publisher count: 1',
                                    'Subscription count: 1']

    def info_in():
        code, out, err = ros2(ros_env, 'topic', 'info', '/test/in', '--spin-time', '3.5')
        assert code == 0, err
        assert out.splitlines()[1:] == ['Publisher count: 0', 'Subscription count: 1']

    def unknown_and_list():
        code, _, err = ros2(ros_env, 'topic', 'info', '/test/none', '--timeout', '1')
        assert code == 1 and "unknown topic '/test/none'" in one_error_line(err)
        # topic list hides the topics inside the action (a name token starting with _).
        code, out, err = ros2(ros_env, 'topic', 'list', '--spin-time', '3.5')
        assert code == 0, err
        assert '/test/ticks' in out.splitlines() and '/_action/' not in out, out

    def hz():
        # 6 s: the publisher may take a DDS announcement period (3 s) to be matched.
        code, out, err = ros2(ros_env, 'topic', 'hz', '/test/ticks', '--duration', '6')
        assert code == 0, err
        rates = [float(r) for r in re.findall(r'^average rate: ([0-9.]+)$', out, re.M)]
        windows = [int(w) for w in re.findall(r'window: (\d+)$', out, re.M)]
        assert len(rates) >= 2, out
        assert rates[-1] == pytest.approx(25.0, rel=0.3), out
        assert windows == sorted(windows) and windows[-1] > windows[0], out

    def ticks():        # hz after info: its own subscription would count in the info
        info_ticks()
        hz()

    in_parallel(ticks, info_in, unknown_and_list)


def test_bag_record_info_play(ros_env, processes, graph, tmp_path):
    start_action_node(processes, graph, 'tick_rate:=20.0')
    bag = str(tmp_path / 'ticks.mcap')
    rec = processes.start(ROS2 + ['bag', 'record', '/test/ticks', '-o', bag], name='bag_record')
    wait_for(lambda: 'recording /test/ticks' in processes.output(rec), 30,
             'the recorder to subscribe to /test/ticks')
    time.sleep(2.0)
    assert processes.stop(rec) == 0, processes.output(rec)

    code, out, err = ros2(ros_env, 'bag', 'info', bag)
    assert code == 0, err
    m = re.search(r'Topic: /test/ticks \| Type: std_msgs/msg/Float64 \| Count: (\d+)', out)
    assert m, out
    count = int(m.group(1))
    assert 20 <= count <= 200, out       # about 2 s at 20 Hz, plus the recorder's start

    from std_msgs.msg import Float64
    got = []
    sink = graph.create_node('sink')
    sink.create_subscription(Float64, '/replayed/ticks', lambda m: got.append(m.data), 1000)
    # The replay's publisher is volatile: its delay (-d) must outlast the discovery of the
    # sink (up to about 2.5 s here) or the first messages go to no one.
    code, out, err = ros2(ros_env, 'bag', 'play', bag, '-r', '5', '--remap',
                          '/test/ticks:=/replayed/ticks', '-d', '4')
    assert code == 0, out + err
    assert f'played {count} messages' in err + out, out + err
    try:
        wait_for(lambda: len(got) >= count, 5, 'the replayed messages')
    except TimeoutError:
        pytest.fail(f'{len(got)} of {count} replayed messages arrived: {got}')
    assert len(got) == count
    assert got == [got[0] + k for k in range(count)]     # the recorded ticks, in order

    code, _, err = ros2(ros_env, 'bag', 'info', str(tmp_path / 'missing.mcap'))
    assert code == 1 and 'missing.mcap' in one_error_line(err)
    code, _, err = ros2(ros_env, 'bag', 'record')
    assert code == 1 and 'name the topics' in one_error_line(err)
