"""The servo and the tuners stand on the description, never on the simulator (issue 9 item 2,
DESIGN.md section 1): no control or tuning module imports flexbot_sim, and `ros2 run
flexbot_control servo` starts and holds with flexbot_sim absent from every search path (as on a
machine that drives a real robot), while the composed stack says clearly that the simulator is
not installed."""
import ast
import glob
import os
import subprocess
import sys

import pytest
from flexbot_msgs.msg import ServoStatus
from flexbot_msgs.srv import GetGains, SetTrajectory

from harness import wait_for

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), '..'))
PATH_VARS = ('PYTHONPATH', 'AMENT_PREFIX_PATH', 'CMAKE_PREFIX_PATH', 'PATH', 'LD_LIBRARY_PATH',
             'COLCON_PREFIX_PATH')


def _imports(path):
    tree = ast.parse(open(path, encoding='utf-8').read(), filename=path)
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.lineno, node.module


@pytest.mark.parametrize('package', ['flexbot_control', 'flexbot_tuning', 'flexbot_description',
                                     'flexbot_runtime'])
def test_no_module_of_the_controller_side_imports_the_simulator(package):
    modules = glob.glob(os.path.join(ROOT, 'ros2_ws', 'src', package, package, '**', '*.py'),
                        recursive=True)
    assert modules, package
    hits = [f'{os.path.relpath(m, ROOT)}:{line}: import {name}' for m in modules
            for line, name in _imports(m) if name.split('.')[0] == 'flexbot_sim']
    assert not hits, 'only the simulator may know the plant:\n' + '\n'.join(hits)


def _without_sim(env):
    """The environment with flexbot_sim's install prefix (and its build directory, which a
    --symlink-install puts on PYTHONPATH) removed from every search path."""
    prefixes = tuple(os.path.join(ROOT, 'ros2_ws', d, 'flexbot_sim') for d in ('install', 'build'))
    out = dict(env)
    for var in PATH_VARS:
        if var in out:
            out[var] = os.pathsep.join(p for p in out[var].split(os.pathsep)
                                       if p and not p.startswith(prefixes))
    return out


@pytest.fixture
def no_sim_env(ros_env, processes):
    env = _without_sim(ros_env)
    probe = subprocess.run([sys.executable, '-c', 'import flexbot_sim'], env=env,
                           capture_output=True, text=True, cwd='/', timeout=60)
    assert probe.returncode != 0, 'flexbot_sim is still importable: the test would prove nothing'
    processes.env = env
    return env


def test_the_servo_starts_and_holds_without_the_simulator(no_sim_env, processes, graph):
    servo = processes.start(['ros2', 'run', 'flexbot_control', 'servo'])
    node = graph.create_node('no_sim_probe')
    status = []
    node.create_subscription(ServoStatus, '/flexbot/servo/status', status.append, 10)
    wait_for(lambda: status, 60.0, what='the servo status (servo log:\n'
             f'{processes.output(servo)})')
    assert status[-1].state == 'waiting_for_robot'
    # its services answer: it holds, ready for a robot, with the nominal model loaded
    gains = graph.call(node.create_client(GetGains, '/flexbot/servo/get_gains'),
                       GetGains.Request(), timeout=30.0)
    assert gains.success and len(gains.gains) == 6
    r = graph.call(node.create_client(SetTrajectory, '/flexbot/servo/set_trajectory'),
                   SetTrajectory.Request(task='arc:joint_1'), timeout=30.0)
    assert r.success and r.samples > 0, r.message
    n = len(status)
    wait_for(lambda: len(status) >= n + 3, 10.0, what='the servo staying up')
    assert servo.poll() is None, processes.output(servo)
    out = processes.output(servo)
    assert 'Traceback' not in out and 'flexbot_sim' not in out, out


def test_the_stack_says_the_simulator_is_not_installed(no_sim_env, processes):
    proc = processes.start(['ros2', 'run', 'flexbot_control', 'stack', '--no-recorder'])
    wait_for(lambda: proc.poll() is not None, 60.0, what='the stack to exit')
    out = processes.output(proc)
    assert proc.returncode == 2, out
    assert "node component 'flexbot_sim::SimNode' is not installed" in out, out
    assert 'ros2 run flexbot_control servo' in out and 'Traceback' not in out, out
