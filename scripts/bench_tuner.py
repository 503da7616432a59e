#!/usr/bin/env python3
"""Speed of the ESC tuner (issue 12 item 7). Prints figures; times nothing as a test.

1. End to end: joint_1's 65 iterations of arc:joint_1 from Table 3.1's initial gains through
   the Tune action of a tuner node in this process, against the composed stack started as a
   process (`ros2 run flexbot_control stack --no-recorder`): wall clock of the goal, the time
   inside servo/run_iteration (the servo's reset, settle and sample loop), and the tuner's own
   time per iteration (everything else: the gradient, the barrier and the step search,
   feedback; the gains go with the run_iteration request, checked inside it), with the
   quick-service round trips (set_gains only to restore gains after a failed iteration) apart.
2. The core alone (no ROS): EscTuning steps against an instant fake servo (a quadratic cost),
   i.e. the gradient estimate, eq 3.13 with its gradient, the step-size tree with the sampled
   check, per iteration.
3. Inside servo/run_iteration (item 7 counts all of it but the sample loop): the composed stack
   in this process (flexbot_tuning.stack_runner, the same build_stack as the stack process),
   run_iteration of arc:joint_1 with a gain change in the request, as the tuner sends it, with the
   supervisor's phases timestamped by wrappers around its methods: the streaming check and arm
   before the reset, the sim/reset (in the composed stack run on the sample loop's thread,
   with the settle's samples stepped inside it as its rest: until the reply or the first task
   sample, whichever comes first), the settle margin (reply to the first task sample: the
   lockstep samples of the settle over DDS, none in process), the sample
   loop (first to last task sample), the wake-up after the last sample, the result (eq 3.27 and
   the norms, core.result) and the message building, and the reply's way back.
The machine's load average is printed with the figures (2 shared CPUs: figures move with it).

Usage: scripts/bench_tuner.py [--iterations 65] [--skip-stack] [--split-iterations 30]
       [--stack-log PATH] [--domain N]
"""
import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from tuning_graph import TuningGraph, load_average, progress  # noqa: E402


def core_only(iterations):
    from flexbot_description.linearize import two_mass_parameters
    from flexbot_description.params import load_robot_params

    from flexbot_tuning import tuning_run as T
    p = load_robot_params()
    tm = two_mass_parameters(p, 'joint_1', p.posture('home'))
    x1 = np.array([10.0, 0.23, 0.1])
    opt = np.array([10.3, 0.35, 0.125])

    class Instant:
        gains = {f'joint_{i}': (10.0, 0.2, 0.1) for i in range(1, 7)}

        def get_gains(self):
            return dict(self.gains), 'pid'

        def set_gains(self, g):
            self.gains.update(g)
            return True, ''

        def set_trajectory(self, task):
            return True, ''

        def set_mode(self, mode):
            return True, ''

        def run_iteration(self, return_signals=False):
            g = np.array(self.gains['joint_1'])
            c = 300.0 * (1 + 2 * np.sum(((g - opt) / x1) ** 2))
            return T.IterationData('ok', '', 1, T.JOINT_NAMES, (c, 1, 1, 1, 1, 1),
                                   (c, 1, 1, 1, 1, 1), 1.0, 0.3)
    run = T.EscTuning(T.make_config(['joint_1'], iterations=iterations), Instant(), [tm])
    run.start()
    times = []
    while not run.done:
        t0 = time.perf_counter()
        run.step()
        times.append(time.perf_counter() - t0)
    return np.array(times)


PHASES = (('call', 'run_iteration request to its callback'),
          ('pre_reset', 'gains (checked) + streaming check + arm'),
          ('reset', 'sim/reset with its rest, to the reply or the start'),
          ('settle', 'settle margin: reset reply -> first task sample'),
          ('loop', 'sample loop (first -> last task sample)'),
          ('wake', 'last sample -> the response is built'),
          ('result', 'core.result (eq 3.27, norms)'),
          ('message', 'IterationResult message, publish'),
          ('reply', 'the response back to the caller'))


def inside_split(iterations, domain):
    """Section 3 of the module docstring: per-phase times [s] of each iteration, a dict of
    arrays (the first iteration, which loads the task, left out)."""
    from flexbot_control.cascade import TABLE_3_1_INITIAL

    from flexbot_msgs.srv import RunIteration

    from flexbot_tuning.stack_runner import StackRunner
    r = StackRunner(domain, log_level='warn')
    sup, core = r.supervisor, r.nodes[1].core
    t = {}

    def stamp(obj, name, key):
        f = getattr(obj, name)

        def w(*args, **kw):
            t.setdefault(key + '_in', time.perf_counter())
            out = f(*args, **kw)
            t[key + '_out'] = time.perf_counter()
            return out
        setattr(obj, name, w)
    for obj, name, key in ((sup, '_run', 'run'), (sup, '_respond', 'respond'),
                           (core, 'result', 'result'), (core, '_finish', 'finish')):
        stamp(obj, name, key)
    for name in ('_reset_direct', '_reset_over_dds'):      # the reset, in process or DDS
        f = getattr(sup, name)

        def timed_reset(*args, _f=f):
            t['reset_in'] = time.perf_counter()
            out = _f(*args)
            t['reset_out'] = time.perf_counter()
            return out
        setattr(sup, name, timed_reset)
    run_sample = core._run_sample

    def first_sample(*args):
        if core.i == 0:
            t['start'] = time.perf_counter()
        return run_sample(*args)
    core._run_sample = first_sample
    rows = []
    try:
        r.set_trajectory('arc:joint_1')
        r.set_mode('pid')
        base = {k: np.array(v, float) for k, v in TABLE_3_1_INITIAL.items()}
        for k in range(iterations + 1):
            g = {key: v.copy() for key, v in base.items()}
            g['kp'][0] *= 1.0 + 0.01 * (k % 3)          # a gain change per iteration
            # the gains with the run_iteration request, as the tuner sends them
            req = RunIteration.Request(gains=r.gain_msgs(g, joints=[0]))
            t.clear()
            t1 = time.perf_counter()
            res = r.call(RunIteration, '/flexbot/servo/run_iteration', req).result
            t2 = time.perf_counter()
            if res.status != 'ok' or 'start' not in t or 'reset_in' not in t:
                raise RuntimeError(f'iteration {k}: {res.status} {res.message}')
            rows.append({'call': t['run_in'] - t1,
                         'pre_reset': t['reset_in'] - t['run_in'],
                         # in process the first task sample can come before the supervisor
                         # has woken up with the reply (the start is set on the loop's thread)
                         'reset': min(t['reset_out'], t['start']) - t['reset_in'],
                         'settle': max(0.0, t['start'] - t['reset_out']),
                         'loop': t['finish_out'] - t['start'],
                         'wake': t['respond_in'] - t['finish_out'],
                         'result': t['result_out'] - t['result_in'],
                         'message': (t['respond_out'] - t['respond_in'])
                         - (t['result_out'] - t['result_in']),
                         'reply': t2 - t['run_out'], 'samples': res.samples})
    finally:
        r.close()
    rows = rows[1:]
    return {k: np.array([row[k] for row in rows], dtype=float) for k in rows[0]}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--iterations', type=int, default=65)
    ap.add_argument('--skip-stack', action='store_true')
    ap.add_argument('--stack-log', default=None,
                    help='keep the stack process\'s log here (its per-iteration lines show '
                    'where the wall time of section 1 went)')
    ap.add_argument('--split-iterations', type=int, default=30,
                    help='iterations of section 3 (0: skip it)')
    ap.add_argument('--domain', type=int, default=None,
                    help='ROS domain of the stack (default: a random one in 30-89)')
    a = ap.parse_args()
    print(f'# bench_tuner ({load_average()} at the start)')
    t = core_only(a.iterations) * 1e3
    print(f'core alone, {t.size} iterations: mean {t.mean():.1f} ms, median '
          f'{np.median(t):.1f} ms, p90 {np.percentile(t, 90):.1f} ms, max {t.max():.1f} ms '
          f'(iteration 1 builds the barrier: {t[0]:.1f} ms)')
    own = None
    if not a.skip_stack:
        from flexbot_msgs.action import Tune
        from flexbot_msgs.msg import JointGains
        import tempfile
        log_path = a.stack_log or os.path.join(tempfile.mkdtemp(prefix='bench_tuner_'),
                                               'stack.log')
        g = TuningGraph(a.domain, {'output_dir': ''}, log_path=log_path)
        try:
            goal = Tune.Goal(joints=['joint_1'], task='arc:joint_1', iterations=a.iterations,
                             apply_final=False)
            goal.initial_gains = [JointGains(name='joint_1', kp=10.0, kv=0.23, ki=0.1)]
            r, wall = g.tune(goal, progress('bench'))
            sys.stderr.write('\n')
            tm = g.tuner.last_timing
        finally:
            g.close()
        own = np.array(tm['tuner_times']) * 1e3
        servo = np.array(tm['servo_times'])
        n = len(own)
        print(f'end to end, joint_1, {n} iterations of arc:joint_1: {wall:.1f} s wall '
              f'({wall / n:.2f} s per iteration), of which in servo/run_iteration '
              f'{servo.sum():.1f} s ({servo.mean():.2f} s per iteration); result: {r.message}')
        print(f"tuner's own time per iteration: mean {own.mean():.1f} ms, median "
              f'{np.median(own):.1f} ms, p90 {np.percentile(own, 90):.1f} ms, max '
              f'{own.max():.1f} ms;'
              f' of it quick servo round trips (set_gains, ...) '
              f'{1e3 * tm["round_trips"] / n:.1f} ms per iteration on average')
        # the sample loop of each iteration, from the servo's log line in the stack process:
        # run_iteration's time at the tuner minus it is the rest of item 7's own time, measured
        # in the run itself (no in-process stand-in)
        import re
        with open(log_path, errors='replace') as f:
            loops = [float(m.group(1)) for m in re.finditer(r'\(sample loop ([0-9.]+) s\)',
                                                              f.read())]
        ran = servo > 0                     # the tuner's refused steps call no servo
        if len(loops) == ran.sum():
            rest = (servo[ran] - np.array(loops)) * 1e3
            print(f'  in run_iteration but not its sample loop (the tuner\'s time of each call '
                  f'minus the servo\'s logged sample loop): mean {rest.mean():.1f} ms, median '
                  f'{np.median(rest):.1f} ms, p90 {np.percentile(rest, 90):.1f} ms; with the '
                  f'own time outside: {own.mean() + rest.mean():.1f} ms per iteration (mean), '
                  f'{np.median(own[ran] + rest):.1f} ms (median)')
        else:
            print(f'  (the stack log has {len(loops)} sample-loop lines for {ran.sum()} '
                  f'iterations run: '
                  'no direct split)')
    inside = None
    if a.split_iterations > 0:
        import random
        dom = a.domain + 1 if a.domain is not None else random.randint(30, 89)
        sp = inside_split(a.split_iterations, dom)
        n = len(sp['loop'])
        print(f'inside servo/run_iteration, {n} iterations of arc:joint_1 in process '
              f'(section 3; median / mean / p90 ms):')
        for key, label in PHASES:
            v = sp[key] * 1e3
            print(f'  {label:48s} {np.median(v):7.1f} {v.mean():7.1f} '
                  f'{np.percentile(v, 90):7.1f}')
        per = sp['loop'] / sp['samples'] * 1e6
        print(f'  (sample loop {np.median(per):.0f} us per task sample)')
        inside = sum(np.median(sp[k]) for k in ('call', 'pre_reset', 'reset', 'settle', 'wake',
                                                  'result', 'message', 'reply')) * 1e3
        print(f'  inside run_iteration but not the sample loop: {inside:.1f} ms per iteration '
              f'(sum of medians), of it the settle {1e3 * np.median(sp["settle"]):.1f} ms')
        if own is not None:
            print(f"tuner's own time by item 7 (everything but the sample loop): "
                  f'{own.mean():.1f} ms outside run_iteration (mean, section 1) + {inside:.1f} ms '
                  f'inside = {own.mean() + inside:.1f} ms per iteration')
    print(f'({load_average()} at the end)')


if __name__ == '__main__':
    main()
