"""The composed stack (flexbot_control.stack) in process: both couplings of sim and servo.

'direct' hands each sample from the sim to the servo loop in process (the fast path);
'topics' makes the servo answer over /flexbot/motor/encoders and /flexbot/motor/command. Both
are lockstep, so they must run the same iteration to the same numbers, and both must publish
the same topics for observers.
"""
import math
import time

import numpy as np
import pytest
from flexbot_msgs.msg import MotorCommand, SimStatus
from flexbot_msgs.srv import Reset, RunIteration, SetTrajectory

from harness import ComposedStack, InProcessGraph, allocate_domain_id, wait_for


class Stack:
    """build_stack in an InProcessGraph (its executor thread spins the loop nodes) with the
    supervisor on its own executor, plus a client node; closed by close()."""

    def __init__(self, coupling):
        from flexbot_control.servo_node import spin_supervisor
        from flexbot_control.stack import build_stack
        self.graph = InProcessGraph(allocate_domain_id(), events=True)   # per-sample topics
        self.sup_exec = None
        try:
            nodes, self.sup = build_stack(self.graph.context, with_recorder=False,
                                          coupling=coupling)
            self.sim, self.loop = nodes[0], nodes[1]
            for n in nodes:
                self.graph.add(n)
            self.sup_exec, _ = spin_supervisor(self.sup, self.graph.context)
            self.graph.nodes.insert(0, self.sup)          # destroyed by graph.close()
            self.client = self.graph.create_node('stack_test_client')
            self.commands = []
            self.client.create_subscription(MotorCommand, '/flexbot/motor/command',
                                            self.commands.append, 10000)
            self.status = []
            self.client.create_subscription(SimStatus, '/flexbot/sim/status',
                                            self.status.append, 100)
        except Exception:
            self.close()
            raise

    def call(self, srv, name, request, timeout=60.0):
        cli = self.client.create_client(srv, name)
        return self.graph.call(cli, request, timeout=timeout)

    def close(self):
        if self.sup_exec is not None:
            self.sup_exec.shutdown(timeout_sec=2.0)
        self.graph.close()


def run_arc(coupling):
    stack = Stack(coupling)
    try:
        r = stack.call(SetTrajectory, '/flexbot/servo/set_trajectory',
                       SetTrajectory.Request(task='arc:joint_1'))
        assert r.success, r.message
        r = stack.call(RunIteration, '/flexbot/servo/run_iteration', RunIteration.Request())
        assert r.success, r.message
        res = r.result
        # observers see the command of every sample of the iteration
        t0 = res.start_time.sec * 10**9 + res.start_time.nanosec
        t1 = res.end_time.sec * 10**9 + res.end_time.nanosec

        def seen():
            return sum(t0 <= c.header.stamp.sec * 10**9 + c.header.stamp.nanosec <= t1
                       for c in list(stack.commands))
        wait_for(lambda: seen() == res.samples, 10.0, what=f'{res.samples} commands')
        if coupling == 'direct':        # the coupled sim never waits for a command
            wait_for(lambda: stack.status, 5.0, what='a sim status')
            assert stack.status[-1].state == 'running', stack.status[-1]
            assert stack.status[-1].missing_commands == 0
        return res
    finally:
        stack.close()


def test_a_start_planned_in_the_past_is_refused_so_the_supervisor_resets_again(ros_env):
    stack = Stack('direct')
    try:
        wait_for(lambda: stack.loop.samples > 50, 20.0, what='the loop running')
        assert stack.loop.start_at(0) is False              # sample 0 is long past
        assert getattr(stack.loop.core, '_start_stamp', None) is None
        assert stack.loop.start_at(stack.loop.last_stamp_ns + 10**9) is True
        assert stack.loop.start_at(0, late_ok=True) is True  # the last attempt starts anyway
    finally:
        stack.close()


def test_direct_and_topic_coupling_run_the_same_iteration(ros_env):
    direct = run_arc('direct')
    topics = run_arc('topics')
    assert direct.status == topics.status == 'ok'
    assert direct.samples == topics.samples > 4000
    assert math.isfinite(direct.cost) and direct.cost > 0
    assert direct.cost == pytest.approx(topics.cost, rel=1e-12)
    np.testing.assert_allclose(direct.load_error_rms, topics.load_error_rms, rtol=1e-12)
    np.testing.assert_allclose(direct.peak_torque, topics.peak_torque, rtol=1e-12)


def test_realtime_mode_with_the_direct_coupling_runs_the_lockstep_iteration(ros_env):
    """sim mode realtime: the sim steps on the wall clock; the coupled servo answers every
    sample at once, so the iteration equals the lockstep one and lasts its real time."""
    lockstep = run_arc('direct')
    stack = ComposedStack(allocate_domain_id(), args=['--ros-args', '-p', 'sim:mode:=realtime'])
    try:
        assert stack.sim.mode == 'realtime'
        assert stack.call(SetTrajectory, '/flexbot/servo/set_trajectory',
                          SetTrajectory.Request(task='arc:joint_1'), 30).success
        t0 = time.monotonic()
        r = stack.call(RunIteration, '/flexbot/servo/run_iteration', RunIteration.Request(), 60)
        wall = time.monotonic() - t0
        assert r.success, r.message
        assert r.result.cost == pytest.approx(lockstep.cost, rel=1e-12)
        assert r.result.samples == lockstep.samples
        task_s = r.result.samples * r.result.sample_time
        assert task_s <= wall < task_s + 5.0, (wall, task_s)   # real time, not faster
        assert stack.sim.late == 0 and stack.sim.missing == 0
    finally:
        stack.close()


class NaNController:
    """A coupled controller that answers NaN after a few good samples."""

    def __init__(self, good):
        self.good = good
        self.calls = 0

    def answer(self, sec, nanosec, theta, dtheta, q_load):
        self.calls += 1
        return np.zeros(6) if self.calls <= self.good else np.full(6, np.nan)


def test_a_coupled_controller_without_a_finite_torque_brakes_the_sim(ros_env):
    from flexbot_sim.sim_node import SimNode
    graph = InProcessGraph(int(ros_env['ROS_DOMAIN_ID']))
    try:
        sim = graph.add(SimNode(context=graph.context))
        with pytest.raises(TypeError, match='answer'):
            sim.attach_controller(object())
        ctrl = NaNController(good=50)
        cli = graph.create_node('nan_client').create_client(Reset, '/flexbot/sim/reset')
        r = graph.call(cli, Reset.Request(brakes=False), timeout=10.0)
        assert r.success, r.message
        assert not sim.robot.brakes.any()
        k0 = sim.k
        sim.attach_controller(ctrl)
        wait_for(lambda: sim.rejected > 0, 10.0, what='the NaN answer rejected')
        assert sim.robot.brakes.all()
        assert 'finite' in sim.last_rejection
        assert sim.k >= k0 + 50
        assert np.isfinite(sim.robot.q).all()
        # the sim keeps stepping (braked) and serving
        k1 = sim.k
        wait_for(lambda: sim.k > k1 + 100, 10.0, what='the sim stepping on')
        r = graph.call(cli, Reset.Request(brakes=True), timeout=10.0)
        assert r.success, r.message
    finally:
        graph.close()


def test_cpu_affinity_parameter_pins_or_refuses(ros_env):
    import os

    from rclpy.parameter import Parameter

    from flexbot_control.servo_node import ServoLoop
    from flexbot_sim.sim_node import SimNode
    graph = InProcessGraph(int(ros_env['ROS_DOMAIN_ID']))
    before = os.sched_getaffinity(0)
    try:
        with pytest.raises(ValueError, match='no CPU'):
            SimNode(context=graph.context,
                    parameter_overrides=[Parameter('cpu_affinity', value=[os.cpu_count()])])
        assert os.sched_getaffinity(0) == before            # refused: nothing changed
        cpu = max(before)
        loop = graph.add(ServoLoop(context=graph.context, subscribe_samples=False,
                                   parameter_overrides=[Parameter('cpu_affinity', value=[cpu])]))
        assert loop.cpus == {cpu} == os.sched_getaffinity(0)
    finally:
        graph.close()
        for tid in os.listdir('/proc/self/task'):
            try:
                os.sched_setaffinity(int(tid), before)
            except OSError:
                pass


@pytest.mark.parametrize('argv, says', [
    (['ros2', 'run', 'flexbot_sim', 'sim', '--ros-args', '-p', 'cpu_affinity:=[99]'],
     'no CPU [99]'),
    (['ros2', 'run', 'flexbot_control', 'servo', '--ros-args', '-p',
      'gains_preset:=table_9_9'], "gains_preset 'table_9_9' unknown"),
    (['ros2', 'run', 'flexbot_control', 'stack', '--no-recorder', '--ros-args', '-p',
      'sim:mode:=fast'], "mode must be 'lockstep' or 'realtime'"),
    (['ros2', 'run', 'flexbot_control', 'stack', '--no-recorder', '--ros-args', '-p',
      'sim:coupled_slice:=0.0'], 'coupled_slice must be in (0, 1]'),
    # a parameter of the wrong type (rclpy's own exception), one outside its range
    (['ros2', 'run', 'flexbot_control', 'servo', '--ros-args', '-p', 'rate:=fast'],
     "Trying to set parameter 'rate' to 'fast'"),
    (['ros2', 'run', 'flexbot_tuning', 'tuner', '--ros-args', '-p', 'call_timeout:=-1.0'],
     'call_timeout out of range'),
    (['ros2', 'run', 'flexbot_tuning', 'tuner', '--ros-args', '-p', 'scaling:=newton'],
     'scaling must be one of'),
    (['ros2', 'run', 'flexbot_control', 'stack', '--no-recorder', '--ros-args', '-p',
      'servo_supervisor:status_rate:=0.0'], 'status_rate out of range'),
    (['ros2', 'run', 'flexbot_sim', 'sim', '--ros-args', '-p', 'lockstep_timeout:=-1.0'],
     'lockstep_timeout out of range'),
    (['ros2', 'run', 'flexbot_tuning', 'identifier', '--ros-args', '-p',
      'two_mass_band:=[30.0, 2.0]'], 'two_mass_band must be [low, high]'),
    (['ros2', 'run', 'flexbot_tuning', 'shaper', '--ros-args', '-p', 'service_timeout:=0.0'],
     'service_timeout out of range'),
])
def test_a_bad_start_parameter_exits_2_saying_which(processes, argv, says):
    proc = processes.start(argv)
    wait_for(lambda: proc.poll() is not None, 60.0, what=f'{argv[2:4]} to exit')
    out = processes.output(proc)
    assert proc.returncode == 2, out
    assert 'cannot start' in out and says in out, out
    assert 'Traceback' not in out, out


def test_ctrl_c_on_the_recording_stack_finishes_the_file_quietly(processes, graph, tmp_path):
    """`stack --record` stopped by SIGINT mid-stream: exit 0, no FATAL or traceback, and a
    finished file that rosbags reads with every per-sample topic to the last sample or two."""
    from rosbags.highlevel import AnyReader
    out = tmp_path / 'ctrl_c.mcap'
    proc = processes.start(['ros2', 'run', 'flexbot_control', 'stack', '--record', str(out)])
    status = []
    graph.create_node('ctrl_c_probe').create_subscription(
        SimStatus, '/flexbot/sim/status', status.append, 10)
    wait_for(lambda: any(s.step > 4000 for s in status), 60.0, what='the stack streaming')
    t0 = time.monotonic()
    rc = processes.stop(proc)                     # SIGINT first
    stop_s = time.monotonic() - t0
    with open(proc.log_file.name, errors='replace') as f:
        text = f.read()
    assert rc == 0, text[-2000:]
    assert stop_s < 4.0, f'SIGINT took {stop_s:.1f} s: ' + text[-2000:]
    assert 'FATAL' not in text and 'Traceback' not in text, text[-2000:]
    with AnyReader([out]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    n = counts['/flexbot/motor/encoders']
    assert n > 4000, counts
    for topic in ('/flexbot/imu', '/flexbot/load/joint_states', '/flexbot/load/tool_pose',
                  '/clock', '/flexbot/motor/command'):
        assert abs(counts[topic] - n) <= 2, counts


@pytest.mark.parametrize('cut_at', ['[servo]: servo loop ready', '[recorder]: recording to',
                                    'stack ready'])
def test_sigterm_while_the_stack_starts_ends_it_with_a_finished_record(processes, tmp_path,
                                                                       cut_at):
    """A demo SIGKILLed as its stack starts sends the stack SIGTERM (the parent-death signal)
    while its nodes are still being built: the start is cut off, the nodes made are destroyed
    (the record finished) and the process ends at once with 0, no traceback (a tuning node
    built on the shut-down context raised and left the process to a hang in CI)."""
    import signal

    from mcap.reader import make_reader
    out = tmp_path / 'cut.mcap'
    proc = processes.start(['ros2', 'run', 'flexbot_control', 'stack', '--record', str(out),
                            '--with-tuning'])
    wait_for(lambda: cut_at in processes.output(proc) or proc.poll() is not None, 90.0,
             what=f'the stack log saying {cut_at!r}', period=0.005)
    proc.send_signal(signal.SIGTERM)
    t0 = time.monotonic()
    wait_for(lambda: proc.poll() is not None, 20.0, what='the stack to end after SIGTERM')
    took = time.monotonic() - t0
    text = processes.output(proc)
    assert proc.returncode == 0, text[-3000:]
    assert 'Traceback' not in text, text[-3000:]
    # its callback threads get 3 s (flexbot_runtime.orphans.end_despite_stuck_callbacks)
    assert took < 8.0, f'{took:.1f} s after SIGTERM: ' + text[-3000:]
    if '[recorder]: recording to' in text:       # the recorder was built: its file is whole
        with open(out, 'rb') as f:
            assert make_reader(f).get_summary() is not None, text[-3000:]
    else:
        assert not out.exists(), text[-3000:]
