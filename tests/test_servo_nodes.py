"""Sim and servo in separate `ros2 run` processes, driven by a plain service client (issue 4)."""
import math
import time

import pytest
from flexbot_msgs.msg import JointGains
from flexbot_msgs.srv import GetGains, RunIteration, SetGains, SetMode, SetTrajectory
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from harness import wait_for

NAMES = [f'joint_{i}' for i in range(1, 7)]
HOME = [0.0, 0.0, 0.0, 0.0, -1.5708, 0.0]


@pytest.fixture
def servo_graph(processes, graph):
    sim = processes.start(['ros2', 'run', 'flexbot_sim', 'sim'])
    servo = processes.start(['ros2', 'run', 'flexbot_control', 'servo'])
    node = graph.create_node('servo_client')
    clients = {name: node.create_client(t, f'/flexbot/servo/{name}') for name, t in (
        ('set_gains', SetGains), ('get_gains', GetGains), ('set_trajectory', SetTrajectory),
        ('set_mode', SetMode), ('run_iteration', RunIteration))}
    for name, c in clients.items():
        if not c.wait_for_service(timeout_sec=60.0):
            raise AssertionError(f'servo/{name} did not appear:\n' + processes.output(servo)
                                 + processes.output(sim))
    # the first answers right after discovery can be lost (the server not yet matched with
    # the client's response reader: harness.InProcessGraph.call); an idempotent get_gains,
    # repeated until one is answered, settles the matching before the tests' own requests
    # (CI: a test's first get_gains unanswered for 10 s)
    graph.call(clients['get_gains'], GetGains.Request(), timeout=30.0, retry_every=2.0)
    return graph, clients


def _gains(graph, clients):
    return [(g.name, g.kp, g.kv, g.ki) for g in
            graph.call(clients['get_gains'], GetGains.Request()).gains]


def _traj(points):
    t = JointTrajectory(joint_names=NAMES)
    for sec, q in points:
        p = JointTrajectoryPoint(positions=q)
        p.time_from_start.sec = int(sec)
        p.time_from_start.nanosec = int(round((sec - int(sec)) * 1e9))
        t.points.append(p)
    return t


def test_iteration_through_services(servo_graph):
    graph, c = servo_graph
    r = graph.call(c['set_trajectory'], SetTrajectory.Request(task='arc:joint_1'))
    assert r.success and r.samples == 5001, r.message
    r = graph.call(c['run_iteration'], RunIteration.Request(return_signals=True), timeout=120)
    assert r.success, r.message
    res = r.result
    assert res.status == 'ok' and res.samples == 5001
    assert math.isfinite(res.cost) and res.cost > 0
    assert res.cost == pytest.approx(sum(res.joint_cost), rel=1e-9)
    assert res.w1 == 1.0 and res.w2 == pytest.approx(0.3)
    assert len(r.signals.time) == 5001 and len(r.signals.motor_position) == 6 * 5001
    # the load-side arc really happened: 22.5 deg out and back on joint_1
    q1 = r.signals.load_position[0::6]
    assert max(q1) == pytest.approx(math.radians(22.5), abs=0.01)
    # a second run with the same gains and seed gives the same cost
    r2 = graph.call(c['run_iteration'], RunIteration.Request(), timeout=120)
    assert r2.result.cost == pytest.approx(res.cost, rel=1e-9)


def test_bad_requests_change_nothing(servo_graph):
    graph, c = servo_graph
    before = _gains(graph, c)
    nan = float('nan')
    bad_gains = [
        [JointGains(name='joint_1', kp=nan, kv=0.2, ki=0.1)],
        [JointGains(name='joint_1', kp=10.0, kv=-0.2, ki=0.1)],
        [JointGains(name='joint_7', kp=10.0, kv=0.2, ki=0.1)],
        [JointGains(name='joint_1', kp=10.0, kv=0.2, ki=0.1),
         JointGains(name='joint_1', kp=11.0, kv=0.2, ki=0.1)],
        [JointGains(name='joint_1', kp=10.0, kv=50.0, ki=0.1)],      # destabilising
        [],
    ]
    for gains in bad_gains:
        r = graph.call(c['set_gains'], SetGains.Request(gains=gains))
        assert not r.success and r.message, gains
    assert _gains(graph, c) == before
    for req in (SetTrajectory.Request(task='arc:joint_9'),
                SetTrajectory.Request(task='circle'),
                SetTrajectory.Request(),                                   # empty trajectory
                SetTrajectory.Request(trajectory=_traj([(0.0, HOME),
                                                        (1.0, [4.0] + HOME[1:])])),  # limit
                SetTrajectory.Request(trajectory=_traj([(0.0, HOME), (0.5, HOME[:5])]))):
        r = graph.call(c['set_trajectory'], req)
        assert not r.success and 'refused' in r.message, r.message
    r = graph.call(c['run_iteration'], RunIteration.Request())
    assert not r.success and 'set_trajectory' in r.message        # nothing loaded yet
    r = graph.call(c['set_mode'], SetMode.Request(mode='turbo'))
    assert not r.success and 'turbo' in r.message
    # a run request while one runs is refused; the running one finishes
    assert graph.call(c['set_trajectory'], SetTrajectory.Request(task='arc:joint_2')).success
    first = c['run_iteration'].call_async(RunIteration.Request())
    wait_for(lambda: graph.call(c['get_gains'], GetGains.Request()) is not None, 5)
    r = None
    for _ in range(50):
        r = graph.call(c['run_iteration'], RunIteration.Request())
        if not r.success and 'already running' in r.message:
            break
    assert r is not None and 'already running' in r.message, r.message
    wait_for(first.done, 120, what='the first iteration')
    assert first.result().result.status == 'ok', first.result().message
    assert _gains(graph, c) == before


def test_forced_unstable_gains_abort_and_the_servo_survives(servo_graph):
    graph, c = servo_graph
    assert graph.call(c['set_trajectory'], SetTrajectory.Request(task='arc:joint_1')).success
    r = graph.call(c['set_gains'], SetGains.Request(
        gains=[JointGains(name='joint_1', kp=10.0, kv=50.0, ki=0.1)], force=True))
    assert r.success, r.message
    r = graph.call(c['run_iteration'], RunIteration.Request(), timeout=120)
    assert not r.success and r.result.status == 'unstable', r.message
    assert r.result.samples < 5001
    r = graph.call(c['set_gains'], SetGains.Request(
        gains=[JointGains(name='joint_1', kp=10.0, kv=0.23, ki=0.1)]))
    assert r.success, r.message
    r = graph.call(c['run_iteration'], RunIteration.Request(), timeout=120)
    assert r.success and r.result.status == 'ok', r.message


def test_identification_and_dob_modes(servo_graph):
    from flexbot_msgs.msg import Excitation
    graph, c = servo_graph
    before = _gains(graph, c)
    nan = float('nan')
    for ex in (Excitation(type='sweep', joint='joint_9', amplitude=0.5, f_start=1.0, f_end=20.0,
                          duration=2.0),
               Excitation(type='sweep', joint='joint_1', amplitude=nan, f_start=1.0, f_end=20.0,
                          duration=2.0),
               Excitation(type='chirp', joint='joint_1', amplitude=0.5),
               Excitation(type='sweep', joint='joint_1', amplitude=0.5, f_start=1.0,
                          f_end=5000.0, duration=2.0)):          # beyond Nyquist
        r = graph.call(c['set_mode'], SetMode.Request(mode='identification', excitation=ex))
        assert not r.success and 'refused' in r.message, (ex, r.message)
    r = graph.call(c['set_mode'], SetMode.Request(
        mode='dob', tuned_gains=[JointGains(name='joint_1', kp=-1.0, kv=0.2, ki=0.1)]))
    assert not r.success
    assert _gains(graph, c) == before
    # identification of joint_1 (Fig. 2.7): Table 2.1 gains during the run, then back
    ex = Excitation(type='sweep', joint='joint_1', amplitude=0.5, f_start=2.0, f_end=30.0,
                    duration=2.0, logarithmic=True)
    r = graph.call(c['set_mode'], SetMode.Request(mode='identification', excitation=ex))
    assert r.success, r.message
    r = graph.call(c['run_iteration'], RunIteration.Request(return_signals=True), timeout=120)
    assert r.success and r.result.status == 'ok', r.message
    g1 = [g for g in r.result.gains if g.name == 'joint_1'][0]
    assert (g1.kp, g1.kv, g1.ki) == (0.0, 0.0, 0.0)        # Table 2.1: joint under test
    exc = r.signals.excitation[0::6]
    assert max(exc) == pytest.approx(0.5, rel=0.02) and max(map(abs, r.signals.excitation[1::6])) == 0
    assert _gains(graph, c) == before
    # DOB framework mode (eq. 4.3) runs the arc too
    assert graph.call(c['set_mode'], SetMode.Request(mode='dob')).success
    assert graph.call(c['set_trajectory'], SetTrajectory.Request(task='arc:joint_1')).success
    r = graph.call(c['run_iteration'], RunIteration.Request(), timeout=120)
    assert r.success and r.result.mode == 'dob', r.message


def test_sim_and_servo_survive_each_other_restarting(processes, graph):
    import signal
    sim = processes.start(['ros2', 'run', 'flexbot_sim', 'sim'])
    servo = processes.start(['ros2', 'run', 'flexbot_control', 'servo'])
    node = graph.create_node('restart_client')
    st = node.create_client(SetTrajectory, '/flexbot/servo/set_trajectory')
    run = node.create_client(RunIteration, '/flexbot/servo/run_iteration')
    assert st.wait_for_service(timeout_sec=60.0), processes.output(servo)
    assert graph.call(st, SetTrajectory.Request(task='step:joint_1'), timeout=60,
                      retry_every=2.0).success
    cost = graph.call(run, RunIteration.Request(), timeout=120).result.cost
    # the simulator dies and comes back: the servo keeps serving and runs the task again
    processes.stop(sim)
    sim = processes.start(['ros2', 'run', 'flexbot_sim', 'sim'])
    r = graph.call(run, RunIteration.Request(), timeout=120)
    assert r.success, r.message + '\n' + '\n'.join(
        line for line in processes.output(sim).splitlines() if 'stale' not in line)[-3000:]
    assert r.result.cost == pytest.approx(cost, rel=1e-9), processes.output(servo)[-3000:]
    # the servo is killed hard and restarted: the sim (braked meanwhile) follows the new one
    import os
    os.killpg(servo.pid, signal.SIGKILL)
    servo.wait(timeout=10)
    servo = processes.start(['ros2', 'run', 'flexbot_control', 'servo'])
    wait_for(lambda: 'servo loop ready' in processes.output(servo) or servo.poll() is not None,
             60, what='the restarted servo to start')
    assert servo.poll() is None, processes.output(servo)[-3000:]
    # the same client lives on: a request sent before it has discovered the new server goes to
    # the dead one (its participant is not timed out yet) and is lost, so it asks again until
    # answered (here within about 2 s of the new server's start)
    t0 = time.monotonic()
    try:
        r = graph.call(st, SetTrajectory.Request(task='step:joint_1'), timeout=60,
                       retry_every=2.0)
    except TimeoutError as e:   # seen once in CI: say what both nodes printed meanwhile
        pytest.fail(f'{e} ({time.monotonic() - t0:.1f} s after the restarted servo was ready)\n'
                    f'servo:\n{processes.output(servo)[-3000:]}\nsim:\n' + '\n'.join(
                        line for line in processes.output(sim).splitlines()
                        if 'stale' not in line)[-3000:])
    assert r.success, r.message
    r = graph.call(run, RunIteration.Request(), timeout=120)
    assert r.success, r.message
    assert r.result.cost == pytest.approx(cost, rel=1e-9)
    # and a client that comes with the new server (its own participant) is served at once
    from harness import InProcessGraph
    g2 = InProcessGraph(graph.domain_id)
    try:
        node2 = g2.create_node('restart_client2')
        get = node2.create_client(GetGains, '/flexbot/servo/get_gains')
        assert g2.call(get, GetGains.Request(), timeout=30).success
    finally:
        g2.close()
    assert sim.poll() is None and servo.poll() is None


_SLOW_CLIENT = r'''
import os, sys
sys.path.insert(0, os.environ["FLEXBOT_TESTS_DIR"])
from flexbot_msgs.srv import RunIteration
from harness import InProcessGraph
g = InProcessGraph(int(os.environ["ROS_DOMAIN_ID"]))
c = g.create_node("slow_client").create_client(RunIteration, "/flexbot/servo/run_iteration")
assert c.wait_for_service(timeout_sec=30)
print("sending", flush=True)
r = g.call(c, RunIteration.Request(return_signals=True, timeout=float(sys.argv[1])), timeout=120)
print("got", r.result.status, len(r.signals.time), flush=True)
g.close()
'''


def test_a_big_reply_to_a_slow_client_loses_no_command_of_a_slow_sim(servo_graph, processes):
    """A busy machine: the sim and the client that asked for the signals get no CPU while the
    servo sends a reply of several MB. The command the sim waits for must still arrive when it
    runs again. With the loop and the supervisor on one DDS participant the reply overflowed
    its shared-memory segment and Fast DDS reclaimed that command (servo_node's docstring): the
    sim's lockstep timeout braked the robot a second later and the next iteration aborted
    unstable. The pause is kept under the 1 s lockstep timeout; a longer one (a slow machine)
    judges nothing and is tried again (up to 3 times)."""
    import os
    import signal
    import subprocess
    import sys
    graph, c = servo_graph
    sim, servo = processes.procs[0], processes.procs[1]
    assert sim.args[:4] == ['ros2', 'run', 'flexbot_sim', 'sim'], sim.args
    # a 20 s hold at home: the 2.5 s wall-clock timeout ends it with ~5,000-10,000 samples
    # recorded, 2-4 MB of signals (the segment is 512 KB)
    r = graph.call(c['set_trajectory'], SetTrajectory.Request(
        trajectory=_traj([(0.0, HOME), (20.0, HOME)])))
    assert r.success, r.message
    env = dict(os.environ, FLEXBOT_TESTS_DIR=os.path.dirname(os.path.abspath(__file__)))
    judged = 0
    for attempt in range(3):
        timeouts = processes.output(sim).count('lockstep timeout')
        replies = processes.output(servo).count('timeout: no end within')
        child = subprocess.Popen([sys.executable, '-c', _SLOW_CLIENT, '2.5'], env=env,
                                 stdout=subprocess.PIPE, text=True)
        try:
            assert child.stdout.readline().strip() == 'sending'
            time.sleep(2.0)
            os.kill(child.pid, signal.SIGSTOP)       # the client takes no fragment meanwhile
            os.killpg(sim.pid, signal.SIGSTOP)       # nor the sim its command
            t_stop = time.monotonic()
            try:
                wait_for(lambda: processes.output(servo).count('timeout: no end within')
                         > replies, 10, what='the timed-out iteration\'s reply')
                time.sleep(0.1)                      # the reply sent after the log line
            finally:
                os.killpg(sim.pid, signal.SIGCONT)
                paused = time.monotonic() - t_stop
                time.sleep(0.2)
                os.kill(child.pid, signal.SIGCONT)
            assert child.wait(60) == 0
            assert child.stdout.read().startswith('got timeout')
        finally:
            if child.poll() is None:
                child.kill()
        time.sleep(1.5)              # a lost command: the sim's lockstep timeout by now
        if paused > 0.8:
            continue                 # too near the lockstep timeout to judge
        judged += 1
        assert processes.output(sim).count('lockstep timeout') == timeouts, (
            f'the sim lost its command while paused {paused:.2f} s:\n'
            + processes.output(sim)[-1500:])
        break
    if not judged:
        pytest.skip('the sim was paused too long each time to judge (a very slow machine)')
    # and the loop is fine: the arc repeats its cost of a separate run
    assert graph.call(c['set_trajectory'], SetTrajectory.Request(task='arc:joint_1')).success
    r = graph.call(c['run_iteration'], RunIteration.Request(), timeout=120)
    assert r.success and r.result.status == 'ok', r.message
