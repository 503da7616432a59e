#!/usr/bin/env python3
"""Speed of the ESC tuner (issue 12 item 7). Prints figures; times nothing as a test.

1. End to end: joint_1's 65 iterations of arc:joint_1 from Table 3.1's initial gains through
   the Tune action of a tuner node in this process, against the composed stack started as a
   process (`ros2 run flexbot_control stack --no-recorder`): wall clock of the goal, the time
   inside servo/run_iteration (the servo's reset, settle and sample loop), and the tuner's own
   time per iteration (everything else: set_gains round trip with the servo's stability check,
   the gradient, the barrier and the step search, feedback), with the quick-service round trips
   apart.
2. The core alone (no ROS): EscTuning steps against an instant fake servo (a quadratic cost),
   i.e. the gradient estimate, eq 3.13 with its gradient, the step-size tree with the sampled
   check, per iteration.
The machine's load average is printed with the figures (2 shared CPUs: figures move with it).

Usage: scripts/bench_tuner.py [--iterations 65] [--skip-stack] [--domain N]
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


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--iterations', type=int, default=65)
    ap.add_argument('--skip-stack', action='store_true')
    ap.add_argument('--domain', type=int, default=None,
                    help='ROS domain of the stack (default: a random one in 30-89)')
    a = ap.parse_args()
    print(f'# bench_tuner ({load_average()} at the start)')
    t = core_only(a.iterations) * 1e3
    print(f'core alone, {t.size} iterations: mean {t.mean():.1f} ms, median '
          f'{np.median(t):.1f} ms, p90 {np.percentile(t, 90):.1f} ms, max {t.max():.1f} ms '
          f'(iteration 1 builds the barrier: {t[0]:.1f} ms)')
    if a.skip_stack:
        return
    from flexbot_msgs.action import Tune
    from flexbot_msgs.msg import JointGains
    g = TuningGraph(a.domain, {'output_dir': ''})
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
          f'{np.median(own):.1f} ms, p90 {np.percentile(own, 90):.1f} ms, max {own.max():.1f} ms;'
          f' of it the quick servo round trips (set_gains with the servo\'s check, ...) '
          f'{1e3 * tm["round_trips"] / n:.1f} ms per iteration on average')
    print(f'({load_average()} at the end)')


if __name__ == '__main__':
    main()
