#!/usr/bin/env python3
"""Benchmark of the closed sim-servo loop in lockstep at 2 kHz (issue 4, item 7). Prints figures.

What it runs, in one go (about 2.5 minutes on the 2-core machine):
1. composed: SimNode + ServoLoop on one rclpy.experimental.EventsExecutor in one thread, the
   ServoSupervisor on its own executor (flexbot_control.stack.build_stack(ctx,
   with_recorder=False, coupling=...) + servo_node.spin_supervisor, as `ros2 run
   flexbot_control stack`); a client in another context loads a 10 s explicit JointTrajectory
   (home posture, then a slow joint_1 move) and calls servo/run_iteration; samples/s from the
   sim's sample counter (SimNode.k) and the wall clock around the call. Both couplings: direct
   (the stack's default: the sim hands each sample to the servo loop in process, every topic
   still published) and topics (an in-process DDS round trip per sample).
2. separate processes: `ros2 run flexbot_sim sim` + `ros2 run flexbot_control servo`, driven
   the same way, not pinned and pinned (cpu_affinity [0] and [1]); samples/s from the step
   counter of /flexbot/sim/status and the wall clock, plus the status's own real_time_factor.
3. bare DDS ping-pong of sensor_msgs/JointState (6 joints), stream QoS, raw CDR bytes as the
   nodes send them: in one process (two nodes on one EventsExecutor) and across two processes
   (scripts/bench_echo.py as the echo subprocess) with the nodes' executors, not pinned and
   pinned like the separate nodes; typed messages (the kind of DESIGN.md section 5's table) and
   the SingleThreadedExecutor for reference.
4. a profile of the composed loop thread (direct coupling): cProfile, grouped by where each
   sample's time goes; and, with py-spy installed, a native sampling profile of the same
   thread, grouped alike.
5. the RNE feedforward of a 4,000-sample six-joint trajectory (target < 20 ms).
Ends with the summary table. Every figure is measured in this run; nothing is hard-coded.

Before/after (the loop speed of two versions of the code on the same machine load):
``--before ROOT`` (a checkout or git worktree of an earlier commit, e.g. ``git worktree add
--detach /tmp/flexbot-before <commit>``) runs the loop setups (``--setups``, default all four)
alternately on that code and on the code of the checkout this script is in, ``--rounds`` times
each, every run in a child process of its own whose PYTHONPATH puts that checkout's
flexbot_sim, flexbot_control, flexbot_runtime and flexbot_description sources ahead of the
installed ones (the separate processes inherit it; so a script run from a worktree of a commit
measures that commit); it prints every run with the load average at its start and a table of the best of each.
No ping-pong, profile or feedforward then (they do not depend on the loop's code).

Usage: scripts/bench_loop.py [--domain 91] [--iterations 2] [--pingpong-seconds 2] [--no-py-spy]
                             [--setups direct,topics,separate,pinned]
                             [--before ROOT [--rounds 3]]
The figures go to stdout; the nodes' log lines go to stderr (`2>/dev/null` to drop them), among
them a FATAL "Exception in 'subscriptions' callback" each time the benchmark ends a spin on
purpose (StopLoop, see ComposedStack).
Each part runs on its own ROS_DOMAIN_ID (--domain .. --domain+6) with discovery limited to
localhost; every subprocess runs in its own process group and is killed at the end (finally).
"""
import argparse
import cProfile
import io
import json
import os
import pstats
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections import defaultdict

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'   # before rclpy reads it
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, 'tests'))   # the launch-free harness

import numpy as np  # noqa: E402
import rclpy  # noqa: E402
from builtin_interfaces.msg import Duration  # noqa: E402
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor  # noqa: E402
from rclpy.experimental import EventsExecutor  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402
from rclpy.task import Future  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Empty  # noqa: E402
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint  # noqa: E402

from flexbot_control.servo_node import spin_supervisor  # noqa: E402
from flexbot_control.stack import build_stack  # noqa: E402
from flexbot_msgs.msg import SimStatus  # noqa: E402
from flexbot_msgs.srv import RunIteration, SetTrajectory  # noqa: E402
from flexbot_runtime.qos import STREAM_QOS  # noqa: E402
from flexbot_runtime.spinning import set_cpu_affinity  # noqa: E402
from harness import InProcessGraph, ProcessGroup, wait_for  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_echo import spin_events  # noqa: E402

RATE = 2000.0
ALL_CPUS = frozenset(os.sched_getaffinity(0))
DT = 1.0 / RATE
JOINTS = [f'joint_{i}' for i in range(1, 7)]
HOME = [0.0, 0.0, 0.0, 0.0, -1.5708, 0.0]
TARGET = {'composed': 4.0, 'separate': 1.2}   # real-time factor, issue 4 item 7


def log(*args):
    print(*args, flush=True)


# ---------------------------------------------------------------------------- the task
def ten_second_trajectory():
    """10 s load-side task: hold home 1 s, joint_1 0 -> 0.3 rad -> 0 (slow), hold to 10 s."""
    msg = JointTrajectory(joint_names=JOINTS)
    for t, j1 in ((0.0, 0.0), (1.0, 0.0), (5.0, 0.3), (9.0, 0.0), (10.0, 0.0)):
        q = list(HOME)
        q[0] = j1
        sec = int(t)
        msg.points.append(JointTrajectoryPoint(
            positions=q, time_from_start=Duration(sec=sec, nanosec=int(round((t - sec) * 1e9)))))
    return msg


class Client:
    """Service client + /flexbot/sim/status listener in its own context (harness graph)."""

    def __init__(self, domain):
        self.t_created = time.perf_counter()
        self.graph = InProcessGraph(domain)
        self.node = self.graph.create_node('bench_client')
        self.set_traj = self.node.create_client(SetTrajectory, '/flexbot/servo/set_trajectory')
        self.run = self.node.create_client(RunIteration, '/flexbot/servo/run_iteration')
        self.status = []          # (receive perf_counter, SimStatus)
        self.node.create_subscription(SimStatus, '/flexbot/sim/status', self._on_status, 50)

    def _on_status(self, msg):
        self.status.append((time.perf_counter(), msg))

    def load_task(self):
        r = self.graph.call(self.set_traj, SetTrajectory.Request(
            trajectory=ten_second_trajectory()), timeout=30.0)
        if not r.success:
            raise RuntimeError(f'set_trajectory failed: {r.message}')
        return r

    def run_iteration(self, counter=None):
        """Call run_iteration; returns a dict of the timing (counter(): the sim's sample index)."""
        n_status = len(self.status)
        k0 = counter() if counter else None
        t0 = time.perf_counter()
        r = self.graph.call(self.run, RunIteration.Request(timeout=60.0), timeout=90.0)
        t1 = time.perf_counter()
        k1 = counter() if counter else None
        st = [(t, s) for t, s in self.status[n_status:] if t0 <= t <= t1]
        out = {'response': r, 'wall': t1 - t0, 'task_samples': r.result.samples,
               'status_rtf': [s.real_time_factor for _, s in st[1:]], 'n_status': len(st)}
        if k0 is not None:
            out['samples'] = k1 - k0
        if len(st) >= 2:
            (ta, sa), (tb, sb) = st[0], st[-1]
            out['status_samples_per_s'] = (sb.step - sa.step) / (tb - ta)
        return out

    def close(self):
        self.graph.close()


def report_iteration(label, it):
    r = it['response']
    line = (f'  {label}: {r.result.status} {r.result.samples} task samples, call {it["wall"]:.2f} s'
            f' wall; cost {r.result.cost:.4g}')
    if 'samples' in it:
        sps = it['samples'] / it['wall']
        line += (f'; sim advanced {it["samples"]} samples -> {sps:,.0f} samples/s, '
                 f'RTF {sps / RATE:.2f}')
    if 'status_samples_per_s' in it:
        line += (f'; sim/status steps -> {it["status_samples_per_s"]:,.0f} samples/s '
                 f'(RTF {it["status_samples_per_s"] / RATE:.2f})')
    if it['status_rtf']:
        line += (f'; sim/status real_time_factor median {statistics.median(it["status_rtf"]):.2f}'
                 f' ({len(it["status_rtf"])} msgs)')
    else:
        line += f'; {it["n_status"]} sim/status msgs received during the call'
    log(line)
    log(f'    servo: {r.message}')


# ---------------------------------------------------------------------------- composed stack
class StopLoop(Exception):
    """Raised by a callback in the loop thread to end the spin (the executors pass it up)."""


class ComposedStack:
    """build_stack(ctx, with_recorder=False) + spin_supervisor; the loop nodes on one
    EventsExecutor in one thread, spun in `mode` (bench_echo.SPIN_MODES; 'slices' is what
    stack.main does). A 'bench_ctl' node on the same executor ends the spin from inside the
    loop thread when /bench/stop arrives (its callback raises StopLoop): an idle
    EventsExecutor.spin() cannot be woken from another thread, and shutting the context down
    under the running loop would fail its publishers mid-sample."""

    def __init__(self, domain, mode='slices', profile=False, coupling='direct'):
        self.mode = mode
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.nodes, self.sup = build_stack(self.ctx, with_recorder=False, coupling=coupling)
        self.sim = self.nodes[0]
        self.sup_exec, self.sup_thread = spin_supervisor(self.sup, self.ctx)
        self.ctl = rclpy.create_node('bench_ctl', context=self.ctx)
        self.ctl.create_subscription(Empty, '/bench/stop', self._on_stop, 10)
        self.ex = EventsExecutor(context=self.ctx)
        for n in self.nodes + [self.ctl]:
            self.ex.add_node(n)
        self.profiler = cProfile.Profile() if profile else None
        self.spin_wall = None
        self.spin_samples = None
        self.error = None
        self.closing = False
        self.entries = 0          # times the loop thread (re)entered the spin
        self._stop_pub = None
        self.thread = threading.Thread(target=self._spin, name='bench-loop', daemon=True)
        self.thread.start()

    def _on_stop(self, _msg):
        raise StopLoop()

    def _spin(self):
        k0 = self.sim.k
        t0 = time.perf_counter()
        if self.profiler:
            self.profiler.enable()
        try:
            while True:
                self.entries += 1
                try:
                    spin_events(self.ex, self.ctx, self.mode)
                except StopLoop:
                    if not self.closing:
                        continue          # re-enter, in the (new) self.mode
                break
        except ExternalShutdownException:
            pass
        except Exception as exc:  # noqa: BLE001 - reported by close()
            self.error = exc
        finally:
            if self.profiler:
                self.profiler.disable()
            self.spin_wall = time.perf_counter() - t0
            self.spin_samples = self.sim.k - k0

    def _stop_loop(self, client):
        """Publish /bench/stop from the client's context: the loop thread raises StopLoop."""
        if self._stop_pub is None:
            self._stop_pub = client.node.create_publisher(Empty, '/bench/stop', 10)
            wait_for(lambda: self._stop_pub.get_subscription_count() > 0, 10.0,
                     what='bench_ctl match')
        self._stop_pub.publish(Empty())

    def switch_mode(self, client, mode):
        """Make the loop thread spin in `mode` from now on (the loop pauses for one message)."""
        if mode == self.mode:
            return
        n = self.entries
        self.mode = mode
        for _ in range(20):
            self._stop_loop(client)
            try:
                wait_for(lambda: self.entries > n, 0.5, what='the loop to re-enter its spin')
                return
            except TimeoutError:
                continue
        raise RuntimeError(f'could not switch the loop to {mode}')

    def close(self, client):
        """Stop the loop through /bench/stop, published from the client's context."""
        self.closing = True
        try:
            for _ in range(50):
                self._stop_loop(client)
                self.thread.join(0.2)
                if not self.thread.is_alive():
                    break
        finally:
            if self.thread.is_alive():
                log('  WARNING: the loop thread did not stop; shutting the context down')
                self.ctx.try_shutdown()
                self.thread.join(5.0)
            self.sup_exec.shutdown(timeout_sec=1.0)
            for n in [self.sup, self.ctl] + self.nodes:
                try:
                    n.destroy_node()
                except Exception:  # noqa: BLE001
                    pass
            self.ctx.try_shutdown()
            self.sup_thread.join(5.0)
        if self.error:
            raise self.error


COMPOSED_LABEL = {
    'slices': 'servo_node.spin_until_shutdown, as stack.main',
}
COUPLING_LABEL = {
    'direct': 'the sim hands each sample to the servo in process (stack default)',
    'topics': 'the servo answers over /flexbot/motor/encoders -> /flexbot/motor/command',
}


def run_composed(domain, coupling, rounds):
    """One composed stack with `coupling`; `rounds` iterations. Returns [iteration timing]."""
    log(f'\n[1{"a" if coupling == "direct" else "b"}] composed stack, coupling {coupling} '
        f'(domain {domain}): {COUPLING_LABEL[coupling]}; sim + servo loop on one '
        'EventsExecutor thread spun as stack.main')
    stack = ComposedStack(domain, 'slices', coupling=coupling)
    client = Client(domain)
    its = []
    try:
        wait_for(lambda: client.run.wait_for_service(0.1), 30.0, what='servo/run_iteration')
        r = client.load_task()
        log(f'  set_trajectory: {r.message}')
        for i in range(rounds):
            it = client.run_iteration(counter=lambda: stack.sim.k)
            report_iteration(f'iteration {i + 1}', it)
            its.append(it)
        t_run = time.perf_counter() - client.t_created
        n_status = len(client.status)
    finally:
        stack.close(client)
        client.close()
    log(f'  /flexbot/sim/status: {n_status} messages in {t_run:.1f} s (status_rate 5 Hz; the '
        'sim\'s timers are on the loop\'s EventsExecutor)')
    return its


# ---------------------------------------------------------------------------- separate processes
def ros_env(domain):
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(domain)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['PYTHONUNBUFFERED'] = '1'
    return env


def stop_group(group):
    for proc in reversed(group.procs):
        try:
            group.stop(proc, grace=2.0)
        except Exception as exc:  # noqa: BLE001
            log(f'  WARNING: stopping {proc.args}: {exc}')
    group.procs.clear()


def run_separate(domain, iterations, log_dir, pinned=False):
    """`ros2 run flexbot_sim sim` + `ros2 run flexbot_control servo`; pinned: each process on
    its own CPU through their cpu_affinity parameters (sim CPU 0, servo CPU 1)."""
    sim_args = ['--ros-args', '-p', 'cpu_affinity:=[0]'] if pinned else []
    servo_args = ['--ros-args', '-p', 'cpu_affinity:=[1]'] if pinned else []
    servo_argv = ['ros2', 'run', 'flexbot_control', 'servo'] + servo_args
    log(f'\n[2{"b" if pinned else "a"}] separate processes (domain {domain}): ros2 run '
        f'flexbot_sim sim {" ".join(sim_args)}, ros2 run flexbot_control servo '
        f'{" ".join(servo_args)}' + (' (pinned: each process on its own CPU)' if pinned else
                                     ' (not pinned)'))
    group = ProcessGroup(ros_env(domain), log_dir)
    client = None
    its = []
    try:
        sim = group.start(['ros2', 'run', 'flexbot_sim', 'sim'] + sim_args, name='sim')
        servo = group.start(servo_argv, name='servo')
        client = Client(domain)
        wait_for(lambda: client.run.wait_for_service(0.1), 60.0, what='servo/run_iteration')
        try:
            wait_for(lambda: client.status and client.status[-1][1].state in ('running',
                                                                               'waiting'),
                     20.0, what='the sim in lockstep')
        except TimeoutError as exc:
            last = client.status[-1][1] if client.status else None
            log(f'  WARNING: {exc}; sim state {last.state if last else "?"}: '
                f'{last.message if last else "no status"}')
        r = client.load_task()
        log(f'  set_trajectory: {r.message}')
        for i in range(iterations):
            it = client.run_iteration()
            report_iteration(f'iteration {i + 1}', it)
            its.append(it)
        for p in (sim, servo):
            if p.poll() is not None:
                log(f'  WARNING: {p.args} exited with {p.returncode}')
    finally:
        if client is not None:
            client.close()
        stop_group(group)
    return its


# ---------------------------------------------------------------------------- ping-pong
def _joint_state():
    return JointState(name=JOINTS, position=[0.1] * 6, velocity=[0.2] * 6, effort=[0.3] * 6)


def pingpong(domain, seconds, mode, remote=None, typed=False, log_dir=None, pin=False):
    """Round trips/s of a JointState ping-pong over `seconds`.

    mode: how this process spins (bench_echo.SPIN_MODES on an EventsExecutor in a thread, or
    'single': a SingleThreadedExecutor in this thread, as rclpy.spin). remote: None = the echo
    node in this process on the same executor, else the echo's mode in a bench_echo.py
    subprocess. typed: typed messages instead of raw CDR bytes. pin: this process on CPU 0 and
    the echo process on CPU 1 for the measurement (as the pinned sim and servo). Raises
    RuntimeError when no pong comes back."""
    if pin:
        set_cpu_affinity([0])
        try:
            return pingpong(domain, seconds, mode, remote, typed, log_dir, pin=False) \
                if remote is None else _pingpong(domain, seconds, mode, remote, typed, log_dir,
                                                 ['--cpu-affinity', '1'])
        finally:
            set_cpu_affinity(sorted(ALL_CPUS))
    return _pingpong(domain, seconds, mode, remote, typed, log_dir, [])


def _pingpong(domain, seconds, mode, remote, typed, log_dir, echo_args):
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    group = ProcessGroup(ros_env(domain), log_dir) if remote else None
    nodes = []
    try:
        a = rclpy.create_node('bench_ping', context=ctx)
        nodes.append(a)
        pa = a.create_publisher(JointState, '/bench/ping', STREAM_QOS)
        st = {'n': 0, 't1': None}
        done = Future()

        def on_pong(data):
            st['n'] += 1
            now = time.perf_counter()
            if now < st['deadline']:
                pa.publish(data)
            else:
                st['t1'] = now
                if mode == 'single':
                    done.set_result(True)
                else:
                    raise StopLoop()     # ends the spin from inside the loop thread

        a.create_subscription(JointState, '/bench/pong', on_pong, STREAM_QOS, raw=not typed)
        if remote:
            argv = [sys.executable, os.path.join(ROOT, 'scripts', 'bench_echo.py'),
                    '--executor', remote] + (['--typed'] if typed else []) + echo_args
            echo = group.start(argv, name=f'echo-{remote}')
            wait_for(lambda: 'ready' in group.output(echo) or echo.poll() is not None, 30.0,
                     what='the echo process')
            if echo.poll() is not None:
                raise RuntimeError(f'echo process died: {group.output(echo)}')
        else:
            b = rclpy.create_node('bench_echo', context=ctx)
            nodes.append(b)
            pb = b.create_publisher(JointState, '/bench/pong', STREAM_QOS)
            b.create_subscription(JointState, '/bench/ping', pb.publish, STREAM_QOS,
                                  raw=not typed)
            wait_for(lambda: pb.get_subscription_count() > 0, 10.0, what='pong match')
        wait_for(lambda: pa.get_subscription_count() > 0, 10.0, what='ping match')
        first = _joint_state() if typed else serialize_message(_joint_state())
        ex = SingleThreadedExecutor(context=ctx) if mode == 'single' else \
            EventsExecutor(context=ctx)
        for n in nodes:
            ex.add_node(n)
        # the first ping goes out before the executor spins (an idle EventsExecutor.spin()
        # cannot be woken from another thread); its event waits in the queue
        st['t0'] = time.perf_counter()
        st['deadline'] = st['t0'] + seconds
        pa.publish(first)
        if mode == 'single':
            ex.spin_until_future_complete(done, timeout_sec=seconds + 4.0)
            ex.shutdown(timeout_sec=1.0)
        else:
            def spin():
                try:
                    spin_events(ex, ctx, mode)
                except (StopLoop, ExternalShutdownException):
                    pass
            th = threading.Thread(target=spin, daemon=True, name='bench-pingpong')
            th.start()
            th.join(seconds + 4.0)
            if th.is_alive() and mode != 'spin':
                ctx.try_shutdown()       # finite waits: the loop sees it
                th.join(2.0)
            if th.is_alive():
                raise RuntimeError('ping-pong thread stuck in EventsExecutor.spin()')
        if st['t1'] is None:
            raise RuntimeError(f'no answer: {st["n"]} round trips in {seconds + 4.0:g} s')
        return st['n'] / (st['t1'] - st['t0'])
    finally:
        for n in nodes:
            try:
                n.destroy_node()
            except Exception:  # noqa: BLE001
                pass
        ctx.try_shutdown()
        if group:
            stop_group(group)


def pingpong_inprocess(domain, seconds, modes, rounds):
    """Raw JointState ping-pong between two nodes on one EventsExecutor, `rounds` x each spin
    mode in turn (same background load for all). Returns {mode: [round trips/s, ...]}."""
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    nodes = []
    try:
        a = rclpy.create_node('bench_ping', context=ctx)
        b = rclpy.create_node('bench_echo', context=ctx)
        nodes += [a, b]
        pa = a.create_publisher(JointState, '/bench/ping', STREAM_QOS)
        pb = b.create_publisher(JointState, '/bench/pong', STREAM_QOS)
        b.create_subscription(JointState, '/bench/ping', pb.publish, STREAM_QOS, raw=True)
        st = {}

        def on_pong(data):
            st['n'] += 1
            now = time.perf_counter()
            if now < st['deadline']:
                pa.publish(data)
            else:
                st['t1'] = now
                raise StopLoop()

        a.create_subscription(JointState, '/bench/pong', on_pong, STREAM_QOS, raw=True)
        wait_for(lambda: pa.get_subscription_count() > 0 and pb.get_subscription_count() > 0,
                 10.0, what='ping-pong match')
        ex = EventsExecutor(context=ctx)
        ex.add_node(a)
        ex.add_node(b)
        first = serialize_message(_joint_state())
        out = {m: [] for m in modes}

        def run():
            for _ in range(rounds):
                for mode in modes:
                    st.update(n=0, t1=None)
                    st['t0'] = time.perf_counter()
                    st['deadline'] = st['t0'] + seconds
                    pa.publish(first)     # from the loop thread, before it spins
                    try:
                        spin_events(ex, ctx, mode)
                    except StopLoop:
                        pass
                    out[mode].append(st['n'] / (st['t1'] - st['t0']))

        th = threading.Thread(target=run, daemon=True, name='bench-pingpong')
        th.start()
        th.join(rounds * len(modes) * (seconds + 5.0))
        if th.is_alive():
            raise RuntimeError('in-process ping-pong stuck')
        return out
    finally:
        for n in nodes:
            try:
                n.destroy_node()
            except Exception:  # noqa: BLE001
                pass
        ctx.try_shutdown()


PINGPONG_CASES = [
    # key, label, kwargs of pingpong()
    ('in_typed', 'in-process, EventsExecutor slices, typed', dict(mode='slices', typed=True)),
    ('two_events', '2 processes, EventsExecutor slices on both sides (as sim and servo), raw',
     dict(mode='slices', remote='slices')),
    ('two_events_pinned', '2 processes, as above, pinned (CPU 0 / CPU 1), raw',
     dict(mode='slices', remote='slices', pin=True)),
    ('two_single', '2 processes, SingleThreadedExecutor on both sides, raw',
     dict(mode='single', remote='single')),
    ('two_typed', '2 processes, EventsExecutor slices on both sides, typed',
     dict(mode='slices', remote='slices', typed=True)),
]


def run_pingpongs(domain, seconds, log_dir, modes, rounds):
    log(f'\n[3] bare DDS ping-pong, sensor_msgs/JointState (6 joints), stream QoS, '
        f'{seconds:g} s each, {rounds} interleaved rounds (domain {domain}); raw = CDR bytes as '
        'the nodes send them')
    out = {}
    try:
        inproc = pingpong_inprocess(domain, seconds, modes, rounds)
    except Exception as exc:  # noqa: BLE001 - report and go on
        inproc = {m: [] for m in modes}
        log(f'  in-process ping-pong FAILED: {exc}')
    for mode, vals in inproc.items():
        out['in_' + mode] = max(vals) if vals else float('nan')
        log(f'  in-process, EventsExecutor {COMPOSED_LABEL[mode]}, raw: '
            + ', '.join(f'{v:,.0f}' for v in vals) + ' round trips/s')
    vals = {key: [] for key, _, _ in PINGPONG_CASES}
    errors = {}
    for i in range(rounds):            # interleaved rounds: the same background load for all
        for key, label, kw in PINGPONG_CASES:
            if key in errors:
                continue               # a case that got no answer is not retried
            try:
                vals[key].append(pingpong(domain, seconds, log_dir=log_dir, **kw))
            except Exception as exc:  # noqa: BLE001 - report and go on
                errors[key] = exc
    for key, label, kw in PINGPONG_CASES:
        out[key] = max(vals[key]) if vals[key] else float('nan')
        log(f'  {label}: ' + (', '.join(f'{v:,.0f}' for v in vals[key]) + ' round trips/s'
                              if vals[key] else f'FAILED: {errors.get(key)}'))
    return out


# ---------------------------------------------------------------------------- profiles
def _in(*suffixes):
    return lambda f, n: any(f.endswith(x) for x in suffixes)


# groups of time inside the node callbacks (disjoint: none calls into another)
GROUPS = [
    ('sim physics step (dynamics.py + pinocchio aba)', _in('flexbot_sim/dynamics.py')),
    ('sim sensors (encoders, IMU, tool pose)', lambda f, n: f.endswith('flexbot_sim/sensors.py')
     or 'SE3ToXYZQUAT' in n),
    ('CDR pack/unpack of the messages (cdr.py)', _in('flexbot_sim/cdr.py')),
    ('rclpy publish (DDS write; intra-process delivery)', lambda f, n: f.endswith(
        'rclpy/publisher.py') or 'publish_raw' in n),
    ('servo core update (servo_core, cascade)', _in(
        'flexbot_control/servo_core.py', 'flexbot_control/cascade.py', 'flexbot_control/dob.py',
        'flexbot_control/feedforward.py', 'flexbot_control/excitation.py')),
]
_NODE_CODE = _in('flexbot_sim/sim_node.py', 'flexbot_control/servo_node.py')
_SPIN_BUILTINS = ('_rclpy_pybind11.spin>', '_rclpy_pybind11.spin_once>',
                  '_rclpy_pybind11.spin_until_future_complete>')


def _outer_cumtime(stats, pred):
    """Time spent in functions matching pred, counted where called from outside the set."""
    total = 0.0
    for (f, _l, n), (_cc, _nc, _tt, ct, callers) in stats.items():
        if not pred(f, n):
            continue
        if not callers:
            total += ct
        for (cf, _cl, cn), (_a, _b, _t, cct) in callers.items():
            if not pred(cf, cn):
                total += cct
    return total


def run_cprofile(domain, mode):
    log(f'\n[4a] cProfile of the composed loop thread (coupling direct), one 10 s '
        f'iteration (domain {domain})')
    stack = ComposedStack(domain, mode, profile=True, coupling='direct')
    client = Client(domain)
    try:
        wait_for(lambda: client.run.wait_for_service(0.1), 30.0, what='servo/run_iteration')
        client.load_task()
        it = client.run_iteration(counter=lambda: stack.sim.k)
        report_iteration('profiled iteration', it)
    finally:
        stack.close(client)
        client.close()
    stats = pstats.Stats(stack.profiler).stats
    wall, k = stack.spin_wall, stack.spin_samples
    log(f'  loop thread: {wall:.2f} s wall, {k} samples -> {k / wall:,.0f} samples/s under '
        f'cProfile = {wall / k * 1e6:.1f} us per sample (cProfile inflates the Python-heavy '
        'parts; [4b] samples without that bias)')
    node_code = (lambda f, n: _NODE_CODE(f, n) and n != 'spin_until_shutdown')
    callbacks = _outer_cumtime(stats, node_code)
    rows = [(label, _outer_cumtime(stats, pred)) for label, pred in GROUPS]
    rows.append(('node callbacks\' own code (sim_node, servo_node, numpy called there)',
                 callbacks - sum(t for _, t in rows)))
    spin_tt = sum(v[2] for key, v in stats.items() if key[2].endswith(_SPIN_BUILTINS))
    rows.append(('rclpy EventsExecutor C++ outside callbacks (take, dispatch, wait, GIL)',
                 spin_tt))
    rows.append(('Python around the executor (spin slices loop, context.ok, rest)',
                 wall - callbacks - spin_tt))
    log('  ' + 'where the loop thread\'s time goes'.ljust(72) + ' us/sample  share')
    for label, t in rows:
        log(f'  {label:72s} {t / k * 1e6:9.1f} {100 * t / wall:5.1f}%')
    s = io.StringIO()
    pstats.Stats(stack.profiler, stream=s).sort_stats('tottime').print_stats(18)
    text = s.getvalue()
    log('  top functions by tottime (whole loop thread):')
    for line in text[text.find('   ncalls'):].rstrip().splitlines():
        log('   ' + line[:160])
    return {'rows': rows, 'wall': wall, 'samples': k}


def classify_stack(frames):
    """Group of one py-spy sample of the loop thread (frames root -> leaf)."""
    text = ';'.join(frames)
    for label, keys in (
            ('sim physics step (dynamics.py + pinocchio)', ('dynamics.py',)),
            ('sim sensors (encoders, IMU, tool pose)', ('sensors.py',)),
            ('CDR pack/unpack (cdr.py)', ('cdr.py',)),
            ('rclpy publish (DDS write; intra-process delivery)', ('publisher.py',)),
            ('servo core update (servo_core, cascade)', ('servo_core.py', 'cascade.py'))):
        if any(k in text for k in keys):
            return label
    if any(('sim_node.py' in f or 'servo_node.py' in f) and 'spin_until_shutdown' not in f
           for f in frames):
        return 'node callbacks\' own code'
    leaf = frames[-1]
    lib = leaf[leaf.rfind('(') + 1:-1] if leaf.endswith(')') else leaf
    if '.py' in lib:
        return 'executor, outside callbacks: Python (spin_once loop, context.ok)'
    if lib.startswith('libc.so'):
        return 'executor, outside callbacks: libc (event-queue condvar/futex, clock)'
    if '_rclpy_pybind11' in lib:
        return 'executor, outside callbacks: rclpy C++ (take, dispatch)'
    return 'executor, outside callbacks: ' + lib


def run_pyspy(domain, mode, pyspy, log_dir, us_per_sample, seconds=5, rate=100):
    log(f'\n[4b] py-spy --native sampling ({rate} Hz, {seconds:g} s) of the composed loop thread '
        f'(coupling direct) during an iteration (domain {domain})')
    stack = ComposedStack(domain, mode, coupling='direct')
    client = Client(domain)
    out_file = os.path.join(log_dir, 'pyspy.txt')
    spy = None
    spy_out = ''
    try:
        wait_for(lambda: client.run.wait_for_service(0.1), 30.0, what='servo/run_iteration')
        client.load_task()
        loop_tid = stack.thread.native_id
        spy = subprocess.Popen([pyspy, 'record', '--pid', str(os.getpid()), '--native',
                                '--threads', '--rate', str(rate), '--duration', str(int(seconds)),
                                '--format', 'raw', '--output', out_file],
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                               start_new_session=True)
        it = client.run_iteration(counter=lambda: stack.sim.k)
        report_iteration('sampled iteration', it)
        spy_out = spy.communicate(timeout=seconds + 30.0)[0].decode(errors='replace')
    finally:
        if spy is not None and spy.poll() is None:
            os.killpg(spy.pid, 9)
            spy.wait()
        stack.close(client)
        client.close()
    if not os.path.exists(out_file):
        log(f'  py-spy wrote nothing: {spy_out.strip()[-400:]}')
        return None
    counts = defaultdict(int)
    total = 0
    with open(out_file) as f:
        for line in f:
            stack_text, _, n = line.rstrip().rpartition(' ')
            frames = stack_text.split(';')
            if not frames[0].startswith(f'thread ({loop_tid})'):
                continue
            counts[classify_stack(frames[1:] or ['?'])] += int(n)
            total += int(n)
    if total == 0:
        log('  no samples of the loop thread in the py-spy output')
        return None
    log(f'  {total} samples of the loop thread (py-spy pauses the process per sample, so the '
        'loop runs slower meanwhile: shares are what count; us/sample = share x the '
        f'unprofiled {us_per_sample:.0f} us per sample of [1])')
    log('  ' + 'group'.ljust(72) + ' us/sample  share')
    for label, n in sorted(counts.items(), key=lambda kv: -kv[1]):
        if 100 * n / total >= 0.5:
            log(f'  {label:72s} {us_per_sample * n / total:9.1f} {100 * n / total:5.1f}%')
    return counts


# ---------------------------------------------------------------------------- feedforward
def run_feedforward(samples=4000, repeat=15):
    from flexbot_control.feedforward import rne_feedforward
    from flexbot_control.trajectory import from_points
    from flexbot_description.model import build_model
    from flexbot_description.params import load_robot_params
    log(f'\n[5] RNE feedforward of a {samples}-sample six-joint trajectory '
        '(flexbot_sim M-16iB/20 model)')
    p = load_robot_params()
    model = build_model(p)
    data = model.createData()
    rng = np.random.default_rng(0)
    pts = np.array(HOME) + rng.uniform(-0.3, 0.3, size=(6, 6))
    pts[0] = HOME
    traj = from_points(np.linspace(0.0, (samples - 1) * DT, 6), pts, DT)
    assert len(traj) == samples, len(traj)
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        rne_feedforward(model, traj.q, traj.dq, traj.ddq, p.gear_ratio, p.motor_inertia,
                        p.motor_damping, data=data)
        times.append(time.perf_counter() - t0)
    ms = np.array(times) * 1e3
    log(f'  rne_feedforward: median {np.median(ms):.2f} ms, best {ms.min():.2f} ms over '
        f'{repeat} runs (target < 20 ms)')
    return float(np.median(ms))


# ---------------------------------------------------------------------------- before/after
SETUPS = ('direct', 'topics', 'separate', 'pinned')
SETUP_LABEL = {'direct': 'composed, coupling direct (stack default)',
               'topics': 'composed, coupling topics',
               'separate': 'separate, ros2 run sim + servo, not pinned',
               'pinned': 'separate, pinned (cpu_affinity [0] / [1])'}
# the packages whose code makes the loop; flexbot_tuning (the harness's runner) and the
# messages stay the installed ones
LOOP_PACKAGES = ('flexbot_sim', 'flexbot_control', 'flexbot_runtime', 'flexbot_description')


def code_env(root):
    """The environment of a child that imports the loop's packages from checkout ``root``."""
    env = dict(os.environ)
    src = os.path.join(os.path.abspath(root), 'ros2_ws', 'src')
    missing = [p for p in LOOP_PACKAGES if not os.path.isdir(os.path.join(src, p))]
    if missing:
        raise SystemExit(f'{root}: no {", ".join(missing)} under ros2_ws/src')
    env['PYTHONPATH'] = os.pathsep.join([os.path.join(src, p) for p in LOOP_PACKAGES]
                                        + [env.get('PYTHONPATH', '')])
    return env


def run_setups(setups, domain, iterations, log_dir):
    """{setup: [samples/s per iteration]} of the chosen setups."""
    out = {}
    for k, setup in enumerate(SETUPS):
        if setup not in setups:
            continue
        if setup in ('direct', 'topics'):
            its = run_composed(domain + k, setup, iterations)
            out[setup] = [it['samples'] / it['wall'] for it in its if 'samples' in it]
        else:
            its = run_separate(domain + k, iterations, log_dir, pinned=setup == 'pinned')
            out[setup] = [it['status_samples_per_s'] for it in its
                          if 'status_samples_per_s' in it]
    return out


def compare(args, setups):
    """--before: the setups on ROOT's code and on this checkout's, alternately."""
    me = ROOT
    runs = {'before': [], 'after': []}
    log(f'bench_loop --before: {os.cpu_count()} CPUs; setups {", ".join(setups)}; '
        f'{args.rounds} rounds of (before = {args.before}, after = {me}), '
        f'{args.iterations} iteration(s) of the 10 s task per setup and run')
    for r in range(args.rounds):
        for j, (tag, root) in enumerate((('before', args.before), ('after', me))):
            la = os.getloadavg()
            cmd = [sys.executable, os.path.abspath(__file__), '--child-json',
                   '--setups', ','.join(setups), '--iterations', str(args.iterations),
                   '--domain', str(args.domain + 4 * j)]
            t0 = time.perf_counter()
            proc = subprocess.run(cmd, env=code_env(root), capture_output=True, text=True,
                                  timeout=1800)
            lines = [x for x in proc.stdout.splitlines() if x.startswith('{')]
            if proc.returncode != 0 or not lines:
                log(f'  round {r + 1} {tag}: FAILED (exit {proc.returncode}): '
                    f'{(proc.stdout + proc.stderr)[-1500:]}')
                continue
            res = json.loads(lines[-1])
            res['load'] = la[0]
            runs[tag].append(res)
            log(f'  round {r + 1} {tag:6s} (code {res["code"]}): load average {la[0]:.2f} at start; '
                + '; '.join(f'{s} ' + ', '.join(f'{v / RATE:.2f}x' for v in res['rates'][s])
                            for s in setups if s in res['rates'])
                + f' ({time.perf_counter() - t0:.0f} s)')
    loads = [x['load'] for v in runs.values() for x in v]
    log(f'\nSUMMARY before/after (best samples/s of each setup over the {args.rounds} '
        'interleaved rounds; us per sample = 1e6 / samples/s, everything in the loop: sim step, '
        'IMU, servo update, publishing, executor)'
        + (f'; load average {min(loads):.2f}-{max(loads):.2f} at the runs\' starts'
           if loads else ''))
    log('| setup | before: samples/s, us/sample, RTF | after: samples/s, us/sample, RTF | '
        'after / before | target |')
    log('|---|---|---|---|---|')
    for s in setups:
        vals = {}
        for tag in ('before', 'after'):
            v = [x for res in runs[tag] for x in res['rates'].get(s, [])]
            vals[tag] = max(v) if v else float('nan')
        target = TARGET['composed' if s in ('direct', 'topics') else 'separate']
        cells = [f'{v:,.0f}, {1e6 / v:.1f} us, {v / RATE:.2f}x' for v in
                 (vals['before'], vals['after'])]
        log(f'| {SETUP_LABEL[s]} | {cells[0]} | {cells[1]} | '
            f'{vals["after"] / vals["before"]:.2f} | >= {target:g}x '
            f'({"met" if vals["after"] / RATE >= target else "NOT met"}) |')


# ---------------------------------------------------------------------------- main
def best_rate(its, key):
    vals = [it[key] / it['wall'] if key == 'samples' else it[key] for it in its if key in it]
    return max(vals) if vals else float('nan')


def find_pyspy():
    for path in (shutil.which('py-spy'), os.path.join(os.path.dirname(sys.executable), 'py-spy')):
        if path and os.path.exists(path):
            return path
    return None


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--domain', type=int, default=91, help='first ROS_DOMAIN_ID (uses 7)')
    ap.add_argument('--iterations', type=int, default=2,
                    help='iterations per setup (and rounds of the ping-pongs)')
    ap.add_argument('--pingpong-seconds', type=float, default=2.0)
    ap.add_argument('--no-py-spy', action='store_true', help='skip the native py-spy profile')
    ap.add_argument('--setups', default=','.join(SETUPS),
                    help=f'with --before: comma list of the loop setups to compare, of '
                    f'{", ".join(SETUPS)} (without it every setup runs)')
    ap.add_argument('--before', metavar='ROOT', help='compare with the code of checkout ROOT '
                    '(interleaved runs, see the module docstring)')
    ap.add_argument('--rounds', type=int, default=3, help='with --before: runs of each version')
    ap.add_argument('--child-json', action='store_true', help=argparse.SUPPRESS)
    args = ap.parse_args()
    setups = [x for x in args.setups.split(',') if x]
    bad = [x for x in setups if x not in SETUPS]
    if bad or not setups:
        ap.error(f'--setups: unknown {bad}; valid: {", ".join(SETUPS)}')
    if args.before:
        return compare(args, setups)
    t_start = time.perf_counter()
    log_dir = tempfile.mkdtemp(prefix='bench_loop_')
    if args.child_json:                  # a run of compare(): the rates alone, as JSON
        import flexbot_sim
        rates = run_setups(setups, args.domain, args.iterations, log_dir)
        shutil.rmtree(log_dir, ignore_errors=True)
        print(json.dumps({'rates': rates, 'code': os.path.dirname(os.path.dirname(
            os.path.abspath(flexbot_sim.__file__)))}), flush=True)
        return
    la = os.getloadavg()
    log(f'bench_loop: {os.cpu_count()} CPUs, load average {la[0]:.2f} {la[1]:.2f} {la[2]:.2f} '
        f'at start (the machine is shared); logs in {log_dir}')
    log(f'task: explicit JointTrajectory, 10 s at {RATE:g} Hz (20,001 samples) after the '
        'servo\'s 200 settle samples; IMU, ground truth and /clock published every sample')
    d = args.domain
    composed = {c: run_composed(d + k, c, args.iterations)
                for k, c in enumerate(('direct', 'topics'))}
    separate = {pin: run_separate(d + 2 + k, args.iterations, log_dir, pinned=pin)
                for k, pin in enumerate((False, True))}
    pp = run_pingpongs(d + 4, args.pingpong_seconds, log_dir, ('slices',), args.iterations)
    prof = run_cprofile(d + 5, 'slices')
    pyspy = None if args.no_py_spy else find_pyspy()
    if pyspy:
        try:
            run_pyspy(d + 6, 'slices', pyspy, log_dir,
                      1e6 / best_rate(composed['direct'], 'samples'))
        except Exception as exc:  # noqa: BLE001 - optional
            log(f'  py-spy profile failed: {exc}')
    else:
        log('\n[4b] py-spy not found (.venv/bin/pip install py-spy): native profile skipped')
    ff = run_feedforward()

    rows = [('composed, coupling direct (stack default)', best_rate(composed['direct'],
                                                                   'samples'),
             pp['in_slices'], TARGET['composed']),
            ('composed, coupling topics', best_rate(composed['topics'], 'samples'),
             pp['in_slices'], TARGET['composed']),
            ('separate, ros2 run sim + servo, not pinned',
             best_rate(separate[False], 'status_samples_per_s'), pp['two_events'],
             TARGET['separate']),
            ('separate, pinned (cpu_affinity [0] / [1])',
             best_rate(separate[True], 'status_samples_per_s'), pp['two_events_pinned'],
             TARGET['separate'])]
    log('\nSUMMARY (best of each setup\'s iterations and of the ping-pong rounds; samples/s of '
        'the lockstep loop while run_iteration ran; ratio = samples/s / round trips/s of the '
        'bare ping-pong of the same kind: raw CDR JointState, stream QoS, the same executors, '
        'spin and pinning; the direct coupling makes no DDS round trip per sample, so its '
        'ratio is to the round trip it replaces)')
    cols = ('setup', 'samples/s', 'real-time factor', 'ping-pong rt/s', 'ratio', 'target', 'met')
    widths = (42, 9, 16, 14, 5, 7, 3)
    log('| ' + ' | '.join(c.ljust(w) if i == 0 else c.rjust(w)
                          for i, (c, w) in enumerate(zip(cols, widths))) + ' |')
    log('|' + '|'.join('-' * (w + 2) for w in widths) + '|')
    for label, sps, ppr, target in rows:
        rtf = sps / RATE
        met = 'yes' if rtf >= target else 'NO'
        vals = (label, f'{sps:,.0f}', f'{rtf:.2f}x', f'{ppr:,.0f}', f'{sps / ppr:.2f}',
                f'>= {target:g}x', met)
        log('| ' + ' | '.join(v.ljust(w) if i == 0 else v.rjust(w)
                              for i, (v, w) in enumerate(zip(vals, widths))) + ' |')
    groups = [(f'composed {c}', its) for c, its in composed.items()] + [
        (f'separate {"pinned" if p else "not pinned"}', its) for p, its in separate.items()]
    log('whole run_iteration call incl. reset and settle (10 s of task / call wall): '
        + ', '.join(f'{label} {max(it["task_samples"] / it["wall"] for it in its) / RATE:.2f}x'
                    for label, its in groups if its))
    log(f'ping-pong for reference: in-process typed {pp["in_typed"]:,.0f} rt/s (DESIGN.md '
        f'section 5 kind), two processes typed {pp["two_typed"]:,.0f}, two processes '
        f'SingleThreadedExecutor raw {pp["two_single"]:,.0f} rt/s')
    log(f'cProfile\'d loop (direct): {prof["samples"] / prof["wall"]:,.0f} samples/s')
    log(f'feedforward, 4,000 samples x 6 joints: {ff:.2f} ms median (target < 20 ms: '
        f'{"met" if ff < 20 else "NOT met"})')
    log(f'total bench time {time.perf_counter() - t_start:.0f} s')
    shutil.rmtree(log_dir, ignore_errors=True)


if __name__ == '__main__':
    main()
